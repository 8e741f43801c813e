"""Refinements of the FFRLS identification: output error, short-horizon fit, break-points.

The FFRLS of Eq. (27) minimises the *equation* error: the past outputs in its
regressor are the measured, quantised and noisy ones (12-bit ADC: 0.05 mm a
count over a 200 mm stroke), so its a_i are biased, and a free-run
simulation of the biased model drifts away from the record. Here the model
found by `controller.ffrls.identify_with_deadzone` is the start of an
*output-error* fit: the Hammerstein model DZ(v) -> ARX-4 is simulated on the
record and its parameters moved (scipy's Levenberg-Marquardt) until the
simulated position matches the measured one. The parameterisation keeps the
integrator of Table 1 exact, A(q) = (1 - q^-1)(1 + c1 q^-1 + c2 q^-2 +
c3 q^-3), so the free run cannot drift from a pole slightly off z = 1.

The two metrics of a model on data it was not fitted to:

* `nrmse_fit_percent` of the free-run simulation (the paper's Figure 4
  "fit"), which piles up every velocity error of an integrating model;
* `k_step_fit_percent`: each sample predicted from the measured outputs
  `horizon` samples before it (the model's own outputs in between), the
  short-horizon metric a controller cares about.

`hinge_breakpoint` estimates a dead-zone break-point from steady velocities
measured on a staircase of constant commands: the least-squares hinge
vel = k max(a - b, 0) + c on one branch (c absorbs a creep of the locked
cylinder), refined on the steps within `span` of the first estimate.

Pure: numpy and scipy, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.signal import lfilter

from paper.arx import N_THETA, ORDER, Theta, nrmse_fit_percent

FloatArray = NDArray[np.float64]
Delta = tuple[float, float, float, float]

#: The model's scale convention (the paper's): DZ_hat(V_REF) = V_REF, as a 7 V step identifies.
V_REF = 7.0


def deadzone_array(v: ArrayLike, delta: Delta) -> FloatArray:
    """Eq. (20) over an array, delta = (m_r, m_r b_r, m_l, m_l b_l) as in Eq. (30)."""
    vv = np.asarray(v, dtype=np.float64)
    m_r, mb_r, m_l, mb_l = delta
    return np.where(vv >= mb_r / m_r, m_r * vv - mb_r,
                    np.where(vv <= mb_l / m_l, m_l * vv - mb_l, 0.0))


def simulate(theta: ArrayLike, delta: Delta, v: ArrayLike, y0: float) -> FloatArray:
    """Free run of DZ(v) -> A(q) y = B(q) u from rest at y0 (same as `paper.arx.simulate_arx`)."""
    th = np.asarray(theta, dtype=np.float64)
    a = np.concatenate([[1.0], th[:ORDER]])
    b = np.concatenate([[0.0], th[ORDER:]])
    out: FloatArray = lfilter(b, a, deadzone_array(v, delta)) + y0
    return out


@dataclass(frozen=True)
class OutputErrorFit:
    theta: Theta
    """ARX-4 of the linear part, scaled so that DZ_hat(V_REF) = V_REF (Table 1's convention)."""
    delta: Delta
    """Dead-zone (m_r, m_r b_r, m_l, m_l b_l) relative to ``theta``."""
    y0_m: float
    """Fitted start position (the first sample is as noisy as the others)."""
    fit_percent: float
    """Free-run NRMSE fit on the fitted record."""
    start_fit_percent: float
    """The same for the starting model (the FFRLS's)."""
    evaluations: int

    @property
    def breakpoints_v(self) -> tuple[float, float]:
        return breakpoints(self.delta)


def breakpoints(delta: Delta) -> tuple[float, float]:
    """(b_r, b_l) in V from delta = (m_r, m_r b_r, m_l, m_l b_l)."""
    return delta[1] / delta[0], delta[3] / delta[2]


def _to_vector(theta: ArrayLike, delta: Delta, y0: float) -> FloatArray:
    th = np.asarray(theta, dtype=np.float64)
    c1 = th[0] + 1.0
    c2 = th[1] + c1
    c3 = th[2] + c2
    b_r, b_l = breakpoints(delta)
    return np.array([c1, c2, c3, *(th[ORDER:] * delta[0]), b_r, b_l, delta[2] / delta[0], y0])


def _from_vector(p: FloatArray) -> tuple[FloatArray, Delta]:
    c1, c2, c3 = p[0], p[1], p[2]
    b_r, b_l, ratio = float(p[7]), float(p[8]), float(p[9])
    a = np.array([c1 - 1.0, c2 - c1, c3 - c2, -c3])
    # m_r = 1 inside the fit; rescale so that DZ_hat(V_REF) = V_REF.
    g = (V_REF - b_r) / V_REF
    m_r = 1.0 / g
    delta: Delta = (m_r, m_r * b_r, ratio * m_r, ratio * m_r * b_l)
    return np.concatenate([a, p[3:7] * g]), delta


def _as_theta(th: FloatArray) -> Theta:
    t = [float(x) for x in th]
    return (t[0], t[1], t[2], t[3], t[4], t[5], t[6], t[7])


def refine_output_error(
    v: ArrayLike, y: ArrayLike, theta0: ArrayLike, delta0: Delta
) -> OutputErrorFit:
    """Output-error fit of the Hammerstein model, started from (theta0, delta0).

    Every |v| used should lie outside the dead-zone most of the time, or the
    break-points are not determined. Raises ValueError on a record that
    cannot be fitted (too short, or the fit leaves the model's domain).
    """
    vv = np.asarray(v, dtype=np.float64)
    yy = np.asarray(y, dtype=np.float64)
    if vv.shape != yy.shape or vv.ndim != 1 or vv.shape[0] <= 4 * N_THETA:
        raise ValueError(f"need equal 1-D records longer than {4 * N_THETA} samples, "
                         f"got {vv.shape} and {yy.shape}")
    th0 = np.asarray(theta0, dtype=np.float64)
    if th0.shape != (N_THETA,):
        raise ValueError(f"theta0 must have {N_THETA} entries, got shape {th0.shape}")
    if not (delta0[0] > 0.0 and delta0[2] > 0.0):
        raise ValueError(f"delta0 needs positive slopes, got {delta0}")
    p0 = _to_vector(th0, delta0, float(yy[0]))
    scale = np.abs(p0) + 1e-9
    y_norm = float(np.std(yy)) or 1.0

    def residuals(q: FloatArray) -> FloatArray:
        p = q * scale
        a = np.array([1.0, p[0] - 1.0, p[1] - p[0], p[2] - p[1], -p[2]])
        b = np.concatenate([[0.0], p[3:7]])
        u = np.where(vv >= p[7], vv - p[7], np.where(vv <= p[8], p[9] * (vv - p[8]), 0.0))
        r: FloatArray = (lfilter(b, a, u) + p[10] - yy) / y_norm
        # A start that leaves the stable region overflows; steer the solver back.
        return np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6)

    with np.errstate(over="ignore", invalid="ignore"):
        start_fit = nrmse_fit_percent(yy, simulate(th0, delta0, vv, float(yy[0])))
        sol = least_squares(residuals, p0 / scale, method="lm", x_scale="jac")
    p = sol.x * scale
    if not (p[9] > 0.0 and p[7] < V_REF):
        raise ValueError("the output-error fit left the model's domain (slopes or break-points)")
    theta, delta = _from_vector(p)
    fit = nrmse_fit_percent(yy, simulate(theta, delta, vv, float(p[10])))
    return OutputErrorFit(theta=_as_theta(theta), delta=delta, y0_m=float(p[10]),
                          fit_percent=fit, start_fit_percent=start_fit,
                          evaluations=int(sol.nfev))


