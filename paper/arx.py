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
