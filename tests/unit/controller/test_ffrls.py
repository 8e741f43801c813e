"""FFRLS identification, paper Eqs. (24)-(27) and Table 1."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.deadzone_inverse import deadzone, deadzone_delta
from controller.ffrls import FFRLS, FFRLSParams, identify, identify_with_deadzone, prbs
from paper.arx import TABLE1_G1, TABLE1_G2, nrmse_fit_percent, simulate_arx

ADC_LSB_M = 0.2 / 4096  # 12-bit ADC over the 200 mm stroke
T_S = 0.005


def quantise(y: np.ndarray) -> np.ndarray:
    return np.round(y / ADC_LSB_M) * ADC_LSB_M


def step_input(n: int, level_v: float = 7.0, at: int = 20) -> np.ndarray:
    u = np.zeros(n)
    u[at:] = level_v
    return u


def coeff_tolerance(theta: tuple[float, ...]) -> np.ndarray:
    """5 % of each coefficient, or 0.005 for small a_i / 5 % of max|b| for small b_i."""
    th = np.asarray(theta)
    b_floor = 0.05 * np.max(np.abs(th[4:]))
    return np.maximum(0.05 * np.abs(th), np.r_[[0.005] * 4, [b_floor] * 4])


def test_simulate_arx_first_order_by_hand() -> None:
    # y(k) = 0.5 y(k-1) + 2 u(k-1): from rest, u = [1, 1, 0, 0].
    theta = (-0.5, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0)
    y = simulate_arx(theta, [1.0, 1.0, 0.0, 0.0], y0=0.0)
    np.testing.assert_allclose(y, [0.0, 2.0, 3.0, 1.5])


def test_simulate_arx_offsets_by_y0() -> None:
    y = simulate_arx(TABLE1_G1, step_input(50), y0=0.1)
    assert y[0] == pytest.approx(0.1)
    np.testing.assert_allclose(y - 0.1, simulate_arx(TABLE1_G1, step_input(50), 0.0), atol=1e-15)


@pytest.mark.parametrize(
    ("y", "y_hat", "fit"),
    [
        ([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], 100.0),
        ([1.0, 2.0, 3.0], [2.0, 2.0, 2.0], 0.0),  # the mean is 0 %
        ([0.0, 2.0], [0.0, 1.0], 100.0 * (1.0 - 1.0 / math.sqrt(2.0))),
    ],
)
def test_nrmse_fit_by_hand(y: list[float], y_hat: list[float], fit: float) -> None:
    assert nrmse_fit_percent(y, y_hat) == pytest.approx(fit)


def test_nrmse_rejects_constant_output() -> None:
    with pytest.raises(ValueError, match="constant"):
        nrmse_fit_percent([1.0, 1.0], [1.0, 1.0])


def test_recursive_update_builds_eq25_regressor() -> None:
    est = FFRLS()
    for u, y in [(1.0, 0.1), (2.0, 0.2), (3.0, 0.3), (4.0, 0.4), (5.0, 0.5)]:
        est.update(u, y)
    # After the call with (u(k-1)=5, y(k)=0.5): next H holds y(k..k-3), u(k-1..k-4).
    np.testing.assert_allclose(est.regressor, [-0.5, -0.4, -0.3, -0.2, 5.0, 4.0, 3.0, 2.0])


KNOWN = (-0.6, 0.2, -0.05, 0.01, 1.0, 0.5, -0.3, 0.2)  # stable, well conditioned


@pytest.mark.parametrize("theta", [KNOWN, TABLE1_G1, TABLE1_G2], ids=["known", "G1", "G2"])
def test_noise_free_prbs_recovers_theta_to_1e6(theta: tuple[float, ...]) -> None:
    u = prbs(1000, seed=1)
    y = simulate_arx(theta, u, y0=0.1)
    res = identify(u, y, lam=0.995)
    np.testing.assert_allclose(res.theta, theta, rtol=0.0, atol=1e-6)
    assert res.fit_percent > 99.99


def test_recursive_class_on_raw_si_data() -> None:
    """The online class, no normalisation, well-conditioned model."""
    rng = np.random.default_rng(3)
    u = rng.normal(0.0, 1.0, 600)
    y = simulate_arx(KNOWN, u, 0.0)
    est = FFRLS(FFRLSParams(lam=0.99))
    for k in range(1, len(u)):
        est.update(float(u[k - 1]), float(y[k]))
    np.testing.assert_allclose(est.theta, KNOWN, atol=1e-6)


@pytest.mark.parametrize(
    ("name", "theta", "excitation"),
    [
        ("G1 7V step", TABLE1_G1, "step"),
        ("G2 7V step", TABLE1_G2, "step"),
        ("G1 PRBS", TABLE1_G1, "prbs"),
        ("G2 PRBS", TABLE1_G2, "prbs"),
    ],
)
def test_table1_identified_within_5_percent(
    name: str, theta: tuple[float, ...], excitation: str
) -> None:
    """Noise-free records (with a 12-bit ADC the a_i of a step are ill-conditioned)."""
    n = 360  # 1.8 s: the 7 V step reaches ~0.18 m, inside the 0.2 m stroke
    u = step_input(n) if excitation == "step" else prbs(n, seed=2)
    y = simulate_arx(theta, u, 0.0 if excitation == "step" else 0.1)
    res = identify(u, y, lam=0.995)
    err = np.abs(np.asarray(res.theta) - np.asarray(theta))
    assert np.all(err <= coeff_tolerance(theta)), (name, res.theta)
    assert res.fit_percent >= 98.9


@pytest.mark.parametrize("theta", [TABLE1_G1, TABLE1_G2], ids=["G1", "G2"])
def test_table1_step_with_adc_quantisation_fits_like_the_paper(theta: tuple[float, ...]) -> None:
    u = step_input(360)
    res = identify(u, quantise(simulate_arx(theta, u, 0.0)), lam=0.995)
    assert res.fit_percent >= 98.9  # paper: 98.9 % / 98.84 %


def test_covariance_guard_bounds_p_without_excitation() -> None:
    params = FFRLSParams(lam=0.995, p0=1.0e6, p_max=1.0e8)
    est = FFRLS(params)
    for _ in range(5000):  # constant regressor: excites one direction only
        est.update(1.0, 0.0)
    tr = float(np.trace(est.P))
    assert math.isfinite(tr)
    assert tr <= 8 * params.p_max * (1 + 1e-12)
    assert est.n_trace_resets > 0  # 1e6 / 0.995**5000 would be ~1e17


def test_prbs_is_seeded_outside_deadzone_and_balanced() -> None:
    a = prbs(4000, seed=7)
    b = prbs(4000, seed=7)
    c = prbs(4000, seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all((np.abs(a) >= 4.0) & (np.abs(a) <= 8.0))
    # Volt-sample sum stays within one segment (8 V * 60 samples): no drift.
    assert np.max(np.abs(np.cumsum(a))) <= 8.0 * 60 + 1e-9
    assert np.count_nonzero(np.diff(np.sign(a))) > 20


@pytest.mark.parametrize(
    "kwargs",
    [{"n": 0}, {"level_min_v": 5.0, "level_max_v": 4.0}, {"min_hold": 0}],
)
def test_prbs_rejects_bad_arguments(kwargs: dict[str, float]) -> None:
    args: dict[str, float] = {"n": 100, "seed": 0}
    args.update(kwargs)
    with pytest.raises(ValueError):
        prbs(**args)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("field", "value"), [("lam", 0.0), ("lam", 1.5), ("p0", -1.0), ("p_max", 1.0)]
)
def test_params_validation_names_the_value(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=field):
        FFRLSParams(**{field: value})


# --- identification through a valve dead-zone ---------------------------------------

DZ_TRUE = (1.0, 2.8, 1.1, -3.0)  # m_r, b_r, m_l, b_l
GAIN = 7.0 / deadzone(7.0, *DZ_TRUE)  # keeps the plant's 7 V response = Table 1


def dz_plant(theta: tuple[float, ...], v: np.ndarray, y0: float) -> np.ndarray:
    th = np.asarray(theta, dtype=float).copy()
    th[4:] *= GAIN
    return simulate_arx(th, [deadzone(float(x), *DZ_TRUE) for x in v], y0)


def closed_loop_error(theta: tuple[float, ...], dz: object, n: int = 1600) -> np.ndarray:
    """PI (paper gains) sine tracking error of 'ARX behind dz': the validation data."""
    a, b = theta[:4], theta[4:]
    ys, us = [0.1] * 4, [0.0] * 4
    y, integ, out = 0.1, 0.0, []
    for k in range(n):
        e = 0.1 + 0.05 * math.sin(0.25 * math.pi * k * T_S) - y
        integ += 20.0 * T_S * e
        v = min(max(900.0 * e + integ, -10.0), 10.0)
        out.append(e)
        us = [dz(v), *us[:3]]  # type: ignore[operator]
        y = sum(-a[i] * ys[i] + b[i] * us[i] for i in range(4))
        ys = [y, *ys[:3]]
    return np.asarray(out)


@pytest.mark.parametrize("theta", [TABLE1_G1, TABLE1_G2], ids=["G1", "G2"])
@pytest.mark.parametrize("seed", [1, 2])
def test_prbs_with_deadzone_regressor_beats_7v_step(theta: tuple[float, ...], seed: int) -> None:
    true_plant = np.asarray(theta, dtype=float).copy()
    true_plant[4:] *= GAIN
    e_true = closed_loop_error(tuple(true_plant), lambda v: deadzone(v, *DZ_TRUE))

    u_step = step_input(360)
    step = identify(u_step, quantise(dz_plant(theta, u_step, 0.0)))
    v = prbs(1000, seed=seed, min_hold=5, max_hold=40)
    dzid = identify_with_deadzone(v, quantise(dz_plant(theta, v, 0.1)))

    # Break-points: the step has no information at all about them.
    m_r, mb_r, m_l, mb_l = dzid.delta
    assert mb_r / m_r == pytest.approx(DZ_TRUE[1], abs=0.2)
    assert mb_l / m_l == pytest.approx(DZ_TRUE[3], abs=0.2)
    # Validation: closed-loop PI sine tracking error predicted by each model.
    fit_step = nrmse_fit_percent(e_true, closed_loop_error(step.theta, lambda v: v))
    fit_dz = nrmse_fit_percent(
        e_true, closed_loop_error(dzid.theta, lambda v: deadzone_delta(v, dzid.delta))
    )
    assert fit_dz > 90.0
    assert fit_dz > fit_step + 30.0


def test_deadzone_identification_exact_without_noise() -> None:
    v = prbs(600, seed=4, min_hold=5, max_hold=40)
    res = identify_with_deadzone(v, dz_plant(TABLE1_G1, v, 0.1))
    # Normalised so DZ_hat(7) = 7: theta is Table 1 and delta the scaled truth.
    np.testing.assert_allclose(res.theta, TABLE1_G1, atol=1e-6)
    m_r, b_r, m_l, b_l = DZ_TRUE
    np.testing.assert_allclose(
        res.delta, [GAIN * m_r, GAIN * m_r * b_r, GAIN * m_l, GAIN * m_l * b_l], rtol=1e-5
    )
    assert res.rank1_ratio < 1e-6


def test_deadzone_identification_needs_levels_outside_the_band() -> None:
    with pytest.raises(ValueError, match="nonzero"):
        identify_with_deadzone(np.zeros(100), np.zeros(100))