def k_step_predictions(
    theta: ArrayLike, delta: Delta, v: ArrayLike, y: ArrayLike, horizon: int
) -> FloatArray:
    """y_hat(k | k - horizon) for k >= ORDER + horizon - 1 (NaN before).

    The prediction of sample k starts from the measured y(k - horizon - 3)
    .. y(k - horizon) and runs the model over the inputs up to v(k - 1).
    """
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    th = np.asarray(theta, dtype=np.float64)
    a, b = th[:ORDER], th[ORDER:]
    u = deadzone_array(v, delta)
    yy = np.asarray(y, dtype=np.float64)
    n = yy.shape[0]
    out = np.full(n, np.nan)
    # One row per prediction: its first sample index s (the first predicted one).
    starts = np.arange(ORDER, n - horizon + 1)
    if starts.size == 0:
        return out
    buf = np.empty((starts.size, ORDER + horizon))
    for i in range(ORDER):  # buf[:, i] = y(s - ORDER + i), measured
        buf[:, i] = yy[starts - ORDER + i]
    for j in range(horizon):
        col = ORDER + j
        acc = np.zeros(starts.size)
        for i in range(ORDER):
            acc += -a[i] * buf[:, col - 1 - i] + b[i] * u[starts + j - 1 - i]
        buf[:, col] = acc
    out[starts + horizon - 1] = buf[:, -1]
    return out


def k_step_fit_percent(
    theta: ArrayLike, delta: Delta, v: ArrayLike, y: ArrayLike, horizon: int
) -> float:
    """NRMSE fit (%) of the horizon-step-ahead predictions against the record."""
    pred = k_step_predictions(theta, delta, v, y, horizon)
    m = ~np.isnan(pred)
    yy = np.asarray(y, dtype=np.float64)
    if int(m.sum()) < 2:
        raise ValueError(f"record too short for a {horizon}-step prediction")
    return nrmse_fit_percent(yy[m], pred[m])


def hinge_breakpoint(levels_v: ArrayLike, vel_m_s: ArrayLike, span_v: float = 1.5) -> float:
    """Break-point of one branch from (|command|, |steady velocity|) pairs.

    Both arrays are for one side, as magnitudes (the left branch passes
    -v and -vel). The grid search over b (2 mV) fits k and c by linear least
    squares at each b; the second pass uses only the steps within
    ``span_v`` of the first estimate, so the branch's curvature far from the
    break-point does not move it.
    """
    a = np.asarray(levels_v, dtype=np.float64)
    w = np.asarray(vel_m_s, dtype=np.float64)
    if a.shape != w.shape or a.ndim != 1 or a.size < 4:
        raise ValueError(f"need at least 4 (level, velocity) pairs, got {a.shape} and {w.shape}")
    if np.any(a < 0.0):
        raise ValueError("levels must be magnitudes (>= 0)")
    first = _hinge_grid(a, w, 0.0, float(a.max()) - 0.5)
    near = np.abs(a - first) <= span_v
    if int(near.sum()) < 4:
        return first
    return _hinge_grid(a[near], w[near], max(0.0, first - span_v), first + span_v)


def _hinge_grid(a: FloatArray, w: FloatArray, lo: float, hi: float) -> float:
    grid = np.arange(lo, max(hi, lo + 0.002), 0.002)
    best_b, best_r = lo, np.inf
    ones = np.ones(a.size)
    for b in grid:
        x = np.stack([np.maximum(a - b, 0.0), ones], axis=1)
        coef, *_ = np.linalg.lstsq(x, w, rcond=None)
        r = float(np.sum((x @ coef - w) ** 2))
        if r < best_r:
            best_b, best_r = float(b), r
    return best_b
