"""Forgetting-factor recursive least squares (FFRLS), paper Eqs. (24)-(27).

Model (4th-order ARX, Eq. 24-25), input ``u`` in V, output ``y`` in m,
one sample per control period T (the paper's 5 ms; the recursion itself knows
no time: the model is discrete at the period of its record, which the caller
states with it, ``paper.arx.resample_arx`` moves it to another)::

    y(k) = H(k)^T theta
    H(k) = [-y(k-1), -y(k-2), -y(k-3), -y(k-4), u(k-1), u(k-2), u(k-3), u(k-4)]
    theta = [a1, a2, a3, a4, b1, b2, b3, b4]

i.e. A(q) y = B(q) u with A = 1 + a1 q^-1 + ... + a4 q^-4 and
B = b1 q^-1 + ... + b4 q^-4. Update, Eq. (27)::

    K(k)     = P(k-1) H(k) / (lambda + H(k)^T P(k-1) H(k))
    theta(k) = theta(k-1) + K(k) (y(k) - H(k)^T theta(k-1))
    P(k)     = (I - K(k) H(k)^T) P(k-1) / lambda

Under poor excitation (e.g. the ramp after a step) dividing by lambda
inflates P in the unexcited directions ("covariance wind-up"); here P is
symmetrised every step and rescaled whenever trace(P)/n exceeds ``p_max``
so it cannot blow up.

Table 1 of the paper (``TABLE1_G1``, ``TABLE1_G2``), the period and the ARX
model's own helpers (``simulate_arx``, ``nrmse_fit_percent``,
``velocity_gain``) live in :mod:`paper.arx`, which the emulator's ARX plant
imports too.

Batch helpers: ``identify`` (runs the recursion over a record and reports
the NRMSE fit of the *simulated*, not one-step-predicted, model) and a
seeded PRBS generator whose levels stay outside the valve dead-zone.

Identification through the dead-zone. A 7 V step stays on the right branch
of Eq. (20), where DZ is affine, so the 8-parameter ARX of a step is exact
up to the gain DZ(7)/7 (the paper's convention: the identified model
absorbs it, and the dead-zone slopes relative to that model are
m * 7/DZ(7)); but the step says nothing about b_r, b_l or the left side,
and with a 12-bit ADC its a_i are ill-conditioned (the normalised
regressor's smallest singular value is ~3e-5). A sign-switching PRBS fed
to the *plain* ARX is worse, not better: the sign-dependent offset
-m_s b_s of the dead-zone biases the fit. ``identify_with_deadzone`` puts
the dead-zone regressor of Eq. (30) into the FFRLS regression and recovers
both the ARX part and delta from a PRBS (tests/unit/controller/test_ffrls.py
shows it beats the step model on closed-loop validation data).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from paper.arx import (
    N_THETA,
    ORDER,
    Theta,
    nrmse_fit_percent,
    simulate_arx,
)
from paper.checks import require_positive

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class FFRLSParams:
    lam: float = 0.995
    """Forgetting factor lambda, 0 < lambda <= 1 (memory ~ 1/(1-lambda) samples)."""
    p0: float = 1.0e12
    """Initial covariance P0 = p0 * I. Large because the prior's weight 1/p0
    must stay below the smallest squared singular value of the (normalised)
    regressor: ~1e-9 for a 7 V step into the Table 1 models."""
    p_max: float = 1.0e13
    """Covariance guard: P is rescaled whenever trace(P)/n exceeds p_max."""

    def __post_init__(self) -> None:
        if not (0.0 < self.lam <= 1.0):
            raise ValueError(f"lam must be in (0, 1], got {self.lam}")
        require_positive("p0", self.p0)
        if not (math.isfinite(self.p_max) and self.p_max >= self.p0):
            raise ValueError(f"p_max must be finite and >= p0 = {self.p0}, got {self.p_max}")


class FFRLS:
    """Recursive estimator, Eq. (27), for any regressor length ``n_params``.

    ARX use (the paper's, ``n_params == 8``): call ``update(u_km1, y_k)`` once
    per sample with the input applied during the previous period u(k-1) and
    the new output y(k); the regressor history H(k) of Eq. (25) is kept here.
    Other linear-in-theta models call ``update_regressor(h, y_k)``.
    """

    def __init__(
        self,
        params: FFRLSParams | None = None,
        theta0: ArrayLike | None = None,
        n_params: int = N_THETA,
    ) -> None:
        self.params = params if params is not None else FFRLSParams()
        if n_params < 1:
            raise ValueError(f"n_params must be >= 1, got {n_params}")
        self.n_params = n_params
        self._theta0 = (
            np.zeros(n_params) if theta0 is None else np.asarray(theta0, dtype=np.float64).copy()
        )
        if self._theta0.shape != (n_params,):
            raise ValueError(f"theta0 must have {n_params} entries, got shape {self._theta0.shape}")
        self.reset()

    def reset(self, y0: float = 0.0, u0: float = 0.0) -> None:
        """Start again; the ARX history is filled with a rest state (y0, u0)."""
        self.theta: FloatArray = self._theta0.copy()
        self.P: FloatArray = np.eye(self.n_params) * self.params.p0
        self._h: FloatArray = np.array([-y0] * ORDER + [u0] * ORDER, dtype=np.float64)
        self.n_updates = 0
        self.n_trace_resets = 0

    @property
    def regressor(self) -> FloatArray:
        """ARX regressor H(k) (Eq. 25) of the last ``update``."""
        return self._h.copy()

    def update(self, u_km1: float, y_k: float) -> float:
        """ARX step: shift u(k-1) into H(k), update theta with y(k).

        Returns the a-priori prediction error y(k) - H(k)^T theta(k-1).
        """
        if self.n_params != N_THETA:
            raise ValueError(f"update() is the ARX-{ORDER} form; n_params is {self.n_params}")
        h = self._h
        # H(k) = [-y(k-1..k-4), u(k-1..k-4)]: outputs were shifted last call.
        h[ORDER + 1 :] = h[ORDER : N_THETA - 1].copy()
        h[ORDER] = u_km1
        err = self.update_regressor(h, y_k)
        h[1:ORDER] = h[0 : ORDER - 1].copy()
        h[0] = -y_k
        return err

    def update_regressor(self, h: FloatArray, y_k: float) -> float:
        """Eq. (27) for a given regressor; returns the a-priori error."""
        lam = self.params.lam
        P = self.P
        ph = P @ h
        denom = lam + float(h @ ph)
        k = ph / denom
        err = y_k - float(h @ self.theta)
        self.theta = self.theta + k * err
        P = (P - np.outer(k, ph)) / lam
        P = 0.5 * (P + P.T)
        # Covariance guard: without excitation P grows by 1/lambda per step.
        tr_max = self.params.p_max * self.n_params
        tr = float(np.trace(P))
        if tr > tr_max:
            P *= tr_max / tr
            self.n_trace_resets += 1
        self.P = P
        self.n_updates += 1
        return err


@dataclass(frozen=True)
class IdentResult:
    theta: Theta
    fit_percent: float
    """NRMSE fit of ``simulate_arx(theta, u, y[0])`` against ``y``."""
    n_trace_resets: int = 0


def _check_record(u: FloatArray, y: FloatArray, n_min: int) -> None:
    if u.shape != y.shape or u.ndim != 1:
        raise ValueError(f"u and y must be 1-D of equal length, got {u.shape} and {y.shape}")
    if u.shape[0] <= n_min:
        raise ValueError(f"need more than {n_min} samples, got {u.shape[0]}")


def _rms(x: FloatArray) -> float:
    return float(np.sqrt(np.mean(x * x)))


def identify(
    u: ArrayLike,
    y: ArrayLike,
    lam: float = 0.995,
    *,
    p0: float = 1.0e12,
    normalise: bool = True,
) -> IdentResult:
    """Run FFRLS over a record (u[k] applied during period k, y[k] sampled at k).

    With ``normalise`` the recursion runs on u/u_scale and (y - y[0])/y_scale
    (RMS scales) so that P0 = p0*I suits both the volt and the metre
    columns; theta is mapped back (b_i scale by y_scale/u_scale, a_i do not).
    The record is assumed to start at rest at (y[0], u = 0); y - y[0] obeys
    the same ARX equation for the integrating models of Table 1.
    """
    uu = np.asarray(u, dtype=np.float64)
    yy = np.asarray(y, dtype=np.float64)
    _check_record(uu, yy, N_THETA)
    y_dev = yy - yy[0]
    u_scale = _rms(uu) if normalise else 1.0
    y_scale = _rms(y_dev) if normalise else 1.0
    if u_scale == 0.0 or y_scale == 0.0:
        raise ValueError("u or y carries no excitation (all zero)")
    us = (uu / u_scale).tolist()
    ys = (y_dev / y_scale).tolist()
    est = FFRLS(FFRLSParams(lam=lam, p0=p0, p_max=max(10.0 * p0, 1.0e13)))
    for k in range(1, len(us)):
        est.update(us[k - 1], ys[k])
    th = est.theta.copy()
    th[ORDER:] *= y_scale / u_scale
    theta = _as_theta(th)
    fit = nrmse_fit_percent(yy, simulate_arx(th, uu, float(yy[0])))
    return IdentResult(theta=theta, fit_percent=fit, n_trace_resets=est.n_trace_resets)


def _as_theta(th: FloatArray) -> Theta:
    t = [float(x) for x in th]
    return (t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7])


@dataclass(frozen=True)
class DeadZoneIdentResult:
    theta: Theta
    """ARX model of the linear part, scaled so that ``DZ_hat(v_ref) = v_ref``
    (the same convention as a ``v_ref`` step identification, Table 1)."""
    delta: tuple[float, float, float, float]
    """Dead-zone (m_r, m_r*b_r, m_l, m_l*b_l) relative to ``theta``."""
    rank1_ratio: float
    """sigma2/sigma1 of the input-coefficient matrix: ~0 when the data fit
    the dead-zone-behind-ARX structure, larger when they do not."""


def identify_with_deadzone(
    v: ArrayLike,
    y: ArrayLike,
    lam: float = 0.995,
    *,
    p0: float = 1.0e12,
    v_ref: float = 7.0,
) -> DeadZoneIdentResult:
    """Identify ARX-behind-dead-zone from valve commands outside the band.

    A plain 8-parameter ARX fitted to a sign-switching excitation through a
    dead-zone is biased: beyond the break-points DZ(v) = m_s (v - b_s) has a
    sign-dependent offset the ARX cannot represent (a 7 V step avoids this by
    staying on one branch, but then tells nothing about b_r, b_l or the left
    side). Here the dead-zone's linear parameterisation, Eq. (30), is put
    into the regression (over-parameterised Hammerstein ARX)::

        A(q) y = B(q)[-delta^T omega]
               = sum_i c1_i w1(k-i) + c2_i chi(k-i) + c3_i w3(k-i) + c0

    with w1 = -chi v, w3 = (chi - 1) v (chi from the sign of v), c1 = -m_r b,
    c2 = -(m_r b_r - m_l b_l) b, c3 = -m_l b and c0 = -m_l b_l sum(b)
    (17 parameters; chi and 1 - chi are collinear, hence the constant c0).
    The FFRLS recursion runs on RMS-normalised columns; a rank-1
    factorisation (SVD) of [c1; c2; c3] gives b and (m_r, m_r b_r - m_l b_l,
    m_l); c0 gives m_l b_l. Every |v| must exceed the break-points (use
    ``prbs`` with level_min_v above them).
    """
    vv = np.asarray(v, dtype=np.float64)
    yy = np.asarray(y, dtype=np.float64)
    n_p = ORDER + 3 * ORDER + 1
    _check_record(vv, yy, n_p)
    if np.any(vv == 0.0):
        raise ValueError("v must be nonzero everywhere (levels outside the dead-zone)")
    chi = (vv > 0.0).astype(np.float64)
    cols = np.stack([-chi * vv, chi, (chi - 1.0) * vv])  # w1, w2 = chi, w3
    y_dev = yy - yy[0]
    y_scale = _rms(y_dev)
    c_scale = np.array([_rms(c) or 1.0 for c in cols])
    if y_scale == 0.0:
        raise ValueError("y carries no excitation (constant)")
    ys = y_dev / y_scale
    cs = cols / c_scale[:, None]
    est = FFRLS(FFRLSParams(lam=lam, p0=p0, p_max=max(10.0 * p0, 1.0e13)), n_params=n_p)
    h = np.zeros(n_p)
    for k in range(ORDER, vv.shape[0]):
        h[:ORDER] = -ys[k - 1 : k - ORDER - 1 : -1] if k > ORDER else -ys[k - 1 :: -1][:ORDER]
        for j in range(3):
            seg = cs[j, k - ORDER : k][::-1]
            h[ORDER + j * ORDER : ORDER + (j + 1) * ORDER] = seg
        h[-1] = 1.0
        est.update_regressor(h, float(ys[k]))
    th = est.theta
    a = th[:ORDER]
    c = th[ORDER : ORDER + 3 * ORDER].reshape(3, ORDER) * (y_scale / c_scale[:, None])
    c0 = float(th[-1]) * y_scale
    uu, sv, vt = np.linalg.svd(c)
    d = -uu[:, 0] * sv[0]  # (m_r, m_r b_r - m_l b_l, m_l) * scale
    b = vt[0].copy()
    if d[0] < 0.0:
        d, b = -d, -b
    b_sum = float(b.sum())
    if b_sum == 0.0:
        raise ValueError("identified input polynomial has zero DC gain")
    mb_l = -c0 / b_sum
    delta = np.array([d[0], d[1] + mb_l, d[2], mb_l])
    # Fix the free scale between B and delta: DZ_hat(v_ref) = v_ref.
    g = (delta[0] * v_ref - delta[1]) / v_ref
    if g <= 0.0:
        raise ValueError(f"identified right branch does not pass v_ref = {v_ref} V")
    delta /= g
    b *= g
    theta = _as_theta(np.concatenate([a, b]))
    dl = (float(delta[0]), float(delta[1]), float(delta[2]), float(delta[3]))
    return DeadZoneIdentResult(theta=theta, delta=dl, rank1_ratio=float(sv[1] / sv[0]))


def prbs(
    n: int,
    seed: int,
    *,
    level_min_v: float = 4.0,
    level_max_v: float = 8.0,
    min_hold: int = 10,
    max_hold: int = 60,
) -> FloatArray:
    """Seeded random-level switching excitation, in V.

    Each segment holds a level drawn uniformly in [level_min_v, level_max_v]
    for between ``min_hold`` and ``max_hold`` samples (both drawn from the
    seeded generator), so the valve always works outside its dead-zone
    (choose level_min_v above the largest break-point). The sign of each
    segment is chosen to bring the running volt-sample sum back towards zero,
    which keeps an integrating plant near its start (inside the stroke)
    instead of random-walking away.
    """
    if n <= 0:
        raise ValueError(f"n must be > 0, got {n}")
    if not (0.0 <= level_min_v <= level_max_v):
        raise ValueError(f"need 0 <= level_min_v <= level_max_v, got {level_min_v}, {level_max_v}")
    if not (1 <= min_hold <= max_hold):
        raise ValueError(f"need 1 <= min_hold <= max_hold, got {min_hold}, {max_hold}")
    rng = np.random.default_rng(seed)
    out = np.empty(n, dtype=np.float64)
    k = 0
    running = 0.0
    while k < n:
        hold = min(int(rng.integers(min_hold, max_hold + 1)), n - k)
        level = float(rng.uniform(level_min_v, level_max_v))
        if running > 0.0:
            sign = -1.0
        elif running < 0.0:
            sign = 1.0
        else:
            sign = 1.0 if rng.random() < 0.5 else -1.0
        out[k : k + hold] = sign * level
        running += sign * level * hold
        k += hold
    return out
