"""`twinrig experiment`: one experiment across the emulator and controller processes.

1. Identification: the controller's law needs the identified models. Unless
   the config (or ``--ident``) gives them, the orchestrator runs the same
   FFRLS identification of the emulated rig as `twinrig simulate`
   (``twinrig.experiments.identify_both``: the paper's 7 V step through the
   DAQ, in this process) and hands the thetas to the controller as a file.
   So a lockstep experiment and `twinrig simulate` of the same seed use the
   same models, and their runs are the same run. ``--identify bus`` runs the
   step over the bus instead: per axis a fresh emulator and ``twinrig
   controller --identify-axis N`` (the same models bit for bit: each axis'
   ADC noise comes from its own stream in the Station).
2. Transport: ``zenoh`` -> a free loopback port; the emulator listens on
   ``tcp/127.0.0.1:<port>``, the controller connects (peer mode, scouting
   off, a channel of its own). ``socketcan:<if>`` -> both on that interface.
   ``virtual`` is python-can's in-process bus and cannot join processes: it is
   refused with a one-line error.
3. Children: ``python -m twinrig.cli emulator|controller ...`` in sessions of
   their own (a terminal's Ctrl-C reaches only the orchestrator, which stops
   them in order) and with ``PR_SET_PDEATHSIG`` = SIGTERM (if the orchestrator
   itself is killed, the kernel stops them: no orphans). Each is ready when
   it prints its ``READY`` line; stderr goes to ``<out>/<name>.log``. A suite
   (``twinrig paper``) forks them from a warm fork server instead
   (``launcher="fork"``, :mod:`twinrig.runtime.launch`): the same children,
   without ~1.5 s of start-up CPU each.
4. Run until the controller exits. A child that exits early or fails stops
   the other; the message names it, its exit code and its last log line;
   the exit code is 1. Ctrl-C / SIGTERM: both children get SIGTERM (the
   controller commands 0 V and writes what it has), exit code 130.
   With ``supervisor`` (``--supervisor``; realtime only: the PLC scans on
   the wall clock), a third child, ``twinrig supervisor --auto``, sequences
   the rig as an operator would: the emulator starts depressurised
   (``[emulator] pressurised = false``), the controller holds 0 V until
   HB_SUPERVISOR says RUNNING (``[controller] start = "supervisor"``), the
   supervisor starts the pumps, waits for pressure, enables the amplifiers,
   runs the profile, and stops once the controller is done. The run's whole
   config goes to ``<out>/run.toml`` (:mod:`twinrig.runtime.runconfig`) and
   every child reads it; the supervisor's state changes and alarms go to
   ``<out>/events_supervisor.jsonl``.
5. Results in ``--out``: the controller's ``trace.csv`` with the emulator's
   truth columns joined on the tick (``y1_true_m``, pressures, valve inputs:
   the columns of `twinrig simulate`, in its order, then the runtime's),
   ``metrics.json`` (plant, seed, thetas, ``timing``, the emulator's
   counters), ``run.png``, ``deadzone.png``, both logs.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

from runtime.common import RuntimeFailure
from runtime.config import Config
from runtime.output import UserError, prepare_dir, read_csv, write_json
from twinrig.runtime import launch
from twinrig.runtime.launch import ForkedChild

INPROCESS_COLUMNS = (
    "t_s", "r_m", "r_ref_m", "y1_m", "y2_m", "y1_true_m", "y2_true_m", "v1_v", "v2_v",
    "u_e_v", "u_c1_v", "u_c2_v", "sync_error_m", "track_error1_m", "track_error2_m",
    "d1_mr", "d1_mrbr", "d1_ml", "d1_mlbl", "d2_mr", "d2_mrbr", "d2_ml", "d2_mlbl",
    "p1_ax1_pa", "p2_ax1_pa", "p1_ax2_pa", "p2_ax2_pa")
TRUTH_JOIN = ("y1_true_m", "y2_true_m", "p1_ax1_pa", "p2_ax1_pa", "p1_ax2_pa", "p2_ax2_pa",
              "valve1_v", "valve2_v")
#: What the run and dead-zone plots read of the joined trace.
PLOT_COLUMNS = ("t_s", "r_m", "r_ref_m", "y1_m", "y2_m", "track_error1_m", "track_error2_m",
                "sync_error_m", "v1_v", "v2_v", "u_e_v")
DEADZONE_COLUMNS = tuple(f"d{a}_{k}" for a in (1, 2) for k in ("mr", "mrbr", "ml", "mlbl"))
STOP_GRACE_S = 5.0


class Interrupted(Exception):
    """SIGINT/SIGTERM to the orchestrator."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Child:
    """One child process, its stdout lines (a reader thread) and its log file."""

    name: str
    argv: list[str]
    log_path: Path
    launcher: str = "exec"  # twinrig.runtime.launch: exec (fresh interpreter) or fork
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
    """(emulator URL, controller URL) for the experiment's transport kind."""
    kind = cfg.bus.transport.strip()
    if kind.startswith("virtual"):
        raise UserError("transport 'virtual' is python-can's in-process bus and cannot connect "
                        "separate processes; use zenoh (default) or socketcan:vcan0")
    if kind == "zenoh" or kind.startswith("zenoh:"):
        if "?" in kind:
            raise UserError("experiment --transport takes 'zenoh' (it picks the endpoints); "
                            "for fixed endpoints run `twinrig emulator` and `twinrig controller`")
        chan = kind.partition(":")[2] or f"{cfg.bus.channel}-{os.getpid()}"
        port = free_port()
        return (f"zenoh:{chan}?listen=tcp/127.0.0.1:{port}",
                f"zenoh:{chan}?connect=tcp/127.0.0.1:{port}")
    if kind.startswith("socketcan:"):
        from bus.transport import open_bus

        try:
            open_bus(kind).shutdown()
        except Exception as exc:
            raise UserError(socketcan_unavailable(kind, exc)) from None
        return kind, kind
    raise UserError(f"unknown experiment transport {kind!r}: zenoh, socketcan:<ifname>")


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
        write_json(path, {"theta1": list(c.theta1), "theta2": list(c.theta2)})
        return path, None
    from twinrig.experiments import identify_both

    log.write(f"[experiment] identifying both axes (FFRLS, 7 V step, {cfg.emulator.plant} "
              f"plant, seed {cfg.emulator.seed})\n")
    ident = identify_both(cfg.emulator.plant, cfg.emulator.seed)
    obj = {f"axis{a}": ident[a].as_json() for a in (1, 2)}
    write_json(path, obj)
    return path, obj


