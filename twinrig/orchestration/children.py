"""The orchestrator's children: how each is started (exec or fork), waited for
(its READY line), stopped and reported; the transports and command lines they
get. See :mod:`twinrig.orchestration.experiment`."""

from __future__ import annotations

import contextlib
import queue
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from bus.transport import open_bus
from controller.trajectories import by_name
from emulator.params import RigParams
from emulator.rigfile import load_rig
from emulator.station import StationParams
from runtime.common import RuntimeFailure
from runtime.config import Config
from runtime.output import UserError, write_json
from twinrig.identification import identify_both
from twinrig.orchestration import launch, network
from twinrig.orchestration.launch import ForkedChild

STOP_GRACE_S = 5.0


class Interrupted(Exception):
    """SIGINT/SIGTERM to the orchestrator."""


class ChildFailure(RuntimeFailure):
    """A run that could not go on (a child failed, died or never got going), after
    every child was stopped: their exit codes and the emulator's counters."""

    def __init__(self, message: str, codes: dict[str, int | None],
                 emulator_stats: dict[str, int]) -> None:
        super().__init__(message)
        self.codes = codes
        self.emulator_stats = emulator_stats


@dataclass
class Child:
    """One child process, its stdout lines (a reader thread) and its log file."""

    name: str
    argv: list[str]
    log_path: Path
    launcher: str = "exec"  # twinrig.orchestration.launch: exec (fresh interpreter) or fork
    proc: subprocess.Popen[str] | ForkedChild | None = None
    lines: queue.Queue[str] = field(default_factory=queue.Queue)
    stdout: list[str] = field(default_factory=list)
    _log: TextIO | None = None
    _reader: threading.Thread | None = None

    def start(self, env: dict[str, str]) -> None:
        self._log = self.log_path.open("w")
        self.proc = launch.start(self.argv, self._log, env, self.launcher)
        self._reader = threading.Thread(target=self._read, name=f"{self.name}-stdout",
                                        daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.stdout.append(line)
            self.lines.put(line)

    def wait_ready(self, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self.lines.get(timeout=0.05)
            except queue.Empty:
                line = None
            if line is not None and line.startswith("READY"):
                return line
            code = self.poll()
            if code is not None and self.lines.empty():
                raise RuntimeFailure(f"{self.name} exited with code {code} before it was ready"
                                     f"{self.last_words()}")
            if time.monotonic() > deadline:
                raise RuntimeFailure(f"{self.name} not ready within {timeout_s:g} s"
                                     f"{self.last_words()}")

    def poll(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def last_words(self) -> str:
        """': <last non-empty log line>' or ''."""
        if self._log is not None and not self._log.closed:
            self._log.flush()
        try:
            lines = [ln.strip() for ln in self.log_path.read_text().splitlines() if ln.strip()]
        except OSError:
            lines = []
        return f": {lines[-1]}" if lines else ""

    def stop(self, grace_s: float = STOP_GRACE_S) -> int | None:
        """SIGTERM, then SIGKILL after ``grace_s``; returns the exit code."""
        p = self.proc
        if p is None:
            return None
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
            try:
                p.wait(grace_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    p.kill()
                p.wait(5.0)
        self.close()
        return p.returncode

    def close(self) -> None:
        if self._reader is not None:
            self._reader.join(timeout=2.0)
        if self.proc is not None and self.proc.stdout is not None:
            self.proc.stdout.close()
        if self._log is not None and not self._log.closed:
            self._log.close()

    def line_values(self, prefix: str) -> dict[str, str] | None:
        """``key=value`` items of the newest stdout line starting with ``prefix``."""
        for line in reversed(self.stdout):
            if line.startswith(prefix):
                items = (item.partition("=") for item in line[len(prefix):].split())
                return {k: v for k, eq, v in items if eq}
        return None

    def stopped_line(self) -> dict[str, int]:
        """The counters of the emulator's ``STOPPED`` line."""
        out: dict[str, int] = {}
        for key, value in (self.line_values("STOPPED ") or {}).items():
            with contextlib.suppress(ValueError):
                out[key] = int(value)
        return out


# --------------------------------------------------------------------------- set-up


def transports(cfg: Config) -> tuple[str, str]:
    """(emulator URL, the others' URL) for the experiment's transport
    (:mod:`twinrig.orchestration.network`: a transport without fixed endpoints
    gets a free loopback port here; fix it once with
    :func:`~twinrig.orchestration.network.fixed_transport` to reuse them)."""
    kind = cfg.bus.transport.strip()
    if kind.startswith("socketcan:"):

        try:
            open_bus(kind).shutdown()
        except Exception as exc:
            raise UserError(socketcan_unavailable(kind, exc)) from None
        return kind, kind
    return network.urls(network.fixed_transport(cfg))


def socketcan_unavailable(url: str, exc: BaseException) -> str:
    """One line: why ``url`` (``socketcan:<ifname>``) cannot be opened, and what sets
    that interface up (a vcan is created; a real CAN interface is brought up)."""
    ifname = url.partition(":")[2]
    reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    reason = reason.removeprefix(f"{url}: ")
    if ifname.startswith("vcan"):
        hint = f"modprobe vcan; ip link add dev {ifname} type vcan; ip link set up {ifname}"
    else:
        hint = f"ip link set {ifname} up type can bitrate 1000000"
    return f"{url}: {reason} (on Linux: {hint})"


def thetas(cfg: Config, out: Path, log: TextIO) -> tuple[Path, dict[str, Any] | None]:
    """The identified models as a file for the controller (identifying if needed)."""
    path = out / "identify.json"
    c = cfg.controller
    if c.theta1 and c.theta2:
        write_json(path, {"theta1": list(c.theta1), "theta2": list(c.theta2),
                          "period_s": c.theta_period_s})
        return path, None

    log.write(f"[experiment] identifying both axes (FFRLS, 7 V step, {cfg.emulator.plant} "
              f"plant, seed {cfg.emulator.seed})\n")
    rig = load_rig(cfg.emulator.rig) if cfg.emulator.rig else None
    station = StationParams(rig=rig or RigParams(), fmu=cfg.fmu)
    ident = identify_both(cfg.emulator.plant, cfg.emulator.seed, cfg.timing.period_s,
                          station=station)
    obj = {f"axis{a}": ident[a].as_json() for a in (1, 2)}
    write_json(path, obj)
    return path, obj


def child_argv(cfg: Config, which: str, url: str, out: Path, ident: Path | None,
               identify_axis: int = 0, start_mm: float | None = None) -> list[str]:
    """The command line of a child; the emulator's rods start at ``start_mm`` (default:
    the profile's r(0); identification: 10 mm)."""
    argv = [sys.executable, "-m", "twinrig.cli", which]
    if cfg.source != "defaults":
        argv += ["--config", cfg.source]
    c, e = cfg.controller, cfg.emulator
    if which == "emulator":

        # identification starts at 10 mm, as twinrig.identification does
        if start_mm is None:
            start_mm = 10.0 if identify_axis else by_name(c.scenario)(0.0) * 1000.0
        argv += ["--transport", url, "--plant", e.plant, "--seed", str(e.seed),
                 "--clock", c.clock, "--start-mm", repr(start_mm),
                 "--command-timeout", repr(e.command_timeout_s)]
        if e.rig:
            argv += ["--rig", e.rig]
        if not identify_axis:
            argv += ["--trace", str(out / "emulator_trace.csv")]
    elif identify_axis:
        argv += ["--transport", url, "--clock", c.clock, "--identify-axis", str(identify_axis),
                 "--out", str(out)]
    else:
        assert ident is not None
        argv += ["--no-plots"]  # collect() draws run.png (one matplotlib per run, not two)
        argv += ["--transport", url, "--scenario", c.scenario, "--sync", c.sync,
                 "--params", c.params, "--inverse", c.inverse, "--clock", c.clock,
                 "--pid-gains", c.pid_gains, "--mradic-update", c.mradic_update,
                 "--ident", str(ident), "--out", str(out)]
        if c.hold_band_v >= 0.0:
            argv += ["--hold-band", repr(c.hold_band_v)]
        if c.duration_s > 0.0:
            argv += ["--duration", repr(c.duration_s)]
    return argv


