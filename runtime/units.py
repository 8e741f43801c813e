"""A DBC signal's unit to SI, once at load: ``si = physical * factor + offset``.

The controller computes in SI (metres, pascals, volts, m/s); a DBC states its
own units (``"mm"``, ``"bar"``, ``"%"``...). :func:`to_si` turns a unit and the
quantity a role carries into a :class:`Linear` map, parsed and converted by
pint's registry, never by string comparison. The 5 ms path then only
multiplies and adds (no pint call per frame); a unit that already is the SI
one (twinrig's own DBC: ``m``, ``Pa``, ``V``) gives :data:`IDENTITY` without
loading pint at all.

``%`` (or any dimensionless unit) on a voltage means a fraction of a full
scale the caller states (``full_scale_v``: what 100 % stands for).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

#: Quantity -> its SI unit (what the controller computes in).
SI_UNITS = {"length": "m", "pressure": "Pa", "voltage": "V", "velocity": "m/s", "time": "s"}


class UnitError(ValueError):
    """A unit that cannot stand for the quantity (unknown, empty, other dimension)."""


@dataclass(frozen=True)
class Linear:
    """``si = physical * factor + offset``."""

    factor: float = 1.0
    offset: float = 0.0

    @property
    def identity(self) -> bool:
        return self.factor == 1.0 and self.offset == 0.0

    def to_si(self, physical: float) -> float:
        return physical * self.factor + self.offset

    def from_si(self, si: float) -> float:
        return (si - self.offset) / self.factor


IDENTITY = Linear()


def to_si(unit: str, quantity: str, *, full_scale_v: float | None = None) -> Linear:
    """The map from a signal in ``unit`` to the SI unit of ``quantity`` (a key of
    :data:`SI_UNITS`). Raises :class:`UnitError` saying why not."""
    target = SI_UNITS[quantity]
    text = unit.strip()
    if text == target:
        return IDENTITY
    if not text:
        raise UnitError(f"no unit (a {quantity} unit expected, e.g. {target})")
    ureg = _registry()
    try:
        one = ureg.Quantity(1.0, text)
        zero = ureg.Quantity(0.0, text)
    except Exception as exc:  # pint raises several types for a string it cannot parse
        raise UnitError(f"unknown unit {unit!r}") from exc
    if quantity == "voltage" and one.dimensionless:
        if full_scale_v is None:
            raise UnitError(f"unit {unit!r} is not a voltage")
        fraction = float(one.to("").magnitude)
        return Linear(fraction * full_scale_v, float(zero.to("").magnitude) * full_scale_v)
    try:
        factor = float(one.to(target).magnitude)
        offset = float(zero.to(target).magnitude)
    except Exception as exc:  # DimensionalityError, or an offset unit pint refuses to scale
        raise UnitError(f"unit {unit!r} is not a {quantity} (SI: {target})") from exc
    factor_at_zero = factor - offset  # pint's 1 unit -> SI includes the offset
    return Linear(factor_at_zero, offset)


@functools.cache
def _registry() -> Any:
    # Imported here, not at the top: building pint's registry takes about half a
    # second, and twinrig's own DBC (already SI) never needs it.
    import pint

    return pint.UnitRegistry()