def child_argv(cfg: Config, which: str, url: str, out: Path, ident: Path | None,
               identify_axis: int = 0) -> list[str]:
    argv = [sys.executable, "-m", "twinrig.cli", which]
    if cfg.source != "defaults":
        argv += ["--config", cfg.source]
    c, e = cfg.controller, cfg.emulator
    if which == "emulator":
        from controller.trajectories import by_name

        # identification starts at 10 mm, as twinrig.identification does
        start_mm = 10.0 if identify_axis else by_name(c.scenario)(0.0) * 1000.0
        argv += ["--transport", url, "--plant", e.plant, "--seed", str(e.seed),
                 "--clock", c.clock, "--start-mm", repr(start_mm),
                 "--command-timeout", repr(e.command_timeout_s)]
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


# --------------------------------------------------------------------------- run


def main(cfg: Config, out: str | None, clock_given: bool = False, *,
         record: str | None = None, identify: str = "inprocess",
         log: TextIO = sys.stderr, supervisor: bool = False, launcher: str = "exec") -> int:
    """`twinrig experiment`: run, print the one-line summary; 130 on Ctrl-C."""
    c = cfg.controller
    out_dir = Path(out or f"out/experiment/{c.scenario}_{c.sync}")
    t0 = time.monotonic()
    try:
        m = run_experiment(cfg, out_dir, clock_given=clock_given, record=record,
                           identify=identify, log=log, supervisor=supervisor,
                           launcher=launcher)
    except Interrupted:
        log.write("twinrig experiment: interrupted; stopped the controller and the emulator\n")
        return 130
    se = m["sync_error"]
    t = m["timing"]
    speed = f", {t['x_realtime']:.1f}x real time" if c.clock == "lockstep" and t["x_realtime"] \
        else ""
    print(f"{c.scenario} / {c.sync} / {cfg.emulator.plant} / {c.clock} over "
          f"{cfg.bus.transport}: sync error M_e {se['max_abs_m'] * 1e3:.3f} mm, "
          f"mu_e {se['mean_abs_m'] * 1e3:.3f} mm, sigma_e {se['std_abs_m'] * 1e3:.3f} mm; "
          f"{t['ticks']} periods, {t['missed_periods']} missed{speed}; "
          f"{time.monotonic() - t0:.1f} s; wrote {out_dir}/")
    return 0


