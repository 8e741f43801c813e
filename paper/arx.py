"""The paper's identified plant models (Table 1) and the period they are discrete at.

4th-order ARX, Eqs. (24)-(25), input ``u`` in V, output ``y`` in m, sample
period T = 5 ms (``PAPER_PERIOD_S``, the controller's period too)::

    A(q) y = B(q) u,  A = 1 + a1 q^-1 + ... + a4 q^-4,  B = b1 q^-1 + ... + b4 q^-4
    theta = [a1, a2, a3, a4, b1, b2, b3, b4]

Table 1 of the paper, with a14 = +0.0761 (the printed -0.0761 puts a pole at
z = 1.12; with + G1 has its integrator at z = 1 like G2), is ``TABLE1_G1`` and
``TABLE1_G2``. Both sides use them: the emulator's ``arx`` plant mode runs
them, the controller's reference model and identification check start from
them. Nothing here knows either side.

A discrete model is only meaningful at the period it was identified at: the
Table 1 models are discrete at ``PAPER_PERIOD_S``. :func:`resample_arx`
turns a model identified at one period into the model of the same plant at
another, for a controller that runs at that other period (zero-order hold:
the input held over each period, as a DAC holds it).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
Theta = tuple[float, float, float, float, float, float, float, float]

ORDER = 4
N_THETA = 2 * ORDER

TABLE1_G1: Theta = (-1.118, 0.1751, -0.1332, 0.0761, 4.437e-5, 1.81e-5, 1.099e-6, -6.873e-7)
TABLE1_G2: Theta = (-1.003, 0.03041, -0.01021, -0.0172, 5.795e-5, 1.504e-6, -1.342e-5, 3.025e-5)
PAPER_PERIOD_S = 0.005


def simulate_arx(theta: ArrayLike, u: ArrayLike, y0: float = 0.0) -> FloatArray:
    """Pure simulation of A(q) y = B(q) u from rest at y0 (u before k=0 is 0).

    Uses only the model's own past outputs (not measured ones), so errors
    accumulate: this is what the paper's Figure 4 "fit" compares against.
    Returns y_hat with y_hat[0] = y0 and len(y_hat) == len(u).
    """
    th = np.asarray(theta, dtype=np.float64)
    if th.shape != (N_THETA,):
        raise ValueError(f"theta must have {N_THETA} entries, got shape {th.shape}")
    uu = np.asarray(u, dtype=np.float64)
    a = [float(x) for x in th[:ORDER]]
    b = [float(x) for x in th[ORDER:]]
    n = uu.shape[0]
    # Deviation form: the rest state y0 is a steady state only for
    # integrating models; for others start from deviation 0 around y0.
    ys = [0.0] * ORDER
    us = [0.0] * ORDER
    out = np.empty(n, dtype=np.float64)
    ul = uu.tolist()
    for k in range(n):
        yk = 0.0
        for i in range(ORDER):
            yk += -a[i] * ys[i] + b[i] * us[i]
        out[k] = yk + y0
        ys = [yk, *ys[:-1]]
        us = [ul[k], *us[:-1]]
    return out


def _is_whole(x: float) -> bool:
    return abs(x - round(x)) < 1e-9 and round(x) >= 1


def resample_arx(theta: tuple[float, ...], from_period_s: float, to_period_s: float,
                 name: str = "theta") -> Theta:
    """The ARX model of ``theta`` (discrete at ``from_period_s``) at ``to_period_s``.

    Zero-order-hold resampling. With the model as a state-space system
    (A, B, C) and the augmented matrix M = [[A, B], [0, 1]] (M = expm(Mc T1)
    for the ZOH continuous equivalent Mc, what ``d2c`` computes), the model
    at T2 is M^(T2/T1) = expm(Mc T2) (``c2d`` of that equivalent), C unchanged.
    An integer ratio T2/T1 is the exact lifting M^n, which needs no continuous
    equivalent and holds for any poles. A fractional ratio needs the
    equivalent, which a pole on the negative real axis (or at 0) does not
    have (it alternates sign every sample: no real continuous mode does);
    such a model is refused with a ``ValueError`` naming the pole: identify
    at the new period instead. The result has the same 4th-order ARX form.
    """
    # imported here: scipy costs start-up, and only a resampling needs it
    from scipy.linalg import fractional_matrix_power

    th = np.asarray(theta, dtype=np.float64)
    if th.shape != (N_THETA,) or not np.all(np.isfinite(th)):
        raise ValueError(f"{name} must be {N_THETA} finite numbers, got {tuple(theta)}")
    for what, period in (("from_period_s", from_period_s), ("to_period_s", to_period_s)):
        if not (np.isfinite(period) and period > 0.0):
            raise ValueError(f"{what} must be finite and > 0, got {period}")
    ratio = to_period_s / from_period_s
    if abs(ratio - 1.0) < 1e-12:
        return (float(th[0]), float(th[1]), float(th[2]), float(th[3]),
                float(th[4]), float(th[5]), float(th[6]), float(th[7]))
    # controllable canonical form of B(z)/A(z) (scipy.signal.tf2ss's)
    a = np.eye(ORDER, k=-1)
    a[0, :] = -th[:ORDER]
    b = np.zeros((ORDER, 1))
    b[0, 0] = 1.0
    c = th[ORDER:].reshape(1, ORDER)
    m = np.zeros((ORDER + 1, ORDER + 1))
    m[:ORDER, :ORDER] = a
    m[:ORDER, ORDER:] = b
    m[ORDER, ORDER] = 1.0
    if _is_whole(ratio):
        m2 = np.linalg.matrix_power(m, round(ratio))
    else:
        for p in np.linalg.eigvals(a):
            if abs(p.imag) < 1e-9 and p.real <= 1e-9:
                raise ValueError(
                    f"{name} has a pole at z = {p.real:.4g}: no zero-order-hold continuous "
                    f"equivalent, so it cannot be resampled from {from_period_s * 1e3:g} ms "
                    f"to {to_period_s * 1e3:g} ms; identify the rig at {to_period_s * 1e3:g} ms")
        m2 = np.real_if_close(fractional_matrix_power(m, ratio), tol=1e6)
        if np.iscomplexobj(m2):  # pragma: no cover - excluded by the pole check above
            raise ValueError(f"{name} has no real zero-order-hold equivalent")
    a2, b2 = m2[:ORDER, :ORDER], m2[:ORDER, ORDER:]
    # the transfer function of (a2, b2, c, 0), as scipy.signal.ss2tf, without its
    # warning about the numerator's leading zero: both polynomials are monic
    den = np.real(np.poly(a2))
    num = np.real(np.poly(a2 - b2 @ c)) - den
    out = np.r_[den[1:], num[1:]]
    return (float(out[0]), float(out[1]), float(out[2]), float(out[3]),
            float(out[4]), float(out[5]), float(out[6]), float(out[7]))


def velocity_gain(theta: tuple[float, ...], period_s: float = PAPER_PERIOD_S) -> float:
    """Steady velocity per volt, (m/s)/V, of an integrating ARX model: B(1) / (T A'(1)).

    A(q) = (1 - q) A'(q) with q = z^-1, so A'(1) = -(a1 + 2 a2 + 3 a3 + 4 a4).
    """
    a, b = theta[:4], theta[4:]
    a_prime_1 = -(a[0] + 2.0 * a[1] + 3.0 * a[2] + 4.0 * a[3])
    if a_prime_1 == 0.0:
        raise ValueError(f"theta={theta} has a double integrator; no velocity gain")
    return float(sum(b)) / (period_s * a_prime_1)


def nrmse_fit_percent(y: ArrayLike, y_hat: ArrayLike) -> float:
    """Fit = 100 (1 - ||y - y_hat|| / ||y - mean(y)||), in percent."""
    yy = np.asarray(y, dtype=np.float64)
    yh = np.asarray(y_hat, dtype=np.float64)
    if yy.shape != yh.shape:
        raise ValueError(f"y and y_hat shapes differ: {yy.shape} vs {yh.shape}")
    den = float(np.linalg.norm(yy - yy.mean()))
    if den == 0.0:
        raise ValueError("y is constant; the NRMSE fit is undefined")
    return 100.0 * (1.0 - float(np.linalg.norm(yy - yh)) / den)
