"""A co-simulation FMU as the rig model (``plant = "fmu:PATH.fmu"``): the
station's :class:`~emulator.model.RigModel` over an FMI 2 or FMI 3 slave run
through fmpy (``FMU2Slave`` / ``FMU3Slave``).

The station keeps everything around the plant (amplifiers and their
watchdog, the DAQ's ADC/DAC quantisation and noise, the PLC I/O); the FMU is
stepped with its inputs held, one ``doStep`` of ``STEP_S`` (the emulator's
1 ms tick) after another. The variables exchanged are those of the map
(:class:`runtime.plant_fmu.FmuMap`): what it leaves out is not exchanged, and
then

- velocity (not mapped): the position's difference over the last advance;
- chamber pressures, spool (not mapped): NaN (the ADC reads 0 counts, as on
  the ``arx`` plant);
- supply pressure (not mapped): a first-order lag (0.2 s) to the power
  unit's relief setting while its supply is on, as on the ``arx`` plant, so
  the PLC's pressure switch works;
- the rig parameters of the emulator (``set_params``) do not reach the FMU:
  its parameters are its own (their start values, or the map's start
  parameters); plant faults refuse an FMU plant (``PlantFault.plants``).
"""

from __future__ import annotations

import contextlib
import math
import shutil
import sys
import weakref
from pathlib import Path
from typing import Any

from emulator.model import AxisState
from emulator.params import RigParams
from runtime.plant_fmu import (
    INPUT_KEYS,
    OUTPUT_KEYS,
    FmuMap,
    FmuPlantError,
    fmu_problems,
    read_description,
)

STEP_S = 1.0e-3  # one doStep per emulator tick
_SUPPLY_TAU_S = 0.2


def _release(fmu: Any, folder: str) -> None:
    try:
        fmu.terminate()
        fmu.freeInstance()  # (and unloads its library)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


