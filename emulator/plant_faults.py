"""Timed plant faults: sensor, valve, amplifier, friction, dead-zone, supply, pump, e-stop,
load and coupling faults.

A fault is a frozen dataclass with the axis it hits (1, 2 or "both"), a start
time and an optional end time (None = until the end of the run), in the run's
time (0 = start of the scenario), SI units. A `PlantFaultSchedule` switches
them on and off on a `emulator.station.Station` and puts the healthy values
back when each one ends.

How a caller drives it (the emulator process and the in-process closed loop
alike; the same calls give the same run, in process or across the bus)::

    from emulator.fault_schedule import PlantFaultSchedule
    from emulator.plant_faults import SensorBias

    schedule = PlantFaultSchedule([SensorBias(axis=1, start_s=3.0, end_s=5.0, bias_m=0.002)],
                                  seed=seed)
    # or, from a TOML array of tables (errors name "plant_faults[i]" and the key):
    schedule = PlantFaultSchedule.from_mapping(doc["plant_faults"], seed=seed,
                                               name="plant_faults")

    for k in range(n_periods):            # one 5 ms control period per pass
        t_run = k * PERIOD_S              # the run's time of the station's present instant
        schedule.apply(station, t_run)    # 1. faults at t_run
        ... station.read_adc(axis) ...    # 2. the sample of t_run (the controller's input)
        ... station.write_dac(axis, code)
        station.advance_ticks(5)          # 3. advance to t_run + 5 ms
        trace_row(..., schedule.active(t_run))

Rule: call `apply(station, t)` whenever the station is at run time t and
before it advances from t; once per control period is the normal rate, once
per 1 ms I/O tick also works (valve, supply, load and coupling faults then
switch on the millisecond). Whether the ADC sample of t is read before or
after apply(t) does not matter: sensor faults are installed at the first
apply and act by each ADC scan's own time (station.t_s - t, taken at each
call, is the offset between the two clocks), so the in-process loop (apply,
read, write, advance) and the lockstep emulator (publish the samples, then
in `lockstep_advance` apply, then the ticks) put the same faults on the same
samples. The one exception: scans read before the first apply (the t = 0
sample in the emulator's order) see no fault. In realtime, once per
`realtime_tick` before its ticks. t must advance with the station's clock.

Keys of each kind (TOML / `from_mapping`; all take axis, start_s, end_s):

    sensor_stuck     -
    sensor_bias      bias_m
    sensor_drift     rate_m_s
    sensor_noise     std_m
    sensor_spike     spike_m            (no end_s: one sample)
    sensor_wire_break reads_m           (0: 0 V; 0.2: full scale)
    valve_stuck      -
    valve_slow       factor             (>= 1)
    friction_increase factor            (>= 1: viscous, Coulomb and static friction; wear)
    deadzone_drift   b_r_rate_v_s, b_l_rate_v_s  or  b_r_target_v, b_l_target_v, ramp_s
    supply_drop      fraction  or  p_supply_pa
    supply_over_pressure fraction (> 1)  or  p_supply_pa (above the healthy supply)
    supply_sensor_fail reads_pa          (0: broken wire; 10e6: full scale, shorted)
    pump_trip        -
    valve_hard_over  volts              (default +10; 0 < |volts| <= 10)
    amp_fault        -
    estop_pressed    -                  (axis "both", the default; end_s = released)
    load_step        force_n
    coupling_change  stiffness_n_m, damping_n_s_m   (axis "both", the default)

    [[plant_faults]]
    kind = "sensor_bias"
    axis = 1
    start_s = 3.0
    end_s = 5.0
    bias_m = 0.002

Timing: a fault is active for start_s <= t < end_s (times compare with 1 ns of
slack, so k * 0.005 rounding never moves an event by a period): a fault with
start_s = 3.0 switches on at the first apply with t >= 3.0 and off at the
first with t >= end_s. One schedule drives one station (one run). With no
fault active, apply changes nothing: a run with an empty schedule, or before
the first fault, is bit-identical to a run without one.

What each fault does physically:

* Sensor faults act on the displacement sensor's output before its volts and
  the 12-bit ADC (so the controller reads a faulty, quantised count); the
  physical state (`Station.truth`), the limit switches and the pressure
  channels stay healthy. They apply to the ADC scans taken (scan time) at or
  after start_s and before end_s. Several on one sensor combine: a stuck
  sensor replaces the position, then biases, drifts, noises and spikes add.
  - `SensorStuck`: output frozen at its value at start (the first scan at or
    after start_s), while the rod may move on.
  - `SensorBias`: + bias_m.
  - `SensorDrift`: + rate_m_s * (t - start_s).
  - `SensorNoise`: + std_m * N(0, 1), seeded (schedule seed, fault, axis), a
    stream of its own so the DAQ's noise is unchanged.
  - `SensorSpike`: + spike_m on one sample (the first scan at or after
    start_s that is read out; `active()` lists it for one control period,
    `SPIKE_LISTED_S`) or, with end_s, on every scan before end_s.
* `ValveStuck`: the spool stays where it is and ignores its input (a jammed
  spool: an open one keeps the rod moving, a centred one keeps it stopped).
* `ValveSlow`: spool time constant of Eq. (18) times `factor` (>= 1; silt).
* `DeadzoneDrift`: wear of the spool lands: the break-points b_r, b_l of
  Eq. (20) move by b_r_rate_v_s, b_l_rate_v_s from start, or ramp linearly to
  b_r_target_v / b_l_target_v over ramp_s and stay there; the slopes keep.
  b_r stays in [0, 9.99] V, b_l in [-9.99, 0] V.
* `SupplyDrop`: the relief valve setting drops so the supply's pressure at
  no flow (crack + override) is `fraction` of the healthy one or `p_supply_pa`;
  pressures above it are cut at once, the accumulator then works lower.
* `SupplyOverPressure`: the relief valve sticks or is set high: the supply's
  pressure at no flow is `fraction` (> 1) of the healthy one or `p_supply_pa`;
  the pump's flow fills the accumulator up to it (5.5 -> 6.0 MPa in ~0.11 s
  with the valve shut). The supervisor's SUPPLY_HIGH is what catches it.
* `SupplySensorFail`: the supply pressure transducer fails: the ADC's supply
  channel (PS_COUNTS of ADC_AXn, what the supervisor's analog supply checks
  read) reads `reads_pa` (plus the ADC input's own noise), by scan time like
  the sensor faults; the true supply and the PLC's pressure switch (a device
  of its own) stay healthy. 0 (a broken wire) fails safe: SUPPLY_LOW; full
  scale (a short) reads high: SUPPLY_HIGH.
* `ValveHardOver`: the amplifier's output stage fails to full scale: the
  valve input is `volts` whatever the command. It persists through the
  amplifier's disable and its command watchdog (both act before the failed
  stage: the worst case), so only the supply dump of the supervisor's FAULT
  or ESTOP (unloading valve open, pump off) stops the rod, once the
  accumulator has emptied through the open valve.
* `AmpFault`: the valve amplifier trips internally: its output goes to 0 V
  (the spool centres on its springs; the rod stops) and its "amplifier
  enabled" contact opens, so the PLC's DI drops at its next scan
  (AMP_FEEDBACK). At end_s it follows its enable again.
* `EstopPressed`: the e-stop button pressed at start_s, released at end_s:
  the PLC's hard-wired relay (`Station.press_estop`) opens both motor
  contactors and unloading valves and disables both amplifiers at once,
  whatever the PLC program's outputs; the e-stop DI is set at the next PLC
  scan. Released, the PLC's outputs are the program's again (the
  supervisor's, all off in ESTOP).
* `PumpTrip`: the pump motor's overload trips: the motor runs down whatever
  its contactor, so the PLC's pump-running input falls within a scan or two;
  the check valve holds the line, the supply pressure decays as the valves
  draw from the accumulator (and at once when the unloading valve opens),
  until the PLC's pressure switch falls too. At end_s the trip is reset: the
  motor follows its contactor again.
* `LoadStep`: + force_n on the rod (positive opposes extension), added to the
  station's load force.
* `CouplingChange`: stiffness and damping of the mechanical coupling between
  the rods (on y1 - y2, `CouplingParams`), axis "both".

Overlapping faults combine where that is clear (sensor offsets and load
forces add, stuck/trip/e-stop are on while any is on, a hard-over wins over
an amplifier trip); two `ValveSlow`, `DeadzoneDrift`, `ValveHardOver` or
relief settings (`SupplyDrop`, `SupplyOverPressure`) on the same axis, or two
`CouplingChange`, may not overlap.

Plants: sensor faults (the supply transducer's too), `PumpTrip`,
`DeadzoneDrift`, `ValveHardOver`, `AmpFault` and `EstopPressed` work on both
the physics and the arx plant; the others need the physics plant (the Table 1
models have no spool, supply pressure, load or coupling): applying them to
an arx station raises `PlantFaultError`.

How the hooks stay cheap: sensor faults install a transform on the DAQ's
position channel (`AxisDaq.pos_fault`, one Python call per converted sample,
only on an axis the schedule has sensor faults for; outside their windows it
returns the position unchanged, so the counts are bit-identical); valve, supply and
coupling faults swap the rig's parameters (`Rig.set_params`, the numba kernel
is untouched); the stuck spool holds the spool command at the spool position
(`Rig.freeze_spool`); the pump trip masks the motor contactor
(`Station.set_pump_trip`); the load step writes the rig's load force input;
the supply transducer's fault is a transform on the DAQ's supply channel
(`AxisDaq.ps_fault`, like `pos_fault`); the amplifier faults set two fields
of the `Amplifier` (`hard_over_v`, `tripped`, read where it computes its
output anyway) and the PLC's DI mask (`Plc.amp_tripped`); the e-stop is the
station's own relay (`Station.press_estop`). All are switched only when the
active set changes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, fields, replace
from typing import Any, ClassVar

from emulator.params import CouplingParams, RigParams
from paper.names import PLANTS

EPS_S = 1e-9  # slack when comparing run times (k * 0.005 is not exact in binary)
SPIKE_LISTED_S = 0.005  # a one-sample spike is listed by active() for one control period
_BR_MAX_V = 9.99
_BL_MIN_V = -9.99
MAX_COUPLING_STIFFNESS_N_M = 1.0e8  # the coupling mode stays far inside RK4's stable step
MAX_COUPLING_DAMPING_N_S_M = 1.0e5
MAX_OVER_FRACTION = 4.0  # supply_over_pressure: at most 4 x the healthy supply (22 MPa)
MAX_OVER_PRESSURE_PA = 4.0e7  # 40 MPa: what the rig's hoses and cylinders are not rated for
PRESSURE_FULL_SCALE_PA = 10.0e6  # the supply transducer's range (0..10 V over 0..10 MPa)


class PlantFaultError(ValueError):
    """A plant fault, a schedule or a fault entry that cannot be built or applied."""


def _bad(obj: PlantFault, key: str, detail: str) -> PlantFaultError:
    return PlantFaultError(f"{obj.kind}: {key} {detail}")


def _finite(
    obj: PlantFault,
    key: str,
    *,
    lo: float | None = None,
    lo_open: bool = False,
    hi: float | None = None,
    nonzero: bool = False,
    optional: bool = False,
) -> None:
    """Check a numeric field (ints become floats); raise PlantFaultError naming it."""
    v = getattr(obj, key)
    if v is None and optional:
        return
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _bad(obj, key, f"must be a finite number, got {v!r}")
    v = float(v)
    object.__setattr__(obj, key, v)
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise _bad(obj, key, f"must be {'>' if lo_open else '>='} {lo:g}, got {v!r}")
    if hi is not None and v > hi:
        raise _bad(obj, key, f"must be <= {hi:g}, got {v!r}")
    if nonzero and v == 0.0:
        raise _bad(obj, key, "must not be 0")


@dataclass(frozen=True, kw_only=True)
class PlantFault:
    """Base of the timed plant faults: axis (1, 2 or "both"), start_s, end_s (None = to the end)."""

    kind: ClassVar[str] = "plant_fault"
    plants: ClassVar[tuple[str, ...]] = ("physics",)

    axis: int | str
    start_s: float
    end_s: float | None = None

    def __post_init__(self) -> None:
        a = self.axis
        if not ((isinstance(a, int) and not isinstance(a, bool) and a in (1, 2)) or a == "both"):
            raise _bad(self, "axis", f'must be 1, 2 or "both", got {a!r}')
        _finite(self, "start_s", lo=0.0)
        _finite(self, "end_s", optional=True)
        if self.end_s is not None and not self.end_s > self.start_s:
            raise _bad(
                self, "end_s", f"must be after start_s ({self.start_s!r}), got {self.end_s!r}"
            )
        self._check()

    def _check(self) -> None:
        """Validate the kind's own fields."""

    @property
    def axes(self) -> tuple[int, ...]:
        return (1, 2) if self.axis == "both" else (int(self.axis),)

    def active_at(self, t_s: float) -> bool:
        """start_s <= t_s < end_s (with 1 ns of slack on both edges)."""
        return t_s >= self.start_s - EPS_S and (self.end_s is None or t_s < self.end_s - EPS_S)

    def as_mapping(self) -> dict[str, Any]:
        """The fault as a table `PlantFaultSchedule.from_mapping` reads back (for reports)."""
        out: dict[str, Any] = {"kind": self.kind}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None:
                out[f.name] = v
        return out


