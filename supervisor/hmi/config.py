"""``[supervisor.hmi]``: whether the supervisor serves the web HMI, where, and with which TLS.

Plain HTTP only on a loopback address (127.0.0.0/8, ::1, localhost): on any
other host the page, its login and its e-stop button would travel in clear
over a network, so a non-loopback ``host`` needs ``tls_cert`` and
``tls_key`` (PEM files), and the server speaks HTTPS.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DEFAULT_PORT = 8080
_KEYS = {"enabled", "host", "port", "tls_cert", "tls_key", "sample_s"}


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class HmiConfig:
    enabled: bool = False
    """Off when the config is built in code; ``[supervisor.hmi]`` of a file turns it on
    unless it says ``enabled = false`` (:meth:`from_mapping`)."""
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    """0: any free port. The default port, when taken, falls back to a free one
    (the URL is printed at start); a port the config names must be free."""
    port_given: bool = False
    tls_cert: str = ""
    tls_key: str = ""
    sample_s: float = 0.05
    """One sample to the page every this many seconds (20 Hz; the scan is 10 ms)."""

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ValueError(f"hmi enabled must be true or false, got {self.enabled!r}")
        if not isinstance(self.host, str) or not self.host:
            raise ValueError(f"hmi host must be a non-empty string, got {self.host!r}")
        if isinstance(self.port, bool) or not isinstance(self.port, int) \
                or not 0 <= self.port <= 65535:
            raise ValueError(f"hmi port must be an integer 0..65535, got {self.port!r}")
        if isinstance(self.sample_s, bool) or not isinstance(self.sample_s, (int, float)) \
                or not 0.01 <= self.sample_s <= 0.1:
            raise ValueError(f"hmi sample_s must be 0.01..0.1 s (>= 10 Hz), got {self.sample_s!r}")
        if bool(self.tls_cert) != bool(self.tls_key):
            raise ValueError("hmi tls_cert and tls_key go together (PEM certificate and key)")
        if not self.tls and not is_loopback(self.host):
            raise ValueError(f"hmi host {self.host!r} is not loopback: plain HTTP is for "
                             "loopback only; set tls_cert and tls_key for HTTPS")
        for name in ("tls_cert", "tls_key"):
            path = getattr(self, name)
            if path and not Path(path).is_file():
                raise ValueError(f"hmi {name} {path!r}: no such file")

    @property
    def tls(self) -> bool:
        return bool(self.tls_cert)

    @property
    def scheme(self) -> str:
        return "https" if self.tls else "http"

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], base: Path | None = None) -> HmiConfig:
        """From ``[supervisor.hmi]``: on unless ``enabled = false``; relative certificate
        paths are relative to ``base`` (the config file's folder)."""
        unknown = set(table) - _KEYS
        if unknown:
            raise ValueError(f"unknown keys in [supervisor.hmi]: {sorted(unknown)}")
        kw = dict(table)
        for name in ("tls_cert", "tls_key"):
            if name in kw:
                if not isinstance(kw[name], str):
                    raise ValueError(f"hmi {name} must be a path, got {kw[name]!r}")
                if base is not None and kw[name] and not Path(kw[name]).is_absolute():
                    kw[name] = str(base / kw[name])
        return cls(enabled=kw.pop("enabled", True), port_given="port" in kw, **kw)