@dataclass(frozen=True)
class Action:
    """A process fault the orchestrator performs: ``kill`` (SIGKILL) or ``restart``
    (SIGKILL, then a fresh controller ``down_s`` later), at run time ``at_s``."""

    kind: str
    process: str
    at_s: float
    down_s: float = 0.0


@dataclass
class RunOutcome:
    """What happened to the children (for callers that expect some to die)."""

    codes: dict[str, int | None] = field(default_factory=dict)
    emulator_stats: dict[str, int] = field(default_factory=dict)
    supervisor_stats: dict[str, int] = field(default_factory=dict)
    run0_wall_s: float | None = None
    performed: list[dict[str, Any]] = field(default_factory=list)
    restarted_out: Path | None = None


SUPERVISOR_MARGIN_S = 1.0  # the profile outlasts the controller's run: it stops first
SUPERVISOR_EXIT_S = 3.0  # after the run: STOP, pumps and amplifiers off, OFF, exit


def run_experiment(cfg: Config, out_dir: Path, *, clock_given: bool = True,
                   record: str | None = None, identify: str = "inprocess",
                   log: TextIO = sys.stderr, supervisor: bool = False,
                   launcher: str = "exec") -> dict[str, Any]:
    """One experiment across the processes (see the module docstring); returns
    the completed metrics.json. Raises :class:`UserError` (bad settings),
    :class:`RuntimeFailure` (a child failed) or :class:`Interrupted`
    (SIGINT/SIGTERM; the children are stopped first). Usable from other
    code (e.g. a suite of experiments): the signal handlers are restored.
    ``launcher="fork"``: the children are forked from a warm fork server
    (:mod:`twinrig.runtime.launch`; for suites, where start-up adds up)."""
    c, e = cfg.controller, cfg.emulator
    if not clock_given and c.clock != e.clock:
        raise UserError(f"{cfg.source}: [emulator] clock {e.clock!r} and [controller] clock "
                        f"{c.clock!r} differ; an experiment runs both on one clock")
    if supervisor and c.clock != "realtime":
        raise UserError("--supervisor needs --clock realtime: the supervisor's PLC scan runs on "
                        "the wall clock (a lockstep run starts the emulator pressurised, in "
                        "the state the sequence ends in)")
    transports(cfg)  # refuse a bad transport before anything starts
    out_dir = prepare_dir(out_dir)
    for stale in ("metrics.json", "trace.csv", "emulator_trace.csv", "run.png", "deadzone.png"):
        with contextlib.suppress(FileNotFoundError):
            (out_dir / stale).unlink()
    if record is not None and Path(record).suffix.lower() not in (".blf", ".log"):
        raise UserError(f"--record {record!r}: the file must end in .blf or .log")

    def on_signal(signum: int, frame: FrameType | None) -> None:
        raise Interrupted(signal.Signals(signum).name)

    in_main = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)} \
        if in_main else {}
    supervisor_stats: dict[str, int] = {}
    ident: dict[str, Any] | None
    try:
        if identify == "bus" and not (c.theta1 and c.theta2):
            ident_path, ident = identify_over_bus(cfg, out_dir, log)
        else:
            ident_path, ident = thetas(cfg, out_dir, log)
        if supervisor:
            cfg = supervised_config(cfg, out_dir)
            log.write(f"[experiment] {c.scenario}/{c.sync}: realtime over {cfg.bus.transport}, "
                      f"sequenced by the supervisor\n")
            outcome = run_processes(cfg, out_dir, ident_path, log, supervisor=True,
                                    record=record, launcher=launcher)
            bad = {n: code for n, code in outcome.codes.items() if code not in (0, None)}
            if bad:
                name, code = next(iter(bad.items()))
                raise RuntimeFailure(f"{name} exited with code {code}")
            stats = outcome.emulator_stats
            supervisor_stats = outcome.supervisor_stats
        else:
            em_url, co_url = transports(cfg)
            emulator = Child("emulator", child_argv(cfg, "emulator", em_url, out_dir,
                                                    ident_path), out_dir / "emulator.log",
                             launcher)
            controller = Child("controller",
                               child_argv(cfg, "controller", co_url, out_dir, ident_path),
                               out_dir / "controller.log", launcher)
            log.write(f"[experiment] {c.scenario}/{c.sync}: {c.clock} over "
                      f"{cfg.bus.transport}\n")
            run_pair(cfg, emulator, controller, log, record=record, record_url=co_url)
            stats = emulator.stopped_line()
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    m = collect(cfg, out_dir, ident, stats)
    if supervisor:
        from runtime.faults import read_events

        states = [ev["state"] for ev in read_events(out_dir / "events_supervisor.jsonl")]
        m["supervisor"] = {"states": [s for i, s in enumerate(states)
                                      if i == 0 or s != states[i - 1]],
                           **{k: supervisor_stats[k] for k in ("wall_ms", "cpu_ms", "loop_cpu_ms")
                              if k in supervisor_stats}}
        write_json(out_dir / "metrics.json", m)
    return m


