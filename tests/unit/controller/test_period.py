"""The control period enters every algorithm: each one's discretisation at 2 ms and
10 ms is the one scipy.signal gives for its continuous design at that period."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy import signal

from controller.ffrls import identify
from controller.ladrc import LADRC, LADRCParams, LESOState, sync_input_gain
from controller.law import LawParams, SyncLaw
from controller.mradic import design_filters
from controller.paramsets import law_base
from controller.pi import PI, PIParams
from controller.td import TDParams, TrackingDifferentiator
from paper.arx import PAPER_PERIOD_S, TABLE1_G1, TABLE1_G2, resample_arx, velocity_gain

PERIODS = (0.002, 0.010)


def _theta_of(plant: tuple[list[float], np.ndarray], period_s: float) -> tuple[float, ...]:
    numd, dend, _ = signal.cont2discrete(plant, period_s, method="zoh")
    numd = np.ravel(numd) / dend[0]
    dend = np.ravel(dend) / dend[0]
    return (*dend[1:], *numd[1:])


#: An integrating 4th-order axis: K / (s (tau s + 1) (s^2/wn^2 + 2 zeta s / wn + 1)).
AXIS = ([0.015 * 60.0**2], np.polymul([0.006, 1.0, 0.0], [1.0, 2 * 0.3 * 60.0, 60.0**2]))


@pytest.mark.parametrize("period_s", PERIODS)
def test_the_leso_is_the_zoh_plant_and_its_error_poles_are_exp_minus_wo_t(
        period_s: float) -> None:
    """The observer error e = x - z of a plant that is exactly the LESO's model (y' = f +
    b0 u, f constant), ZOH-sampled by scipy: e(k) = A_e e(k-1), and A_e's characteristic
    polynomial is (z - exp(-w_o T))^2: the continuous double pole -w_o, mapped exactly."""
    p = LADRCParams(l_e=10.0, w_o=40.0, b0=0.03, u_limit_v=1e9)
    a_c = np.array([[0.0, 1.0], [0.0, 0.0]])
    b_c = np.array([[p.b0], [0.0]])
    phi, gam, _, _, _ = signal.cont2discrete((a_c, b_c, np.eye(2), np.zeros((2, 1))),
                                             period_s, method="zoh")
    u0 = 0.7  # the applied u(k-1)
    cols = []
    for e0 in (np.array([1e-3, 0.0]), np.array([0.0, 1e-3])):
        x0 = np.array([0.02, -0.01])
        z0 = x0 - e0
        leso = LADRC(p)
        leso.state = LESOState(z1_m=float(z0[0]), z2_m_s=float(z0[1]), u_prev_v=u0,
                               enabled=True)
        x1 = phi @ x0 + gam[:, 0] * u0
        leso.step(float(x1[0]), period_s)
        z1 = np.array([leso.state.z1_m, leso.state.z2_m_s])
        cols.append((x1 - z1) / 1e-3)
    a_e = np.column_stack(cols)
    beta = math.exp(-p.w_o * period_s)
    np.testing.assert_allclose(np.poly(a_e), [1.0, -2.0 * beta, beta * beta], atol=1e-9)


@pytest.mark.parametrize("period_s", PERIODS)
def test_the_td_is_hans_euler_step_of_its_linear_zone_at_the_period(period_s: float) -> None:
    """Near the end of a transition fhan is linear, v2' = -(v1 - r)/h0^2 - 2 v2/h0
    (a double pole at -1/h0): one TD step there is scipy's forward-Euler ('euler')
    discretisation of it at T, poles 1 - T/h0."""
    p = TDParams()
    a_c = np.array([[0.0, 1.0], [-1.0 / p.h0_s**2, -2.0 / p.h0_s]])
    want, *_ = signal.cont2discrete((a_c, np.zeros((2, 1)), np.eye(2), np.zeros((2, 1))),
                                    period_s, method="euler")
    eps = 1e-9  # well inside the linear zone (|v1 - r + h0 v2| < r0 h0^2 = 2e-5 m)
    cols = []
    for d in (np.array([eps, 0.0]), np.array([0.0, eps])):  # (v1 - r, v2) off the rest
        td = TrackingDifferentiator(p)
        td.reset(0.05 + d[0])
        td.state.v2_m_s = float(d[1])
        td.step(0.05, period_s)
        cols.append(np.array([td.state.v1_m - 0.05, td.state.v2_m_s]) / eps)
    got = np.column_stack(cols)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-9)
    q = 1.0 - period_s / p.h0_s  # the double pole (a Jordan block: compare its polynomial)
    np.testing.assert_allclose(np.poly(got), [1.0, -2.0 * q, q * q], atol=1e-6)


def test_the_td_transition_takes_the_same_time_at_every_period() -> None:
    """r0 and h0 are times: a 0 -> 0.1 m step takes ~2 sqrt(D / r0) = 2.83 s (plus the
    h0 smoothing) at 2, 5 and 10 ms alike; its peak speed sqrt(r0 D) = 0.071 m/s."""
    for period_s in (0.002, 0.005, 0.010):
        td = TrackingDifferentiator()
        td.reset(0.0)
        n = round(5.0 / period_s)
        v = np.array([td.step(0.1, period_s) for _ in range(n)])
        t_done = (int(np.argmax(np.abs(v - 0.1) < 1e-5)) + 1) * period_s
        assert 2.8 < t_done < 3.1, (period_s, t_done)
        assert np.max(np.diff(v)) / period_s == pytest.approx(math.sqrt(0.05 * 0.1), rel=0.03)


@pytest.mark.parametrize("period_s", PERIODS)
def test_the_pi_is_the_backward_difference_of_kp_plus_ki_over_s(period_s: float) -> None:
    kp, ki = 900.0, 20.0
    num, den, _ = signal.cont2discrete(([kp, ki], [1.0, 0.0]), period_s, method="backward_diff")
    e = np.full(50, 1e-3)
    _, want = signal.dlsim((np.ravel(num), np.ravel(den), period_s), e)
    pi = PI(PIParams(kp_v_m=kp, ki_v_ms=ki, u_max_v=1e9))
    got = np.array([pi.step(float(x), period_s) for x in e])
    np.testing.assert_allclose(got, want.ravel(), rtol=1e-12)


def _step_response(num: tuple[float, ...], den: tuple[float, ...], period_s: float,
                   t_s: np.ndarray) -> np.ndarray:
    b = np.trim_zeros(np.asarray(num), "f")  # strictly proper: no leading zero for scipy
    _, y = signal.dstep((b, np.asarray(den), period_s), n=round(t_s[-1] / period_s) + 2)
    k = np.round(t_s / period_s).astype(int)
    return np.ravel(y[0])[k]


def test_the_mradic_reference_model_is_the_same_closed_loop_at_every_period() -> None:
    """Gm = C G / (1 + C G), Eq. (36), from the model discrete at T and the PI at T:
    scipy's feedback of its own discretisations at 2 and 10 ms, and the same
    continuous-time response at both (within what backward Euler moves it)."""
    t = np.arange(0.0, 0.5, 0.01)
    responses = []
    for period_s in PERIODS:
        theta = _theta_of(AXIS, period_s)
        f = design_filters(theta, 900.0, 20.0, period_s)
        cn, cd, _ = signal.cont2discrete(([900.0, 20.0], [1.0, 0.0]), period_s,
                                         method="backward_diff")
        g_num, g_den = np.r_[0.0, theta[4:]], np.r_[1.0, theta[:4]]
        ol_num = np.polymul(np.ravel(cn), g_num)
        cl_den = np.polyadd(np.polymul(np.ravel(cd), g_den), ol_num)
        want = _step_response(tuple(ol_num), tuple(cl_den), period_s, t)
        got = _step_response(f.gm_num, f.den, period_s, t)
        np.testing.assert_allclose(got, want, atol=1e-9)
        responses.append(got)
    assert np.max(np.abs(responses[0] - responses[1])) < 0.05
    assert responses[0][-1] == pytest.approx(1.0, abs=0.01)


def test_ffrls_on_a_model_identified_at_2_ms_then_resampled_to_10_ms() -> None:
    """FFRLS on noise-free data of the plant ZOH-sampled at 2 ms finds scipy's 2 ms
    model; resampled to 10 ms it is scipy's 10 ms model (same step response)."""
    th2 = _theta_of(AXIS, 0.002)
    rng = np.random.default_rng(3)
    u = np.repeat(rng.choice([-6.0, 6.0], 150), 20)  # 40 ms holds, 6 s
    _, y = signal.dlsim((np.asarray(th2[4:]), np.r_[1.0, th2[:4]], 0.002), u)
    res = identify(u, y.ravel() + 0.05, lam=1.0)
    assert res.fit_percent > 99.99
    assert velocity_gain(res.theta, 0.002) == pytest.approx(0.015, rel=1e-3)
    t = np.arange(0.0, 0.3, 0.01)
    th10 = resample_arx(res.theta, 0.002, 0.010)
    want = _theta_of(AXIS, 0.010)
    got_step = _step_response(th10[4:], (1.0, *th10[:4]), 0.010, t)
    want_step = _step_response(want[4:], (1.0, *want[:4]), 0.010, t)
    np.testing.assert_allclose(got_step, want_step, rtol=2e-3, atol=1e-7)


