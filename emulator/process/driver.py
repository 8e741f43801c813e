"""`twinrig emulator`: the emulated rig (``emulator.station.Station``) behind the bus.

Frames in: DAC_CMD_AXn (raw codes to the amplifiers), TICK (lockstep),
PLC_DO (supervisor's output image), HB_CONTROLLER. Frames out: ADC_AXn and
ADC_P_AXn (raw counts), PLC_DI, HB_EMULATOR. Everything goes through the
codec and the typed records of ``bus.messages``.

``TICK_LO`` of an ADC frame is the tick of the newest command the sample
reflects (the command was applied before the physics that produced the
sample ran); 0xFFFF before any command. That one rule serves both clocks.

Lockstep (virtual time; the controller is the master)::

    TICK k, DAC_CMD_AX1/2(TICK_LO = k)  ->  write both codes, P Station ticks,
                                            ADC_AXn / ADC_P_AXn (TICK_LO = k)

  P = the TICK's PERIOD_US / 1 ms (``[timing] period_s`` when the TICK has
  none): 5 at the paper's 5 ms; a period is a whole number of 1 ms ticks.

  Until the first TICK the initial sample is repeated every heartbeat
  (TICK_LO = 0xFFFF) so a controller that joins late still gets it. A TICK
  already served is answered again (the controller retries after a loss).
  The controller's view is then exactly `twinrig.closedloop.run`: read the
  held counts at the period start, law, write codes, P 1 ms ticks.

Realtime (wall clock): a timerfd expires every 1 ms; at each expiry the
emulator latches the commands received since the last one, advances the
Station one tick, and publishes the sample at the end of that tick: ADC_AXn
(``adc_schedule = "phased"``, default) in the tick that applied a new
command (the answer: it reflects it) and P - 3 and P - 2 ticks later (fresh
for the controller's next period, whose command comes P ticks after the
last; P = ``[timing] period_s`` in ticks: 2 and 3 at 5 ms), every period
while no commands come; ADC_P_AXn every 5 ms, PLC_DI every 10 ms,
heartbeat every 100 ms. ``"every_tick"`` sends ADC_AXn each tick (5/3 of the
frames). The plant's time runs one tick ahead of the wall clock: a
command waits up to 1 ms for the next expiry and then acts over the whole
tick, and the first sample that reflects it is on the bus within that tick.
Missed expiries (descheduled) are run as extra ticks at the next one, at most
``MAX_CATCH_UP_TICKS``, so the plant keeps to the wall clock through small
hiccups, without a burst of frames; a longer stall is not replayed. The
amplifier watchdog of the Station (``command_timeout_s``) centres a valve
when its commands stop; the emulator logs the transition and sets bit n-1
of its heartbeat ``FAULT_CODE`` while it lasts.

The truth trace (``--trace``) has one row per command period: the state at
the instant the period's commands were applied (the columns the in-process
loop records next to its measurements). The plant log (``[emulator]
plant_log``) has one row after every advance, commands or not: what the
plant did through outages and after the safe state.

A vendor DBC (``[bus] dbc`` other than twinrig's; the bus side
:class:`~emulator.process.bus_side.VendorSide`): the rig as I/O modules with
their own DBC. Positions (and pressures, where mapped) go out every
``[emulator] sample_cycle_s`` in the DBC's units and layout; PLC and
heartbeat frames only where their roles are mapped; the commands are
checked (checksum, alive counter, constants, enable) and an ignored one
ends, as a missing one does, at the amplifier watchdog. Lockstep needs the
tick roles mapped (``load_config(process="emulator")`` says so).

Fault injection (a ``[faults]`` table in the config, written by `twinrig
faults`; :mod:`runtime.faults`): the bus is wrapped in
:class:`bus.faults.FaultyBus`; run time is anchored at the first command of
the scenario (its tick k is run time k * T; station time in lockstep, the
monotonic clock in realtime); plant faults (:mod:`emulator.plant_faults`) are
applied on that run time before each advance; watchdog trips, resumed
commands and plant faults switching on and off go to ``events_emulator.jsonl``.
"""

from __future__ import annotations

import select
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import can

from bus.codec import CRC_OFF_WARNING, Codec
from bus.faults import FaultyBus, counts_dict
from bus.messages import Frame, Heartbeat, Process, ProcessState
from bus.send import send_all, send_now
from bus.transport import open_bus
from emulator.fault_schedule import PlantFaultSchedule
from emulator.process.bus_side import TwinrigSide, VendorSide
from emulator.process.canopen_side import CanopenSide
from emulator.process.core import (
    MAX_CATCH_UP_TICKS,
    PLANT_COLUMNS,
    TRUTH_COLUMNS,
    EmulatorCore,
    EmulatorStats,
)
from emulator.process.replay import ReplayError, load_recorded_plant
from emulator.station import IO_TICK_S, Station
from runtime.clock import GcWatch, PeriodicTimer, Stopwatch, bus_thread_priority
from runtime.common import CsvStream
from runtime.config import Config, vendor_dbc
from runtime.faults import bus_report, load_for
from runtime.output import UserError
from runtime.stats import Percentiles

