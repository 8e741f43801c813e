"""`twinrig controller`: the synchronisation law behind the bus, every period T.

T is ``[timing] period_s`` (whole milliseconds within 1..20 ms, the paper's
5 ms by default). Per period k (both clocks; the same :class:`ControllerCore`)::

    y_i  = latest position samples (DBC scaling of the mapped signals)
    v_i  = SyncLaw.step(r(t_k), y1, y2, T)             (controller.law)
    send TICK k (PERIOD_US = T), command_ax1/2 = DAC codes of v_i (TICK_LO = k)

which is the order of `twinrig.closedloop.run` (read counts at the period
start -> law -> write codes -> the plant runs T). What is counted in periods
follows T: the heartbeat every ``timing.heartbeat_s``, CTRL_STATUS every
10 ms, the stale fault after 100 ms of stale periods, the stop hold. r is the
scenario's: a Section 5 trajectory, a profile file's, or the latest frame of
the bus reference (:mod:`.session`); per axis where the file or the map gives
two. Before the bus is opened, a profile the run would trip on is refused
(:func:`controller.process.core.reference_problems`: one line, exit 2).

Clocks:

- ``lockstep``: the period starts when the samples answering tick k-1 have
  arrived (``*_tick`` signals echo k-1; the initial sample echoes 0xFFFF).
  No deadline, no waiting beyond the answer: deterministic and as fast as
  the two processes go. A lost answer is asked for again (TICK k resent
  after 0.5 s); none within ``timing.lockstep_timeout_s`` ends the run.
  A plain loop: there is nothing to wait on but the bus.
- ``realtime``: asyncio; a timerfd (:mod:`runtime.clock`) expires on
  the absolute grid of period T and its reader callback runs the period: drain the
  receive queue into the latest-value cache (positions with their arrival
  time: the sample age at use is reported), law, send. Missed periods come
  from the expiration count; the next period simply runs at the newest
  deadline (its row index is the grid index), never a burst of catch-up
  periods. A position older than ``timing.max_sample_age_s`` is stale: the
  period commands 0 V and is counted. So is one that, by its echo
  (``position_tick``), has reflected no newer command for that long: a frozen
  or replayed frame arrives fresh but carries old news. With ``controller.start =
  "supervisor"`` the scenario waits (0 V each period) for HB_SUPERVISOR
  RUNNING and stops when the supervisor leaves RUNNING or goes silent.

Thetas (the identified ARX models the law's MRADIC and feedforward need)
come from the config (``controller.theta1/2``, discrete at
``controller.theta_period_s``) or ``--ident FILE`` (its ``period_s``; none:
the paper's 5 ms). Models of another period than T are refused at load, or
with ``controller.resample_models`` resampled to T (zero-order hold; a line
on stderr, ``models`` in metrics.json).
``--identify-axis N`` runs the paper's identification experiment instead of a
scenario (:class:`IdentifyCore`: 7 V step for 1.5 s on axis N, FFRLS) over
the bus and writes ``identify.json``: on a real rig, do it once and put the
models in the deployment's config.

Safety chain (each period, both clocks; ``fault_bits``: 1 ``FAULT_STALE``,
2 ``FAULT_DECODE``, 4 ``FAULT_POSITION``, 8 ``FAULT_LAW``, 16
``FAULT_OWN_IDS``, 32 / 64 ``FAULT_FOLLOWING_AX1`` / ``_AX2``, 128
``FAULT_SYNC``, 256 ``FAULT_REFERENCE_STALE`` (scenario bus), 512
``FAULT_RIG`` (the rig's own heartbeat, mapped in its layout, says it may not
be driven, or is silent), 1024 ``FAULT_REFERENCE_RANGE``, in HB_CONTROLLER's
FAULT_CODE). Every fault latches: 0 V on both axes from the period it is
found in, whatever comes back (samples from a restarted emulator, frames that
decode again), and the profile's time stops, until an operator's reset
(SIGUSR1, or the mapped ``reset`` signal going non-zero) finds the causes gone
(:meth:`Session._try_reset`; refused and logged otherwise): the law restarts
with its dead-zone estimates, an approach to where the profile stopped, the
rest of the profile. A run that ends with a fault latched ends
``completed: false`` with ``stop_reason`` and ``fault`` (period, bits, names)
in metrics.json, one line on stderr and exit code 1; one whose faults were
reset ends ``completed: true`` with them under ``resets``, and exit code 1
too (the exit code never hides a fault). The checks:
a stale period always commands 0 V (above); stale for
``STALE_FAULT_S`` in a row (100 ms of periods: not a scheduling hiccup of a
loaded host) is ``FAULT_STALE`` (a mutant's ``stale_latch`` off lets it clear);
more than ``MAX_BAD_FRAMES_PER_S`` rejected frames of the ids it reads in the
last second is ``FAULT_DECODE`` (corrupted ADC frames, not foreign traffic on
other ids); a position outside ``controller.position_window_m`` (default -1 %
.. 101 % of ``controller.stroke_m``) is ``FAULT_POSITION`` (a sensor at its
rail or a broken wire must not drive a rod into its end stop); after the law,
|r_td - y_i| over ``controller.following_error_max_m`` (default stroke / 10)
is that axis' following-error fault, |y1 - y2| over
``controller.sync_error_max_m`` (default stroke / 20) ``FAULT_SYNC``, each
when over in ``controller.limit_periods`` (3) periods in a row: a one-sample
sensor spike is not a runaway axis (:mod:`controller.limits`; the period that
trips already sends 0 V). A law output that
is not finite (NaN, inf: a numeric blow-up; ``core.checked_command``) is never
encoded: ``FAULT_LAW``. Valid frames of ids this controller sends, received
from the bus (``OWN_ID_FRAMES_FAULT``: no transport here delivers a node's own
frames, so another node sends them: a second controller left on the bus), are
``FAULT_OWN_IDS``. A new fault sends the heartbeat at once with STATE = FAULT
and FAULT_CODE = the bits (the supervisor's CONTROLLER_FAULT interlock), and
again every 100 ms, the stop heartbeats included; the event log (fault
injection runs) says when. The law's output is clamped to +-10 V (and the DAC
code to its range) whatever happens.

The approach (:mod:`controller.approach`): at period 0 the controller plans a
ramp, common to both axes, from the measured positions' mean to the profile's
r(0) at ``controller.approach_speed_m_s``; its periods run first (profile time
t < 0 in the trace), then the profile. Rods within
``controller.approach_tolerance_m`` of r(0) (the lockstep paper runs: the
emulator starts there) get none: the run is the profile alone, bit for bit.
The metrics are the profile's; metrics.json's ``approach`` block gives the
approach's periods, duration and largest sync error.

Fault injection (a ``[faults]`` table, :mod:`runtime.faults`): the bus
is wrapped in :class:`bus.faults.FaultyBus` on the run clock (period 0 =
0 s: virtual in lockstep, monotonic in realtime); a stall blocks the loop for
its milliseconds at its time (realtime); a ``command_stuck`` freezes one
axis' command, a ``law_nan`` makes the law's output NaN (the finite check
above catches it); a mutant's ``checks_off`` switches the finite, own-ids,
stale-latch or sample-age check off; ``RUN controller wall_s=...`` on
stdout marks period 0 for the orchestrator.

The stop (realtime): at the run's end, on SIGINT/SIGTERM (acted on at the
next expiry, within one period) or when the supervisor leaves RUNNING, the
expiry that sees it sends 0 V on both axes, and so does every period for
``timing.stop_hold_s`` (a second signal cuts it short); then the last 0 V
frames and the STOPPED heartbeat, on the same grid: the command stream never
pauses longer than one period (an amplifier watchdog of 15 ms stays fed). A
signal in the ready wait acts within 50 ms: nothing is commanded, exit code
130. Lockstep: the last command is 0 V on both axes, the heartbeat says
STOPPED. Then the results are written: ``trace.csv`` (row by
row, flushed every ``timing.trace_flush_s``), ``metrics.json`` (the keys of
`twinrig simulate` plus a ``timing`` block), ``run.png``.
"""


