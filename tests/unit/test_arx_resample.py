"""paper.arx.resample_arx against scipy: the ZOH model of a continuous plant at one
period, resampled, is scipy's ZOH model of the same plant at the other period."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from paper.arx import TABLE1_G1, TABLE1_G2, resample_arx, velocity_gain


def plant_theta(period_s: float) -> tuple[float, ...]:
    """An integrating 4th-order plant like one axis (velocity gain 0.015 (m/s)/V, a
    spool lag of 6 ms, a load resonance at 60 rad/s), ZOH-sampled by scipy."""
    k, tau, wn, zeta = 0.015, 0.006, 60.0, 0.3
    num = [k * wn * wn]
    den = np.polymul([tau, 1.0, 0.0], [1.0, 2.0 * zeta * wn, wn * wn])
    numd, dend, _ = signal.cont2discrete((num, den), period_s, method="zoh")
    numd = np.ravel(numd) / dend[0]
    dend = np.ravel(dend) / dend[0]
    assert abs(numd[0]) < 1e-12  # strictly proper: b1 z^-1 + ... + b4 z^-4
    return (*dend[1:], *numd[1:])


@pytest.mark.parametrize(("t1", "t2"), [(0.005, 0.002), (0.005, 0.010), (0.002, 0.005),
                                        (0.005, 0.001), (0.005, 0.020), (0.010, 0.003)])
def test_resampling_a_zoh_model_is_scipys_zoh_model_at_the_other_period(
        t1: float, t2: float) -> None:
    got = np.array(resample_arx(plant_theta(t1), t1, t2))
    want = np.array(plant_theta(t2))
    np.testing.assert_allclose(got[:4], want[:4], rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(got[4:], want[4:], rtol=1e-6, atol=1e-14)
    assert velocity_gain(tuple(got), t2) == pytest.approx(0.015, rel=1e-6)


def test_the_same_period_is_the_model_itself() -> None:
    assert resample_arx(TABLE1_G1, 0.005, 0.005) == TABLE1_G1


def test_table1_g1_goes_to_2_ms_and_back() -> None:
    there = resample_arx(TABLE1_G1, 0.005, 0.002)
    back = resample_arx(there, 0.002, 0.005)
    np.testing.assert_allclose(back, TABLE1_G1, rtol=1e-9, atol=1e-12)
    # the integrator stays at z = 1, the velocity gain is the plant's at any period
    assert sum(there[:4]) == pytest.approx(-1.0, abs=1e-9)
    assert velocity_gain(there, 0.002) == pytest.approx(velocity_gain(TABLE1_G1, 0.005),
                                                        rel=1e-6)


def test_a_whole_multiple_is_the_lifted_model_whatever_its_poles() -> None:
    """G2 has a real pole at z = -0.222 (no continuous equivalent), but at 10 ms with
    the input held over two of its 5 ms samples it is exact: scipy's dlsim of both."""
    th10 = resample_arx(TABLE1_G2, 0.005, 0.010)
    rng = np.random.default_rng(1)
    u10 = rng.uniform(-7.0, 7.0, 200)
    sys5 = (np.asarray(TABLE1_G2[4:]), np.r_[1.0, TABLE1_G2[:4]], 0.005)
    sys10 = (np.asarray(th10[4:]), np.r_[1.0, th10[:4]], 0.010)
    _, y5 = signal.dlsim(sys5, np.repeat(u10, 2))
    _, y10 = signal.dlsim(sys10, u10)
    np.testing.assert_allclose(y10.ravel(), y5.ravel()[::2], rtol=1e-9, atol=1e-12)


def test_a_negative_real_pole_cannot_go_to_a_fractional_period() -> None:
    with pytest.raises(ValueError, match=r"theta2 has a pole at z = -0\.2221.*cannot be "
                                         r"resampled from 5 ms to 2 ms; identify the rig at 2 ms"):
        resample_arx(TABLE1_G2, 0.005, 0.002, name="theta2")


@pytest.mark.parametrize(("theta", "t1", "t2", "word"), [
    ((1.0,) * 7, 0.005, 0.002, "8 finite numbers"),
    (TABLE1_G1, 0.0, 0.002, "from_period_s"),
    (TABLE1_G1, 0.005, float("nan"), "to_period_s"),
])
def test_bad_arguments_are_value_errors(theta: tuple[float, ...], t1: float, t2: float,
                                        word: str) -> None:
    with pytest.raises(ValueError, match=word):
        resample_arx(theta, t1, t2)
