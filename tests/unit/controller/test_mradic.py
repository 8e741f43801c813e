"""MRADIC adaptive dead-zone inverse, paper Eqs. (29)-(42)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from scipy.signal import lfilter

from controller.deadzone_inverse import Delta, breakpoints, deadzone
from controller.mradic import (
    DELTA10,
    MRADIC,
    MRADICParams,
    design_filters,
    project,
    sigma_flow_norm,
)
from controller.pi import PI
from paper.arx import TABLE1_G1, TABLE1_G2, Theta

T_S = 0.005
DZ_TRUE = (1.0, 2.8, 1.1, -3.0)  # axis-1 valve: m_r, b_r, m_l, b_l
GAIN = 7.0 / deadzone(7.0, *DZ_TRUE)  # plant gain so the 7 V response equals Table 1
# Relative to the identified model the plant's dead-zone has slopes GAIN * m.
M_R, B_R, M_L, B_L = GAIN * DZ_TRUE[0], DZ_TRUE[1], GAIN * DZ_TRUE[2], DZ_TRUE[3]
DELTA_TRUE: Delta = (M_R, M_R * B_R, M_L, M_L * B_L)
ADC_LSB_M = 0.2 / 4096


def sine_ref(t_s: float) -> float:
    return 0.1 + 0.05 * math.sin(0.25 * math.pi * t_s)


@dataclass
class Run:
    y: list[float] = field(default_factory=list)
    r: list[float] = field(default_factory=list)
    e1: list[float] = field(default_factory=list)
    eps: list[float] = field(default_factory=list)
    zeta: list[tuple[float, ...]] = field(default_factory=list)
    delta: list[Delta] = field(default_factory=list)
    applied: list[Delta] = field(default_factory=list)
    u_c: list[float] = field(default_factory=list)
    v: list[float] = field(default_factory=list)


def closed_loop(
    mr: MRADIC,
    t_end_s: float,
    theta: Theta = TABLE1_G1,
    noise_m: float = 0.0,
    seed: int = 0,
    ref: object = sine_ref,
) -> Run:
    """Table 1 ARX (input gain * GAIN) behind DZ_TRUE, PI (Eq. 28) + MRADIC."""
    a, b = theta[:4], [GAIN * x for x in theta[4:]]
    pi = PI()
    rng = np.random.default_rng(seed)
    ys, us = [0.1] * 4, [0.0] * 4
    y = 0.1
    out = Run()
    for k in range(round(t_end_s / T_S)):
        r = ref(k * T_S)  # type: ignore[operator]
        y_meas = y
        if noise_m > 0.0:
            y_meas = round((y + noise_m * rng.normal()) / ADC_LSB_M) * ADC_LSB_M
        u_c = pi.step(r - y_meas, T_S)
        out.zeta.append(tuple(s[0] for s in mr._s_z) if mr.state.initialised else (0.0,) * 4)
        v = mr.step(u_c, y_meas, T_S)
        out.y.append(y)
        out.r.append(r)
        out.e1.append(mr.state.e1_m)
        out.eps.append(mr.state.eps_m)
        out.delta.append(mr.state.delta_hat)
        out.applied.append(mr.state.delta_applied)
        out.u_c.append(u_c)
        out.v.append(v)
        us = [deadzone(v, *DZ_TRUE), *us[:3]]
        y = sum(-a[i] * ys[i] + b[i] * us[i] for i in range(4))
        ys = [y, *ys[:3]]
    return out


def mb_error(delta: Delta) -> np.ndarray:
    """|(m_r, b_r, m_l, b_l) - truth| (slopes relative to the model)."""
    return np.abs(np.asarray(breakpoints(delta)) - np.array([M_R, B_R, M_L, B_L]))


# --- design --------------------------------------------------------------------------


@pytest.mark.parametrize("theta", [TABLE1_G1, TABLE1_G2], ids=["G1", "G2"])
def test_reference_filters_are_eq36_eq37(theta: Theta) -> None:
    f = design_filters(theta, 900.0, 20.0, T_S)
    assert all(abs(p) < 1.0 for p in f.closed_loop_poles)
    # Gm(1) = 1 (type-1 loop), H(1) = 0 (the PI integrator).
    assert sum(f.gm_num) / sum(f.den) == pytest.approx(1.0)
    assert abs(sum(f.h_num)) < 1e-18
    # Frequency-response identities Gm = CG/(1+CG), H = G/(1+CG) at a few points.
    for w in (0.5, 5.0, 50.0):
        z = np.exp(1j * w * T_S)
        zi = 1.0 / z
        g = sum(theta[4 + i] * zi ** (i + 1) for i in range(4)) / (
            1 + sum(theta[i] * zi ** (i + 1) for i in range(4))
        )
        c = 900.0 + 20.0 * T_S / (1 - zi)
        d = sum(x * zi**i for i, x in enumerate(f.den))
        assert sum(x * zi**i for i, x in enumerate(f.gm_num)) / d == pytest.approx(
            c * g / (1 + c * g)
        )
        assert sum(x * zi**i for i, x in enumerate(f.h_num)) / d == pytest.approx(g / (1 + c * g))


def test_unstable_reference_loop_is_rejected() -> None:
    with pytest.raises(ValueError, match="unstable"):
        MRADIC(MRADICParams(kp_v_m=1.0e6))


# --- the error signals ---------------------------------------------------------------


def test_with_the_true_deadzone_e1_vanishes() -> None:
    mr = MRADIC(MRADICParams(delta0=DELTA_TRUE, gamma=1e-12))
    run = closed_loop(mr, 8.0)
    assert max(abs(x) for x in run.e1) < 1e-10
    assert max(abs(x) for x in run.eps) < 1e-10


def test_eps_is_parameter_error_times_zeta_eq44() -> None:
    mr = MRADIC(MRADICParams(gamma=1e-12))  # delta0 = DELTA10, frozen
    run = closed_loop(mr, 8.0)
    pred = [
        sum((d[i] - DELTA_TRUE[i]) * z[i] for i in range(4))
        for d, z in zip(run.delta, run.zeta, strict=True)
    ]
    np.testing.assert_allclose(run.eps, pred, atol=1e-10)
    assert max(abs(x) for x in run.eps) > 1e-4  # the wrong inverse is visible


def test_reference_model_output_equals_gm_of_r_in_the_paper_loop() -> None:
    """y_m = Gm[y] + H[u_c] is the paper's Gm[r] when u_c = C[r - y]."""
    mr = MRADIC(MRADICParams(gamma=1e-12))
    run = closed_loop(mr, 6.0)
    f = mr.filters
    r_dev = np.asarray(run.r) - 0.1  # the model loop was initialised at rest at 0.1 m
    y_m_paper = lfilter(f.gm_num, f.den, r_dev) + 0.1
    y_m_ours = np.asarray(run.y) - np.asarray(run.e1)
    np.testing.assert_allclose(y_m_ours, y_m_paper, atol=1e-9)


