"""Error-based LADRC, paper Eqs. (52)-(57), discretised as a current observer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.ladrc import LADRC, EulerLESO, LADRCParams

T_S = 0.005


def integrator_loop(
    ctrl: LADRC | EulerLESO,
    t_end_s: float,
    f_m_s: object = lambda t: 0.0,
    b: float = 1.5,
    y0: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact ZOH of y_e' = f + b u_e; returns y_e, u_e, z2 per tick."""
    y = y0
    ys, us, z2 = [], [], []
    for k in range(round(t_end_s / T_S)):
        u = ctrl.step(y, T_S)
        ys.append(y)
        us.append(u)
        z2.append(ctrl.state.z2_m_s)
        y += T_S * (f_m_s(k * T_S) + b * u)  # type: ignore[operator]
        if not math.isfinite(y) or abs(y) > 1e6:
            break
    return np.asarray(ys), np.asarray(us), np.asarray(z2)


def test_observer_poles_are_exp_minus_wo_t() -> None:
    for w_o in (20.0, 200.0, 500.0):
        c = LADRC(LADRCParams(w_o=w_o))
        c._gains(T_S)
        phi = np.array([[1.0, T_S], [0.0, 1.0]])
        l_vec = np.array([[c._l1], [c._l2]])
        m = (np.eye(2) - l_vec @ np.array([[1.0, 0.0]])) @ phi
        np.testing.assert_allclose(np.linalg.eigvals(m), [math.exp(-w_o * T_S)] * 2, atol=1e-6)


@pytest.mark.parametrize("f", [0.002, -0.01])
def test_leso_converges_to_constant_disturbance(f: float) -> None:
    c = LADRC()
    ys, _, z2 = integrator_loop(c, 3.0, f_m_s=lambda t: f)
    assert z2[-1] == pytest.approx(f, rel=1e-4)  # b = b0: f* = f
    assert abs(ys[-1]) < 1e-6  # rejected


def test_leso_estimates_total_disturbance_with_gain_mismatch() -> None:
    """With b != b0 the LESO reports f* = f + (b - b0) u (Eq. 52) and still rejects."""
    c = LADRC()
    f, b = 0.003, 0.5
    ys, us, z2 = integrator_loop(c, 5.0, f_m_s=lambda t: f, b=b)
    assert z2[-1] == pytest.approx(f + (b - 1.5) * us[-1], rel=1e-3)
    assert abs(ys[-1]) < 1e-5


@pytest.mark.parametrize("w_o", [20.0, 100.0, 380.0, 500.0, 1000.0])
def test_exact_leso_stable_for_any_bandwidth(w_o: float) -> None:
    c = LADRC(LADRCParams(w_o=w_o, u_limit_v=1e3))
    ys, _, _ = integrator_loop(c, 2.0, f_m_s=lambda t: 0.002, y0=0.001)
    assert len(ys) == 400
    assert np.all(np.isfinite(ys))
    assert abs(ys[-1]) < 1e-5


@pytest.mark.parametrize(("w_o", "diverges"), [(300.0, False), (500.0, True)])
def test_forward_euler_leso_diverges_above_2_over_t(w_o: float, diverges: bool) -> None:
    """Euler error poles at 1 - w_o T: |.| > 1 for w_o > 2/T = 400 rad/s."""
    c = EulerLESO(LADRCParams(w_o=w_o, u_limit_v=1e3))
    ys, _, _ = integrator_loop(c, 2.0, f_m_s=lambda t: 0.002, y0=0.001)
    blew_up = len(ys) < 400 or not np.all(np.isfinite(ys)) or np.max(np.abs(ys)) > 1.0
    assert bool(blew_up) == diverges
    exact = LADRC(LADRCParams(w_o=w_o, u_limit_v=1e3))
    ys_exact, _, _ = integrator_loop(exact, 2.0, f_m_s=lambda t: 0.002, y0=0.001)
    assert np.max(np.abs(ys_exact)) < 0.01


def test_positive_sync_error_gives_negative_ue() -> None:
    c = LADRC()
    c.step(0.0, T_S)
    assert c.step(0.001, T_S) < 0.0


def test_output_clamped_and_observer_sees_the_clamped_value() -> None:
    p = LADRCParams(u_limit_v=0.5)
    c = LADRC(p)
    # Disturbance needs |u| = 0.03/1.5 = 0.02 V... make it need 2 V: saturated.
    f = -3.0
    ys, us, _ = integrator_loop(c, 1.0, f_m_s=lambda t: f)
    assert np.max(np.abs(us)) <= 0.5 + 1e-12
    assert us[-1] == pytest.approx(0.5)
    # The observer still tracks y_e during saturation because it was fed the
    # applied (clamped) u: z1 - y_e stays small.
    assert abs(c.state.z1_m - ys[-1]) < 0.05 * abs(ys[-1])


def test_anti_windup_recovery_after_saturation() -> None:
    """After a saturating disturbance ends, y_e returns without a windup swing."""
    p = LADRCParams(u_limit_v=0.5)
    f = lambda t: -1.2 if t < 1.0 else 0.0  # noqa: E731
    ys, _, _ = integrator_loop(LADRC(p), 3.0, f_m_s=f)
    y_at_release = ys[199]
    assert y_at_release < -0.1  # really saturated
    after = ys[200:]
    assert after.max() <= 0.05 * abs(y_at_release)  # no big overshoot past 0
    assert abs(after[-1]) < 0.01 * abs(y_at_release)


def test_bumpless_enable_continues_from_applied_value() -> None:
    c = LADRC(auto_enable=False)
    assert c.step(0.002, T_S) == 0.0  # disabled
    c.enable(0.002, u_applied_v=0.4)
    assert c.step(0.002, T_S) == pytest.approx(0.4, abs=0.02)
    c.disable()
    assert c.step(0.002, T_S) == 0.0
    auto = LADRC()
    assert auto.step(0.002, T_S) == pytest.approx(0.0, abs=1e-12)


def test_reset() -> None:
    c = LADRC()
    integrator_loop(c, 0.5, f_m_s=lambda t: 0.01)
    c.reset()
    assert c.state.z2_m_s == 0.0
    assert not c.state.enabled


@pytest.mark.parametrize(("field", "value"), [("l_e", 0.0), ("w_o", -1.0), ("b0", math.nan)])
def test_params_validation_names_the_value(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        LADRCParams(**{field: value})


def test_sync_input_gain_of_table1() -> None:
    from controller.ladrc import sync_input_gain
    from paper.arx import TABLE1_G1, TABLE1_G2

    # ~0.1 m/s at 7 V per axis: 2 * 0.1/7 = 0.029 (m/s)/V.
    assert sync_input_gain(TABLE1_G1, TABLE1_G2, T_S) == pytest.approx(0.0292, abs=2e-4)