# ---------------------------------------------------------------- sensor faults


@dataclass(frozen=True, kw_only=True)
class SensorStuck(PlantFault):
    """Displacement sensor output frozen at its value at start_s."""

    kind: ClassVar[str] = "sensor_stuck"
    plants: ClassVar[tuple[str, ...]] = PLANTS


@dataclass(frozen=True, kw_only=True)
class SensorBias(PlantFault):
    """Constant offset of the sensed position [m]."""

    kind: ClassVar[str] = "sensor_bias"
    plants: ClassVar[tuple[str, ...]] = PLANTS
    bias_m: float

    def _check(self) -> None:
        _finite(self, "bias_m")


@dataclass(frozen=True, kw_only=True)
class SensorDrift(PlantFault):
    """Offset growing at rate_m_s [m/s] from start_s."""

    kind: ClassVar[str] = "sensor_drift"
    plants: ClassVar[tuple[str, ...]] = PLANTS
    rate_m_s: float

    def _check(self) -> None:
        _finite(self, "rate_m_s")


@dataclass(frozen=True, kw_only=True)
class SensorNoise(PlantFault):
    """Extra Gaussian noise of standard deviation std_m [m] on the sensed position, seeded."""

    kind: ClassVar[str] = "sensor_noise"
    plants: ClassVar[tuple[str, ...]] = PLANTS
    std_m: float

    def _check(self) -> None:
        _finite(self, "std_m", lo=0.0, lo_open=True)


