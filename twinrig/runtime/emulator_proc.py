"""`twinrig emulator`: the emulated rig (``emulator.station.Station``) behind the bus.

Frames in: DAC_CMD_AXn (raw codes to the amplifiers), TICK (lockstep),
PLC_DO (supervisor's output image), HB_CONTROLLER. Frames out: ADC_AXn and
ADC_P_AXn (raw counts), PLC_DI, HB_EMULATOR. Everything goes through the
codec and the typed records of ``bus.messages``.

``TICK_LO`` of an ADC frame is the tick of the newest command the sample
reflects (the command was applied before the physics that produced the
sample ran); 0xFFFF before any command. That one rule serves both clocks.

Lockstep (virtual time; the controller is the master)::

    TICK k, DAC_CMD_AX1/2(TICK_LO = k)  ->  write both codes, 5 Station ticks,
                                            ADC_AXn / ADC_P_AXn (TICK_LO = k)

  Until the first TICK the initial sample is repeated every heartbeat
  (TICK_LO = 0xFFFF) so a controller that joins late still gets it. A TICK
  already served is answered again (the controller retries after a loss).
  The controller's view is then exactly `twinrig.closedloop.run`: read the
  held counts at the period start, law, write codes, five 1 ms ticks.

Realtime (wall clock): a timerfd expires every 1 ms; at each expiry the
emulator latches the commands received since the last one, advances the
Station one tick, and publishes the sample at the end of that tick: ADC_AXn
(``adc_schedule = "phased"``, default) in the tick that applied a new
command (the answer: it reflects it) and 2 and 3 ticks later (fresh for the
controller's next period, whose command comes 5 ticks after the last), every
5 ms while no commands come; ADC_P_AXn every 5 ms, PLC_DI every 10 ms,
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
loop records next to its measurements).

Fault injection (a ``[faults]`` table in the config, written by `twinrig
faults`; :mod:`runtime.faults`): the bus is wrapped in
:class:`bus.faults.FaultyBus`; run time is anchored at the first command of
the scenario (its tick k is run time k * 5 ms; station time in lockstep, the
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
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

import can

from bus.codec import Codec
from bus.faults import FaultyBus, counts_dict
from bus.messages import (
    AdcPressures,
    AdcSample,
    DacCommand,
    Frame,
    Heartbeat,
    PlcInputs,
    PlcOutputs,
    Process,
    ProcessState,
    Tick,
    from_decoded,
)
from bus.transport import open_bus, send_all, send_now
from emulator import plc as eplc
from emulator.plant_faults import PlantFaultSchedule
from emulator.station import Station, StationParams
from paper.arx import PAPER_PERIOD_S
from runtime.clock import GcWatch, Percentiles, PeriodicTimer, Stopwatch
from runtime.common import CsvStream
from runtime.config import Config

if TYPE_CHECKING:
    from runtime.faults import ProcessFaults

TICKS_PER_PERIOD = 5
NO_TICK = 0xFFFF
HOLD_TICK = 0xFFFE  # the controller's 0 V hold before a supervised run
PERIOD_S = PAPER_PERIOD_S  # the control period: the paper's (its models are discrete at it)
#: Realtime: ticks run at one expiry after missed ones (plant time follows the
#: wall clock through small hiccups; a long stall is not replayed).
MAX_CATCH_UP_TICKS = 5
#: Phased ADC schedule: ticks after the one that applied a command when
#: samples go out: 0 is the answer (it reflects the command); 2 and 3 are fresh
#: for the controller's next period, whose command comes 5 ticks after the
#: last (3 arrives in time when its compute and the hops take under ~1 ms,
#: 2 always does).
PHASED_TICKS = (0, 2, 3)
TRUTH_COLUMNS = ("tick", "t_s", "y1_true_m", "y2_true_m", "p1_ax1_pa", "p2_ax1_pa",
                 "p1_ax2_pa", "p2_ax2_pa", "valve1_v", "valve2_v")


@dataclass
class EmulatorStats:
    periods: int = 0
    ticks: int = 0
    missed_ticks: int = 0
    frames_in: int = 0
    frames_out: int = 0
    rejected: int = 0
    stale_commands: int = 0
    repeated_ticks: int = 0
    watchdog_trips: int = 0
    tick_compute_s: Percentiles = field(default_factory=Percentiles)
    early_ticks: int = 0  # realtime, commands_act = at_arrival: ticks run at the commands' arrival
    lateness_s: Percentiles = field(default_factory=Percentiles)


def station_for(cfg: Config) -> Station:
    e = cfg.emulator
    start = e.start_mm / 1000.0
    params = replace(StationParams(), command_timeout_s=e.command_timeout_s)
    return Station(params, plant=e.plant, seed=e.seed, start_pos_m=(start, start),
                   pressurised=e.pressurised)


class EmulatorNode:
    """The Station and its bus side; driven by :func:`run_lockstep` or :func:`run_realtime`."""

    def __init__(self, cfg: Config, bus: can.BusABC, codec: Codec,
                 log: TextIO = sys.stderr, faults: ProcessFaults | None = None) -> None:
        self.cfg = cfg
        self.faults = faults
        self._plant_active: tuple[str, ...] = ()
        self.bus = bus
        self.codec = codec
        self.log = log
        # The first tick compiles (or loads) the numba kernels: do it on a
        # scratch station, not inside the first period of a run.
        station_for(cfg).tick()
        self.station = station_for(cfg)
        self.stats = EmulatorStats()
        self.state = ProcessState.READY
        self._alive = 0
        self._pending_codes: dict[int, dict[int, int]] = {}  # lockstep: tick_lo -> axis -> code
        self._tick_req: int | None = None  # lockstep: TICK received, not yet served
        self.served_tick: int | None = None  # lockstep: last TICK advanced
        self.applied_tick_lo = [NO_TICK, NO_TICK]  # per axis: tick of the newest command applied
        self._truth_tick_lo = NO_TICK
        self._phase_tick = 0  # realtime: station tick that applied the newest command
        self._latched: dict[int, tuple[int, int]] = {}  # realtime: axis -> (code, tick_lo)
        self._commanded = [False, False]
        self._timed_out = [False, False]
        self.controller_state: ProcessState | None = None
        trace = cfg.emulator.trace
        self.trace = CsvStream(Path(trace), TRUTH_COLUMNS, cfg.timing.trace_flush_s) \
            if trace else None
        self._tick_unwrap = 0

    # ------------------------------------------------------------------ frames in

    def handle(self, msg: can.Message) -> None:
        d = self.codec.try_decode(msg)
        if d is None:
            self.stats.rejected += 1
            return
        self.stats.frames_in += 1
        rec = from_decoded(d)
        if isinstance(rec, DacCommand):
            self._on_command(rec)
        elif isinstance(rec, Tick):
            self._on_tick(rec)
        elif isinstance(rec, PlcOutputs):
            self.station.write_outputs(_plc_outputs(rec))
        elif isinstance(rec, Heartbeat) and rec.process is Process.CONTROLLER:
            assert isinstance(rec.state, ProcessState)
            self.controller_state = rec.state

    def _on_command(self, cmd: DacCommand) -> None:
        pf = self.faults
        if pf is not None and not pf.clock.anchored and cmd.tick_lo < HOLD_TICK:
            pf.clock.anchor(cmd.tick_lo * PERIOD_S)  # the scenario's first command
            pf.event("run_start", tick=cmd.tick_lo)
        if self.cfg.emulator.clock == "lockstep":
            served = self.served_tick
            if served is not None and cmd.tick_lo == served & 0xFFFF:
                self.stats.stale_commands += 1  # a retry of a served period
                return
            # The card holds the newest code; physics only moves on a TICK, so
            # writing now or at the TICK is the same instant of station time.
            self.station.write_dac(cmd.axis, cmd.dac_code)
            self._pending_codes.setdefault(cmd.tick_lo, {})[cmd.axis] = cmd.dac_code
        else:
            self._latched[cmd.axis] = (cmd.dac_code, cmd.tick_lo)

    def _on_tick(self, tick: Tick) -> None:
        if self.cfg.emulator.clock != "lockstep":
            return
        k = tick.tick
        if self.served_tick is not None and k == self.served_tick:
            self.stats.repeated_ticks += 1
            self.publish_samples()  # the answer was lost: say it again
            return
        expected = 0 if self.served_tick is None else self.served_tick + 1
        if k != expected:
            self.stats.rejected += 1
            hint = " (a lockstep emulator serves one run: restart it)" if k == 0 else ""
            self.log.write(f"emulator: unexpected TICK {k} (expected {expected}); ignored{hint}\n")
            return
        self._tick_req = k

    # ------------------------------------------------------------------ lockstep

    def lockstep_ready(self) -> bool:
        k = self._tick_req
        return k is not None and len(self._pending_codes.get(k & 0xFFFF, {})) == 2

    def lockstep_advance(self) -> None:
        k = self._tick_req
        assert k is not None
        self._pending_codes.clear()
        st = self.station
        if self.faults is not None:
            self.apply_plant_faults()
        truth = self._truth_values(k)  # the state the period starts from
        st.advance_ticks(TICKS_PER_PERIOD)  # = 5 x tick(), the quiet ticks in one integration
        self.stats.ticks += TICKS_PER_PERIOD
        self.stats.periods += 1
        self.served_tick = k
        self._tick_req = None
        self.applied_tick_lo = [k & 0xFFFF, k & 0xFFFF]
        self.state = ProcessState.RUNNING
        burst: list[Frame] = [*self._positions(), *self._pressures()]
        if self.stats.periods % 2 == 0:
            burst.append(_plc_inputs(st.read_inputs(), st.ticks))
        if self.stats.periods % 20 == 0:  # in the same burst: one Zenoh message
            burst.append(self._heartbeat_frame())
        self._send_all(burst)
        send_now(self.bus)  # the answer goes out; the truth row while the controller works
        if truth is not None and self.trace is not None:
            self.trace.write(truth)

    # ------------------------------------------------------------------ realtime

    def commands_ready(self) -> bool:
        """Both axes' commands of a period not applied yet are latched."""
        latched = self._latched
        if len(latched) < 2:
            return False
        t1, t2 = latched[1][1], latched[2][1]
        return t1 == t2 and (t1 != self.applied_tick_lo[0] or t2 != self.applied_tick_lo[1])

    def realtime_tick(self, n_ticks: int) -> None:
        st = self.station
        for axis, (code, tick_lo) in self._latched.items():
            st.write_dac(axis, code)
            if tick_lo != self.applied_tick_lo[axis - 1]:
                self._phase_tick = st.ticks + n_ticks  # the tick that applies it
            self.applied_tick_lo[axis - 1] = tick_lo
            self._commanded[axis - 1] = True
        a1, a2 = self.applied_tick_lo
        if a1 == a2 != self._truth_tick_lo:  # both commands of a period are in
            self._truth_tick_lo = a1
            if a1 < HOLD_TICK:  # not the 0 V hold before a supervised run
                self._truth_row(self._unwrap(a1))
        self._latched.clear()
        if self.faults is not None:
            self.apply_plant_faults()
        st.advance_ticks(n_ticks)
        self.stats.ticks += n_ticks
        self._watchdog()
        burst: list[Frame] = [*self._positions()] if self._positions_due(st.ticks) else []
        if st.ticks % TICKS_PER_PERIOD == 0:
            burst += self._pressures()
        if st.ticks % 10 == 0:
            burst.append(_plc_inputs(st.read_inputs(), st.ticks))
        if burst:
            self._send_all(burst)

    def apply_plant_faults(self) -> None:
        """The scenario's plant faults at the current run time (before the physics runs)."""
        pf = self.faults
        assert pf is not None
        if pf.plant is None or not pf.clock.anchored:
            return
        t = pf.clock()
        pf.plant.apply(self.station, t)
        active = tuple(sorted(f.kind + (f" axis {f.axis}" if getattr(f, "axis", None) else "")
                              for f in pf.plant.active(t)))
        if active != self._plant_active:
            for name in sorted(set(active) - set(self._plant_active)):
                pf.event("plant_fault_on", fault=name)
                self.log.write(f"emulator: plant fault on: {name}\n")
            for name in sorted(set(self._plant_active) - set(active)):
                pf.event("plant_fault_off", fault=name)
                self.log.write(f"emulator: plant fault off: {name}\n")
            self._plant_active = active

    def _positions_due(self, ticks: int) -> bool:
        if self.cfg.emulator.adc_schedule == "every_tick":
            return True
        d = ticks - self._phase_tick
        # the answer to a new command, a fresh sample before the next one
        # (commands come every 5 ticks), and every 5 ms when they stop
        return d in PHASED_TICKS or (d >= TICKS_PER_PERIOD and d % TICKS_PER_PERIOD == 0)

    def _unwrap(self, tick_lo: int) -> int:
        base = self._tick_unwrap
        k = (base & ~0xFFFF) | tick_lo
        if k < base - 0x8000:
            k += 0x10000
        self._tick_unwrap = k
        return k

    def _watchdog(self) -> None:
        for i, amp in enumerate(self.station.amps):
            if not self._commanded[i]:
                continue
            if amp.timed_out and not self._timed_out[i]:
                self.stats.watchdog_trips += 1
                self.log.write(
                    f"emulator: command timeout axis {i + 1}: no command for "
                    f"{self.cfg.emulator.command_timeout_s * 1e3:.0f} ms, valve input "
                    f"{self.station.valve_input_v(i + 1):.3f} V (spool centred)\n")
                self.log.flush()
                if self.faults is not None:
                    self.faults.event("command_timeout", axis=i + 1,
                                      valve_v=self.station.valve_input_v(i + 1))
            elif not amp.timed_out and self._timed_out[i]:
                self.log.write(f"emulator: commands resumed axis {i + 1}\n")
                self.log.flush()
                if self.faults is not None:
                    self.faults.event("commands_resumed", axis=i + 1)
            self._timed_out[i] = amp.timed_out
        running = any(self._commanded) and not all(
            t for t, c in zip(self._timed_out, self._commanded, strict=True) if c)
        self.state = ProcessState.RUNNING if running else ProcessState.READY

    # ------------------------------------------------------------------ frames out

    def _send(self, rec: AdcSample | AdcPressures | PlcInputs | Heartbeat) -> None:
        try:
            self.bus.send(rec.to_message(self.codec))
            self.stats.frames_out += 1
        except can.CanError as exc:
            self.log.write(f"emulator: send {rec.message_name}: {exc}\n")

    def _sample_cnt(self, axis: int) -> int:
        held = self.station.read_adc(axis)
        return round(held.t_s * self.station.params.daq.scan_rate_hz) & 0xFF

    def _send_all(self, recs: Sequence[Frame]) -> None:
        msgs = [r.to_message(self.codec) for r in recs]
        try:
            send_all(self.bus, msgs)  # one burst where the transport has them
            self.stats.frames_out += len(msgs)
        except can.CanError as exc:
            self.log.write(f"emulator: send {', '.join(r.message_name for r in recs)}: {exc}\n")

    def _positions(self) -> list[AdcSample | AdcPressures]:
        """ADC_AX1/2: displacement and supply pressure counts, as the DAQ holds them."""
        return self._adc_frames(pressures=False)

    def _pressures(self) -> list[AdcSample | AdcPressures]:
        """ADC_P_AX1/2: the two chamber pressures' counts."""
        return self._adc_frames(pressures=True)

    def _adc_frames(self, *, pressures: bool) -> list[AdcSample | AdcPressures]:
        out: list[AdcSample | AdcPressures] = []
        for axis in (1, 2):
            s = self.station.read_adc(axis)
            frame = AdcPressures if pressures else AdcSample
            a, b = (s.p1_counts, s.p2_counts) if pressures else (s.pos_counts, s.ps_counts)
            out.append(frame(axis, a, b, self._sample_cnt(axis), self.applied_tick_lo[axis - 1]))
        return out

    def publish_samples(self) -> None:
        self._send_all(self._positions() + self._pressures())

    def heartbeat(self) -> None:
        self._send(self._heartbeat_frame())

    def _heartbeat_frame(self) -> Heartbeat:
        fault = sum(1 << i for i in (0, 1) if self._timed_out[i])
        alive, self._alive = self._alive, self._alive + 1
        return Heartbeat(Process.EMULATOR, self.state, alive & 0xFF, fault)

    def _truth_values(self, tick: int) -> tuple[float, ...] | None:
        if self.trace is None:
            return None
        st = self.station
        s1, s2 = st.truth(1), st.truth(2)
        return (tick, st.t_s, s1.pos_m, s2.pos_m, s1.p1_pa, s1.p2_pa, s2.p1_pa,
                s2.p2_pa, st.valve_input_v(1), st.valve_input_v(2))

    def _truth_row(self, tick: int) -> None:
        row = self._truth_values(tick)
        if row is not None and self.trace is not None:
            self.trace.write(row)

    def close(self) -> None:
        if self.trace is not None:
            self.trace.close()