if TYPE_CHECKING:
    from runtime.faults import ProcessFaults


class EmulatorNode(EmulatorCore):
    """The core on a bus: frames in are decoded by the bus side and handed to the
    core; what the core emits is encoded and sent at once; truth rows go to the
    trace file. Driven by :func:`run_lockstep` or :func:`run_realtime`. The bus
    side is twinrig's DBC, or a vendor DBC through the signal map
    (:class:`~emulator.process.bus_side.VendorSide`)."""

    def __init__(self, cfg: Config, bus: can.BusABC, codec: Codec,
                 log: TextIO = sys.stderr, faults: ProcessFaults | None = None) -> None:
        trace = cfg.emulator.trace
        self.side: TwinrigSide | VendorSide | CanopenSide
        if cfg.canopen.enabled:
            super().__init__(cfg, log, faults, want_truth=bool(trace))
            self.side = CanopenSide(cfg, bus, self.station, log)
        elif vendor_dbc(cfg):
            self.side = VendorSide(cfg, codec, log, lockstep=cfg.emulator.clock == "lockstep")
            super().__init__(cfg, log, faults, want_truth=bool(trace),
                             sample_cycle_ticks=self.side.sample_cycle_ticks(),
                             pressures=self.side.has_pressures)
        else:
            self.side = TwinrigSide(codec)
            super().__init__(cfg, log, faults, want_truth=bool(trace))
        self.bus = bus
        self.codec = codec
        self.trace = CsvStream(Path(trace), TRUTH_COLUMNS, cfg.timing.trace_flush_s) \
            if trace else None
        plant = cfg.emulator.plant_log
        self.plant_log = CsvStream(Path(plant), PLANT_COLUMNS, cfg.timing.trace_flush_s) \
            if plant else None

    def handle(self, msg: can.Message) -> None:
        if isinstance(self.side, CanopenSide):
            # one frame may be many typed ones (a SYNC: commands, outputs, the tick),
            # or none (SDO, NMT, RPDOs: the devices' own business)
            self.stats.frames_in += 1
            for frame in self.side.decode_all(msg):
                self.on_frame(frame)
            return
        rec = self.side.decode(msg)
        if rec is None:
            if not self.side.ignored(msg):  # (another node's frame is not a rejected one)
                self.stats.rejected += 1
            return
        self.stats.frames_in += 1
        self.on_frame(rec)

    def emit_one(self, frame: Frame) -> None:
        try:
            for msg in self.side.encode([frame]):
                self.bus.send(msg)
                self.stats.frames_out += 1
        except can.CanError as exc:
            self.log.write(f"emulator: send {frame.message_name}: {exc}\n")

    def emit_burst(self, frames: Sequence[Frame]) -> None:
        msgs = self.side.encode(frames)
        if not msgs:
            return
        try:
            send_all(self.bus, msgs)  # one burst where the transport has them
            self.stats.frames_out += len(msgs)
        except can.CanError as exc:
            self.log.write(f"emulator: send {', '.join(r.message_name for r in frames)}: {exc}\n")

    def flush(self) -> None:
        send_now(self.bus)

    def record_truth(self, row: tuple[float, ...]) -> None:
        if self.trace is not None:
            self.trace.write(row)

    def record_plant(self, row: tuple[float, ...]) -> None:
        if self.plant_log is not None:
            self.plant_log.write(row)

    def poll(self, now: float) -> None:
        """Wall-clock services of the bus side (the CANopen heartbeat consumers)."""
        if isinstance(self.side, CanopenSide):
            for frame in self.side.poll(now):
                self.on_frame(frame)

    def close(self) -> None:
        if isinstance(self.side, CanopenSide):
            self.side.close()
        if self.trace is not None:
            self.trace.close()
        if self.plant_log is not None:
            self.plant_log.close()


