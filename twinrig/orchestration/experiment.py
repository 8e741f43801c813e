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
   off, a channel of its own); ``listen=`` fixes the endpoint, ``mode=client
   &connect=<router>`` puts every process behind a router
   (:mod:`twinrig.orchestration.network`). ``socketcan:<if>`` -> both on that
   interface. ``virtual`` is python-can's in-process bus and cannot join
   processes: it is refused with a one-line error. The bus is fixed once per
   run, printed on the log and written to ``<out>/bus.json`` (python-can
   keyword arguments: what a CAN tool needs to attach).
3. Children: ``python -m twinrig.cli emulator|controller ...`` in sessions of
   their own (a terminal's Ctrl-C reaches only the orchestrator, which stops
   them in order) and with ``PR_SET_PDEATHSIG`` = SIGTERM (if the orchestrator
   itself is killed, the kernel stops them: no orphans). Each is ready when
   it prints its ``READY`` line; stderr goes to ``<out>/<name>.log``. A suite
   (``twinrig paper``) forks them from a warm fork server instead
   (``launcher="fork"``, :mod:`twinrig.orchestration.launch`): the same children,
   without ~1.5 s of start-up CPU each.
4. Run until the controller exits. A child that exits early or fails stops
   the other. The run's outcome (:func:`twinrig.orchestration.results.judge`)
   is honest: exit code 1 and one line saying which and why ("incomplete at
   period 924 of 4000: supervisor FAULT AMP_FEEDBACK_AX1") unless the run
   completed, every child ended well and the supervisor did not end in FAULT
   or ESTOP. Ctrl-C / SIGTERM: both children get SIGTERM (the
   controller commands 0 V and writes what it has), exit code 130.
   With ``supervisor`` (``--supervisor``; realtime only: the PLC scans on
   the wall clock), a third child, ``twinrig supervisor --auto``, sequences
   the rig as an operator would: the emulator starts depressurised
   (``[emulator] pressurised = false``), the controller holds 0 V until
   HB_SUPERVISOR says RUNNING (``[controller] start = "supervisor"``), the
   supervisor starts the pumps, waits for pressure, enables the amplifiers,
   runs the profile, and stops once the controller is done. The run's whole
   config goes to ``<out>/run.toml`` (:mod:`twinrig.orchestration.runconfig`) and
   every child reads it; the supervisor's state changes and alarms go to
   ``<out>/events_supervisor.jsonl``. Its OPC UA server is on as the user's
   ``[supervisor]`` table says (default 127.0.0.1:4840; a taken port is refused
   before anything starts). The wait for the profile's start is bounded: a
   supervisor in FAULT or ESTOP before it, or not RUNNING within
   :data:`START_TIMEOUT_S`, ends the run.
5. Results in ``--out``: the controller's ``trace.csv`` with the emulator's
   truth columns joined on the tick (``y1_true_m``, pressures, valve inputs:
   the columns of `twinrig simulate`, in its order, then the runtime's),
   ``metrics.json`` (plant, seed, thetas, ``timing``, the emulator's
   counters, ``outcome``, ``exit_codes``; ``cut_short`` with its reason and
   child when the run did not complete), written in every case: from the
   controller's trace as far as it got when it left none (kill -9),
   ``run.png``, ``deadzone.png``, the logs.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, TextIO

from bus.transport import open_bus, open_recorder
from bus.zenoh_bus import ZenohBus
from controller.trajectories import by_name
from runtime.common import RuntimeFailure
from runtime.config import Config, load_config
from runtime.faults import faults_table, read_events
from runtime.output import UserError, prepare_dir, write_json
from twinrig.orchestration import network
from twinrig.orchestration.children import (
    Child,
    ChildFailure,
    Interrupted,
    child_argv,
    thetas,
    transports,
)
from twinrig.orchestration.results import collect, exit_text, judge, partial_metrics
from twinrig.orchestration.runconfig import dumps, foreign_tables, write_run_config

if TYPE_CHECKING:
    from supervisor.opcua_config import OpcUaConfig

# --------------------------------------------------------------------------- run


def main(cfg: Config, out: str | None, clock_given: bool = False, *,
         record: str | None = None, identify: str = "inprocess",
         log: TextIO = sys.stderr, supervisor: bool = False, launcher: str = "exec",
         opcua_port: int | None = None, opcua: bool | None = None,
         start_mm: float | None = None) -> int:
    """`twinrig experiment`: run, print the one-line summary; 130 on Ctrl-C; 1 with one
    line saying which and why when the run did not complete (a fault, an e-stop, a
    child that died)."""
    c = cfg.controller
    out_dir = Path(out or f"out/experiment/{c.scenario}_{c.sync}")
    t0 = time.monotonic()
    try:
        m = run_experiment(cfg, out_dir, clock_given=clock_given, record=record,
                           identify=identify, log=log, supervisor=supervisor,
                           launcher=launcher, opcua_port=opcua_port, opcua=opcua,
                           start_mm=start_mm)
    except Interrupted:
        log.write("twinrig experiment: interrupted; stopped the controller and the emulator\n")
        return 130
    verdict = m["outcome"]
    if not verdict["ok"]:
        log.write(f"twinrig experiment: error: {verdict['line']} (wrote {out_dir}/)\n")
        return 1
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
    """A process fault the orchestrator performs at run time ``at_s``: ``kill``
    (SIGKILL), ``restart`` (SIGKILL, then a fresh controller or emulator ``down_s``
    later, its files in ``restarted/`` or ``restarted_emulator/``) or
    ``duplicate_node`` (a second controller on the same bus, in ``duplicate/``,
    stopped by its pid at the end)."""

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
    restarted_emulator_out: Path | None = None
    duplicate_out: Path | None = None


SUPERVISOR_MARGIN_S = 1.0  # the profile outlasts the controller's run: it stops first
SUPERVISOR_EXIT_S = 3.0  # after the run: STOP, pumps and amplifiers off, OFF, exit


def run_experiment(cfg: Config, out_dir: Path, *, clock_given: bool = True,
                   record: str | None = None, identify: str = "inprocess",
                   log: TextIO = sys.stderr, supervisor: bool = False,
                   launcher: str = "exec", opcua_port: int | None = None,
                   opcua: bool | None = None, start_mm: float | None = None
                   ) -> dict[str, Any]:
    """One experiment across the processes (see the module docstring); returns
    the completed metrics.json. Raises :class:`UserError` (bad settings),
    :class:`RuntimeFailure` (a child failed) or :class:`Interrupted`
    (SIGINT/SIGTERM; the children are stopped first). Usable from other
    code (e.g. a suite of experiments): the signal handlers are restored.
    ``launcher="fork"``: the children are forked from a warm fork server
    (:mod:`twinrig.orchestration.launch`; for suites, where start-up adds up)."""
    c, e = cfg.controller, cfg.emulator
    if not clock_given and c.clock != e.clock:
        raise UserError(f"{cfg.source}: [emulator] clock {e.clock!r} and [controller] clock "
                        f"{c.clock!r} differ; an experiment runs both on one clock")
    if supervisor and c.clock != "realtime":
        raise UserError("--supervisor needs --clock realtime: the supervisor's PLC scan runs on "
                        "the wall clock (a lockstep run starts the emulator pressurised, in "
                        "the state the sequence ends in)")
    cfg = network.fixed_transport(cfg)  # one bus for the whole run: children, recorder
    transports(cfg)  # refuse a bad transport before anything starts
    served = opcua_setting(cfg, opcua_port, opcua) if supervisor else None
    if served is not None:
        check_port_free(served)
    out_dir = prepare_dir(out_dir)
    for stale in ("metrics.json", "trace.csv", "emulator_trace.csv", "run.png", "deadzone.png",
                  "events_supervisor.jsonl"):  # an event log appends: a past run's FAULT
        with contextlib.suppress(FileNotFoundError):
            (out_dir / stale).unlink()
    if record is not None and Path(record).suffix.lower() not in (".blf", ".log"):
        raise UserError(f"--record {record!r}: the file must end in .blf or .log")
    network.announce(cfg, out_dir, log)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        raise Interrupted(signal.Signals(signum).name)

    in_main = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)} \
        if in_main else {}
    supervisor_stats: dict[str, int] = {}
    ident: dict[str, Any] | None
    codes: dict[str, int | None] = {}
    failure = ""
    stats: dict[str, int] = {}
    try:
        if identify == "bus" and not (c.theta1 and c.theta2):
            ident_path, ident = identify_over_bus(cfg, out_dir, log)
        else:
            ident_path, ident = thetas(cfg, out_dir, log)
        if supervisor:
            cfg = supervised_config(cfg, out_dir, opcua=served)
            where = "" if served is None else f"; OPC UA on {served.endpoint}"
            log.write(f"[experiment] {c.scenario}/{c.sync}: realtime over {cfg.bus.transport}, "
                      f"sequenced by the supervisor{where}\n")
            log.flush()
            try:
                outcome = run_processes(cfg, out_dir, ident_path, log, supervisor=True,
                                        record=record, launcher=launcher, start_mm=start_mm)
                codes = outcome.codes
                stats = outcome.emulator_stats
                supervisor_stats = outcome.supervisor_stats
            except ChildFailure as exc:
                failure, codes, stats = str(exc), exc.codes, exc.emulator_stats
        else:
            em_url, co_url = transports(cfg)
            emulator = Child("emulator", child_argv(cfg, "emulator", em_url, out_dir,
                                                    ident_path, start_mm=start_mm),
                             out_dir / "emulator.log", launcher)
            controller = Child("controller",
                               child_argv(cfg, "controller", co_url, out_dir, ident_path),
                               out_dir / "controller.log", launcher)
            log.write(f"[experiment] {c.scenario}/{c.sync}: {c.clock} over "
                      f"{cfg.bus.transport}\n")
            try:
                run_pair(cfg, emulator, controller, log, record=record, record_url=co_url)
            except RuntimeFailure as exc:
                failure = str(exc)
            codes = {"emulator": emulator.poll(), "controller": controller.poll()}
            stats = emulator.stopped_line()
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    return finish(cfg, out_dir, ident, stats, codes, failure,
                  supervisor_stats if supervisor else None)