@dataclass(frozen=True, kw_only=True)
class SensorSpike(PlantFault):
    """+spike_m on one sample at start_s (end_s None) or on every scan until end_s."""

    kind: ClassVar[str] = "sensor_spike"
    plants: ClassVar[tuple[str, ...]] = PLANTS
    spike_m: float

    def _check(self) -> None:
        _finite(self, "spike_m", nonzero=True)

    def active_at(self, t_s: float) -> bool:
        if self.end_s is None:  # one sample: listed for one control period
            return self.start_s - EPS_S <= t_s < self.start_s + SPIKE_LISTED_S - EPS_S
        return super().active_at(t_s)


@dataclass(frozen=True, kw_only=True)
class SensorWireBreak(PlantFault):
    """Broken sensor wire: the reading goes to reads_m at once (0: the 0 V of a broken
    signal wire; the stroke, 0.2 m: full scale, a broken ground or supply)."""

    kind: ClassVar[str] = "sensor_wire_break"
    plants: ClassVar[tuple[str, ...]] = PLANTS
    reads_m: float = 0.0

    def _check(self) -> None:
        _finite(self, "reads_m", lo=0.0, hi=0.2)


SENSOR_KINDS = (SensorStuck, SensorBias, SensorDrift, SensorNoise, SensorSpike, SensorWireBreak)