def _plc_outputs(rec: PlcOutputs) -> eplc.PlcOutputs:
    if rec.estop_cmd:
        return eplc.PlcOutputs()
    return eplc.PlcOutputs(motor_1=rec.motor_contactor_ax1, motor_2=rec.motor_contactor_ax2,
                           unload_closed_1=rec.unload_valve_ax1,
                           unload_closed_2=rec.unload_valve_ax2,
                           amp_enable_1=rec.amp_enable_ax1, amp_enable_2=rec.amp_enable_ax2)


def _plc_inputs(i: eplc.PlcInputs, scan: int) -> PlcInputs:
    return PlcInputs(i.pump_running_1, i.pump_running_2, i.pressure_ok_1, i.pressure_ok_2,
                     i.limit_min_1, i.limit_max_1, i.limit_min_2, i.limit_max_2, i.estop,
                     i.amp_enabled_1, i.amp_enabled_2, scan & 0xFF)


# --------------------------------------------------------------------------- drivers


def run_lockstep(node: EmulatorNode, stop: threading.Event) -> None:
    """Serve ticks until ``stop``; heartbeat (and, before the first tick, the
    initial sample) every ``timing.heartbeat_s`` of wall time."""
    hb_s = node.cfg.timing.heartbeat_s
    next_hb = 0.0
    bus = node.bus
    while not stop.is_set():
        msg = bus.recv(timeout=0.05)
        now = time.monotonic()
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
    with PeriodicTimer(0.001, nonblocking=at_arrival) as timer:
        timer.start()
        ticks_per_hb = max(1, round(node.cfg.timing.heartbeat_s / 0.001))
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
            if exp.index >= hb_due:
                node.heartbeat()
                hb_due = exp.index + ticks_per_hb
            node.stats.tick_compute_s.add(time.monotonic() - exp.woke)


def serve_replay(cfg: Config, stop: threading.Event, *, ready: threading.Event | None = None,
                 out: TextIO = sys.stdout, log: TextIO = sys.stderr) -> EmulatorStats:
    """``--replay``: answer each TICK from the recording (:mod:`bus.replay`)."""
    from bus.replay import ReplayError, load_recorded_plant
    from runtime.output import UserError

    codec = cfg.codec()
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
    from runtime.faults import load_for

    codec = cfg.codec()
    station_clock: list[Station] = []
    lockstep = cfg.emulator.clock == "lockstep"
    if not lockstep:
        from runtime.clock import bus_thread_priority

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
        node.heartbeat()
        out.write(f"READY emulator clock={cfg.emulator.clock} plant={cfg.emulator.plant} "
                  f"seed={cfg.emulator.seed} transport={cfg.emulator.transport}\n")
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
            faults.event("stop")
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
              f" loop_cpu_ms={round(loop_cpu_s * 1e3)}{counts}\n")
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
