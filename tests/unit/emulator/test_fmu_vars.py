"""The rig parameters as flat FMU parameter names, and back."""

from __future__ import annotations

import dataclasses

import pytest

from emulator.fmu_vars import flat_params, params_from_flat
from emulator.params import RigParams


def _numbers(obj: object) -> int:
    """How many numbers a (nested) dataclass holds, counted here on its own."""
    n = 0
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        n += _numbers(v) if dataclasses.is_dataclass(v) else 1
    return n


def test_every_field_has_a_name() -> None:
    p = RigParams()
    flat = flat_params(p)
    assert len(flat) == _numbers(p)
    assert flat["ax1.mass_kg"] == p.axis1.mass_kg
    assert flat["ax2.mass_kg"] == 55.0
    assert flat["ax2.deadzone.b_r_v"] == p.axis2.deadzone.b_r_v
    assert flat["supply1.relief_crack_pa"] == p.supply1.relief_crack_pa
    assert flat["coupling.stiffness_n_m"] == 0.0
    assert flat["substeps_per_ms"] == 5 and isinstance(flat["substeps_per_ms"], int)


@pytest.mark.parametrize(("name", "value", "get"), [
    ("ax2.mass_kg", 61.5, lambda p: p.axis2.mass_kg),
    ("ax1.deadzone.b_l_v", -2.2, lambda p: p.axis1.deadzone.b_l_v),
    ("supply2.accumulator_volume_m3", 1e-3, lambda p: p.supply2.accumulator_volume_m3),
    ("coupling.damping_n_s_m", 40.0, lambda p: p.coupling.damping_n_s_m),
    ("substeps_per_ms", 10, lambda p: p.substeps_per_ms),
])
def test_a_value_lands_in_its_field(name: str, value: float, get: object) -> None:
    p = params_from_flat({name: value})
    assert get(p) == value  # type: ignore[operator]
    assert flat_params(p) == {**flat_params(RigParams()), name: value}


def test_round_trip_and_refusals() -> None:
    assert params_from_flat(flat_params(RigParams())) == RigParams()
    with pytest.raises(KeyError, match=r"ax3\.mass_kg"):
        params_from_flat({"ax3.mass_kg": 1.0})
    with pytest.raises(ValueError, match="mass_kg"):  # RigParams' own check
        params_from_flat({"ax1.mass_kg": -1.0})
    with pytest.raises(ValueError, match="finite"):
        params_from_flat({"ax1.mass_kg": float("nan")})