# ---------------------------------------------------------------- valve faults


@dataclass(frozen=True, kw_only=True)
class ValveStuck(PlantFault):
    """Spool jammed where it is: the valve ignores its input."""

    kind: ClassVar[str] = "valve_stuck"


@dataclass(frozen=True, kw_only=True)
class ValveSlow(PlantFault):
    """Spool time constant of Eq. (18) multiplied by factor (>= 1)."""

    kind: ClassVar[str] = "valve_slow"
    factor: float

    def _check(self) -> None:
        _finite(self, "factor", lo=1.0, hi=1000.0)

    def modify(self, p: RigParams, healthy: RigParams, t_s: float) -> RigParams:
        for i in self.axes:
            tau = healthy.axis(i).spool_tau_s * self.factor
            p = p.with_axis(i, replace(p.axis(i), spool_tau_s=tau))
        return p


@dataclass(frozen=True, kw_only=True)
class FrictionIncrease(PlantFault):
    """Seal and guide wear: the viscous, Coulomb and static friction of Eq. (12)
    multiplied by factor (>= 1); the LuGre bristles stay as they are. The arx
    plant has no friction (Table 1 is linear): there it changes nothing."""

    kind: ClassVar[str] = "friction_increase"
    factor: float

    def _check(self) -> None:
        _finite(self, "factor", lo=1.0, hi=100.0)

    def modify(self, p: RigParams, healthy: RigParams, t_s: float) -> RigParams:
        for i in self.axes:
            h = healthy.axis(i)
            p = p.with_axis(i, replace(p.axis(i), viscous_n_s_m=h.viscous_n_s_m * self.factor,
                                       coulomb_n=h.coulomb_n * self.factor,
                                       stribeck_n=h.stribeck_n * self.factor))
        return p