# --- adaptation ----------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["continuous", "stepped"])
@pytest.mark.parametrize("theta", [TABLE1_G1, TABLE1_G2], ids=["G1", "G2"])
def test_sine_run_moves_estimates_toward_true_deadzone(mode: str, theta: Theta) -> None:
    mr = MRADIC(MRADICParams(theta=theta, update_mode=mode))  # type: ignore[arg-type]
    run = closed_loop(mr, 20.0, theta=theta, noise_m=2e-5, seed=1)
    before = mb_error(DELTA10)
    after = mb_error(run.applied[-1])
    # Every one of m_r, b_r, m_l, b_l is at least 40 % closer to the truth.
    assert np.all(after <= 0.6 * before), (before, after)


def test_without_signal_scaling_the_paper_gamma_barely_moves() -> None:
    mr = MRADIC(MRADICParams(signal_scale=1.0))
    run = closed_loop(mr, 20.0)
    assert np.max(np.abs(np.subtract(run.delta[-1], DELTA10))) < 0.01


def test_estimates_stay_bounded_under_noise() -> None:
    mr = MRADIC()
    run = closed_loop(mr, 60.0, noise_m=1e-4, seed=3)  # 0.1 mm noise + 12-bit ADC
    d0 = float(np.linalg.norm(np.subtract(DELTA10, DELTA_TRUE)))
    dist = [float(np.linalg.norm(np.subtract(d, DELTA_TRUE))) for d in run.delta]
    assert max(dist) < 1.2 * d0
    assert all(math.isfinite(x) for d in run.delta for x in d)
    assert max(abs(e) for e in np.subtract(run.r, run.y)) < 0.01


