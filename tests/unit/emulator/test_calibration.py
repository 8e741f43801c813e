"""Default parameters reproduce the paper's identified models (Table 1) for the 7 V step."""

from __future__ import annotations

import numpy as np
import pytest

from emulator.arx import TABLE1
from emulator.calibration import calibrate_axis
from emulator.openloop import arx_fit_percent, mean_velocity_m_s, run_step
from emulator.params import RigParams
from paper.arx import simulate_arx, velocity_gain


def test_table1_a14_sign_gives_integrator() -> None:
    for theta in TABLE1.values():
        assert 1.0 + sum(theta[:4]) == pytest.approx(0.0, abs=1e-12)
        roots = np.roots(np.r_[1.0, theta[:4]])
        assert np.max(np.abs(roots)) == pytest.approx(1.0, abs=1e-9)
    # as printed (a14 = -0.0761) G1 would have an unstable pole near 1.12
    printed = np.r_[1.0, TABLE1[1][:3], -0.0761]
    assert np.max(np.abs(np.roots(printed))) == pytest.approx(1.12, abs=0.01)


@pytest.mark.parametrize("axis", [1, 2])
@pytest.mark.parametrize("plant", ["physics", "arx"])
def test_seven_volt_step_matches_table1(axis: int, plant: str) -> None:
    trace = run_step(7.0, 1.5, axis=axis, start_pos_m=0.01, plant=plant)
    v = mean_velocity_m_s(trace, RigParams().axis(axis).stroke_m)
    assert v == pytest.approx(0.10, rel=0.05)
    assert v == pytest.approx(velocity_gain(TABLE1[axis]) * 7.0, rel=0.01)
    assert arx_fit_percent(trace, axis) >= 90.0


@pytest.mark.parametrize("axis", [1, 2])
def test_arx_plant_is_table1_at_seven_volts(axis: int) -> None:
    """The 7 / DZ(7) gain makes the arx plant behind its dead-zone equal to Table 1 at 7 V."""
    trace = run_step(7.0, 1.0, axis=axis, plant="arx")
    expected = simulate_arx(TABLE1[axis], np.full(len(trace.t_s), 7.0), y0=0.01)
    np.testing.assert_allclose(trace.pos_m, expected, atol=1e-12)
    # ... and inside the dead-zone it does not move at all
    dz = RigParams().axis(axis).deadzone
    still = run_step(0.5 * (dz.b_r_v + 0.0), 0.5, axis=axis, plant="arx")
    assert np.all(still.pos_m == 0.01)


@pytest.mark.slow
def test_calibration_reproduces_defaults() -> None:
    params = RigParams()
    for axis in (1, 2):
        k = calibrate_axis(params, axis)
        assert k == pytest.approx(params.axis(axis).k_valve_m3_s_sqrtpa, rel=1e-3)


def test_run_step_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="volts"):
        run_step(12.0, 1.0)
    with pytest.raises(ValueError, match="axis"):
        run_step(7.0, 1.0, axis=3)
    with pytest.raises(ValueError, match="plant"):
        run_step(7.0, 1.0, plant="x")