@dataclass(frozen=True, kw_only=True)
class DeadzoneDrift(PlantFault):
    """Dead-zone wear: break-points move at given V/s, or ramp to given values over ramp_s."""

    kind: ClassVar[str] = "deadzone_drift"
    plants: ClassVar[tuple[str, ...]] = PLANTS
    b_r_rate_v_s: float = 0.0
    b_l_rate_v_s: float = 0.0
    b_r_target_v: float | None = None
    b_l_target_v: float | None = None
    ramp_s: float | None = None

    def _check(self) -> None:
        _finite(self, "b_r_rate_v_s")
        _finite(self, "b_l_rate_v_s")
        _finite(self, "b_r_target_v", lo=0.0, hi=_BR_MAX_V, optional=True)
        _finite(self, "b_l_target_v", lo=_BL_MIN_V, hi=0.0, optional=True)
        _finite(self, "ramp_s", lo=0.0, lo_open=True, optional=True)
        targets = self.b_r_target_v is not None or self.b_l_target_v is not None
        rates = self.b_r_rate_v_s != 0.0 or self.b_l_rate_v_s != 0.0
        if targets and rates:
            raise _bad(self, "b_r_rate_v_s", "and b_l_rate_v_s cannot be given with targets")
        if targets and self.ramp_s is None:
            raise _bad(self, "ramp_s", "is needed with b_r_target_v / b_l_target_v")
        if not targets and self.ramp_s is not None:
            raise _bad(self, "ramp_s", "needs b_r_target_v and/or b_l_target_v")
        if not targets and not rates:
            raise _bad(self, "b_r_rate_v_s", "or b_l_rate_v_s (or a target) must be given")

    def break_points(self, b_r0: float, b_l0: float, t_s: float) -> tuple[float, float]:
        """(b_r, b_l) at run time t_s, from the healthy (b_r0, b_l0)."""
        dt = max(0.0, t_s - self.start_s)
        if self.ramp_s is not None:
            s = min(1.0, dt / self.ramp_s)
            b_r = b_r0 if self.b_r_target_v is None else b_r0 + (self.b_r_target_v - b_r0) * s
            b_l = b_l0 if self.b_l_target_v is None else b_l0 + (self.b_l_target_v - b_l0) * s
        else:
            b_r = b_r0 + self.b_r_rate_v_s * dt
            b_l = b_l0 + self.b_l_rate_v_s * dt
        return min(max(b_r, 0.0), _BR_MAX_V), min(max(b_l, _BL_MIN_V), 0.0)

    def modify(self, p: RigParams, healthy: RigParams, t_s: float) -> RigParams:
        for i in self.axes:
            dz0 = healthy.axis(i).deadzone
            b_r, b_l = self.break_points(dz0.b_r_v, dz0.b_l_v, t_s)
            ax = p.axis(i)
            p = p.with_axis(i, replace(ax, deadzone=replace(ax.deadzone, b_r_v=b_r, b_l_v=b_l)))
        return p


# ---------------------------------------------------------------- supply faults