def test_estimates_bounded_with_noise_only_no_motion() -> None:
    mr = MRADIC()
    run = closed_loop(mr, 30.0, noise_m=1e-4, seed=4, ref=lambda t: 0.1)
    dist = [float(np.linalg.norm(np.subtract(d, DELTA10))) for d in run.delta]
    assert max(dist) < 1.0


# --- sigma-modification, Eq. (39) ----------------------------------------------------


@pytest.mark.parametrize(
    ("delta0", "expect_norm"),
    [
        ((2.0, 10.0, 2.0, -10.0), 10.0),  # M0 <= |d| < 2 M0: pulled back to M0
        ((3.0, 27.0, 3.0, -27.0), 10.0),  # |d| >= 2 M0: pulled back to M0
        ((1.2, 3.96, 1.6, -5.28), math.sqrt(1.2**2 + 3.96**2 + 1.6**2 + 5.28**2)),  # < M0
    ],
)
def test_sigma_modification_pulls_norm_back_to_m0(delta0: Delta, expect_norm: float) -> None:
    mr = MRADIC(MRADICParams(delta0=delta0))
    for _ in range(3):  # at rest: zeta = 0, no gradient, only the leakage
        mr.step(0.0, 0.1, T_S)
    norm = math.sqrt(sum(x * x for x in mr.delta_hat))
    assert norm == pytest.approx(expect_norm, abs=1e-6)


@pytest.mark.parametrize("n0", [5.0, 10.0, 12.0, 19.9, 20.0, 25.0, 100.0])
@pytest.mark.parametrize("dt", [1e-5, 1e-4, 5e-3])
def test_sigma_flow_matches_fine_integration(n0: float, dt: float) -> None:
    rate, m0 = 60.0 * 50.0, 10.0
    n = n0
    steps = 2000
    h = dt / steps
    for _ in range(steps):  # RK4 of n' = -rate * (sigma/sigma0) * n

        def f(x: float) -> float:
            s = 0.0 if x < m0 else (x / m0 - 1.0 if x < 2 * m0 else 1.0)
            return -rate * s * x

        k1 = f(n)
        k2 = f(n + 0.5 * h * k1)
        k3 = f(n + 0.5 * h * k2)
        k4 = f(n + h * k3)
        n += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
    exact = sigma_flow_norm(n0, rate, m0, dt)
    assert exact == pytest.approx(n, rel=1e-6)
    assert exact >= min(n0, m0)


# --- projection, stepped mode, clamp ---------------------------------------------------


@pytest.mark.parametrize(
    ("delta", "expected_mb"),
    [
        ((1.2, 3.96, 1.6, -5.28), (1.2, 3.3, 1.6, -3.3)),  # inside: unchanged
        ((0.01, 0.1, 9.0, -9.0), (0.2, 0.5, 5.0, -1.8)),  # slopes clamped first
        ((1.0, 20.0, 1.0, -20.0), (1.0, 10.0, 1.0, -10.0)),  # |b| <= b_max
        ((1.0, -1.0, 1.0, 1.0), (1.0, 0.05, 1.0, -0.05)),  # b_r > 0 > b_l
    ],
)
def test_projection_keeps_physical_estimates(delta: Delta, expected_mb: tuple[float, ...]) -> None:
    assert breakpoints(project(delta, MRADICParams())) == pytest.approx(expected_mb)


