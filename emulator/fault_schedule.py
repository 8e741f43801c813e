"""A run's timed plant faults (:mod:`emulator.plant_faults`) applied to a
station: each fault on at its start, off at its end, sensor faults on the
sensor path by scan time, parameter faults by swapping the rig's
parameters."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, TypeVar

import numpy as np

from emulator.params import RigParams
from emulator.plant_faults import (
    EPS_S,
    NO_OVERLAP,
    PARAM_KINDS,
    SAME_SETTING,
    SENSOR_KINDS,
    AmpFault,
    DeadzoneDrift,
    EstopPressed,
    LoadStep,
    ParamFault,
    PlantFault,
    PlantFaultError,
    PumpTrip,
    SensorBias,
    SensorDrift,
    SensorNoise,
    SensorSpike,
    SensorStuck,
    SensorWireBreak,
    SupplyDrop,
    SupplyOverPressure,
    SupplySensorFail,
    ValveHardOver,
    ValveStuck,
    parse_fault,
)
from emulator.rig import Rig
from emulator.station import Station

_F = TypeVar("_F", bound=PlantFault)

# ---------------------------------------------------------------- sensor path


class _SensorPath:
    """The faulty displacement sensor of one axis: (scan time, true position) -> output."""

    def __init__(self, schedule: PlantFaultSchedule, axis: int, idx: tuple[int, ...]) -> None:
        self._sched = schedule
        self._axis = axis
        self._faults = [(i, schedule.faults[i]) for i in idx]
        self.offset_s = schedule._offset_s

    def __call__(self, t_s: float, pos_m: float) -> float:
        t = t_s - self.offset_s  # the scan's run time
        sched = self._sched
        y = pos_m
        for _, f in self._faults:
            if isinstance(f, SensorWireBreak) and f.active_at(t):
                return f.reads_m  # nothing of the rod reaches the ADC
        for i, f in self._faults:
            if isinstance(f, SensorStuck) and f.active_at(t):
                # frozen at the first scan in its window (the sensor's value at start)
                y = sched._stuck_pos.setdefault((i, self._axis), pos_m)
                break
        for i, f in self._faults:
            if isinstance(f, SensorSpike) and f.end_s is None:
                key = (i, self._axis)
                if t >= f.start_s - EPS_S and key not in sched._spike_done:
                    sched._spike_done.add(key)
                    y += f.spike_m
                continue
            if not f.active_at(t):
                continue
            if isinstance(f, SensorBias):
                y += f.bias_m
            elif isinstance(f, SensorDrift):
                y += f.rate_m_s * (t - f.start_s)
            elif isinstance(f, SensorNoise):
                y += f.std_m * float(sched._rngs[(i, self._axis)].standard_normal())
            elif isinstance(f, SensorSpike):
                y += f.spike_m
        return y


class _SupplySensorPath:
    """The failed supply transducer of one axis: (scan time, true supply) -> output."""

    def __init__(self, schedule: PlantFaultSchedule, faults: list[SupplySensorFail]) -> None:
        self._faults = faults
        self.offset_s = schedule._offset_s

    def __call__(self, t_s: float, ps_pa: float) -> float:
        t = t_s - self.offset_s  # the scan's run time
        for f in self._faults:
            if f.active_at(t):
                return f.reads_pa
        return ps_pa


# ---------------------------------------------------------------- schedule


class PlantFaultSchedule:
    """Timed plant faults switched on and off on one Station; see the module docstring."""

    def __init__(
        self, faults: Iterable[PlantFault] = (), seed: int = 0, *, name: str = "faults"
    ) -> None:
        """`name` is what error messages call the list (faults[0], ...)."""
        self.faults: tuple[PlantFault, ...] = tuple(faults)
        self.name = name
        for i, f in enumerate(self.faults):
            if not isinstance(f, PlantFault):
                raise PlantFaultError(f"{name}[{i}]: not a plant fault: {f!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise PlantFaultError(f"seed must be an int >= 0, got {seed!r}")
        self.seed = seed
        self._check_overlaps()
        self._station: Station | None = None
        self._active: frozenset[int] = frozenset()
        self._offset_s = 0.0
        self._paths: list[_SensorPath | _SupplySensorPath] = []
        self._stuck_pos: dict[tuple[int, int], float] = {}
        self._spike_done: set[tuple[int, int]] = set()
        self._rngs: dict[tuple[int, int], np.random.Generator] = {
            (i, a): np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(i, a)))
            for i, f in enumerate(self.faults)
            if isinstance(f, SensorNoise)
            for a in f.axes
        }
        self._healthy_params: RigParams | None = None
        self._healthy_load: dict[int, float] = {}
        self._frozen = {1: False, 2: False}
        self._tripped = {1: False, 2: False}
        self._amp_tripped = {1: False, 2: False}
        self._hard_over: dict[int, float | None] = {1: None, 2: None}
        self._estop = False

    @classmethod
    def from_mapping(
        cls, entries: Sequence[Mapping[str, Any]], seed: int = 0, name: str = "faults"
    ) -> PlantFaultSchedule:
        """Build from TOML-like tables, e.g. {kind = "sensor_bias", axis = 1, start_s = 3.0,
        end_s = 5.0, bias_m = 0.002}. Errors are one line naming `name[index]` and the key."""
        if isinstance(entries, (str, bytes, Mapping)) or not isinstance(entries, Sequence):
            raise PlantFaultError(f"{name}: must be a list of tables, got {type(entries).__name__}")
        faults = [parse_fault(e, f"{name}[{i}]") for i, e in enumerate(entries)]
        return cls(faults, seed=seed, name=name)

    # ---- queries ----
    def active(self, t_s: float) -> tuple[PlantFault, ...]:
        """The faults active at run time t_s, in schedule order (for traces and reports)."""
        return tuple(f for f in self.faults if f.active_at(t_s))

    # ---- driving ----
    def apply(self, station: Station, t_run_s: float) -> None:
        """Put the station in the fault state of run time t_run_s (see the module docstring)."""
        if not self.faults:
            return
        if self._station is None:
            self._bind(station)
        elif station is not self._station:
            raise PlantFaultError("a PlantFaultSchedule drives one station: build one per run")
        self._offset_s = station.t_s - t_run_s
        now = frozenset(i for i, f in enumerate(self.faults) if f.active_at(t_run_s))
        changed = now != self._active
        self._active = now
        for p in self._paths:
            p.offset_s = self._offset_s
        if not changed and not any(isinstance(self.faults[i], DeadzoneDrift) for i in now):
            return
        if changed:
            self._valves_and_pumps(station, now)
            self._loads(station, now)
        self._params(station, now, t_run_s)

    def _bind(self, station: Station) -> None:
        for i, f in enumerate(self.faults):
            if station.plant not in f.plants:
                raise PlantFaultError(
                    f"{self.name}[{i}] {f.kind}: not modelled by the {station.plant!r} plant "
                    f"(needs {' or '.join(f.plants)})"
                )
            if isinstance(f, SupplyOverPressure):
                for a in f.axes:
                    healthy = getattr(station.rig.params, f"supply{a}").p_max_pa
                    if f.target_pa(station.rig.params, a) <= healthy:
                        raise PlantFaultError(
                            f"{self.name}[{i}] supply_over_pressure: p_supply_pa must be above "
                            f"the healthy supply ({healthy:g} Pa) on axis {a}"
                        )
            if isinstance(f, SupplyDrop):
                for a in f.axes:
                    if f.relief_crack_pa(station.rig.params, a) <= 0.0:
                        over = getattr(station.rig.params, f"supply{a}").relief_override_pa
                        raise PlantFaultError(
                            f"{self.name}[{i}] supply_drop: the supply pressure must stay "
                            f"above the relief valve's override ({over:g} Pa) on axis {a}"
                        )
        self._station = station
        # Sensor faults stay installed for the whole run and act by each ADC scan's own
        # time: the same scans are hit whether the caller reads the sample of t before
        # or after apply(t). Outside their windows the position passes through unchanged.
        for a in (1, 2):
            idx = tuple(
                i for i, f in enumerate(self.faults) if isinstance(f, SENSOR_KINDS) and a in f.axes
            )
            if idx:
                path = _SensorPath(self, a, idx)
                self._paths.append(path)
                station.set_position_fault(a, path)
            ps_faults = [f for f in self.faults if isinstance(f, SupplySensorFail) and a in f.axes]
            if ps_faults:
                ps_path = _SupplySensorPath(self, ps_faults)
                self._paths.append(ps_path)
                station.set_supply_sensor_fault(a, ps_path)

    def _valves_and_pumps(self, station: Station, now: frozenset[int]) -> None:
        for a in (1, 2):
            frozen = any(a in f.axes for f in self._of(now, ValveStuck))
            if frozen != self._frozen[a]:
                self._frozen[a] = frozen
                assert isinstance(station.rig, Rig)  # checked by _bind (physics plant only)
                station.rig.freeze_spool(a, frozen)
            tripped = any(a in f.axes for f in self._of(now, PumpTrip))
            if tripped != self._tripped[a]:
                self._tripped[a] = tripped
                station.set_pump_trip(a, tripped)
            amp = any(a in f.axes for f in self._of(now, AmpFault))
            if amp != self._amp_tripped[a]:
                self._amp_tripped[a] = amp
                station.set_amp_trip(a, amp)
            hard = [f.volts for f in self._of(now, ValveHardOver) if a in f.axes]
            volts = hard[0] if hard else None  # no overlap on an axis (_check_overlaps)
            if volts != self._hard_over[a]:
                self._hard_over[a] = volts
                station.set_amp_hard_over(a, volts)
        estop = bool(self._of(now, EstopPressed))
        if estop != self._estop:
            self._estop = estop
            station.press_estop(estop)

    def _loads(self, station: Station, now: frozenset[int]) -> None:
        rig = station.rig
        if not isinstance(rig, Rig):  # no load faults on the arx plant (checked by _bind)
            return
        for a in (1, 2):
            steps = [f for f in self._of(now, LoadStep) if a in f.axes]
            if steps:
                if a not in self._healthy_load:
                    self._healthy_load[a] = rig.load_force_n(a)
                force = self._healthy_load[a] + math.fsum(f.force_n for f in steps)
                rig.set_load_force(a, force)
            elif a in self._healthy_load:
                rig.set_load_force(a, self._healthy_load.pop(a))

    def _of(self, now: frozenset[int], cls: type[_F]) -> list[_F]:
        """The active faults of one kind, in schedule order."""
        return [f for i in sorted(now) if isinstance(f := self.faults[i], cls)]

    def _params(self, station: Station, now: frozenset[int], t_s: float) -> None:
        active: list[ParamFault] = [
            f for i in sorted(now) if isinstance(f := self.faults[i], PARAM_KINDS)
        ]
        if not active:
            if self._healthy_params is not None:
                station.rig.set_params(self._healthy_params)
                self._healthy_params = None
            return
        if self._healthy_params is None:
            self._healthy_params = station.rig.params
        healthy = self._healthy_params
        p = healthy
        for f in active:
            p = f.modify(p, healthy, t_s)
        if p != station.rig.params:
            station.rig.set_params(p)

    def _check_overlaps(self) -> None:
        for i, f in enumerate(self.faults):
            for j in range(i + 1, len(self.faults)):
                g = self.faults[j]
                same = type(f) is type(g) and isinstance(f, NO_OVERLAP)
                if not same and not any(isinstance(f, grp) and isinstance(g, grp)
                                        for grp in SAME_SETTING):
                    continue
                if not set(f.axes) & set(g.axes):
                    continue
                f_end = math.inf if f.end_s is None else f.end_s
                g_end = math.inf if g.end_s is None else g.end_s
                if f.start_s < g_end and g.start_s < f_end:
                    raise PlantFaultError(
                        f"{self.name}[{i}] and {self.name}[{j}] "
                        f"({f.kind}{'' if f.kind == g.kind else ', ' + g.kind}) overlap in time "
                        "on the same axis"
                    )