from __future__ import annotations

import asyncio
import json
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from bus.send import send_now
from bus.transport import open_bus
from runtime.clock import GcWatch, PeriodicTimer, Stopwatch
from runtime.common import RuntimeFailure
from runtime.config import Config
from runtime.output import UserError, prepare_dir, write_json

if TYPE_CHECKING:
    pass


from controller.process.core import reference_problems
from controller.process.session import RESEND_AFTER_S, Session
from runtime.clock import bus_thread_priority
from runtime.faults import bus_report, load_for


def run_lockstep(s: Session, stop: threading.Event) -> None:
    """Periods 0..n-1, each started by the answer to the previous (after :meth:`wait_ready`)."""
    timeout = s.cfg.timing.lockstep_timeout_s
    watch = Stopwatch()
    bus, io = s.bus, s.io
    k = 0
    while k < s.core.n:  # the approach's periods are known from period 0 on
        if stop.is_set():
            s.stop_reason = "stopped (signal)"
            break
        started = time.monotonic()
        if k == 0:
            s.virtual_t = 0.0
            s.run_started()
        s.cycle_start(lockstep=True)  # CANopen: SYNC k, its TPDOs
        s.period(k, started, None)
        send_now(bus)  # the period's frames go out now; the previous row while the emulator works
        s.write_row_up_to(k)
        tick_lo = k & 0xFFFF
        asked = started
        while not io.answered(tick_lo):
            if stop.is_set():
                break
            msg = bus.recv(timeout=0.05)
            if msg is not None:
                io.receive(msg)
                continue
            s.trace.flush_if_due()
            now = time.monotonic()
            if now - started > timeout:
                raise RuntimeFailure(f"lockstep: no answer to tick {k} within {timeout:g} s "
                                     f"(emulator gone?)")
            if now - asked > RESEND_AFTER_S:
                for f in [io.tick_message(k), *io.command_messages(*s.core.last_v, k)]:
                    s.send(f)
                s.timing.resent += 1
                asked = now
        s.collect_round_trips()
        k += 1
    else:
        s.completed = True
    s.timing.wall_s, s.timing.cpu_s = watch.elapsed()
    s.timing.loop_cpu_s = watch.thread_cpu_s()