def test_stepped_mode_refreshes_only_after_hold_at_constant_sign() -> None:
    hold = 0.25
    mr = MRADIC(MRADICParams(update_mode="stepped", hold_s=hold))
    run = closed_loop(mr, 20.0)
    sign = np.sign(run.u_c)
    last_flip = -1.0
    last_change = -1.0
    n_changes = 0
    for k in range(1, len(run.applied)):
        t = k * T_S
        if sign[k] != sign[k - 1]:
            last_flip = t
        if run.applied[k] != run.applied[k - 1]:
            n_changes += 1
            assert t - last_flip >= hold - 1e-9
            assert t - last_change >= hold - 1e-9
            last_change = t
    assert 10 < n_changes <= 20.0 / hold
    assert mr.state.n_applied == n_changes
    # The adapted estimate itself moves every tick.
    moves = sum(run.delta[k] != run.delta[k - 1] for k in range(1, len(run.delta)))
    assert moves > 10 * n_changes


def test_continuous_mode_uses_the_estimate_every_tick() -> None:
    run = closed_loop(MRADIC(), 4.0)
    assert run.applied == run.delta


def test_inverse_output_clamped_to_valve_range() -> None:
    mr = MRADIC()
    assert mr.step(50.0, 0.1, T_S) == 10.0
    assert mr.step(-50.0, 0.1, T_S) == -10.0
    assert mr.step(0.0, 0.1, T_S) == 0.0


def test_reset_restores_initial_estimate() -> None:
    mr = MRADIC()
    closed_loop(mr, 4.0)
    assert mr.delta_hat != DELTA10
    mr.reset()
    assert mr.delta_hat == DELTA10
    assert not mr.state.initialised


@pytest.mark.parametrize(
    ("field_name", "value"),
    [
        ("gamma", 0.0),
        ("signal_scale", -1.0),
        ("update_mode", "sometimes"),
        ("m_min", 0.0),
        ("b_min_v", 20.0),
        ("delta0", (1.0, -1.0, 1.0, -1.0)),
        ("theta", (1.0,) * 7),
    ],
)
def test_params_validation_names_the_value(field_name: str, value: object) -> None:
    with pytest.raises(ValueError, match=field_name if field_name != "b_min_v" else "b_min"):
        MRADICParams(**{field_name: value})  # type: ignore[arg-type]


def test_eps_identity_holds_through_pi_and_valve_saturation() -> None:
    """Big step: the PI clamps at 10 V and the inverse output at the valve's 10 V."""
    mr = MRADIC(MRADICParams(gamma=1e-12))
    run = closed_loop(mr, 3.0, ref=lambda t: 0.1 if t < 0.5 else 0.19)
    assert max(run.v) == 10.0  # (10 + 3.96)/1.2 = 11.6 V was clamped
    assert max(run.u_c) == 10.0
    pred = [
        sum((d[i] - DELTA_TRUE[i]) * z[i] for i in range(4))
        for d, z in zip(run.delta, run.zeta, strict=True)
    ]
    np.testing.assert_allclose(run.eps, pred, atol=1e-10)
    # e1 = H[Delta u] (Eq. 37) with Delta u = u - (-delta_hat^T omega) of the *applied* v.
    d = DELTA10

    def dz_hat(v: float, uc: float) -> float:
        if uc > 0.0:
            return d[0] * v - d[1]
        return d[2] * v - d[3] if uc < 0.0 else 0.0

    du = [
        GAIN * deadzone(v, *DZ_TRUE) - dz_hat(v, uc) for v, uc in zip(run.v, run.u_c, strict=True)
    ]
    e1_expected = lfilter(mr.filters.h_num, mr.filters.den, du)
    np.testing.assert_allclose(run.e1, e1_expected, atol=1e-10)