def finish(cfg: Config, out_dir: Path, ident: dict[str, Any] | None, stats: dict[str, int],
           codes: dict[str, int | None], failure: str,
           supervisor_stats: dict[str, int] | None) -> dict[str, Any]:
    """metrics.json in every case: completed from the controller's (the truth joined,
    the plots) or, when it left none, from its trace as far as it got; then the
    run's outcome (:func:`twinrig.orchestration.results.judge`): ``outcome``,
    ``cut_short`` (and its reason, and which child) when it did not complete."""
    reason = failure or "; ".join(f"{n} {exit_text(code)}" for n, code in codes.items()
                                  if code not in (0, None)) or "the controller left no metrics"
    m: dict[str, Any] | None = None
    if (out_dir / "metrics.json").exists():
        try:
            m = collect(cfg, out_dir, ident, stats)
        except RuntimeFailure:  # unreadable: as if it left none
            m = None
        except (OSError, ValueError, KeyError) as exc:  # the join or a plot: its own stand
            with contextlib.suppress(OSError, ValueError):
                m = json.loads((out_dir / "metrics.json").read_text())
                m["results_error"] = f"{type(exc).__name__}: {exc}"
    if m is None:
        m = partial_metrics(cfg, out_dir, stats, reason)
        if ident is not None:
            m["identified"] = ident
    events: list[dict[str, Any]] | None = None
    if supervisor_stats is not None:
        events = read_events(out_dir / "events_supervisor.jsonl")
        states = [ev["state"] for ev in events if "state" in ev]
        m["supervisor"] = {"states": [s for i, s in enumerate(states)
                                      if i == 0 or s != states[i - 1]],
                           **{k: supervisor_stats[k] for k in SUPERVISOR_STATS
                              if k in supervisor_stats}}
    periods = round(run_duration_s(cfg) / cfg.timing.period_s)
    verdict = judge(m, periods, codes, failure, events)
    m["outcome"] = verdict
    m["exit_codes"] = codes
    if not verdict["ok"]:
        m["completed"] = bool(m.get("completed")) and not m.get("cut_short")
        m["cut_short"] = True
        m["cut_short_reason"] = verdict["line"]
        m["cut_short_child"] = verdict["child"]
    write_json(out_dir / "metrics.json", m)
    return m