def run_duration_s(cfg: Config) -> float:
    """The controller's run length: ``duration_s`` or the scenario's own."""
    from controller.trajectories import by_name

    c = cfg.controller
    return c.duration_s if c.duration_s > 0.0 else by_name(c.scenario).duration_s


def supervised_config(cfg: Config, out_dir: Path,
                      extra: dict[str, dict[str, Any]] | None = None) -> Config:
    """``<out>/run.toml``: the emulator depressurised, the controller gated by the
    supervisor, the supervisor's operator script and event log (module docstring)."""
    from twinrig.runtime.runconfig import write_run_config

    run_s = run_duration_s(cfg)
    cfg = replace(cfg, emulator=replace(cfg.emulator, pressurised=False),
                  controller=replace(cfg.controller, start="supervisor"))
    tables: dict[str, dict[str, Any]] = {
        "supervisor": {"auto": f"{cfg.controller.scenario}:{run_s + SUPERVISOR_MARGIN_S:g}",
                       "events": str((out_dir / "events_supervisor.jsonl").resolve()),
                       "opcua_enabled": False}}
    for name, t in (extra or {}).items():
        tables[name] = {**tables.get(name, {}), **t}
    return write_run_config(cfg, out_dir / "run.toml", tables)


def run_processes(cfg: Config, out_dir: Path, ident_path: Path, log: TextIO, *,
                  supervisor: bool = False, actions: Sequence[Action] = (),
                  record: str | None = None, launcher: str = "exec") -> RunOutcome:
    """Emulator, controller (and supervisor): start in that order, each up to its
    READY line; perform ``actions`` on the run clock (period 0 = the controller's
    ``RUN`` line); until the controller (or its restart) exits; stop the rest.
    Children that die are recorded, not raised (the caller decides); a child that
    is not ready, or Ctrl-C, raises as :func:`run_pair` does. No child is left."""
    em_url, co_url = transports(cfg)
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    emulator = Child("emulator", child_argv(cfg, "emulator", em_url, out_dir, ident_path),
                     out_dir / "emulator.log", launcher)
    controller = Child("controller", child_argv(cfg, "controller", co_url, out_dir, ident_path),
                       out_dir / "controller.log", launcher)
    children = [emulator, controller]
    if supervisor:
        argv = [sys.executable, "-m", "twinrig.cli", "supervisor", "--config", cfg.source,
                "--transport", co_url]
        children.append(Child("supervisor", argv, out_dir / "supervisor.log", launcher))
    outcome = RunOutcome()
    recorder = None
    pending = sorted(actions, key=lambda a: a.at_s)
    restart_at: tuple[float, Action] | None = None
    current = controller
    try:
        try:
            recorder = _start_children(children, cfg, env, log, record, co_url)
            by_name = {ch.name: ch for ch in children}
            while True:
                if outcome.run0_wall_s is None:
                    outcome.run0_wall_s = _run_line(current)
                run0 = outcome.run0_wall_s
                now = time.time()
                while pending and run0 is not None and now - run0 >= pending[0].at_s:
                    a = pending.pop(0)
                    victim = by_name[a.process]
                    if victim.proc is not None and victim.poll() is None:
                        with contextlib.suppress(ProcessLookupError):
                            os.killpg(victim.proc.pid, signal.SIGKILL)
                    wall_s = time.time()
                    done = {"action": "kill", "process": a.process, "at_s": a.at_s,
                            "wall_s": wall_s, "t_run_s": wall_s - run0}
                    outcome.performed.append(done)
                    log.write(f"[experiment] killed the {a.process} (SIGKILL) at "
                              f"{done['t_run_s']:.3f} s\n")
                    if a.kind == "restart":
                        restart_at = (time.time() + a.down_s, a)
                if restart_at is not None and time.time() >= restart_at[0]:
                    a = restart_at[1]
                    restart_at = None
                    folder = prepare_dir(out_dir / "restarted")
                    rest_s = max(run_duration_s(cfg) - a.at_s - a.down_s, 0.5)
                    r_cfg = replace(cfg, controller=replace(cfg.controller, duration_s=rest_s))
                    argv = child_argv(r_cfg, "controller", co_url, folder, ident_path)
                    argv[argv.index("--out") + 1] = str(folder)
                    if "--duration" in argv:
                        argv[argv.index("--duration") + 1] = repr(rest_s)
                    else:
                        argv += ["--duration", repr(rest_s)]
                    current = Child("controller", argv, folder / "controller.log", launcher)
                    controller.close()
                    current.start(env)
                    current.wait_ready(cfg.timing.ready_timeout_s + 30.0)
                    children.append(current)
                    by_name["controller"] = current
                    outcome.restarted_out = folder
                    outcome.performed.append({"action": "restart", "process": "controller",
                                              "wall_s": time.time()})
                    log.write(f"[experiment] restarted the controller ({rest_s:g} s run)\n")
                code = current.poll()
                if code is not None and restart_at is None and not (
                        pending and current is controller and code == -signal.SIGKILL):
                    break
                ecode = emulator.poll()
                if ecode is not None and not any(a["process"] == "emulator"
                                                 for a in outcome.performed):
                    raise RuntimeFailure(f"emulator exited unexpectedly with code {ecode}"
                                         f"{emulator.last_words()}")
                if ecode is not None and current.poll() is None:
                    # the emulator was killed: the controller sees stale samples and ends
                    # its run (or is stopped by the caller's timeout)
                    pass
                time.sleep(0.02)
        except (Interrupted, RuntimeFailure):
            for ch in reversed(children):
                ch.stop()
            raise
        for ch in reversed(children):
            if ch is current or ch is controller:
                continue
            if ch.name == "supervisor" and ch.proc is not None:
                # its operator script stops the sequence and exits once OFF
                with contextlib.suppress(subprocess.TimeoutExpired):
                    ch.proc.wait(SUPERVISOR_EXIT_S)
            code = ch.stop()
            outcome.codes[ch.name] = code
        for ch in (controller, current):
            ch.close()
        outcome.codes["controller"] = controller.poll()
        if current is not controller:
            outcome.codes["controller (restarted)"] = current.poll()
        outcome.emulator_stats = emulator.stopped_line()
        if supervisor:
            outcome.supervisor_stats = children[2].stopped_line()
    finally:
        if recorder is not None:
            recorder.stop()
            log.write(f"[experiment] recorded {recorder.frames} frames to {record}\n")
        for ch in children:
            if ch.poll() is None:
                ch.stop(grace_s=1.0)
    return outcome