class FmuRig:
    """Both axes as one co-simulation FMU. Inputs are held until changed."""

    def __init__(
        self,
        path: str | Path,
        fmap: FmuMap | None = None,
        params: RigParams | None = None,
        start_pos_m: tuple[float, float] = (0.01, 0.01),
        pressurised: bool = True,
    ) -> None:
        # imported here: fmpy (ctypes, lxml) is needed only by an FMU plant
        from fmpy import extract
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        self.params = params or RigParams()
        self.params.check_start(start_pos_m)
        self.fmap = fmap or FmuMap()
        self.path = str(path)
        problems = fmu_problems(path, self.fmap)
        if problems:
            raise FmuPlantError("\n".join(problems))
        md = read_description(path)
        self.fmi3 = str(md.fmiVersion).startswith("3.")
        self._vars = {v.name: v for v in md.modelVariables}
        self._dir = extract(self.path)
        slave_cls: Any = FMU3Slave if self.fmi3 else FMU2Slave
        self.t_s = 0.0
        fmu = None
        try:
            self.fmu = fmu = slave_cls(guid=md.guid, unzipDirectory=self._dir,
                                       modelIdentifier=md.coSimulation.modelIdentifier,
                                       instanceName="twinrig_plant")
            try:
                self.fmu.instantiate()
            finally:
                # a Python FMU (pythonfmu) puts its resources folder first on sys.path to
                # import its slave, with its own copy of packages (twinrig's: `emulator`);
                # left there, processes started from this one later (the fork server's
                # children) would import those copies instead of the installed package
                sys.path[:] = [p for p in sys.path if not p.startswith(str(self._dir))]
            if not self.fmi3:
                self.fmu.setupExperiment(startTime=0.0)
            self._set_start(start_pos_m, pressurised)
            if self.fmi3:
                self.fmu.enterInitializationMode(startTime=0.0)
            else:
                self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
        except Exception as exc:  # fmpy raises plain Exception / FMICallException
            with contextlib.suppress(Exception):  # (what is left of it)
                if fmu is not None and getattr(fmu, "component", None):
                    fmu.freeInstance()  # (and its library)
                elif fmu is not None and getattr(fmu, "dll", None) is not None:
                    fmu.freeLibrary()
            shutil.rmtree(self._dir, ignore_errors=True)
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise FmuPlantError(f"{self.path}: the FMU fails to instantiate or initialise "
                                f"({reason})") from None
        # the instance is freed (and its library unloaded) while Python still runs, at
        # the latest when the interpreter exits: pythonfmu's slaves live in it
        self._release = weakref.finalize(self, _release, self.fmu, self._dir)
        self._in: dict[str, Any] = {}
        self._dirty: set[str] = set()
        self._supply_on = [pressurised, pressurised]
        self._motor = [1.0 if pressurised else 0.0] * 2
        self._valve_v = [0.0, 0.0]
        self._out_keys = [k for k in OUTPUT_KEYS if getattr(self.fmap, k)]
        self._out_vrs = [self._vars[getattr(self.fmap, k)].valueReference
                         for k in self._out_keys]
        self._out: dict[str, float] = {}
        self._ps_model = [self._nominal(i) if pressurised else 0.0 for i in range(2)]
        self._vel_est = [0.0, 0.0]
        for i in (1, 2):
            self.set_valve_input(i, 0.0)
            self.set_supply(i, pressurised, pressurised)
        self._read_outputs()

    # ---- plumbing ----
    def _nominal(self, i: int) -> float:
        return (self.params.supply1 if i == 0 else self.params.supply2).p_max_pa

    def _write(self, name: str, value: float | bool) -> None:
        var = self._vars[name]
        vr = [var.valueReference]
        if var.type == "Boolean":
            self.fmu.setBoolean(vr, [bool(value)])
        elif self.fmi3:
            self.fmu.setFloat64(vr, [float(value)])
        else:
            self.fmu.setReal(vr, [float(value)])

    def _set_start(self, start_pos_m: tuple[float, float], pressurised: bool) -> None:
        for key, value in (("start1", start_pos_m[0]), ("start2", start_pos_m[1]),
                           ("pressurised", pressurised)):
            name = getattr(self.fmap, key)
            if name:
                self._write(name, value)

    def _input(self, key: str, value: float | bool) -> None:
        name = getattr(self.fmap, key)
        if name and self._in.get(key) != value:
            self._in[key] = value
            self._dirty.add(key)

    def _flush_inputs(self) -> None:
        for key in INPUT_KEYS:
            if key in self._dirty:
                self._write(getattr(self.fmap, key), self._in[key])
        self._dirty.clear()

    def _read_outputs(self) -> None:
        if not self._out_vrs:  # pragma: no cover - x1, x2 are required
            return
        values = (self.fmu.getFloat64(self._out_vrs) if self.fmi3
                  else self.fmu.getReal(self._out_vrs))
        self._out = dict(zip(self._out_keys, (float(v) for v in values), strict=True))

    # ---- inputs ----
    def set_params(self, params: RigParams) -> None:
        """The emulator's parameters (stroke, relief setting); the FMU keeps its own."""
        self.params = params

    def set_valve_input(self, axis: int, volts: float) -> None:
        self._valve_v[axis - 1] = volts
        self._input(f"v{axis}", volts)

    def set_supply(self, axis: int, motor_on: bool, unload_closed: bool) -> None:
        on = motor_on and unload_closed
        self._motor[axis - 1] = 1.0 if motor_on else 0.0
        self._supply_on[axis - 1] = on
        name = self.fmap.supply1 if axis == 1 else self.fmap.supply2
        if name:
            self._input(f"supply{axis}", on if self._vars[name].type == "Boolean"
                        else (1.0 if on else 0.0))

    def set_load_force(self, axis: int, force_n: float) -> None:
        self._input(f"load{axis}", force_n)

    # ---- time ----
    def advance(self, dt_s: float) -> None:
        """dt_s (whole 1 ms ticks) in doSteps of STEP_S, the inputs held."""
        n = round(dt_s / STEP_S)
        if n < 1 or abs(n * STEP_S - dt_s) > 1e-12:
            raise ValueError(f"dt_s must be a positive multiple of the {STEP_S} s step, "
                             f"got {dt_s!r}")
        self._flush_inputs()
        before = (self._out["x1"], self._out["x2"])
        for _ in range(n):
            self.fmu.doStep(currentCommunicationPoint=self.t_s, communicationStepSize=STEP_S)
            self.t_s = round(self.t_s + STEP_S, 9)
        self._read_outputs()
        for i in range(2):
            self._vel_est[i] = (self._out[f"x{i + 1}"] - before[i]) / dt_s
            target = self._nominal(i) if self._supply_on[i] else 0.0
            self._ps_model[i] += (target - self._ps_model[i]) * \
                (1.0 - math.exp(-dt_s / _SUPPLY_TAU_S))

    def close(self) -> None:
        """End the FMU's instance, unload it, remove its extracted files (once)."""
        self._release()

    # ---- outputs ----
    def _get(self, key: str) -> float:
        return self._out.get(key, math.nan)

    def axis_state(self, axis: int) -> AxisState:
        i = axis - 1
        vel = self._out.get(f"vel{axis}", self._vel_est[i])
        return AxisState(self._out[f"x{axis}"], vel, self._get(f"p1_ax{axis}"),
                         self._get(f"p2_ax{axis}"), self.supply_pa(axis),
                         self._get(f"spool{axis}"), self._motor[i])

    def supply_pa(self, axis: int) -> float:
        return self._out.get(f"ps{axis}", self._ps_model[axis - 1])

    def sensed(self, axis: int) -> tuple[float, float, float, float]:
        return (self._out[f"x{axis}"], self._get(f"p1_ax{axis}"), self._get(f"p2_ax{axis}"),
                self.supply_pa(axis))

    def position_m(self, axis: int) -> float:
        return self._out[f"x{axis}"]

    def valve_input_v(self, axis: int) -> float:
        return self._valve_v[axis - 1]