@dataclass(frozen=True, kw_only=True)
class SupplyDrop(PlantFault):
    """Relief setting lowered: supply pressure at no flow = fraction x healthy, or p_supply_pa."""

    kind: ClassVar[str] = "supply_drop"
    fraction: float | None = None
    p_supply_pa: float | None = None

    def _check(self) -> None:
        _finite(self, "fraction", lo=0.0, lo_open=True, hi=1.0, optional=True)
        _finite(self, "p_supply_pa", lo=0.0, lo_open=True, optional=True)
        if (self.fraction is None) == (self.p_supply_pa is None):
            raise _bad(self, "fraction", "or p_supply_pa: give exactly one")

    def relief_crack_pa(self, healthy: RigParams, axis: int) -> float:
        sup = getattr(healthy, f"supply{axis}")
        target = sup.p_max_pa * self.fraction if self.fraction is not None else self.p_supply_pa
        assert target is not None
        return float(target - sup.relief_override_pa)

    def modify(self, p: RigParams, healthy: RigParams, t_s: float) -> RigParams:
        for i in self.axes:
            name = f"supply{i}"
            crack = self.relief_crack_pa(healthy, i)
            p = replace(p, **{name: replace(getattr(p, name), relief_crack_pa=crack)})
        return p


@dataclass(frozen=True, kw_only=True)
class PumpTrip(PlantFault):
    """Pump motor overload trip: the motor stops whatever its contactor."""

    kind: ClassVar[str] = "pump_trip"
    plants: ClassVar[tuple[str, ...]] = PLANTS


@dataclass(frozen=True, kw_only=True)
class SupplyOverPressure(PlantFault):
    """Relief valve stuck or set high: supply pressure at no flow = fraction x healthy
    (fraction > 1), or p_supply_pa (above the healthy one)."""

    kind: ClassVar[str] = "supply_over_pressure"
    fraction: float | None = None
    p_supply_pa: float | None = None

    def _check(self) -> None:
        _finite(self, "fraction", lo=1.0, lo_open=True, hi=MAX_OVER_FRACTION, optional=True)
        _finite(self, "p_supply_pa", lo=0.0, lo_open=True, hi=MAX_OVER_PRESSURE_PA,
                optional=True)
        if (self.fraction is None) == (self.p_supply_pa is None):
            raise _bad(self, "fraction", "or p_supply_pa: give exactly one")

    def target_pa(self, healthy: RigParams, axis: int) -> float:
        sup = getattr(healthy, f"supply{axis}")
        target = sup.p_max_pa * self.fraction if self.fraction is not None else self.p_supply_pa
        assert target is not None
        return float(target)

    def modify(self, p: RigParams, healthy: RigParams, t_s: float) -> RigParams:
        for i in self.axes:
            name = f"supply{i}"
            sup = getattr(healthy, name)
            crack = self.target_pa(healthy, i) - sup.relief_override_pa
            p = replace(p, **{name: replace(getattr(p, name), relief_crack_pa=crack)})
        return p


@dataclass(frozen=True, kw_only=True)
class SupplySensorFail(PlantFault):
    """Supply pressure transducer failed: the ADC's supply channel reads reads_pa
    (0: a broken wire; 10 MPa: full scale, a short) whatever the supply does."""

    kind: ClassVar[str] = "supply_sensor_fail"
    plants: ClassVar[tuple[str, ...]] = PLANTS
    reads_pa: float = 0.0

    def _check(self) -> None:
        _finite(self, "reads_pa", lo=0.0, hi=PRESSURE_FULL_SCALE_PA)


# ---------------------------------------------------------------- amplifier and PLC faults


@dataclass(frozen=True, kw_only=True)
class ValveHardOver(PlantFault):
    """Amplifier output stage failed to full scale: the valve input is `volts` whatever
    the command, the amplifier's enable and its watchdog."""

    kind: ClassVar[str] = "valve_hard_over"
    plants: ClassVar[tuple[str, ...]] = PLANTS
    volts: float = 10.0

    def _check(self) -> None:
        _finite(self, "volts", lo=-10.0, hi=10.0, nonzero=True)


@dataclass(frozen=True, kw_only=True)
class AmpFault(PlantFault):
    """Valve amplifier tripped internally: output 0 V (spool on its springs) and its
    "amplifier enabled" contact (the PLC's DI) open, whatever its enable input."""

    kind: ClassVar[str] = "amp_fault"
    plants: ClassVar[tuple[str, ...]] = PLANTS