async def run_realtime(s: Session, stop: asyncio.Event) -> None:
    """Periods on the timerfd grid until the run's end or ``stop`` (after
    :meth:`wait_ready`), then the stop hold on the same grid: 0 V every period
    for ``timing.stop_hold_s`` (the first at the very expiry that ends the run:
    the command stream never pauses longer than one period), then the last
    frames (:meth:`Session.stop_outputs`). A second stop signal ends the hold."""
    loop = asyncio.get_running_loop()
    done = asyncio.Event()

    c = s.cfg.controller
    gated = c.start == "supervisor"
    k0: list[int] = [] if gated else [0]  # grid index of the scenario's period 0
    hold_periods = round(s.cfg.timing.stop_hold_s / s.cfg.timing.period_s)
    hold: list[int] = []  # grid index where the stop hold began
    stopped_at_hold: list[bool] = []  # stop was already set when the hold began

    def end_run(exp: Any, why: str) -> None:
        """The run is over at this expiry: the hold starts here, with this period's 0 V."""
        s.stop_reason = s.stop_reason or why
        s.timing.wall_s, s.timing.cpu_s = watch.elapsed()  # the run's, without the hold
        s.timing.loop_cpu_s = watch.thread_cpu_s()
        hold.append(exp.index)
        stopped_at_hold.append(stop.is_set())
        on_hold(exp)

    def on_hold(exp: Any) -> None:
        held = exp.index - hold[0]
        if held >= hold_periods or (stop.is_set() and not stopped_at_hold[0]):
            s.stop_outputs()  # now, on this expiry: within one period of the last 0 V
            done.set()
            return
        s.cycle_start(lockstep=False)
        s.hold_period(s.last_tick + 1 + held)

    def on_expiry(exp: Any) -> None:
        if done.is_set():  # an expiry read before the loop got to stop: not the run's
            return
        if hold:
            on_hold(exp)
            return
        n = s.core.n  # the approach's periods are known from period 0 on
        if k0 and exp.index - k0[0] >= n:  # past the end (the last periods may be missed)
            # the periods missed before the end count; those after it are not the run's
            s.timing.missed += max(0, n - 1 - s.last_tick)  # no expiry since the last
            s.completed = True
            end_run(exp, "completed")
            return
        if stop.is_set():
            end_run(exp, "stopped (signal)")
            return
        s.cycle_start(lockstep=False)  # CANopen: SYNC, its TPDOs (within the window)
        s.drain()
        if gated and not s.supervisor_allows(exp.index, started=bool(k0)):
            if k0:  # it left RUNNING (or went silent) during the run: stop here
                end_run(exp, "the supervisor left RUNNING")
            return
        if not k0:
            k0.append(exp.index)
            if gated:
                s.log.write(f"controller: supervisor RUNNING: {c.scenario} starts\n")
                s.log.flush()
        if not s.announced:
            s.run_started()
        k = exp.index - k0[0]
        s.timing.missed += exp.missed
        # CANopen: the compute time starts when the TPDOs are in, not at the expiry
        s.period(k, exp.woke if s.master is None else time.monotonic(), exp.lateness_s)
        s.collect_round_trips()
        s.write_row_up_to(k)
        if k == s.core.n - 1:
            s.completed = True
        stall = s.faults.due_stall() if s.faults is not None else None
        if stall is not None:  # fault injection: the loop blocked (e.g. a GC pause, a lock)
            s.faults.event("stall", ms=stall.ms, period=k)  # type: ignore[union-attr]
            s.log.write(f"controller: stalled {stall.ms:g} ms at period {k} (injected)\n")
            time.sleep(stall.ms / 1e3)

    timer = PeriodicTimer(s.cfg.timing.period_s, nonblocking=True)
    watch = Stopwatch()
    try:
        timer.attach(loop, on_expiry)
        timer.start()
        await done.wait()
    finally:
        timer.close()
    s.collect_round_trips()