def run_lockstep(node: EmulatorNode, stop: threading.Event) -> None:
    """Serve ticks until ``stop``; heartbeat (and, before the first tick, the
    initial sample) every ``timing.heartbeat_s`` of wall time."""
    hb_s = node.cfg.timing.heartbeat_s
    next_hb = 0.0
    bus = node.bus
    while not stop.is_set():
        msg = bus.recv(timeout=0.05)
        now = time.monotonic()
        node.poll(now)
        if msg is not None:
            node.handle(msg)
            while node.lockstep_ready():
                node.lockstep_advance()  # heartbeat every 20 periods included
                node.stats.tick_compute_s.add(time.monotonic() - now)
                if node.stats.periods % 20 == 0:
                    next_hb = now + hb_s
        if now >= next_hb:
            node.heartbeat()
            if node.served_tick is None:
                node.publish_samples()
            if node.trace is not None:
                node.trace.flush_if_due()
            next_hb = now + hb_s


def run_realtime(node: EmulatorNode, stop: threading.Event) -> None:
    """1 ms ticks on a timerfd until ``stop``."""
    bus = node.bus
    at_arrival = node.cfg.emulator.commands_act == "at_arrival"
    with PeriodicTimer(IO_TICK_S, nonblocking=at_arrival) as timer:
        timer.start()
        ticks_per_hb = max(1, round(node.cfg.timing.heartbeat_s / IO_TICK_S))
        hb_due = 0
        ahead = 0  # ticks run at the commands' arrival, before their deadline
        while not stop.is_set():
            if at_arrival:
                # frames until the next deadline; a period's commands run that tick now
                wait = timer.next_deadline() - time.monotonic()
                msg = bus.recv(timeout=wait) if wait > 0.0 else None
                if msg is not None:
                    node.handle(msg)
                    while (msg := bus.recv(timeout=0)) is not None:
                        node.handle(msg)
                    if not ahead and node.commands_ready():
                        woke = time.monotonic()
                        node.realtime_tick(1)
                        node.stats.early_ticks += 1
                        node.stats.tick_compute_s.add(time.monotonic() - woke)
                        ahead = 1
                    continue
                exp = timer.read()
                if exp is None:  # the wait ended just before the expiry: wait for it, no spin
                    select.select([timer.fd], [], [], 0.002)
                    continue
            else:
                exp = timer.wait()
                assert exp is not None
            node.stats.lateness_s.add(exp.lateness_s)
            node.stats.missed_ticks += exp.missed
            while (msg := bus.recv(timeout=0)) is not None:
                node.handle(msg)
            n = min(1 + exp.missed, MAX_CATCH_UP_TICKS) - ahead
            ahead = 0
            if n > 0:
                node.realtime_tick(n)
            node.poll(exp.woke)
            if exp.index >= hb_due:
                node.heartbeat()
                hb_due = exp.index + ticks_per_hb
            node.stats.tick_compute_s.add(time.monotonic() - exp.woke)


def serve_replay(cfg: Config, stop: threading.Event, *, ready: threading.Event | None = None,
                 out: TextIO = sys.stdout, log: TextIO = sys.stderr) -> EmulatorStats:
    """``--replay``: answer each TICK from the recording (:mod:`emulator.process.replay`)."""

    codec = cfg.codec()
    if not codec.check_crc:
        log.write(f"emulator: {CRC_OFF_WARNING}\n")
    try:
        plant = load_recorded_plant(cfg.emulator.replay, codec)
    except ReplayError as exc:
        raise UserError(str(exc)) from None
    stats = EmulatorStats()
    bus = open_bus(cfg.emulator.transport)
    alive = 0
    beyond = 0

    def heartbeat(state: ProcessState) -> None:
        nonlocal alive
        bus.send(Heartbeat(Process.EMULATOR, state, alive & 0xFF, 0).to_message(codec))
        alive += 1

    served: int | None = None
    try:
        heartbeat(ProcessState.READY)
        out.write(f"READY emulator clock=lockstep replay={cfg.emulator.replay} "
                  f"ticks={plant.ticks} transport={cfg.emulator.transport}\n")
        out.flush()
        if ready is not None:
            ready.set()
        next_hb = 0.0
        while not stop.is_set():
            msg = bus.recv(timeout=0.05)
            now = time.monotonic()
            if msg is not None:
                d = codec.try_decode(msg)
                if d is None:
                    stats.rejected += 1
                else:
                    stats.frames_in += 1
                    if d.name == "TICK":
                        k = int(d.raw["TICK_CNT"])
                        frames = plant.answer(k)
                        if frames is None:
                            if beyond == 0:
                                log.write(f"emulator: TICK {k} is beyond the recording "
                                          f"({plant.ticks} ticks): not answered\n")
                            beyond += 1
                        else:
                            for f in frames:
                                bus.send(f)
                                stats.frames_out += 1
                            if k != served:
                                stats.periods += 1
                            served = k
            if now >= next_hb:
                heartbeat(ProcessState.RUNNING if served is not None else ProcessState.READY)
                if served is None:
                    for f in plant.initial:
                        bus.send(f)
                next_hb = now + cfg.timing.heartbeat_s
        heartbeat(ProcessState.STOPPED)
    finally:
        bus.shutdown()
    out.write(f"STOPPED emulator periods={stats.periods} frames_in={stats.frames_in} "
              f"frames_out={stats.frames_out} rejected={stats.rejected} "
              f"beyond_recording={beyond}\n")
    out.flush()
    return stats