@dataclass(frozen=True, kw_only=True)
class EstopPressed(PlantFault):
    """The e-stop button pressed at start_s, released at end_s (None: held to the end)."""

    kind: ClassVar[str] = "estop_pressed"
    plants: ClassVar[tuple[str, ...]] = PLANTS
    axis: int | str = "both"

    def _check(self) -> None:
        if self.axis != "both":
            raise _bad(self, "axis", f'must be "both" (one e-stop for the rig), got {self.axis!r}')


# ---------------------------------------------------------------- mechanical faults


@dataclass(frozen=True, kw_only=True)
class LoadStep(PlantFault):
    """External force force_n [N] on the rod, positive opposing extension."""

    kind: ClassVar[str] = "load_step"
    force_n: float

    def _check(self) -> None:
        _finite(self, "force_n")


@dataclass(frozen=True, kw_only=True)
class CouplingChange(PlantFault):
    """Stiffness [N/m] and damping [N s/m] of the mechanical coupling on y1 - y2."""

    kind: ClassVar[str] = "coupling_change"
    axis: int | str = "both"
    stiffness_n_m: float
    damping_n_s_m: float = 0.0

    def _check(self) -> None:
        if self.axis != "both":
            raise _bad(
                self, "axis", f'must be "both" (the coupling joins the rods), got {self.axis!r}'
            )
        _finite(self, "stiffness_n_m", lo=0.0, hi=MAX_COUPLING_STIFFNESS_N_M)
        _finite(self, "damping_n_s_m", lo=0.0, hi=MAX_COUPLING_DAMPING_N_S_M)

    def modify(self, p: RigParams, healthy: RigParams, t_s: float) -> RigParams:
        return replace(p, coupling=CouplingParams(self.stiffness_n_m, self.damping_n_s_m))


KINDS: dict[str, type[PlantFault]] = {
    cls.kind: cls
    for cls in (
        SensorStuck,
        SensorBias,
        SensorDrift,
        SensorNoise,
        SensorSpike,
        SensorWireBreak,
        ValveStuck,
        ValveSlow,
        FrictionIncrease,
        DeadzoneDrift,
        SupplyDrop,
        SupplyOverPressure,
        SupplySensorFail,
        PumpTrip,
        ValveHardOver,
        AmpFault,
        EstopPressed,
        LoadStep,
        CouplingChange,
    )
}
PARAM_KINDS = (  # via Rig.set_params
    ValveSlow, FrictionIncrease, DeadzoneDrift, SupplyDrop, SupplyOverPressure, CouplingChange)
ParamFault = (ValveSlow | FrictionIncrease | DeadzoneDrift | SupplyDrop | SupplyOverPressure
              | CouplingChange)
#: state-setting: two at once on one axis would be ambiguous
NO_OVERLAP = (*PARAM_KINDS, ValveHardOver)
#: kinds that set the same thing (the relief valve): they may not overlap either
SAME_SETTING = ((SupplyDrop, SupplyOverPressure),)


def parse_fault(entry: Mapping[str, Any], where: str = "fault") -> PlantFault:
    """One TOML-like table -> a PlantFault; PlantFaultError names `where` and the key."""
    if not isinstance(entry, Mapping):
        raise PlantFaultError(f"{where}: must be a table, got {type(entry).__name__}")
    known = ", ".join(sorted(KINDS))
    if "kind" not in entry:
        raise PlantFaultError(f"{where}: missing key 'kind' (one of {known})")
    kind = entry["kind"]
    cls = KINDS.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise PlantFaultError(f"{where}: unknown kind {kind!r} (one of {known})")
    names = {f.name: f for f in fields(cls)}
    for key in entry:
        if key != "kind" and key not in names:
            allowed = ", ".join(sorted(names))
            raise PlantFaultError(f"{where} {kind}: unknown key {key!r} (allowed: {allowed})")
    for n, f in names.items():
        if n not in entry and f.default is MISSING and f.default_factory is MISSING:
            raise PlantFaultError(f"{where} {kind}: missing key {n!r}")
    try:
        return cls(**{k: v for k, v in entry.items() if k != "kind"})
    except PlantFaultError as e:
        raise PlantFaultError(f"{where} {e}") from e
