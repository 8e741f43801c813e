"""The variables of twinrig's plant as an FMU (`twinrig export-fmu`), and the
rig parameters as flat FMU parameter names.

Names are FMI "structured" names: ``ax1.valve_v`` (input), ``ax1.pos_m``
(output), ``ax1.mass_kg`` (parameter). Every field of
:class:`~emulator.params.RigParams` is a parameter, in SI units as the field
names say: ``ax1.*`` / ``ax2.*`` the axes (``ax1.deadzone.b_r_v`` the
dead-zone, Eq. 20), ``supply1.*`` / ``supply2.*`` the power units,
``coupling.*`` the shared load, ``substeps_per_ms`` the RK4 sub-steps (an
integer). Pure: no I/O; shipped inside the FMU with the physics.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from emulator.params import RigParams

#: The rig parameters an FMU was exported with, beside the slave in its resources/.
PARAMS_FILE = "rig_params.json"
#: RigParams' fields -> the prefix of their parameters in the FMU.
PREFIXES = {"axis1": "ax1", "axis2": "ax2", "supply1": "supply1", "supply2": "supply2",
            "coupling": "coupling"}


def _prefix(name: str) -> str:
    return PREFIXES.get(name, name)


def flat_params(params: RigParams) -> dict[str, float | int]:
    """Every number of ``params`` by its FMU parameter name (dataclass order)."""
    out: dict[str, float | int] = {}

    def walk(obj: Any, prefix: str) -> None:
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            name = f"{prefix}{_prefix(f.name) if not prefix else f.name}"
            if dataclasses.is_dataclass(value):
                walk(value, name + ".")
            elif isinstance(value, bool):  # pragma: no cover - RigParams has none
                raise TypeError(f"{name}: a flag, not a number")
            elif isinstance(value, int):
                out[name] = value
            else:
                out[name] = float(value)

    walk(params, "")
    return out


def params_from_flat(values: dict[str, float | int], base: RigParams | None = None) -> RigParams:
    """``base`` (the defaults) with the numbers of ``values`` put in (names as
    :func:`flat_params` gives them); RigParams' own checks run on the result."""
    base = base or RigParams()

    def build(obj: Any, prefix: str) -> Any:
        changes: dict[str, Any] = {}
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            name = f"{prefix}{_prefix(f.name) if not prefix else f.name}"
            if dataclasses.is_dataclass(value):
                changes[f.name] = build(value, name + ".")
            elif name in values:
                v = values[name]
                changes[f.name] = int(v) if isinstance(value, int) else float(v)
        return dataclasses.replace(obj, **changes)

    unknown = sorted(set(values) - set(flat_params(base)))
    if unknown:
        raise KeyError(f"not rig parameters: {', '.join(unknown)}")
    for name, v in values.items():
        if not math.isfinite(float(v)):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
    result: RigParams = build(base, "")
    return result


#: Inputs: (name, type, description).
INPUTS: tuple[tuple[str, str, str], ...] = tuple(
    item for i in (1, 2) for item in (
        (f"ax{i}.valve_v", "Real", f"axis {i}: valve input (amplifier output), V"),
        (f"ax{i}.supply_on", "Boolean",
         f"axis {i}: power unit on (motor contactor closed and unloading valve closed)"),
        (f"ax{i}.load_force_n", "Real", f"axis {i}: external force on the rod, N, + opposes "
                                        f"extension"),
    ))
#: Outputs: (name, description).
OUTPUTS: tuple[tuple[str, str], ...] = tuple(
    item for i in (1, 2) for item in (
        (f"ax{i}.pos_m", f"axis {i}: rod position, m (0 retracted)"),
        (f"ax{i}.vel_m_s", f"axis {i}: rod velocity, m/s (+ extends)"),
        (f"ax{i}.p1_pa", f"axis {i}: cap-side chamber pressure, Pa"),
        (f"ax{i}.p2_pa", f"axis {i}: rod-side chamber pressure, Pa"),
        (f"ax{i}.ps_pa", f"axis {i}: supply pressure, Pa"),
        (f"ax{i}.spool", f"axis {i}: normalised spool opening, -1..1"),
    ))
#: Start conditions (parameters besides RigParams').
START: tuple[tuple[str, str, str], ...] = (
    ("ax1.start_pos_m", "Real", "axis 1: rod position at the start, m"),
    ("ax2.start_pos_m", "Real", "axis 2: rod position at the start, m"),
    ("pressurised", "Boolean", "start with the pumps at pressure and the chambers preloaded"),
)