#: The supervisor's STOPPED-line counters kept in metrics.json (scan lateness over its
#: last 2000 scans, its longest GC pause, the frames it refused).
SUPERVISOR_STATS = ("wall_ms", "cpu_ms", "loop_cpu_ms", "scan_p50_us", "scan_p99_us",
                    "scan_max_us", "missed_scans", "gc_max_pause_us", "rejected",
                    "refused_counter")


def opcua_setting(cfg: Config, port: int | None = None,
                  enabled: bool | None = None) -> OpcUaConfig | None:
    """The OPC UA server of a supervised run, as the user's ``[supervisor]`` table
    says (on by default: 127.0.0.1:4840) under the options given; ``None`` when
    switched off."""
    # imported here: the supervisor's config loads asyncua (~0.9 s), which only a
    # supervised run needs
    from supervisor.process.config import load_process_config

    sup = load_process_config(None if cfg.source == "defaults" else cfg.source,
                              {"opcua_port": port, "opcua_enabled": enabled})
    return sup.opcua if sup.opcua_enabled else None


def _opcua_paths(opcua: OpcUaConfig) -> dict[str, str]:
    """The certificate settings as absolute paths (run.toml lives in the output folder)."""
    return {k: str(Path(v).resolve()) for k in ("certificate", "private_key", "pki_dir",
                                                "trusted_clients") if (v := getattr(opcua, k))}


