"""controller.refine against references it does not share code with.

The data come from `paper.arx.simulate_arx` (a plain Python loop, not
scipy's lfilter) behind the dead-zone of `controller.deadzone_inverse`,
quantised like the rig's 12-bit ADC; the one-step predictor reference is a
hand-written sum.
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.deadzone_inverse import deadzone
from controller.ffrls import identify_with_deadzone, prbs
from controller.refine import (
    V_REF,
    breakpoints,
    deadzone_array,
    hinge_breakpoint,
    k_step_fit_percent,
    k_step_predictions,
    refine_output_error,
    simulate,
)
from paper.arx import TABLE1_G2, nrmse_fit_percent, simulate_arx, velocity_gain

QUANTUM_M = 0.2 / 4096  # 12-bit ADC over a 200 mm stroke
B_R, B_L, M_R, M_L = 3.9, -2.4, 1.15, 1.25
# Relative to a model scaled like Table 1 (DZ(7) = 7): the true delta.
G = V_REF / (M_R * (V_REF - B_R))
TRUE_DELTA = (M_R * G, M_R * G * B_R, M_L * G, M_L * G * B_L)
THETA = (*TABLE1_G2[:4], *(b / G for b in TABLE1_G2[4:]))


def _record(seed: int, n: int = 1600) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v = prbs(n, seed, level_min_v=4.5, level_max_v=8.0, min_hold=8, max_hold=30)
    u = np.array([deadzone(float(x), M_R, B_R, M_L, B_L) for x in v])
    y_true = simulate_arx(THETA, u * G, 0.1)
    rng = np.random.default_rng(seed + 77)
    y = np.round((y_true + rng.normal(0.0, 2e-5, n)) / QUANTUM_M) * QUANTUM_M
    return v, y, y_true


def test_simulate_is_the_paper_model_behind_the_deadzone() -> None:
    v = prbs(400, 3, level_min_v=0.0, level_max_v=8.0)
    u = np.array([deadzone(float(x), M_R, B_R, M_L, B_L) for x in v])
    ref = simulate_arx(THETA, u * G, 0.05)
    np.testing.assert_allclose(simulate(THETA, TRUE_DELTA, v, 0.05), ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(deadzone_array(v, TRUE_DELTA), u * G, atol=1e-12)
    assert breakpoints(TRUE_DELTA) == pytest.approx((B_R, B_L))


def test_output_error_removes_the_quantisation_bias_of_the_ffrls() -> None:
    v, y, _ = _record(seed=5)
    start = identify_with_deadzone(v, y, lam=1.0)
    fit = refine_output_error(v, y, start.theta, start.delta)
    vh, yh, _ = _record(seed=6, n=800)
    y0 = float(yh[0])
    ffrls_held = nrmse_fit_percent(yh, simulate(start.theta, start.delta, vh, y0))
    oe_held = nrmse_fit_percent(yh, simulate(fit.theta, fit.delta, vh, y0))
    # the bias is there to remove (else this test proves nothing) ...
    assert ffrls_held < 95.0
    # ... and the output-error fit removes it
    assert oe_held > 99.0 and fit.fit_percent > fit.start_fit_percent
    assert velocity_gain(fit.theta) == pytest.approx(velocity_gain(THETA), rel=2e-3)
    b_r, b_l = fit.breakpoints_v
    assert abs(b_r - B_R) < 0.02 and abs(b_l - B_L) < 0.02
    # the scale convention: DZ_hat(7 V) = 7 V
    assert float(deadzone_array([V_REF], fit.delta)[0]) == pytest.approx(V_REF)
    # the integrator of Table 1 is kept exact
    assert 1.0 + sum(fit.theta[:4]) == pytest.approx(0.0, abs=1e-12)


def test_output_error_refuses_a_record_it_cannot_fit() -> None:
    with pytest.raises(ValueError, match="longer than"):
        refine_output_error(np.ones(10), np.ones(10), THETA, TRUE_DELTA)
    with pytest.raises(ValueError, match="positive slopes"):
        refine_output_error(np.ones(100), np.ones(100), THETA, (1.0, 3.0, -1.0, -3.0))


def test_one_step_prediction_is_the_arx_equation_on_measured_outputs() -> None:
    v, y, _ = _record(seed=2, n=300)
    pred = k_step_predictions(THETA, TRUE_DELTA, v, y, horizon=1)
    u = deadzone_array(v, TRUE_DELTA)
    a, b = THETA[:4], THETA[4:]
    for k in (4, 50, 299):
        ref = sum(-a[i] * y[k - 1 - i] + b[i] * u[k - 1 - i] for i in range(4))
        assert pred[k] == pytest.approx(ref, abs=1e-15)
    assert np.isnan(pred[:4]).all()


def test_k_step_fit_is_perfect_on_the_model_itself_and_drops_with_a_wrong_model() -> None:
    v, _, y_true = _record(seed=4, n=600)
    assert k_step_fit_percent(THETA, TRUE_DELTA, v, y_true, 20) == pytest.approx(100.0, abs=1e-6)
    wrong = (*THETA[:4], *(1.3 * b for b in THETA[4:]))
    short = k_step_fit_percent(wrong, TRUE_DELTA, v, y_true, 5)
    long = k_step_fit_percent(wrong, TRUE_DELTA, v, y_true, 40)
    assert 0.0 < long < short < 100.0
    with pytest.raises(ValueError, match="horizon"):
        k_step_predictions(THETA, TRUE_DELTA, v, y_true, 0)


def test_hinge_breakpoint_through_creep_and_curvature() -> None:
    levels = np.arange(0.5, 7.01, 0.25)
    rng = np.random.default_rng(1)
    # 25 mm/s per V past 3.9 V, a little concave, 0.4 mm/s of creep, 0.1 mm/s noise
    past = np.maximum(levels - 3.9, 0.0)
    vel = 0.025 * past - 0.001 * past**2 + 4e-4 + rng.normal(0.0, 1e-4, levels.size)
    assert hinge_breakpoint(levels, vel) == pytest.approx(3.9, abs=0.03)
    with pytest.raises(ValueError, match="at least 4"):
        hinge_breakpoint(levels[:3], vel[:3])
    with pytest.raises(ValueError, match="magnitudes"):
        hinge_breakpoint(-levels, vel)


def test_simulate_agrees_with_scipys_state_space_simulation() -> None:
    """scipy.signal.dlsim (the transfer function as a state-space model): a path
    through none of the project's code."""
    from scipy.signal import dlsim

    v = prbs(600, 9, level_min_v=0.0, level_max_v=8.0)
    u = deadzone_array(v, TRUE_DELTA)
    _, y = dlsim((list(THETA[4:]), [1.0, *THETA[:4]], 0.005), u)  # b1 z^-1 + ... + b4 z^-4
    np.testing.assert_allclose(simulate(THETA, TRUE_DELTA, v, 0.03), y[:, 0] + 0.03,
                               rtol=0, atol=1e-9)