def _start_children(children: list[Child], cfg: Config, env: dict[str, str], log: TextIO,
                    record: str | None, record_url: str) -> Any:
    """Start ``children`` (emulator, controller[, supervisor]) and wait for each READY,
    in order; returns the recorder, if any. Exec'd, the emulator and the controller
    start together (the controller's start-up overlaps the emulator's; it waits for
    the emulator on the bus, Zenoh connects once the emulator listens), unless the
    run is recorded: then the recorder joins once the emulator is ready, before the
    controller makes any traffic. Forked, a child is ready in ~0.1 s: the controller
    starts once the emulator listens (a Zenoh session whose peer is not listening yet
    takes ~0.5 s to open). The supervisor starts once the controller is ready (its
    sequence arms the heartbeat interlocks at once)."""
    timeout = cfg.timing.ready_timeout_s + 30.0
    forked = children[0].launcher == "fork"
    together = children[:2] if record is None and not forked else children[:1]
    for ch in together:
        ch.start(env)
    recorder = None
    for ch in children:
        if ch not in together:
            ch.start(env)
        ch.wait_ready(timeout)
        assert ch.proc is not None
        log.write(f"[experiment] {ch.name} ready (pid {ch.proc.pid})\n")
        log.flush()
        if ch is children[0] and record is not None:
            recorder = _recorder(record, record_url)
    return recorder


