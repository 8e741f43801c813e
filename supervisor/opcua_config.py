"""The OPC UA server's settings (``[supervisor.opcua]``) and its users.

Plain data, no asyncua: the scan loop's process loads and checks them and
hands them to the OPC UA server's own process (``supervisor.opcua_child``);
the server itself is ``supervisor.opcua_server``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import hmac
import ipaddress
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# ---------------------------------------------------------------------------- config


@dataclass(frozen=True)
class OpcUser:
    """An operator allowed to call commands: name and the SHA-256 hex digest of the password."""

    name: str
    password_sha256: str

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("OpcUser.name must not be empty")
        digest = self.password_sha256.lower()
        if len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
            raise ValueError(f"OpcUser.password_sha256 of {self.name!r} must be 64 hex digits")

    @classmethod
    def with_password(cls, name: str, password: str) -> OpcUser:
        return cls(name, hashlib.sha256(password.encode()).hexdigest())

    def check(self, password: str) -> bool:
        digest = hashlib.sha256(password.encode()).hexdigest()
        return hmac.compare_digest(digest, self.password_sha256.lower())


#: The security policies the server can offer, by their config names
#: (``supervisor.opcua_server.POLICIES`` maps them to asyncua's).
POLICY_NAMES: tuple[str, ...] = ("None", "Basic256Sha256_Sign", "Basic256Sha256_SignAndEncrypt")
APPLICATION_URI = "urn:twinrig:supervisor"
#: File names of the server's own certificate and key when generated into ``pki_dir``.
GENERATED_CERT, GENERATED_KEY = "server_cert.der", "server_key.pem"


def is_loopback(host: str) -> bool:
    """``127.0.0.0/8``, ``::1`` or ``localhost``: reachable from this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name other than localhost: may resolve anywhere
        return False