def serve(cfg: Config, stop: threading.Event, *, ready: threading.Event | None = None,
          out: TextIO = sys.stdout, log: TextIO = sys.stderr) -> EmulatorStats:
    """Open the bus, run the emulator until ``stop``, close everything."""
    if cfg.emulator.replay:
        return serve_replay(cfg, stop, ready=ready, out=out, log=log)

    codec = cfg.codec()
    if not codec.check_crc:
        log.write(f"emulator: {CRC_OFF_WARNING}\n")
        log.flush()
    station_clock: list[Station] = []
    lockstep = cfg.emulator.clock == "lockstep"
    if not lockstep:

        bus_thread_priority(cfg.timing.rt_priority)
    # lockstep: run time is station time (virtual); realtime: the monotonic clock
    faults = load_for("emulator", cfg.source, cfg.bus.dbc,
                      (lambda: station_clock[0].t_s if station_clock else 0.0) if lockstep
                      else time.monotonic, plant=PlantFaultSchedule.from_mapping)
    bus = open_bus(cfg.emulator.transport, faults=None if faults is None else faults.bus_config,
                   fault_clock=None if faults is None else faults.clock)
    if not lockstep:  # this thread: above the bus library's threads (bus_thread_priority)
        from runtime.clock import realtime_priority

        log.write(f"emulator: realtime loop under {realtime_priority(cfg.timing.rt_priority)}\n")
    node = EmulatorNode(cfg, bus, codec, log, faults)
    station_clock.append(node.station)
    gc_watch = GcWatch()
    try:
        if isinstance(node.side, CanopenSide):
            node.side.start()  # every node's boot-up, then its heartbeat
        node.heartbeat()
        out.write(f"READY emulator clock={cfg.emulator.clock} plant={cfg.emulator.plant} "
                  f"seed={cfg.emulator.seed} transport={cfg.emulator.transport}"
                  f"{f' dbc={cfg.bus.dbc}' if isinstance(node.side, VendorSide) else ''}"
                  f"{' profile=canopen' if isinstance(node.side, CanopenSide) else ''}\n")
        out.flush()
        if ready is not None:
            ready.set()
        gc_watch.start()
        watch = Stopwatch()
        if cfg.emulator.clock == "lockstep":
            run_lockstep(node, stop)
        else:
            run_realtime(node, stop)
        wall_s, cpu_s = watch.elapsed()
        loop_cpu_s = watch.thread_cpu_s()
        node.state = ProcessState.STOPPED
        node.heartbeat()
    finally:
        gc_watch.stop()
        node.close()
        bus.shutdown()
        if faults is not None:
            faults.event("stop", **bus_report(codec, bus))
            faults.close()
    s = node.stats
    counts = ""
    if isinstance(bus, FaultyBus):
        counts = "".join(f" fault_{k}={v}" for k, v in counts_dict(bus.counts).items())
    out.write(f"STOPPED emulator periods={s.periods} ticks={s.ticks} missed_ticks={s.missed_ticks}"
              f" frames_in={s.frames_in} frames_out={s.frames_out} rejected={s.rejected}"
              f" watchdog_trips={s.watchdog_trips} repeated_ticks={s.repeated_ticks}"
              f" stale_commands={s.stale_commands} early_ticks={s.early_ticks}"
              f"{_us('tick_compute', s.tick_compute_s)}"
              f"{_us('tick_lateness', s.lateness_s)} gc_collections={gc_watch.collections}"
              f" gc_max_pause_us={round(gc_watch.max_pause_s * 1e6)}"
              f" wall_ms={round(wall_s * 1e3)} cpu_ms={round(cpu_s * 1e3)}"
              f" loop_cpu_ms={round(loop_cpu_s * 1e3)}{counts}"
              f"{''.join(f' {k}={v}' for k, v in node.side.counters().items())}\n")
    out.flush()
    return s


def _us(name: str, p: Percentiles) -> str:
    summary = p.summary()
    if summary["p50"] is None:
        return ""
    return "".join(f" {name}_{k}_us={round(v * 1e6)}" for k, v in summary.items()
                   if v is not None)


def main(cfg: Config) -> int:
    """The `twinrig emulator` process: SIGINT/SIGTERM stop it cleanly."""
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    serve(cfg, stop)
    return 0