def _run_line(child: Child) -> float | None:
    """The wall time of the controller's period 0, once it printed ``RUN``."""
    values = child.line_values("RUN controller")
    return None if values is None or "wall_s" not in values else float(values["wall_s"])


def run_pair(cfg: Config, emulator: Child, controller: Child, log: TextIO, *,
             record: str | None = None, record_url: str = "") -> None:
    """Start both (emulator first), each up to its READY line, run until the
    controller exits, stop the emulator. Raises :class:`RuntimeFailure` (a
    child failed: the other is stopped) or :class:`Interrupted`; whatever
    happens, no child is left running."""
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    children = (emulator, controller)
    recorder = None
    try:
        try:
            recorder = _start_children(list(children), cfg, env, log, record, record_url)
            code = _supervise(emulator, controller)
        except (Interrupted, RuntimeFailure):
            for ch in reversed(children):
                ch.stop()
            raise
        emulator_code = emulator.stop()
        controller.close()
        if code != 0:
            raise RuntimeFailure(f"controller exited with code {code}{controller.last_words()}")
        if emulator_code not in (0, None):
            raise RuntimeFailure(f"emulator exited with code {emulator_code}"
                                 f"{emulator.last_words()}")
    finally:
        if recorder is not None:
            recorder.stop()
            log.write(f"[experiment] recorded {recorder.frames} frames to {record}\n")
        for ch in children:  # never leave one behind, whatever happened
            if ch.poll() is None:
                ch.stop(grace_s=1.0)


def identify_over_bus(cfg: Config, out: Path, log: TextIO) -> tuple[Path, dict[str, Any]]:
    """The 7 V step of each axis by the controller process over the bus, each
    against a fresh emulator (as `twinrig.identification` uses a fresh
    station per axis): the same models, bit for bit."""
    obj: dict[str, Any] = {}
    for axis in (1, 2):
        folder = prepare_dir(out / "identify" / f"axis{axis}")
        em_url, co_url = transports(cfg)
        log.write(f"[experiment] identifying axis {axis} over the bus (7 V step, "
                  f"{cfg.controller.clock})\n")
        run_pair(cfg,
                 Child("emulator", child_argv(cfg, "emulator", em_url, folder, None, axis),
                       folder / "emulator.log"),
                 Child("controller", child_argv(cfg, "controller", co_url, folder, None, axis),
                       folder / "controller.log"),
                 log)
        m = json.loads((folder / "metrics.json").read_text())
        obj[f"axis{axis}"] = {"axis": axis, "plant": cfg.emulator.plant, "theta": m["theta"],
                              "fit_percent": m["fit_percent"], "excitation": "step",
                              "over": f"{m['transport']} {m['clock']}"}
    path = out / "identify.json"
    write_json(path, obj)
    return path, obj


def _recorder(path: str, url: str) -> Any:
    """A bus of the orchestrator's own on the experiment's network, recorded
    with python-can's writers (a bus does not receive its own frames)."""
    from bus.transport import open_bus, open_recorder
    from bus.zenoh_bus import ZenohBus

    bus = open_bus(url)
    if isinstance(bus, ZenohBus):
        bus.wait_for_peers(1, timeout=10.0)
    return open_recorder(path, bus=bus, own_bus=True)