def test_the_law_refuses_models_of_another_period() -> None:
    with pytest.raises(ValueError, match=r"discrete at 0\.005 s but period_s is 0\.002 s"):
        LawParams(period_s=0.002)  # Table 1's thetas are the paper's 5 ms models
    LawParams(period_s=0.002, theta_period_s=0.002)
    with pytest.raises(ValueError, match=r"td\.h0_s = 0\.01 s must be >= period_s"):
        LawParams(period_s=0.02, theta_period_s=0.02, td=TDParams(h0_s=0.01))


@pytest.mark.parametrize("period_s", (0.001, 0.002, 0.010, 0.020))
def test_the_tuned_set_at_another_period_is_the_same_controller(period_s: float) -> None:
    """b0 = K1 + K2 from the models at the period: Table 1 resampled (whole multiples
    only for G2) gives the 5 ms set's b0; the MRADIC filters are designed at T."""
    if (period_s / PAPER_PERIOD_S) % 1 != 0:
        th1 = resample_arx(TABLE1_G1, PAPER_PERIOD_S, period_s)
        b0 = velocity_gain(th1, period_s)
        assert b0 == pytest.approx(velocity_gain(TABLE1_G1), rel=1e-6)
        return
    th1 = resample_arx(TABLE1_G1, PAPER_PERIOD_S, period_s)
    th2 = resample_arx(TABLE1_G2, PAPER_PERIOD_S, period_s)
    base = law_base("tuned", th1, th2, period_s)
    assert base.period_s == period_s
    assert base.ladrc.b0 == pytest.approx(sync_input_gain(TABLE1_G1, TABLE1_G2, PAPER_PERIOD_S),
                                          rel=1e-6)
    law = SyncLaw(replace(base, theta1=th1, theta2=th2))
    assert law.step(0.05, 0.05, 0.05, period_s) == (0.0, 0.0)