def load_thetas(path: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``--ident FILE``: ``{"axis1": {"theta": [...]}, "axis2": {...}}`` (identify.json)
    or ``{"theta1": [...], "theta2": [...]}``; the period they are discrete at:
    :func:`load_model_period`."""
    try:
        obj = json.loads(Path(path).read_text())
    except OSError as exc:
        raise UserError(f"cannot read --ident file {path!r}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"--ident file {path!r} is not JSON: {exc}") from None
    try:
        if "axis1" in obj:
            th = (obj["axis1"]["theta"], obj["axis2"]["theta"])
        else:
            th = (obj["theta1"], obj["theta2"])
        out = tuple(tuple(float(v) for v in t) for t in th)
    except (KeyError, TypeError, ValueError):
        raise UserError(f"--ident file {path!r}: expected axis1/axis2 theta lists") from None
    if any(len(t) != 8 for t in out):
        raise UserError(f"--ident file {path!r}: each theta needs 8 values")
    return out[0], out[1]


def load_model_period(path: str) -> float | None:
    """The ``period_s`` an ``--ident FILE`` states its models at (both axes': one
    value), None when it states none (a file of the paper's 5 ms models)."""
    obj = json.loads(Path(path).read_text())  # load_thetas read it already
    found = {float(o["period_s"]) for o in (obj, obj.get("axis1"), obj.get("axis2"))
             if isinstance(o, dict) and isinstance(o.get("period_s"), (int, float))}
    if len(found) > 1:
        raise UserError(f"--ident file {path!r}: the axes' models are of different periods "
                        f"({', '.join(f'{p:g}' for p in sorted(found))} s)")
    return found.pop() if found else None


def serve(cfg: Config, stop: threading.Event | None = None, *,
          out: TextIO = sys.stdout, log: TextIO = sys.stderr,
          install_signals: bool = False) -> dict[str, Any]:
    """Run one experiment against whatever rig is on the bus; returns metrics."""
    c = cfg.controller
    if not (c.theta1 and c.theta2) and not c.identify_axis:
        raise UserError("the controller needs the identified models: set controller.theta1/2 "
                        "in the config, pass --ident FILE, or identify first (--identify-axis)")
    problems = reference_problems(cfg)  # before the bus: nothing is ever commanded
    if problems:
        raise UserError("\n".join(problems))
    out_dir = prepare_dir(c.out)
    stop = stop or threading.Event()

    holder: list[Session] = []
    lockstep = c.clock == "lockstep"
    faults = load_for("controller", cfg.source, cfg.bus.dbc,
                      (lambda: holder[0].virtual_t if holder else 0.0) if lockstep
                      else time.monotonic)
    if not lockstep:

        bus_thread_priority(cfg.timing.rt_priority)
    # CanInitializationError: the CLI's one-line user error
    bus = open_bus(c.transport, faults=None if faults is None else faults.bus_config,
                   fault_clock=None if faults is None else faults.clock)
    scheduler = "SCHED_OTHER"
    if not lockstep:  # this thread: above the bus library's threads (bus_thread_priority)
        from runtime.clock import realtime_priority

        scheduler = realtime_priority(cfg.timing.rt_priority)
        log.write(f"controller: realtime loop under {scheduler}\n")
    s = Session(cfg, out_dir, bus, log, faults, out)
    s.timing.scheduler = scheduler
    models = getattr(s.core, "models", None)
    if models is not None and models["resampled"]:
        log.write(f"controller: the models were identified at "
                  f"{models['identified_period_s'] * 1e3:g} ms: resampled to the "
                  f"{models['period_s'] * 1e3:g} ms control period (zero-order hold)\n")
        log.flush()
    holder.append(s)
    gc_watch = GcWatch()
    try:
        if c.clock == "lockstep":
            if install_signals:
                _signals(lambda: stop.set())
                signal.signal(signal.SIGUSR1, lambda *_: s.request_reset("SIGUSR1"))
            s.wait_ready(lockstep=True, stop=stop.is_set)
            if stop.is_set():
                return _stopped_before_run(s, out_dir, out, log)
            _ready(out, cfg)
            gc_watch.start()
            run_lockstep(s, stop)
        else:
            async def main_async() -> None:
                aio_stop = asyncio.Event()
                loop = asyncio.get_running_loop()
                if install_signals:
                    for sig in (signal.SIGINT, signal.SIGTERM):
                        loop.add_signal_handler(sig, aio_stop.set)
                    loop.add_signal_handler(signal.SIGUSR1, s.request_reset, "SIGUSR1")

                async def watch() -> None:  # a threading stop (tests) -> the loop's
                    while not stop.is_set():
                        await asyncio.sleep(0.05)
                    aio_stop.set()

                w = asyncio.ensure_future(watch())
                await loop.run_in_executor(
                    None, lambda: s.wait_ready(lockstep=False, stop=aio_stop.is_set))
                if aio_stop.is_set():
                    w.cancel()
                    return
                _ready(out, cfg)
                gc_watch.start()
                await run_realtime(s, aio_stop)
                w.cancel()

            asyncio.run(main_async())
            if not s.announced:
                return _stopped_before_run(s, out_dir, out, log)
    finally:
        try:
            s.stop_outputs()
            if s.master is not None:  # CANopen: valves disabled, NMT pre-operational
                s.master.stop()
        finally:
            bus.shutdown()
            gc_watch.stop()
            s.timing.gc = gc_watch.summary()
            if faults is not None:
                refused = s.io.supervisor_counter
                faults.event("stop", completed=s.completed, **bus_report(s.codec, bus),
                             rejected=s.io.rejected,
                             refused_counter=0 if refused is None else refused.refused)
                faults.close()
    m = s.finish()
    if not c.identify_axis and c.plots:
        _plot(s, m)
    t = m["timing"]
    out.write(f"DONE controller ticks={t['ticks']} missed={t['missed_periods']} "
              f"completed={m['completed']} out={out_dir}\n")
    out.flush()
    return m


def _stopped_before_run(s: Session, out_dir: Path, out: TextIO, log: TextIO) -> dict[str, Any]:
    """A stop signal in the ready wait: nothing was commanded, nothing ran."""
    s.trace.close()
    s.stopped_outputs = True  # no command was ever sent: none now either
    s.heartbeat("STOPPED")
    log.write("controller: stopped before the run started (no command sent)\n")
    m = {"scenario": s.cfg.controller.scenario, "completed": False,
         "stop_reason": "stopped (signal) before the run started", "fault_bits": 0}
    write_json(out_dir / "metrics.json", m)
    out.write(f"DONE controller ticks=0 missed=0 completed=False out={out_dir}\n")
    out.flush()
    return m


def _ready(out: TextIO, cfg: Config) -> None:
    c = cfg.controller
    out.write(f"READY controller clock={c.clock} scenario={c.scenario} sync={c.sync} "
              f"transport={c.transport}\n")
    out.flush()


def _signals(handler: Callable[[], None]) -> None:
    def on_signal(signum: int, frame: object) -> None:
        handler()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)


def _plot(s: Session, m: dict[str, Any]) -> None:
    # imported here: matplotlib costs ~0.4 s of start-up, and only a run that
    # draws its own plot (`twinrig controller` alone) needs it
    from runtime import plots

    cols = s.core.cols
    done = ~np.isnan(cols["tick"])
    if np.sum(done) < 2:
        return
    trace = {k: v[done] for k, v in cols.items()}
    c = s.cfg.controller
    plots.plot_run(trace, f"{c.scenario}, {c.sync}, {c.clock} over {m['transport']}, {c.params}",
                   s.out_dir / "run.png")


#: The exit code of a run that ended on a latched fault (1: the CLI's "cannot go on").
EXIT_FAULT = 1
#: The exit code of a stop signal before the run started (the shell's SIGINT convention).
EXIT_STOPPED_BEFORE_RUN = 130


def main(cfg: Config) -> int:
    """The `twinrig controller` process: 0 when the run ended without a fault
    (its end, a stop signal, the supervisor's stop); ``EXIT_FAULT`` with the
    reason on stderr when a fault latched; ``EXIT_STOPPED_BEFORE_RUN`` when a
    signal came in the ready wait."""
    m = serve(cfg, install_signals=True)
    if m.get("fault_bits"):
        sys.stderr.write(f"twinrig controller: error: {m.get('stop_reason') or 'fault'} "
                         f"(fault bits {m['fault_bits']}; latched: reset with SIGUSR1 or "
                         f"the mapped reset signal during the run)\n")
        return EXIT_FAULT
    if m.get("resets"):  # the exit code never hides a fault, reset or not
        sys.stderr.write(f"twinrig controller: error: {m.get('stop_reason')} (fault bits "
                         f"{m['faults_seen_bits']})\n")
        return EXIT_FAULT
    if m.get("stop_reason", "").endswith("before the run started"):
        return EXIT_STOPPED_BEFORE_RUN
    return 0