def _supervise(emulator: Child, controller: Child) -> int:
    """Until the controller exits; returns its exit code. An emulator that
    dies first makes this raise (after stopping the controller)."""
    while True:
        code = controller.poll()
        if code is not None:
            return code
        ecode = emulator.poll()
        if ecode is not None:
            controller.stop()
            raise RuntimeFailure(f"emulator exited unexpectedly with code {ecode}"
                                 f"{emulator.last_words()}; stopped the controller")
        time.sleep(0.05)


# --------------------------------------------------------------------------- results


def collect(cfg: Config, out: Path, ident: dict[str, Any] | None,
            emulator_stats: dict[str, int]) -> dict[str, Any]:
    """Join the truth trace, complete metrics.json, draw the run and dead-zone plots."""
    metrics_path = out / "metrics.json"
    try:
        m: dict[str, Any] = json.loads(metrics_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise RuntimeFailure(f"the controller left no readable metrics.json: {exc}") from None
    join_truth(out / "trace.csv", out / "emulator_trace.csv")
    e = cfg.emulator
    m["plant"] = e.plant
    m["seed"] = e.seed
    m["transport"] = cfg.bus.transport
    if ident is not None:
        m["identified"] = ident
    m["emulator"] = emulator_stats
    write_json(metrics_path, m)
    c = cfg.controller
    adaptive = c.inverse == "adaptive"
    if not c.plots:
        return m
    trace = read_csv(out / "trace.csv", PLOT_COLUMNS + (DEADZONE_COLUMNS if adaptive else ()))
    if len(trace["t_s"]) > 1:
        from runtime import plots

        plots.plot_run(trace, f"{c.scenario}, {c.sync}, {c.clock} over {m['transport']}, "
                       f"{c.params}", out / "run.png")
        if adaptive:
            from emulator.params import RigParams
            from twinrig.experiments import true_delta_relative

            rig = RigParams()
            plots.plot_deadzone(trace, {a: true_delta_relative(a, rig) for a in (1, 2)},
                                f"dead-zone estimates: {cfg.controller.scenario}, "
                                f"{cfg.controller.sync}, over the bus", out / "deadzone.png")
    return m


def join_truth(trace_path: Path, truth_path: Path) -> None:
    """Rewrite the controller's ``trace_path`` with the emulator's truth row of the
    same tick (``TRUTH_JOIN``; empty where the emulator has none), in the column
    order of `twinrig simulate`, then the runtime's extra columns.

    On the text: both files are :class:`CsvStream`'s (floats as ``repr``, NaN
    empty: what ``write_csv`` writes), so no value is parsed or formatted but the
    ticks, and the file is the one ``write_csv`` would write of the joined columns.
    A row cut short (the last line of a controller that was killed) is dropped."""
    names, rows = _csv_text(trace_path)
    t_names, t_rows = _csv_text(truth_path) if truth_path.exists() else ([], [])
    merged = [*names, *[k for k in TRUTH_JOIN if k not in names]]
    order = [*INPROCESS_COLUMNS, *[k for k in merged if k not in INPROCESS_COLUMNS]]
    index: dict[int, list[str]] = {}
    if "tick" in t_names:
        tk = t_names.index("tick")
        index = {int(float(r[tk])): r for r in t_rows if r[tk]}
    t_col = {n: i for i, n in enumerate(t_names)}
    col = {n: i for i, n in enumerate(names)}
    # where each output column comes from: (from the truth row?, index)
    source = [(True, t_col.get(n, -1)) if n in TRUTH_JOIN else (False, col[n]) for n in order]
    k = col["tick"]
    lines = [",".join(order)]
    for r in rows:
        t = index.get(int(float(r[k]))) if r[k] else None
        lines.append(",".join(
            ((t[i] if t is not None and i >= 0 else "") if from_truth else r[i])
            for from_truth, i in source))
    tmp = trace_path.with_suffix(".csv.tmp")
    tmp.write_text("\r\n".join(lines) + "\r\n", newline="")
    tmp.replace(trace_path)  # a crash meanwhile leaves the controller's file whole


def _csv_text(path: Path) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a CSV of numbers, as strings; rows of another width dropped."""
    lines = path.read_text().splitlines()
    if not lines:
        raise ValueError(f"{path}: empty")
    names = lines[0].split(",")
    width = len(names)
    return names, [r for r in (ln.split(",") for ln in lines[1:]) if len(r) == width]