def check_port_free(opcua: OpcUaConfig) -> None:
    """A taken OPC UA port is a one-line error before anything starts (the server
    binds as asyncio does: SO_REUSEADDR, so only a listener conflicts)."""
    try:
        infos = socket.getaddrinfo(opcua.host, opcua.port, type=socket.SOCK_STREAM)
    except OSError as exc:
        raise UserError(f"[supervisor.opcua] host {opcua.host!r}: {exc.strerror or exc}") \
            from None
    for family, kind, proto, _, addr in infos[:1]:
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(addr)
            except OSError as exc:
                raise UserError(
                    f"OPC UA: cannot listen on {opcua.endpoint}: {exc.strerror or exc} "
                    f"(another supervisor?); set [supervisor.opcua] port, --opcua-port, "
                    f"or --no-opcua") from None


def run_duration_s(cfg: Config) -> float:
    """The controller's run length: ``duration_s`` or the scenario's own."""

    c = cfg.controller
    return c.duration_s if c.duration_s > 0.0 else by_name(c.scenario).duration_s


def supervised_config(cfg: Config, out_dir: Path,
                      extra: dict[str, dict[str, Any]] | None = None, *,
                      opcua: OpcUaConfig | None = None) -> Config:
    """``<out>/run.toml``: the emulator depressurised, the controller gated by the
    supervisor, the supervisor's operator script and event log (module docstring);
    its OPC UA server on ``opcua``'s endpoint (``None``: off)."""

    # the profile's time at the supervisor: the run, the longest approach move (a whole
    # stroke) and a margin; the operator script stops when the controller says it is done
    c = cfg.controller
    run_s = run_duration_s(cfg) + c.stroke_m / c.approach_speed_m_s
    cfg = replace(cfg, emulator=replace(cfg.emulator, pressurised=False),
                  controller=replace(cfg.controller, start="supervisor"))
    sup: dict[str, Any] = {"auto": f"{cfg.controller.scenario}:{run_s + SUPERVISOR_MARGIN_S:g}",
                           "events": str((out_dir / "events_supervisor.jsonl").resolve()),
                           "opcua_enabled": opcua is not None}
    tables: dict[str, dict[str, Any]] = {"supervisor": sup}
    if opcua is not None:  # the endpoint as checked (options over the file)
        tables["supervisor"]["opcua"] = {**foreign_tables(cfg).get("supervisor", {})
                                         .get("opcua", {}), "host": opcua.host,
                                         "port": opcua.port, **_opcua_paths(opcua)}
    for name, t in (extra or {}).items():
        tables[name] = {**tables.get(name, {}), **t}
    return write_run_config(cfg, out_dir / "run.toml", tables)


