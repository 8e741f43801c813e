"""The rig-parameters file (TOML) of :mod:`emulator.params`: written by ``twinrig
fit``, read by ``--rig`` (``twinrig emulator``, ``simulate``, ``experiment``,
``paper``). Apart from the parameters themselves, which an exported FMU
carries without the rest of twinrig (``emulator.fmu_export``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from emulator.params import (
    AxisParams,
    CouplingParams,
    DeadZone,
    RigParams,
    SupplyParams,
    field_names,
)
from runtime.output import UserError, read_toml

# ---- the rig-parameters file (TOML) ----------------------------------------
# Tables: [axis1] / [axis2] (every AxisParams field, the dead-zone in
# [axisN.deadzone]), [supply1] / [supply2] (SupplyParams), [coupling]
# (CouplingParams), and substeps_per_ms at the top. Key names are the
# dataclasses' own, so their units are in the names (SI). A key a file does
# not name keeps its default: a partial file overrides only what it names.

class RigFileError(UserError):
    """A bad rig-parameters file: every mistake found, one line each."""


_RIG_TABLES: dict[str, type] = {"axis1": AxisParams, "axis2": AxisParams,
                                "supply1": SupplyParams, "supply2": SupplyParams,
                                "coupling": CouplingParams}


def _number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _merge(src: str, where: str, base: Any, table: object, errs: list[str]) -> Any:
    """``base`` (a frozen dataclass) with the keys of ``table`` replaced; None on a mistake."""
    if not isinstance(table, dict):
        errs.append(f"{src}: [{where}] must be a table")
        return None
    names = field_names(type(base))
    changes: dict[str, Any] = {}
    ok = True
    for key, value in table.items():
        if key == "deadzone" and isinstance(base, AxisParams):
            dz = _merge(src, f"{where}.deadzone", base.deadzone, value, errs)
            ok = ok and dz is not None
            if dz is not None:
                changes["deadzone"] = dz
        elif key not in names or key == "deadzone":
            valid = ", ".join(n for n in names if n != "deadzone")
            errs.append(f"{src}: [{where}] unknown key {key!r} (valid: {valid}"
                        f"{', [' + where + '.deadzone]' if isinstance(base, AxisParams) else ''})")
            ok = False
        elif not _number(value):
            errs.append(f"{src}: [{where}] {key} must be a finite number, got {value!r}")
            ok = False
        else:
            changes[key] = float(value)
    try:  # the values given are checked even when a key was unknown: all mistakes at once
        merged = replace(base, **changes)
    except ValueError as exc:
        errs.append(f"{src}: [{where}] {exc}")
        return None
    return merged if ok else None


def rig_from_doc(doc: Mapping[str, Any], src: str = "rig file",
                 base: RigParams | None = None) -> RigParams:
    """``base`` (default: the defaults) with what ``doc`` (a parsed rig file) names;
    raises :class:`RigFileError` with every mistake, one line each."""
    base = base or RigParams()
    errs: list[str] = []
    changes: dict[str, Any] = {}
    for key, value in doc.items():
        if key in _RIG_TABLES:
            part = _merge(src, key, getattr(base, key), value, errs)
            if part is not None:
                changes[key] = part
        elif key == "substeps_per_ms":
            if isinstance(value, bool) or not isinstance(value, int):
                errs.append(f"{src}: substeps_per_ms must be an integer, got {value!r}")
            else:
                changes[key] = value
        else:
            valid = ", ".join(f"[{t}]" for t in _RIG_TABLES)
            errs.append(f"{src}: unknown key or table {key!r} (valid: {valid}, substeps_per_ms)")
    if not errs:
        try:
            return replace(base, **changes)
        except ValueError as exc:
            errs.append(f"{src}: {exc}")
    raise RigFileError("\n".join(errs))


def load_rig(path: str | Path, base: RigParams | None = None) -> RigParams:
    """The rig parameters of a TOML file (``twinrig fit`` writes them; ``--rig``
    reads them): the defaults (or ``base``) with what the file names.
    A missing or invalid file, an unknown key or a bad value raise
    :class:`RigFileError` (a :class:`runtime.output.UserError`), all at once."""
    return rig_from_doc(read_toml(path, "rig parameters file", RigFileError), str(path), base)


def rig_doc(params: RigParams) -> dict[str, Any]:
    """Every settable field of ``params`` as the file's tables (plain floats)."""
    doc: dict[str, Any] = {"substeps_per_ms": params.substeps_per_ms}
    for name in _RIG_TABLES:
        part = getattr(params, name)
        table: dict[str, Any] = {}
        for f in fields(part):
            v = getattr(part, f.name)
            table[f.name] = ({g.name: float(getattr(v, g.name)) for g in fields(v)}
                             if isinstance(v, DeadZone) else float(v))
        doc[name] = table
    return doc


def dumps_rig(params: RigParams, header: str = "",
              notes: Mapping[str, str] | None = None) -> str:
    """The rig file's text: every field, ``header`` as comment lines at the top,
    ``notes["axis1.mass_kg"]`` (say) as a comment after that key's line."""
    notes = notes or {}
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    doc = rig_doc(params)
    lines.append(f"substeps_per_ms = {doc.pop('substeps_per_ms')}")

    def table(name: str, t: Mapping[str, Any]) -> None:
        lines.append(f"\n[{name}]")
        subs = []
        for k, v in t.items():
            if isinstance(v, dict):
                subs.append((k, v))
                continue
            note = notes.get(f"{name}.{k}")
            lines.append(f"{k} = {v!r}" + (f"  # {note}" if note else ""))
        for k, v in subs:
            table(f"{name}.{k}", v)

    for name, t in doc.items():
        table(name, t)
    return "\n".join(lines) + "\n"


def dump_rig(params: RigParams, path: str | Path, header: str = "",
             notes: Mapping[str, str] | None = None) -> Path:
    """Write ``params`` as a rig file (every field; :func:`load_rig` reads it back
    equal). ``notes``: per ``"table.key"`` a comment on that line."""
    p = Path(path)
    p.write_text(dumps_rig(params, header, notes))
    return p
