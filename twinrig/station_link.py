"""The supervisor and an ``emulator.station.Station`` in one process, no bus.

For tests and demos: each scan reads the Station's latched PLC inputs and
its ADC (supply pressure, positions), steps the state machine at the
Station's time, writes the DO image and advances the Station by one scan.
Simulated time, so runs are deterministic and faster than real time.

The supervisor's I/O types (``bus.messages``) and the emulated PLC's
(``emulator.plc``) are mapped by the emulator core's own ``plc_outputs`` /
``plc_inputs``, as the emulator process maps PLC_DO / PLC_DI: ESTOP_CMD
forces every output off.

Heartbeats: with no processes in the loop, each of the emulator and the
controller is "alive" by default, its heartbeat arriving every
``heartbeat_period_s`` of station time (so its age runs 0..period); ``kill``
stops one, and its age then grows from its last heartbeat.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from emulator.daq import position_from_counts, pressure_from_counts
from emulator.process.core import plc_inputs, plc_outputs
from emulator.station import Station
from supervisor.inputs import SupervisorInputs
from supervisor.plausibility import SensorWatch
from supervisor.state_machine import Command, SupervisorOutputs, SupervisorStateMachine
from supervisor.telemetry import AxisTelemetry, Telemetry, TimingTelemetry

PROCESSES = ("emulator", "controller")


@dataclass(frozen=True)
class AxisMeasurement:
    """What the ADC reports of one axis, in SI units."""

    pos_m: float
    supply_pa: float
    p1_pa: float
    p2_pa: float


class StationLink:
    """One supervisor scan at a time against an in-process Station."""

    def __init__(self, station: Station, machine: SupervisorStateMachine | None = None,
                 heartbeat_period_s: float = 0.1,
                 before_run: Callable[[Station, SupervisorOutputs], None] | None = None) -> None:
        if not heartbeat_period_s > 0.0:
            raise ValueError(f"heartbeat_period_s must be > 0, got {heartbeat_period_s!r}")
        self.station = station
        self.machine = machine if machine is not None else SupervisorStateMachine()
        self.heartbeat_period_s = heartbeat_period_s
        self.before_run = before_run  # e.g. a test's valve commands, once per scan
        self.controller_fault = False
        self.sync_error_m: float | None = None
        self._alive = {p: True for p in PROCESSES}
        self._last_hb = {p: station.t_s for p in PROCESSES}
        self.last = self.machine.last
        self.inputs = SupervisorInputs()
        self._measured: tuple[AxisMeasurement, AxisMeasurement] | None = None
        # the position sensors' plausibility, from the readings and the valve inputs
        self.watch = {a: SensorWatch(self.machine.params.plausibility) for a in (1, 2)}

    # ---- the processes behind the heartbeats ----
    def kill(self, process: str) -> float:
        """Stop ``process``'s heartbeats; returns the time of its last one."""
        self._heartbeats(self.station.t_s)
        self._alive[process] = False
        return self._last_hb[process]

    def revive(self, process: str) -> None:
        self._alive[process] = True

    def _heartbeats(self, t_s: float) -> None:
        for p in PROCESSES:
            if self._alive[p]:
                period = self.heartbeat_period_s
                self._last_hb[p] = math.floor(t_s / period + 1e-9) * period

    # ---- one scan ----
    def measure(self, axis: int) -> AxisMeasurement:
        s = self.station.read_adc(axis)
        return AxisMeasurement(
            position_from_counts(s.pos_counts), pressure_from_counts(s.ps_counts),
            pressure_from_counts(s.p1_counts), pressure_from_counts(s.p2_counts))

    def read(self) -> SupervisorInputs:
        t = self.station.t_s
        self._heartbeats(t)
        m1, m2 = self._measured = self.measure(1), self.measure(2)
        for a, m in ((1, m1), (2, m2)):
            self.watch[a].command(t, self.station.valve_input_v(a))
            self.watch[a].reading(t, m.pos_m)
        return SupervisorInputs(
            di=plc_inputs(self.station.read_inputs(), self.machine.scan_cnt),
            supply_pa=(m1.supply_pa, m2.supply_pa),
            hb_age_emulator_s=max(0.0, t - self._last_hb["emulator"]),
            hb_age_controller_s=max(0.0, t - self._last_hb["controller"]),
            controller_fault=self.controller_fault,
            sync_error_m=self.sync_error_m,
            position_m=(m1.pos_m, m2.pos_m),
            sensor_finding=(self.watch[1].finding(t), self.watch[2].finding(t)),
        )

    def scan(self, commands: Sequence[Command] = ()) -> SupervisorOutputs:
        """Read, step, write, then advance the Station by one supervisor scan."""
        self.inputs = self.read()
        out = self.machine.step(self.station.t_s, self.inputs, commands)
        self.station.write_outputs(plc_outputs(out.do))
        if self.before_run is not None:
            self.before_run(self.station, out)
        self.station.run(self.machine.params.scan_s)
        self.last = out
        return out

    def telemetry(self, timing: TimingTelemetry | None = None) -> Telemetry:
        """The ADC's view of the last scan (no dead-zone estimates: no controller here)."""
        if self._measured is None:
            return Telemetry(timing=timing or TimingTelemetry())
        m1, m2 = self._measured
        return Telemetry(
            axis1=AxisTelemetry(m1.pos_m, m1.supply_pa, m1.p1_pa, m1.p2_pa),
            axis2=AxisTelemetry(m2.pos_m, m2.supply_pa, m2.p1_pa, m2.p2_pa),
            sync_error_m=m1.pos_m - m2.pos_m if self.sync_error_m is None else self.sync_error_m,
            timing=timing or TimingTelemetry(scan_period_s=self.machine.params.scan_s),
        )

    def run_for(self, duration_s: float) -> SupervisorOutputs:
        """Scan for ``duration_s`` of station time."""
        out = self.last
        for _ in range(max(1, round(duration_s / self.machine.params.scan_s))):
            out = self.scan()
        return out

    def run_until(self, done: Callable[[SupervisorOutputs], bool], timeout_s: float,
                  commands: Sequence[Command] = ()) -> SupervisorOutputs:
        """Scan until ``done(outputs)`` (the first scan gets ``commands``); TimeoutError after
        ``timeout_s`` of station time."""
        t_end = self.station.t_s + timeout_s
        out = self.scan(commands)
        while not done(out):
            if self.station.t_s > t_end:
                raise TimeoutError(f"not done after {timeout_s} s: state {out.state.name}, "
                                   f"phase {out.phase!r}, alarms {out.alarm_names}")
            out = self.scan()
        return out


def station_target(machine: SupervisorStateMachine) -> StationLink:
    """``twinrig supervisor --station``: a fresh, unpressurised Station for the
    supervisor's scan loop (no bus)."""
    return StationLink(Station(pressurised=False), machine)
