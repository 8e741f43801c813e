"""A reference profile file: CSV samples of r(t), read and checked once at load.

Format (one header line, then one sample per line; ``#`` lines and blank lines
are skipped)::

    t [s], r [mm]            common to both axes
    0,     100
    1.5,   100
    ...

    t, r1, r2                one per axis (SI: seconds, metres, when a column
    0, 0.05, 0.05            states no unit)

A column's unit goes in square brackets after its name and is converted by
pint's registry (:mod:`runtime.units`): any time unit for ``t``, any length
for ``r``/``r1``/``r2``. Between samples the reference is linear, after the
last it holds the last value (``controller.trajectories.from_samples``); the
run lasts until the last sample unless ``[controller] duration_s`` says
otherwise.

Checked here, each mistake one line naming the file and line: a missing or
unknown column, a unit that is not a time or a length, a field that is not a
number, NaN or infinity, ``t`` negative or not strictly increasing, fewer
than two samples, a value outside the window the caller gives (the stroke
within the controller's position window). What the law would make of it
(a ramp faster than the axes can go) is checked where the law's parameters
are known (``controller.trajectories.feasibility``).
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.output import UserError
from runtime.units import Linear, UnitError, to_si

#: Column name -> its quantity.
COLUMNS = {"t": "time", "r": "length", "r1": "length", "r2": "length"}
_HEADER = re.compile(r"^\s*([A-Za-z_][A-Za-z0-9_]*)\s*(?:\[([^\]]*)\])?\s*$")


class ProfileError(UserError):
    """A bad profile file; one line per mistake."""


@dataclass(frozen=True)
class Profile:
    """The samples in SI: ``t_s`` strictly increasing from >= 0; ``r2_m`` is
    ``None`` for a profile common to both axes."""

    path: str
    t_s: np.ndarray
    r1_m: np.ndarray
    r2_m: np.ndarray | None

    @property
    def per_axis(self) -> bool:
        return self.r2_m is not None

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])


def read_profile(path: str | Path, errors: list[str],
                 window_m: tuple[float, float] | None = None,
                 window_what: str = "") -> Profile | None:
    """The profile at ``path``, or ``None`` with one line per mistake appended to
    ``errors``. ``window_m``: (lowest, highest) r may take; ``window_what`` says
    where that window comes from (for the message)."""
    src = str(path)
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        errors.append(f"{src}: profile file not found")
        return None
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) else "not a text file"
        errors.append(f"{src}: cannot read the profile file: {why}")
        return None
    lines = [(n, line) for n, line in enumerate(text.splitlines(), 1)
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        errors.append(f"{src}: the profile file is empty (a header line t, r "
                      f"or t, r1, r2, then samples)")
        return None
    n0 = len(errors)
    head_no, head = lines[0]
    names: list[str] = []
    maps: list[Linear] = []
    for field_text in next(csv.reader([head])):
        m = _HEADER.match(field_text)
        if m is None:
            errors.append(f"{src}:{head_no}: header {field_text.strip()!r} is not "
                          f"'name' or 'name [unit]'")
            continue
        name, unit = m.group(1), (m.group(2) or "").strip()
        if name not in COLUMNS:
            errors.append(f"{src}:{head_no}: unknown column {name!r} (columns: t and r, "
                          f"or t, r1 and r2)")
            continue
        if name in names:
            errors.append(f"{src}:{head_no}: column {name} appears twice")
            continue
        names.append(name)
        try:
            maps.append(to_si(unit, COLUMNS[name]) if unit else Linear())
        except UnitError as exc:
            errors.append(f"{src}:{head_no}: column {name} [{unit}]: {exc}")
            maps.append(Linear())
    if len(errors) > n0:
        return None
    have = set(names)
    if "t" not in have:
        errors.append(f"{src}:{head_no}: no column t (the time of each sample)")
    if "r" in have and have & {"r1", "r2"}:
        errors.append(f"{src}:{head_no}: give r (both axes) or r1 and r2 (one per axis), "
                      f"not both")
    elif "r" not in have and not have >= {"r1", "r2"}:
        missing = "r" if not have & {"r1", "r2"} else ("r2" if "r1" in have else "r1")
        errors.append(f"{src}:{head_no}: no column {missing} (a profile has t and r, or "
                      f"t, r1 and r2)")
    if len(errors) > n0:
        return None
    rows: list[list[float]] = []
    row_lines: list[int] = []
    bad_kinds: set[str] = set()  # one line per kind of mistake, at its first line
    for n, line in lines[1:]:
        fields_ = next(csv.reader([line]))
        if len(fields_) != len(names):
            if "count" not in bad_kinds:
                bad_kinds.add("count")
                errors.append(f"{src}:{n}: {len(fields_)} fields, the header has "
                              f"{len(names)} ({', '.join(names)})")
            continue
        values: list[float] = []
        for name, text_value, lin in zip(names, fields_, maps, strict=True):
            try:
                v = float(text_value)
            except ValueError:
                if "number" not in bad_kinds:
                    bad_kinds.add("number")
                    errors.append(f"{src}:{n}: {name} = {text_value.strip()!r} is not a number")
                v = math.nan
            else:
                if not math.isfinite(v) and "finite" not in bad_kinds:
                    bad_kinds.add("finite")
                    errors.append(f"{src}:{n}: {name} = {text_value.strip()} (every sample "
                                  f"needs a finite number)")
            values.append(lin.to_si(v))
        rows.append(values)
        row_lines.append(n)
    if len(errors) > n0:
        return None
    if len(rows) < 2:
        errors.append(f"{src}: {len(rows)} sample{'s' if len(rows) != 1 else ''}; a profile "
                      f"needs at least two (t = 0 and its end)")
        return None
    data = np.asarray(rows, dtype=float)
    col = {name: data[:, i] for i, name in enumerate(names)}
    t = col["t"]
    if t[0] < 0.0:
        errors.append(f"{src}:{row_lines[0]}: t = {t[0]:g} s; the profile's time starts at "
                      f"0 or later")
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        i = int(np.argmax(steps <= 0.0)) + 1
        errors.append(f"{src}:{row_lines[i]}: t = {t[i]:g} s does not come after "
                      f"{t[i - 1]:g} s (line {row_lines[i - 1]}): t must increase")
    r_names = ("r",) if "r" in col else ("r1", "r2")
    if window_m is not None:
        lo, hi = window_m
        for name in r_names:
            r = col[name]
            outside = (r < lo - 1e-12) | (r > hi + 1e-12)
            if np.any(outside):
                i = int(np.argmax(outside))
                errors.append(f"{src}:{row_lines[i]}: {name} = {r[i] * 1e3:g} mm is outside "
                              f"{lo * 1e3:g}..{hi * 1e3:g} mm{window_what}")
    if len(errors) > n0:
        return None
    if "r" in col:
        return Profile(src, t, col["r"], None)
    return Profile(src, t, col["r1"], col["r2"])


def load_profile(path: str | Path, window_m: tuple[float, float] | None = None,
                 window_what: str = "") -> Profile:
    """:func:`read_profile`, raising :class:`ProfileError` (every mistake, one line each)."""
    errors: list[str] = []
    p = read_profile(path, errors, window_m, window_what)
    if p is None:
        raise ProfileError("\n".join(errors))
    return p
