"""twinrig's plant (both axes and their power units, :class:`emulator.rig.Rig`:
the same compiled right-hand side and RK4) as an FMI 2 co-simulation slave,
written with pythonfmu; `twinrig export-fmu` packs it with the physics
modules into an FMU.

Variables (:mod:`emulator.fmu_vars`): inputs ``axN.valve_v`` (V, the valve
input after the amplifier: the dead-zone Eq. 20 and the spool Eq. 18 are
inside), ``axN.supply_on`` (motor contactor and unloading valve together),
``axN.load_force_n``; outputs ``axN.pos_m``, ``axN.vel_m_s``,
``axN.p1_pa``, ``axN.p2_pa``, ``axN.ps_pa``, ``axN.spool``; parameters every
RigParams field (``ax1.mass_kg``...) and the start (``axN.start_pos_m``,
``pressurised``). Parameters set before initialisation take effect at
``exitInitializationMode`` (the rig is built then); inputs are held over a
step (zero-order hold, as from a DAC). A step is whole RK4 sub-steps of
``1 ms / substeps_per_ms`` plus, for a step that is not a multiple of it,
one shorter RK4 step for the rest.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real

from emulator import hydraulics as hy
from emulator.fmu_vars import (
    INPUTS,
    OUTPUTS,
    PARAMS_FILE,
    START,
    flat_params,
    params_from_flat,
)
from emulator.params import RigParams, pack
from emulator.rig import Rig

MODEL_NAME = "TwinrigPlant"
_OUT_INDEX = {"pos_m": hy.Y, "vel_m_s": hy.V, "p1_pa": hy.P1, "p2_pa": hy.P2, "ps_pa": hy.PS,
              "spool": hy.XS}


class TwinrigPlant(Fmi2Slave):  # type: ignore[misc]  # pythonfmu has no type hints
    author = "twinrig"
    description = ("twinrig's emulated rig: two electro-hydraulic axes (valve with dead-zone, "
                   "spool, asymmetric cylinder, LuGre friction, end stops) and their power "
                   "units; SI units")

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.modelName = MODEL_NAME
        self._par: dict[str, float | int] = flat_params(RigParams())
        baked = Path(self.resources or ".") / PARAMS_FILE
        if baked.is_file():  # the parameters the FMU was exported with
            self._par.update(json.loads(baked.read_text()))
        self._start: dict[str, Any] = {"ax1.start_pos_m": 0.01, "ax2.start_pos_m": 0.01,
                                       "pressurised": True}
        self._in: dict[str, Any] = {}
        for name, kind, _ in INPUTS:
            self._in[name] = True if kind == "Boolean" else 0.0
        self._build()
        for name, value in self._par.items():
            cls = Integer if isinstance(value, int) else Real
            self.register_variable(cls(
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                getter=lambda n=name: self._par[n],
                setter=lambda v, n=name: self._par.__setitem__(n, v)))
        for name, kind, text in START:
            cls = Boolean if kind == "Boolean" else Real
            self.register_variable(cls(
                name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                description=text, getter=lambda n=name: self._start[n],
                setter=lambda v, n=name: self._start.__setitem__(n, v)))
        for name, kind, text in INPUTS:
            cls = Boolean if kind == "Boolean" else Real
            self.register_variable(cls(
                name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous
                if kind == "Real" else Fmi2Variability.discrete, description=text,
                getter=lambda n=name: self._in[n],
                setter=lambda v, n=name: self._in.__setitem__(n, v)))
        for name, text in OUTPUTS:
            axis = int(name[2])
            index = (axis - 1) * hy.N_AXIS_X + _OUT_INDEX[name.partition(".")[2]]
            self.register_variable(Real(
                name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                description=text, getter=lambda i=index: float(self.rig.x[i])))

    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """pythonfmu's model description, and the outputs as initial unknowns (FMI 2.0
        section 2.2.8: outputs calculated at initialisation must be listed there)."""
        root: Element = super().to_xml(model_options or {})
        structure = root.find("ModelStructure")
        outputs = structure.find("Outputs") if structure is not None else None
        if structure is not None and outputs is not None:
            unknowns = SubElement(structure, "InitialUnknowns")
            for unknown in outputs:
                SubElement(unknowns, "Unknown", attrib=dict(unknown.attrib))
        return root

    def _build(self) -> None:
        self.params = params_from_flat(self._par)
        self.rig = Rig(self.params, start_pos_m=(float(self._start["ax1.start_pos_m"]),
                                                 float(self._start["ax2.start_pos_m"])),
                       pressurised=bool(self._start["pressurised"]))
        self._p = pack(self.params)
        self._h = 1.0e-3 / self.params.substeps_per_ms

    def exit_initialization_mode(self) -> None:
        self._build()

    def _apply_inputs(self) -> None:
        for axis in (1, 2):
            on = bool(self._in[f"ax{axis}.supply_on"])
            self.rig.set_supply(axis, motor_on=on, unload_closed=on)
            self.rig.set_load_force(axis, float(self._in[f"ax{axis}.load_force_n"]))
            self.rig.set_valve_input(axis, float(self._in[f"ax{axis}.valve_v"]))

    def do_step(self, current_time: float, step_size: float) -> bool:
        self._apply_inputs()
        n = int(step_size / self._h + 1e-9)
        rest = step_size - n * self._h
        if n > 0:
            hy.rk4_advance(self.rig.x, self.rig.u, self._p, self._h, n)
        if rest > 1e-12:
            hy.rk4_advance(self.rig.x, self.rig.u, self._p, rest, 1)
        self.rig.t_s += step_size
        return True
