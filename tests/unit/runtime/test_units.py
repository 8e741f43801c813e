"""DBC units to SI (runtime.units): the table the issue names, and the refusals."""

from __future__ import annotations

import pytest

from runtime.units import IDENTITY, UnitError, to_si


@pytest.mark.parametrize(("unit", "quantity", "factor"), [
    ("m", "length", 1.0), ("mm", "length", 1e-3), ("um", "length", 1e-6),
    ("µm", "length", 1e-6), ("V", "voltage", 1.0), ("mV", "voltage", 1e-3),
    ("Pa", "pressure", 1.0), ("kPa", "pressure", 1e3), ("bar", "pressure", 1e5),
    ("MPa", "pressure", 1e6), ("m/s", "velocity", 1.0), ("mm/s", "velocity", 1e-3),
    ("%", "voltage", 0.1),  # 100 % = the 10 V full scale
])
def test_units_to_si(unit: str, quantity: str, factor: float) -> None:
    lin = to_si(unit, quantity, full_scale_v=10.0)
    assert lin.factor == pytest.approx(factor, rel=1e-12)
    assert lin.offset == 0.0
    assert lin.from_si(lin.to_si(12.5)) == pytest.approx(12.5)


def test_si_units_need_no_conversion() -> None:
    for unit, quantity in (("m", "length"), ("Pa", "pressure"), ("V", "voltage")):
        assert to_si(unit, quantity) is IDENTITY


def test_percent_of_a_stated_full_scale() -> None:
    assert to_si("%", "voltage", full_scale_v=24.0).factor == pytest.approx(0.24)


@pytest.mark.parametrize(("unit", "quantity", "needle"), [
    ("", "length", "no unit"),
    ("  ", "voltage", "no unit"),
    ("blorps", "length", "unknown unit 'blorps'"),
    ("mm", "voltage", "not a voltage"),
    ("bar", "length", "not a length"),
    ("%", "length", "not a length"),
    ("%", "voltage", "not a voltage"),  # no full scale given
    ("counts", "length", "not a length"),
])
def test_units_that_cannot_stand_for_the_quantity(unit: str, quantity: str, needle: str) -> None:
    with pytest.raises(UnitError, match=needle) as exc:
        to_si(unit, quantity)
    assert "\n" not in str(exc.value)