def run_processes(cfg: Config, out_dir: Path, ident_path: Path, log: TextIO, *,
                  supervisor: bool = False, actions: Sequence[Action] = (),
                  record: str | None = None, launcher: str = "exec",
                  start_mm: float | None = None) -> RunOutcome:
    """Emulator, controller (and supervisor): start in that order, each up to its
    READY line; perform ``actions`` on the run clock (period 0 = the controller's
    ``RUN`` line); until the controller (or its restart) exits; stop the rest.
    Children that die are recorded, not raised (the caller decides); a child that
    is not ready, or Ctrl-C, raises as :func:`run_pair` does. No child is left."""
    em_url, co_url = transports(cfg)
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    emulator = Child("emulator", child_argv(cfg, "emulator", em_url, out_dir, ident_path,
                                            start_mm=start_mm),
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
            start_wait = _StartWait(out_dir, children[2]) if supervisor else None
            while True:
                if outcome.run0_wall_s is None:
                    outcome.run0_wall_s = _run_line(current)
                    if outcome.run0_wall_s is None and start_wait is not None:
                        start_wait.check()
                run0 = outcome.run0_wall_s
                now = time.time()
                while pending and run0 is not None and now - run0 >= pending[0].at_s:
                    a = pending.pop(0)
                    if a.kind == "duplicate_node":
                        children.append(_start_duplicate(cfg, a, co_url, ident_path, out_dir,
                                                         launcher, env, run0, outcome, log))
                        continue
                    _kill(by_name[a.process], a, run0, outcome, log)
                    if a.kind == "restart":
                        restart_at = (time.time() + a.down_s, a)
                if restart_at is not None and time.time() >= restart_at[0]:
                    a = restart_at[1]
                    restart_at = None
                    if a.process == "emulator":
                        emulator.close()
                        emulator = _restart_emulator(cfg, a, em_url, ident_path, out_dir,
                                                     launcher, env, outcome, log)
                        children.append(emulator)
                        by_name["emulator"] = emulator
                    else:
                        controller.close()
                        current = _restart_controller(cfg, a, co_url, ident_path, out_dir,
                                                      launcher, env, outcome, log)
                        children.append(current)
                        by_name["controller"] = current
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
        except Interrupted:
            for ch in reversed(children):
                ch.stop()
            raise
        except RuntimeFailure as exc:
            for ch in reversed(children):
                ch.stop()
            codes = {ch.name: ch.poll() for ch in children}
            raise ChildFailure(str(exc), codes, emulator.stopped_line()) from None
        _stop_the_rest(children, controller, current, outcome)
        outcome.emulator_stats = emulator.stopped_line()
        if supervisor:
            outcome.supervisor_stats = children[2].stopped_line()
        _duplicate_on_bus(outcome)
    finally:
        if recorder is not None:
            recorder.stop()
            log.write(f"[experiment] recorded {recorder.frames} frames to {record}\n")
        for ch in children:
            if ch.poll() is None:
                ch.stop(grace_s=1.0)
    return outcome


#: How long a supervised run waits for the profile to start (the controller's ``RUN``
#: line) once every child is ready: the supervisor's own start-up timeouts (pumps 2 s,
#: pressure 5 s, amplifiers 0.1 s) and a margin. A FAULT or ESTOP before it ends the
#: wait at once.
START_TIMEOUT_S = 20.0


class _StartWait:
    """The wait for RUNNING, bounded: the supervisor's state from its event log (read
    every 0.2 s); FAULT/ESTOP, a supervisor that exited, or :data:`START_TIMEOUT_S`
    raise :class:`RuntimeFailure` with the reason (the caller stops every child)."""

    def __init__(self, out_dir: Path, supervisor: Child) -> None:
        self.path = out_dir / "events_supervisor.jsonl"
        self.supervisor = supervisor
        self.t0 = time.monotonic()
        self.next_read = 0.0

    def check(self) -> None:
        now = time.monotonic()
        if now < self.next_read:
            return
        self.next_read = now + 0.2
        states = [ev for ev in read_events(self.path) if "state" in ev] \
            if self.path.exists() else []
        last = states[-1] if states else {}
        state = last.get("state", "OFF")
        if state in ("FAULT", "ESTOP"):
            alarms = " ".join(last.get("alarms") or []) or "no alarm"
            raise RuntimeFailure(f"supervisor {state} {alarms} before the profile started "
                                 f"(in {state_text(states)}): stopped the run")
        code = self.supervisor.poll()
        if code is not None:
            raise RuntimeFailure(f"supervisor exited ({exit_text(code)}) before the profile "
                                 f"started{self.supervisor.last_words()}")
        if now - self.t0 > START_TIMEOUT_S:
            raise RuntimeFailure(f"the supervisor did not reach RUNNING within "
                                 f"{START_TIMEOUT_S:g} s (state {state}, phase "
                                 f"{last.get('phase') or '-'}): stopped the run")


def state_text(states: list[dict[str, Any]]) -> str:
    """The sequence as it went: ``OFF > PUMP_STARTING > FAULT``."""
    names = [ev["state"] for ev in states]
    return " > ".join(n for i, n in enumerate(names) if i == 0 or n != names[i - 1]) or "OFF"


def _kill(victim: Child, a: Action, run0: float, outcome: RunOutcome, log: TextIO) -> None:
    """A kill action: SIGKILL to the child's whole session, recorded on the run clock."""
    if victim.proc is not None and victim.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(victim.proc.pid, signal.SIGKILL)
    wall_s = time.time()
    done = {"action": "kill", "process": a.process, "at_s": a.at_s,
            "wall_s": wall_s, "t_run_s": wall_s - run0}
    outcome.performed.append(done)
    log.write(f"[experiment] killed the {a.process} (SIGKILL) at {done['t_run_s']:.3f} s\n")


def _restart_controller(cfg: Config, a: Action, co_url: str, ident_path: Path, out_dir: Path,
                        launcher: str, env: dict[str, str], outcome: RunOutcome,
                        log: TextIO) -> Child:
    """A restart action: a new controller for the rest of the run, in ``restarted/``."""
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
    current.start(env)
    current.wait_ready(cfg.timing.ready_timeout_s + 30.0)
    outcome.restarted_out = folder
    outcome.performed.append({"action": "restart", "process": "controller",
                              "wall_s": time.time()})
    log.write(f"[experiment] restarted the controller ({rest_s:g} s run)\n")
    return current


def side_config(cfg: Config, folder: Path, tables: dict[str, dict[str, Any]]) -> Config:
    """``cfg``'s run file with ``tables`` merged in, as ``<folder>/run.toml``: a
    second process of the run (a duplicate, a restart) with files of its own."""

    doc: dict[str, Any] = {}
    if cfg.source != "defaults":
        with Path(cfg.source).open("rb") as fh:
            doc = tomllib.load(fh)
    for name, t in tables.items():
        doc[name] = {**doc.get(name, {}), **t}
    path = folder / "run.toml"
    path.write_text(dumps(doc))
    return load_config(path)


def _own_events(cfg: Config, folder: Path) -> dict[str, dict[str, Any]]:
    """The [faults] table with the event logs in ``folder`` (if the run has one)."""
    return {"faults": {"events_dir": str(folder.resolve())}} if faults_table(cfg.source) \
        else {}


def _restart_emulator(cfg: Config, a: Action, em_url: str, ident_path: Path, out_dir: Path,
                      launcher: str, env: dict[str, str], outcome: RunOutcome,
                      log: TextIO) -> Child:
    """A restart of the emulator: a fresh one on the same endpoint, its log, trace,
    plant log and event log in ``restarted_emulator/`` (the first one's are kept)."""
    folder = prepare_dir(out_dir / "restarted_emulator")
    tables = _own_events(cfg, folder)
    if cfg.emulator.plant_log:
        tables["emulator"] = {"plant_log": str((folder / "plant_log.csv").resolve())}
    e_cfg = side_config(cfg, folder, tables)
    fresh = Child("emulator (restarted)", child_argv(e_cfg, "emulator", em_url, folder, ident_path),
                  folder / "emulator.log", launcher)
    fresh.start(env)
    fresh.wait_ready(cfg.timing.ready_timeout_s + 30.0)
    outcome.restarted_emulator_out = folder
    outcome.performed.append({"action": "restart", "process": "emulator",
                              "wall_s": time.time()})
    log.write(f"[experiment] restarted the emulator (down {a.down_s:g} s)\n")
    return fresh


def _start_duplicate(cfg: Config, a: Action, co_url: str, ident_path: Path, out_dir: Path,
                     launcher: str, env: dict[str, str], run0: float, outcome: RunOutcome,
                     log: TextIO) -> Child:
    """A second controller on the bus (a node left over), in ``duplicate/``; not waited
    for (its start-up would hold up the run's actions); stopped at the end."""
    folder = prepare_dir(out_dir / "duplicate")
    d_cfg = side_config(cfg, folder, _own_events(cfg, folder))
    argv = child_argv(d_cfg, "controller", co_url, folder, ident_path)
    argv[argv.index("--out") + 1] = str(folder)
    dup = Child("controller (duplicate)", argv, folder / "controller.log", launcher)
    dup.start(env)
    wall_s = time.time()
    outcome.duplicate_out = folder
    outcome.performed.append({"action": "duplicate", "process": "controller", "at_s": a.at_s,
                              "started_wall_s": wall_s, "wall_s": wall_s,
                              "t_run_s": wall_s - run0})
    assert dup.proc is not None
    log.write(f"[experiment] started a second controller (pid {dup.proc.pid}) at "
              f"{wall_s - run0:.3f} s\n")
    return dup


def _duplicate_on_bus(outcome: RunOutcome) -> None:
    """The duplicate's fault begins with its first frame on the bus (its event
    ``first_send``), not with its process start (a start-up of seconds)."""
    if outcome.duplicate_out is None:
        return
    sent = [ev for ev in read_events(outcome.duplicate_out / "events_controller.jsonl")
            if ev.get("event") == "first_send"]
    for done in outcome.performed:
        if done["action"] == "duplicate" and sent:
            done["wall_s"] = float(sent[0]["wall_s"])
            done["t_run_s"] = done["t_run_s"] + done["wall_s"] - done["started_wall_s"]


def _stop_the_rest(children: list[Child], controller: Child, current: Child,
                   outcome: RunOutcome) -> None:
    """After the controller's run: the others stop (the supervisor first gets its
    time to sequence the rig down); every exit code goes to ``outcome``."""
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
        url = (ch.line_values("READY supervisor") or {}).get("hmi")
        if url:
            log.write(f"[experiment] operator station: {url}\n")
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
                              "period_s": m["period_s"],
                              "fit_percent": m["fit_percent"], "excitation": "step",
                              "over": f"{m['transport']} {m['clock']}"}
    path = out / "identify.json"
    write_json(path, obj)
    return path, obj


def _recorder(path: str, url: str) -> Any:
    """A bus of the orchestrator's own on the experiment's network, recorded
    with python-can's writers (a bus does not receive its own frames)."""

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


