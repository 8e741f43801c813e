"""A co-simulation FMU as the emulator's plant (``plant = "fmu:PATH.fmu"``): the
variable map of ``[plant.fmu]`` and the check of an FMU against it.

The map names, for each thing the station exchanges with its plant, the FMU
variable that carries it (SI units: V, N, m, m/s, Pa):

- inputs: ``v1``, ``v2`` the valve voltages (required); ``supply1``,
  ``supply2`` power unit on (Boolean, or Real 1/0); ``load1``, ``load2`` the
  external force on each rod;
- outputs: ``x1``, ``x2`` the rod positions (required); ``vel1``, ``vel2``;
  ``p1_ax1``, ``p2_ax1``, ``p1_ax2``, ``p2_ax2`` the chamber pressures;
  ``ps1``, ``ps2`` the supply pressures; ``spool1``, ``spool2``;
- start parameters: ``start1``, ``start2`` the rods' start positions,
  ``pressurised`` (Boolean) start at pressure.

Without a ``[plant.fmu]`` table the map is the variables of twinrig's own
export (`twinrig export-fmu`, ``emulator.fmu_vars``); with one, what the
table does not name is not exchanged (an FMU without pressures leaves them
out) and ``v1``, ``v2``, ``x1``, ``x2`` are required. Every mistake is one
line (:func:`fmu_problems`), all of them at once.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from runtime.output import UserError

INPUT_KEYS = ("v1", "v2", "supply1", "supply2", "load1", "load2")
OUTPUT_KEYS = ("x1", "x2", "vel1", "vel2", "p1_ax1", "p2_ax1", "p1_ax2", "p2_ax2", "ps1", "ps2",
               "spool1", "spool2")
START_KEYS = ("start1", "start2", "pressurised")
REQUIRED_KEYS = ("v1", "v2", "x1", "x2")
#: Keys whose FMU variable may be a Boolean (the others are reals).
BOOLEAN_KEYS = ("supply1", "supply2", "pressurised")
_REAL_TYPES = ("Real", "Float64")  # FMI 2 Real, FMI 3 Float64


@dataclass(frozen=True)
class FmuMap:
    """``[plant.fmu]``: key -> FMU variable name ("": not exchanged)."""

    v1: str = "ax1.valve_v"
    v2: str = "ax2.valve_v"
    supply1: str = "ax1.supply_on"
    supply2: str = "ax2.supply_on"
    load1: str = "ax1.load_force_n"
    load2: str = "ax2.load_force_n"
    x1: str = "ax1.pos_m"
    x2: str = "ax2.pos_m"
    vel1: str = "ax1.vel_m_s"
    vel2: str = "ax2.vel_m_s"
    p1_ax1: str = "ax1.p1_pa"
    p2_ax1: str = "ax1.p2_pa"
    p1_ax2: str = "ax2.p1_pa"
    p2_ax2: str = "ax2.p2_pa"
    ps1: str = "ax1.ps_pa"
    ps2: str = "ax2.ps_pa"
    spool1: str = "ax1.spool"
    spool2: str = "ax2.spool"
    start1: str = "ax1.start_pos_m"
    start2: str = "ax2.start_pos_m"
    pressurised: str = "pressurised"

    @classmethod
    def from_table(cls, table: dict[str, Any], where: str, errs: list[str]) -> FmuMap:
        """A ``[plant.fmu]`` table: the keys it names, the others off."""
        known = [f.name for f in fields(cls)]
        values = dict.fromkeys(known, "")
        for key, value in table.items():
            if key not in known:
                errs.append(f"{where}: unknown key {key!r} in [plant.fmu] (valid: "
                            f"{', '.join(known)})")
            elif not isinstance(value, str):
                errs.append(f"{where}: [plant.fmu] {key} must be a string (an FMU variable "
                            f"name), got {value!r}")
            else:
                values[key] = value
        for key in REQUIRED_KEYS:
            if not values[key]:
                errs.append(f"{where}: [plant.fmu] {key} is required (the FMU variable of "
                            f"{_WHAT[key]})")
        return cls(**values)

    def items(self) -> list[tuple[str, str]]:
        return [(f.name, getattr(self, f.name)) for f in fields(self) if getattr(self, f.name)]


_WHAT = {"v1": "axis 1's valve voltage", "v2": "axis 2's valve voltage",
         "x1": "axis 1's position", "x2": "axis 2's position"}


class FmuPlantError(UserError, ValueError):
    """The FMU cannot be the plant (one line per problem)."""


def read_description(path: str | Path) -> Any:
    """fmpy's model description of ``path``; :class:`FmuPlantError` in one line if
    the file is missing or is not an FMU."""
    # imported here: fmpy loads lxml and its schemas, which only an FMU plant needs
    from fmpy import read_model_description

    p = Path(path)
    if not p.is_file():
        raise FmuPlantError(f"FMU {str(p)!r} not found")
    try:
        return read_model_description(str(p), validate=False)
    except Exception as exc:  # fmpy raises many types for a broken file (zip, XML, entries)
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise FmuPlantError(f"{p}: not a readable FMU ({reason})") from None


def fmu_problems(path: str | Path, fmap: FmuMap, where: str = "") -> list[str]:
    """Everything that keeps ``path`` from being the plant under ``fmap``, one line each
    (empty: fine). ``where``: the config's name, for the map's lines."""
    try:
        md = read_description(path)
    except FmuPlantError as exc:
        return [str(exc)]
    p = str(path)
    if md.fmiVersion not in ("2.0",) and not str(md.fmiVersion).startswith("3."):
        return [f"{p}: an FMI {md.fmiVersion} FMU: twinrig runs FMI 2.0 or 3.0 co-simulation "
                f"FMUs"]
    if md.coSimulation is None:
        return [f"{p}: a model-exchange FMU (it has no co-simulation interface): twinrig "
                f"steps a co-simulation FMU (export the model for co-simulation)"]
    by_name = {v.name: v for v in md.modelVariables}
    src = f"{where}: " if where else ""
    errs: list[str] = []
    for key, name in fmap.items():
        want = ("input",) if key in INPUT_KEYS else ("parameter",) if key in START_KEYS \
            else ("output", "local")
        var = by_name.get(name)
        if var is None or var.causality not in want:
            have = [v.name for v in md.modelVariables if v.causality in want]
            shown = ", ".join(have[:40]) + (f", ... ({len(have)} in all)" if len(have) > 40
                                             else "")
            what = "/".join(want)
            why = f"has no {what} {name!r}" if var is None else \
                f"has {name!r} as {var.causality}, not {what}"
            errs.append(f"{src}[plant.fmu] {key}: {p} {why} (its {what}s: {shown or 'none'})")
            continue
        types: tuple[str, ...] = ("Boolean",) if key == "pressurised" else \
            (*_REAL_TYPES, "Boolean") if key in BOOLEAN_KEYS else _REAL_TYPES
        if var.type not in types:
            errs.append(f"{src}[plant.fmu] {key}: {p} variable {name!r} is {var.type}, not "
                        f"{' or '.join(types)}")
    return errs