@dataclass(frozen=True)
class OpcUaConfig:
    host: str = "127.0.0.1"
    port: int = 4840
    users: tuple[OpcUser, ...] = ()
    anonymous_read: bool = True
    command_timeout_s: float = 2.0  # a method call waits this long for its scan
    security: tuple[str, ...] = ("None",)
    """Offered policies, names of :data:`POLICY_NAMES`. The Basic256Sha256 ones need the
    server's certificate (``certificate`` + ``private_key``, or generated into
    ``pki_dir``) and ``trusted_clients``."""
    certificate: str = ""
    private_key: str = ""
    pki_dir: str = ""
    """Where the server's certificate and key are generated on first start (and kept:
    clients pin it), when ``certificate`` is not given."""
    trusted_clients: str = ""
    """A folder of trusted client certificates (.der / .pem); default ``<pki_dir>/trusted``.
    A secure channel from a certificate not in it is refused."""
    allow_none_remote: bool = False
    """Offer SecurityPolicy None on a host other than loopback (explicitly, or never)."""

    def __post_init__(self) -> None:
        if self.__dict__.get("_unchecked"):
            return
        problems = self.problems()
        if problems:
            raise ValueError("; ".join(problems))

    def problems(self) -> list[str]:
        """Every mistake of the settings, one line each."""
        out: list[str] = []
        if not isinstance(self.host, str) or not self.host:
            out.append("host must be a non-empty string")
        if isinstance(self.port, bool) or not (isinstance(self.port, int)
                                               and 1 <= self.port <= 65535):
            out.append(f"port must be an int in 1..65535, got {self.port!r}")
        if not (isinstance(self.command_timeout_s, (int, float))
                and self.command_timeout_s > 0.0):
            out.append(f"command_timeout_s must be > 0, got {self.command_timeout_s!r}")
        names = [u.name for u in self.users]
        if len(set(names)) != len(names):
            out.append(f"users has duplicate names: {names!r}")
        for key in ("anonymous_read", "allow_none_remote"):
            if not isinstance(getattr(self, key), bool):
                out.append(f"{key} must be true or false, got {getattr(self, key)!r}")
        bad = [p for p in self.security if p not in POLICY_NAMES]
        if bad or not self.security:
            out.append(f"security must list one or more of {', '.join(POLICY_NAMES)}, "
                       f"got {list(self.security)!r}")
        if self.secure:
            if bool(self.certificate) != bool(self.private_key):
                out.append("certificate and private_key go together (or neither: generated "
                           "into pki_dir)")
            if not self.certificate and not self.pki_dir:
                out.append(f"security {self.secure_names()!r} needs the server's certificate: "
                           "certificate + private_key, or pki_dir to generate it into")
            if not self.trusted_folder:
                out.append(f"security {self.secure_names()!r} needs trusted_clients (a folder "
                           "of client certificates) or pki_dir (then <pki_dir>/trusted)")
        if ("None" in self.security and isinstance(self.host, str) and self.host
                and not is_loopback(self.host) and self.allow_none_remote is not True):
            out.append(f"security \"None\" on host {self.host!r} (not loopback): anyone on "
                       "that network reads the traffic and the passwords; offer "
                       "Basic256Sha256_SignAndEncrypt, or set allow_none_remote = true")
        return out

    @property
    def secure(self) -> bool:
        return any(p != "None" for p in self.security)

    def secure_names(self) -> list[str]:
        return [p for p in self.security if p != "None"]

    @property
    def trusted_folder(self) -> str:
        if self.trusted_clients:
            return self.trusted_clients
        return str(Path(self.pki_dir) / "trusted") if self.pki_dir else ""

    @property
    def endpoint(self) -> str:
        return f"opc.tcp://{self.host}:{self.port}"

    @classmethod
    def from_mapping(cls, table: Mapping[str, Any], base: Path | None = None) -> OpcUaConfig:
        """From a TOML table: host, port, anonymous_read, command_timeout_s, security,
        certificate, private_key, pki_dir, trusted_clients (paths relative to ``base``,
        the config file's folder), allow_none_remote and ``[[users]]`` with ``name``
        and ``password_sha256`` (or ``password``). Every mistake, one line each, in
        one ValueError."""
        errs: list[str] = []
        known = {"host", "port", "anonymous_read", "command_timeout_s", "users", "security",
                 "certificate", "private_key", "pki_dir", "trusted_clients",
                 "allow_none_remote"}
        unknown = set(table) - known
        if unknown:
            errs.append(f"unknown OPC UA config keys: {sorted(unknown)} "
                        f"(valid: {', '.join(sorted(known))})")
        users = []
        raw_users = table.get("users", ())
        if not isinstance(raw_users, (list, tuple)):
            errs.append("users must be a list of tables ([[supervisor.opcua.users]])")
            raw_users = ()
        for u in raw_users:
            if not isinstance(u, Mapping):
                errs.append(f"an OPC UA user must be a table, got {u!r}")
                continue
            extra = set(u) - {"name", "password_sha256", "password"}
            if extra:
                errs.append(f"unknown OPC UA user keys: {sorted(extra)}")
                continue
            if ("password" in u) == ("password_sha256" in u):
                errs.append(f"OPC UA user {u.get('name')!r} needs exactly one of "
                            "password_sha256 or password")
                continue
            try:
                if "password" in u:
                    users.append(OpcUser.with_password(str(u.get("name", "")),
                                                       str(u["password"])))
                else:
                    users.append(OpcUser(str(u.get("name", "")), str(u["password_sha256"])))
            except ValueError as exc:
                errs.append(str(exc))
        kw: dict[str, Any] = {k: table[k] for k in ("host", "port", "anonymous_read",
                                                    "command_timeout_s", "allow_none_remote")
                              if k in table}
        if "security" in table:
            sec = table["security"]
            sec = [sec] if isinstance(sec, str) else sec
            if not (isinstance(sec, list) and all(isinstance(x, str) for x in sec)):
                errs.append(f"security must be a list of policy names, got {sec!r}")
            else:
                kw["security"] = tuple(sec)
        for key in ("certificate", "private_key", "pki_dir", "trusted_clients"):
            if key in table:
                v = table[key]
                if not isinstance(v, str) or not v:
                    errs.append(f"{key} must be a path, got {v!r}")
                    continue
                kw[key] = str((base or Path.cwd()) / v) if not Path(v).is_absolute() else v
        # every field's checks (the dataclass's own raise would say only the first)
        errs += _defaults_with(users=tuple(users), **kw).problems()
        for path_key in ("certificate", "private_key"):
            path = kw.get(path_key)
            if path and not Path(path).is_file():
                errs.append(f"{path_key} {path!r}: no such file")
        if errs:
            raise ValueError("\n".join(errs))
        return cls(users=tuple(users), **kw)


def _defaults_with(**values: Any) -> OpcUaConfig:
    """An unchecked :class:`OpcUaConfig` of ``values`` (for :meth:`OpcUaConfig.problems`)."""
    probe = object.__new__(OpcUaConfig)
    object.__setattr__(probe, "_unchecked", True)
    for f in dataclasses.fields(OpcUaConfig):
        object.__setattr__(probe, f.name, values.get(f.name, f.default))
    return probe


def to_json(cfg: OpcUaConfig) -> dict[str, Any]:
    """``cfg`` as plain JSON data (what the OPC UA server's process is handed);
    :func:`from_json` reads it back."""
    return dataclasses.asdict(cfg)


def from_json(data: Mapping[str, Any]) -> OpcUaConfig:
    kw = dict(data)
    kw["users"] = tuple(OpcUser(**u) for u in kw.get("users", ()))
    kw["security"] = tuple(kw.get("security", ("None",)))
    return OpcUaConfig(**kw)
