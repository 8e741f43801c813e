"""The emulator's core: the Station (both axes, DAQ, PLC I/O) behind the typed
frames of the bus contract, for both clocks.

Lockstep: :meth:`EmulatorCore.lockstep_advance` runs a period (its 1 ms
ticks: 5 at the paper's 5 ms; the TICK frame's ``PERIOD_US`` says how many,
else ``[timing] period_s``) once both commands of the requested TICK are in;
realtime:
:meth:`EmulatorCore.realtime_tick` runs 1 ms ticks with the latched commands.
Each emits the frames the period or tick sends (see the process docstring in
:mod:`emulator.process.driver` for which and when).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, TextIO

from bus.messages import (
    HOLD_TICK,
    NO_TICK,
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
)
from emulator import plc as eplc
from emulator.rigfile import load_rig
from emulator.station import Station, StationParams
from runtime.config import Config, period_error, same_period, ticks_per_period
from runtime.stats import Percentiles

if TYPE_CHECKING:
    from runtime.faults import ProcessFaults

#: Realtime: ticks run at one expiry after missed ones (plant time follows the
#: wall clock through small hiccups; a long stall is not replayed).
MAX_CATCH_UP_TICKS = 5
#: Realtime: ADC_P_AXn (the chamber pressures, for the trace) every this many ticks
#: (5 ms), whatever the control period.
PRESSURE_TICKS = 5


def phased_ticks(period_ticks: int) -> tuple[int, ...]:
    """Phased ADC schedule: ticks after the one that applied a command when
    samples go out: 0 is the answer (it reflects the command); P - 3 and P - 2
    are fresh for the controller's next period, whose command comes P ticks
    after the last (P - 2 arrives in time when its compute and the hops take
    under ~1 ms, P - 3 always does): (0, 2, 3) at 5 ms, (0,) at 1 and 2 ms."""
    return tuple(sorted({0, *(d for d in (period_ticks - 3, period_ticks - 2) if d > 0)}))


#: The phased schedule at the paper's 5 ms.
PHASED_TICKS = phased_ticks(5)
TRUTH_COLUMNS = ("tick", "t_s", "y1_true_m", "y2_true_m", "p1_ax1_pa", "p2_ax1_pa",
                 "p1_ax2_pa", "p2_ax2_pa", "valve1_v", "valve2_v")
#: The plant log (``[emulator] plant_log``): the station's state after every advance.
PLANT_COLUMNS = ("t_s", "t_run_s", "y1_m", "y2_m", "v1_m_s", "v2_m_s", "valve1_v", "valve2_v",
                 "spool1", "spool2", "ps1_pa", "ps2_pa")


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
    # the file was checked when the command started (one-line errors); a rig
    # file changed since then raises here
    base = StationParams(rig=load_rig(e.rig)) if e.rig else StationParams()
    # the I/O modules' communication watchdog: armed by the first PLC_DO (0: none)
    plc = replace(base.plc, io_timeout_s=e.io_timeout_s if e.io_timeout_s > 0.0 else None)
    params = replace(base, command_timeout_s=e.command_timeout_s, plc=plc, fmu=cfg.fmu)
    return Station(params, plant=e.plant, seed=e.seed, start_pos_m=(start, start),
                   pressurised=e.pressurised)


class EmulatorCore:
    """The Station behind typed frames (``bus.messages``): what each frame in does,
    what each period or tick sends back. No bus, no clock, no files: frames out
    go through :meth:`emit_burst` / :meth:`emit_one` / :meth:`flush`, truth rows
    through :meth:`record_truth`; here they are collected (``outbox``,
    ``truth_rows``), the process's driver sends and writes them."""

    def __init__(self, cfg: Config, log: TextIO = sys.stderr,
                 faults: ProcessFaults | None = None, want_truth: bool = False,
                 station: Station | None = None, sample_cycle_ticks: int = 0,
                 pressures: bool = True) -> None:
        self.cfg = cfg
        self.sample_cycle_ticks = sample_cycle_ticks
        """Realtime: > 0 (a vendor DBC's I/O module): positions and pressures every this
        many ticks, no PLC inputs; 0: twinrig's schedule (``adc_schedule``)."""
        self.pressures = pressures
        """Realtime, ``sample_cycle_ticks``: the pressures go out too (they are mapped)."""
        self.faults = faults
        self._plant_active: tuple[str, ...] = ()
        self.log = log
        self.want_truth = want_truth
        self.want_plant = bool(cfg.emulator.plant_log)
        self.outbox: list[Frame] = []
        self.truth_rows: list[tuple[float, ...]] = []
        if station is None:
            # The first tick compiles (or loads) the numba kernels: do it on a
            # scratch station, not inside the first period of a run.
            station_for(cfg).tick()
            station = station_for(cfg)
        self.station = station
        self.stats = EmulatorStats()
        self.state = ProcessState.READY
        self._alive = 0
        self._di_cnt = 0  # PLC_DI SCAN_CNT of the last one sent
        self._pending_codes: dict[int, dict[int, int]] = {}  # lockstep: tick_lo -> axis -> code
        self._tick_req: int | None = None  # lockstep: TICK received, not yet served
        self.served_tick: int | None = None  # lockstep: last TICK advanced
        self.applied_tick_lo = [NO_TICK, NO_TICK]  # per axis: tick of the newest command applied
        self._truth_tick_lo = NO_TICK
        self._phase_tick = 0  # realtime: station tick that applied the newest command
        self._latched: dict[int, tuple[int, int]] = {}  # realtime: axis -> (code, tick_lo)
        self._commanded = [False, False]
        self._timed_out = [False, False]
        self._io_timed_out = False
        self._do_applied = self.station.plc.applied
        self.controller_state: ProcessState | None = None
        self._tick_unwrap = 0
        self._set_period(cfg.timing.period_s)

    def _set_period(self, period_s: float) -> None:
        """The control period's ticks (lockstep: per advance; realtime: the phased ADC)."""
        self.period_s = period_s
        self.ticks_per_period = ticks_per_period(period_s)
        self.phased = phased_ticks(self.ticks_per_period)

    # ------------------------------------------------------------------ out (hooks)

    def emit_burst(self, frames: Sequence[Frame]) -> None:
        """Frames that go out together (one burst where the transport has them)."""
        self.outbox.extend(frames)

    def emit_one(self, frame: Frame) -> None:
        """A frame that goes out alone."""
        self.outbox.append(frame)

    def flush(self) -> None:
        """What was emitted goes out now (the lockstep answer)."""

    def record_truth(self, row: tuple[float, ...]) -> None:
        """One row of the truth trace (``TRUTH_COLUMNS``)."""
        self.truth_rows.append(row)

    def record_plant(self, row: tuple[float, ...]) -> None:
        """One row of the plant log (``PLANT_COLUMNS``); the driver writes it (here: none)."""

    def _plant_row(self) -> None:
        st = self.station
        a, b = st.truth(1), st.truth(2)
        # the run's time (0: its first command) where a fault clock runs, else NaN
        clock = self.faults.clock if self.faults is not None else None
        t_run = clock() if clock is not None and clock.anchored else math.nan
        self.record_plant((st.t_s, t_run, a.pos_m, b.pos_m, a.vel_m_s, b.vel_m_s,
                           st.valve_input_v(1), st.valve_input_v(2), a.spool, b.spool,
                           a.ps_pa, b.ps_pa))

    # ------------------------------------------------------------------ frames in

    def on_frame(self, rec: Frame) -> None:
        """One decoded frame from the bus."""
        if isinstance(rec, DacCommand):
            self._on_command(rec)
        elif isinstance(rec, Tick):
            self._on_tick(rec)
        elif isinstance(rec, PlcOutputs):
            self.station.write_outputs(plc_outputs(rec))
        elif isinstance(rec, Heartbeat) and rec.process is Process.CONTROLLER:
            assert isinstance(rec.state, ProcessState)
            self.controller_state = rec.state

    def _on_command(self, cmd: DacCommand) -> None:
        pf = self.faults
        if pf is not None and not pf.clock.anchored and cmd.tick_lo < HOLD_TICK:
            pf.clock.anchor(cmd.tick_lo * self.period_s)  # the scenario's first command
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
        if tick.period_us and not self._tick_period(tick.period_us):
            self.stats.rejected += 1
            return
        if k != expected:
            self.stats.rejected += 1
            hint = " (a lockstep emulator serves one run: restart it)" if k == 0 else ""
            self.log.write(f"emulator: unexpected TICK {k} (expected {expected}); ignored{hint}\n")
            return
        self._tick_req = k

    def _tick_period(self, period_us: int) -> bool:
        """Lockstep follows the period the TICK states (the controller's); one that
        is no whole number of the plant's ticks within 1..20 ms is refused."""
        period_s = period_us * 1e-6
        why = period_error(period_s)
        if why:
            self.log.write(f"emulator: TICK PERIOD_US {period_us}: the period {why}; "
                           f"TICK ignored\n")
            return False
        if not same_period(period_s, self.period_s):
            self.log.write(f"emulator: TICK says {period_s * 1e3:g} ms periods ([timing] "
                           f"period_s here: {self.period_s * 1e3:g} ms): lockstep follows "
                           f"the TICK\n")
            self._set_period(period_s)
        return True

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
        n = self.ticks_per_period
        st.advance_ticks(n)  # = n x tick(), the quiet ticks in one integration
        if self.want_plant:
            self._plant_row()
        self.stats.ticks += n
        self.stats.periods += 1
        self.served_tick = k
        self._tick_req = None
        self.applied_tick_lo = [k & 0xFFFF, k & 0xFFFF]
        self.state = ProcessState.RUNNING
        burst: list[Frame] = [*self._adc_frames(positions=True, pressures=True)]
        if self.stats.periods % 2 == 0:
            burst.append(self._plc_di())
        if self.stats.periods % 20 == 0:  # in the same burst: one Zenoh message
            burst.append(self._heartbeat_frame())
        self.emit_burst(burst)
        self.flush()  # the answer goes out; the truth row while the controller works
        if truth is not None:
            self.record_truth(truth)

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
        if self.want_plant:
            self._plant_row()
        self.stats.ticks += n_ticks
        self._watchdog()
        self._io_watchdog()
        cycle = self.sample_cycle_ticks
        if cycle:  # an I/O module's fixed cycle (a vendor DBC)
            if st.ticks // cycle != (st.ticks - n_ticks) // cycle:
                self.emit_burst(self._adc_frames(positions=True, pressures=self.pressures))
            return
        burst: list[Frame] = [*self._positions()] if self._positions_due(st.ticks) else []
        if st.ticks % PRESSURE_TICKS == 0:
            burst += self._pressures()
        if st.ticks % 10 == 0:
            burst.append(self._plc_di())
        if burst:
            self.emit_burst(burst)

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
        p = self.ticks_per_period
        # the answer to a new command, a fresh sample before the next one
        # (commands come every p ticks), and every period when they stop
        return d in self.phased or (d >= p and d % p == 0)

    def _unwrap(self, tick_lo: int) -> int:
        base = self._tick_unwrap
        k = (base & ~0xFFFF) | tick_lo
        if k < base - 0x8000:
            k += 0x10000
        self._tick_unwrap = k
        return k

    def _io_watchdog(self) -> None:
        """The PLC I/O modules' communication watchdog and the DO image the hardware
        runs on: each change of either logged (the event log's ``io_timeout`` /
        ``io_resumed`` and ``do_applied``)."""
        plc = self.station.plc
        if plc.io_timed_out != self._io_timed_out:
            self._io_timed_out = plc.io_timed_out
            timeout = plc.params.io_timeout_s or 0.0
            if plc.io_timed_out:
                self.log.write(f"emulator: PLC I/O watchdog: no valid PLC_DO for "
                               f"{timeout * 1e3:.0f} ms: outputs to substitute values "
                               f"(contactors open, unloading valves open, amplifiers off)\n")
            else:
                self.log.write("emulator: PLC I/O: valid PLC_DO again, outputs follow it\n")
            self.log.flush()
            if self.faults is not None:
                self.faults.event("io_timeout" if plc.io_timed_out else "io_resumed",
                                  timeout_s=timeout)
        if plc.applied != self._do_applied:
            self._do_applied = plc.applied
            if self.faults is not None:
                self.faults.event("do_applied", **{k: int(v) for k, v in
                                                   vars(plc.applied).items()})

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

    # ------------------------------------------------------------------ frames built

    def _positions(self) -> list[AdcSample | AdcPressures]:
        """ADC_AX1/2: displacement and supply pressure counts, as the DAQ holds them."""
        return self._adc_frames(positions=True, pressures=False)

    def _pressures(self) -> list[AdcSample | AdcPressures]:
        """ADC_P_AX1/2: the two chamber pressures' counts."""
        return self._adc_frames(positions=False, pressures=True)

    def _adc_frames(self, *, positions: bool, pressures: bool) -> list[AdcSample | AdcPressures]:
        """ADC_AX1/2 then ADC_P_AX1/2 (those asked for), each axis' held sample read once."""
        st = self.station
        rate = st.params.daq.scan_rate_hz
        pos: list[AdcSample | AdcPressures] = []
        prs: list[AdcSample | AdcPressures] = []
        for axis in (1, 2):
            s = st.read_adc(axis)
            cnt = round(s.t_s * rate) & 0xFF
            tick_lo = self.applied_tick_lo[axis - 1]
            if positions:
                pos.append(AdcSample(axis, s.pos_counts, s.ps_counts, cnt, tick_lo))
            if pressures:
                prs.append(AdcPressures(axis, s.p1_counts, s.p2_counts, cnt, tick_lo))
        return pos + prs

    def _plc_di(self) -> PlcInputs:
        """PLC_DI: the DI image, ``SCAN_CNT`` +1 per frame (one a PLC scan): the
        supervisor takes a frame only when it moves on."""
        self._di_cnt = (self._di_cnt + 1) & 0xFF
        return plc_inputs(self.station.read_inputs(), self._di_cnt)

    def publish_samples(self) -> None:
        self.emit_burst(self._adc_frames(positions=True, pressures=True))

    def heartbeat(self) -> None:
        self.emit_one(self._heartbeat_frame())

    def _heartbeat_frame(self) -> Heartbeat:
        fault = sum(1 << i for i in (0, 1) if self._timed_out[i])
        alive, self._alive = self._alive, self._alive + 1
        return Heartbeat(Process.EMULATOR, self.state, alive & 0xFF, fault)

    def _truth_values(self, tick: int) -> tuple[float, ...] | None:
        if not self.want_truth:
            return None
        st = self.station
        (y1, p11, p21, _), (y2, p12, p22, _) = st.rig.sensed(1), st.rig.sensed(2)
        return (tick, st.t_s, y1, y2, p11, p21, p12, p22, st.valve_input_v(1),
                st.valve_input_v(2))

    def _truth_row(self, tick: int) -> None:
        row = self._truth_values(tick)
        if row is not None:
            self.record_truth(row)


def plc_outputs(rec: PlcOutputs) -> eplc.PlcOutputs:
    if rec.estop_cmd:
        return eplc.PlcOutputs()
    return eplc.PlcOutputs(motor_1=rec.motor_contactor_ax1, motor_2=rec.motor_contactor_ax2,
                           unload_closed_1=rec.unload_valve_ax1,
                           unload_closed_2=rec.unload_valve_ax2,
                           amp_enable_1=rec.amp_enable_ax1, amp_enable_2=rec.amp_enable_ax2)


def plc_inputs(i: eplc.PlcInputs, scan: int) -> PlcInputs:
    return PlcInputs(i.pump_running_1, i.pump_running_2, i.pressure_ok_1, i.pressure_ok_2,
                     i.limit_min_1, i.limit_max_1, i.limit_min_2, i.limit_max_2, i.estop,
                     i.amp_enabled_1, i.amp_enabled_2, scan & 0xFF)
