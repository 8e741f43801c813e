"""Model reference adaptive dead-zone inverse (MRADIC), paper Eqs. (29)-(42).

After Tao & Kokotovic, "Adaptive control of plants with unknown dead-zones",
IEEE TAC 39(1), 1994 (the paper's [23]). Per axis: the PI output u_c (plus
the synchronisation term, see below) goes through the inverse, Eq. (29),
whose parameters delta_hat = (m_r, m_r b_r, m_l, m_l b_l) are adapted.

Discrete-time design (T = ``period_s``, the control period: the paper's
5 ms by default; theta must be discrete at T). From the identified ARX
theta, G(z) = B/A (ffrls.py: A = 1 + a1 z^-1 + ..., B = b1 z^-1 + ...),
and the backward-Euler PI of pi.py, C(z) = Nc/Dc with
Nc = (kp + ki T) - kp z^-1, Dc = 1 - z^-1::

    D  = Dc A + Nc B              closed-loop characteristic polynomial
    Gm = C G / (1 + C G) = Nc B / D     reference model, Eq. (36)
    H  =   G / (1 + C G) = Dc B / D     error filter, Eq. (37)

Both are strictly proper 5th-order filters (direct form II transposed, plain
floats). A ValueError is raised if D is not Schur stable.

Signals per tick (Eqs. 37-42), with u_c the signal the inverse sees and
omega(k) = omega(v(k), u_c(k)) from Eq. (30)::

    y_m  = Gm[y] + H[u_c]            (see below)
    e1   = y - y_m                   = H[(delta_hat - delta)^T omega + d_N]
    zeta = H[omega]                  4 filters, Eq. (42)
    xi   = delta_hat^T zeta - H[delta_hat^T omega]
         = delta_hat^T zeta + H[u_c]  (u_c = -delta_hat^T omega, Eq. 32), Eq. (41)
    eps  = e1 + xi                   = (delta_hat - delta)^T zeta + H[d_N], Eq. (40)

The paper writes y_m = Gm[r]. For the paper's loop, u_c = C[r - y], so
H[u_c] = Gm[r] - Gm[y] and the two are identical; Gm[y] + H[u_c] is the
same model written for any u_c, so it stays exact when u_c also contains
the synchronisation term +-u_e (Section 4) and when the PI or the valve
clamps (then u_c here is the *effective* command -delta_hat^T omega of the
clamped valve input). Hence e1 = H[Delta u] always holds, no reference r is
needed, and the PI saturating does not corrupt the adaptation.

Adaptive law, Eqs. (38)-(39), Gamma = gamma I::

    delta_hat' = -gamma zeta eps / (1 + zeta^T zeta + xi^2) - gamma sigma delta_hat
    sigma = 0, sigma0 (|d|/M0 - 1), sigma0   for |d| < M0, < 2 M0, >= 2 M0

integrated each tick with dt_s by splitting: a forward-Euler step of the
normalised gradient (its gain dt gamma zeta^T zeta / (1 + zeta^T zeta) is
below dt gamma = 0.3 < 2, so the step is a contraction), then the *exact*
flow of the sigma leakage over dt_s (``sigma_flow_norm``). gamma sigma0 =
3000 1/s makes dt gamma sigma0 = 15: an explicit step would flip the sign
of delta_hat and diverge, and an implicit step with sigma frozen would
drop the norm far below M0; the exact flow pulls |delta_hat| back to M0
from above within one tick and never below it. Then a projection keeps
the estimates physically valid: m in [m_min, m_max], b_r in [b_min, b_max],
b_l in [-b_max, -b_min] (delta_2 = m_r b_r etc. rebuilt from the clamped
values).

Signal scaling. With y in metres zeta and eps are ~3e-3 (|H| ~ 1/kp at low
frequency; RMS of zeta on the sine run: 2.7e-3, 0.7e-3, 2.8e-3, 0.7e-3), so
the update gamma zeta eps / (1 + ...) is ~gamma * 1e-5 1/s: with the
paper's gamma = 60 the estimates move by ~1e-2 in 20 s (measured: 0.003).
The law therefore runs on zeta, eps and xi multiplied by ``signal_scale``;
the adaptation rate along zeta is ~gamma s^2 |zeta|^2 / (1 + s^2 |zeta|^2).
Default s = 100 (signals in centimetres): |s zeta| ~ 0.3, rate ~5 1/s, and
on the Section 5.2 sine against a Table 1 plant behind a dead-zone the
errors of all four (m_r, b_r, m_l, b_l) drop by 45-90 % within 20 s and
stay bounded over 160 s. Millimetres (s = 1000) were tried first:
there the normalisation saturates (|s zeta| ~ 3), the law turns into a
projection algorithm with rate ~gamma = 60 1/s, as fast as the closed loop
itself, and once b_hat dips below b (where d_N != 0 and the linear
parameterisation fails) the estimates wander (m_l 1.8 -> 0.5 after ~60 s).
Like all adaptive dead-zone inverses, the estimates settle where the
d_N bias balances: typically a little inside the true break-points.

Update modes. ``"continuous"``: the inverse uses the adapted estimate every
tick. ``"stepped"`` (the paper's Section 5.2: the estimates move "in steps
so the valve does not reverse often"): the estimate is still adapted every
tick (eps is computed with it, so it is a proper gradient on its own
error), but the inverse uses a sample-and-hold copy refreshed only when
sgn(u_c) has been constant for ``hold_s`` and at most once per ``hold_s``;
never within ``hold_s`` after a reversal of u_c, when the inverse's jump
across the dead-zone already moves the valve.

Timing: the filters are designed for ``period_s``; ``dt_s`` only scales
the integration of the adaptive law (a late tick adapts a little more).

What "true" delta means: the dead-zone *relative to the identified model*.
If G was identified from a 7 V step through the valve (Table 1), G already
contains the gain DZ(7)/7, so the slopes the law converges to are
m * 7/DZ(7) (e.g. 1.667 for m_r = 1, b_r = 2.8 V) while the break-points
are the valve's own.

Units: delta_1, delta_3 in V/V; delta_2, delta_4 in V; y in m; u_c, v in V.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from controller.deadzone_inverse import Delta, inverse, validate_delta
from paper.arx import PAPER_PERIOD_S, TABLE1_G1, Theta
from paper.checks import require_positive

UpdateMode = Literal["continuous", "stepped"]

DELTA10: Delta = (1.2, 3.96, 1.6, -5.28)
DELTA20: Delta = (1.2, 3.96, 1.7, -5.61)

_Coeffs = tuple[float, float, float, float, float]


@dataclass(frozen=True)
class MRADICParams:
    theta: Theta = TABLE1_G1
    """Identified ARX model of the axis (ffrls.py convention)."""
    kp_v_m: float = 900.0
    ki_v_ms: float = 20.0
    """The PI of pi.py that the reference model assumes (Eq. 28)."""
    period_s: float = PAPER_PERIOD_S
    """Sample period the filters are designed for; ``theta`` must be discrete at it."""
    gamma: float = 60.0
    """Adaptation gain, Gamma = gamma * I_4."""
    sigma0: float = 50.0
    m0: float = 10.0
    """Sigma-modification, Eq. (39)."""
    delta0: Delta = DELTA10
    """Initial estimate (m_r, m_r b_r, m_l, m_l b_l)."""
    signal_scale: float = 100.0
    """Units of zeta/eps/xi inside the adaptive law per metre (100: cm)."""
    update_mode: UpdateMode = "continuous"
    hold_s: float = 0.25
    """Stepped mode: constant-sign time before the inverse is refreshed."""
    m_min: float = 0.2
    m_max: float = 5.0
    b_min_v: float = 0.05
    b_max_v: float = 10.0
    """Projection bounds on slopes and |break-points|."""
    v_limit_v: float = 10.0
    """Valve input clamp applied to the inverse output."""

    def __post_init__(self) -> None:
        if len(self.theta) != 8 or not all(math.isfinite(x) for x in self.theta):
            raise ValueError(f"theta must be 8 finite numbers, got {self.theta}")
        for name in ("kp_v_m", "ki_v_ms", "period_s", "gamma", "signal_scale", "hold_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        for name in ("sigma0", "m0"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")
        if self.update_mode not in ("continuous", "stepped"):
            raise ValueError(
                f"update_mode must be 'continuous' or 'stepped', got {self.update_mode!r}"
            )
        if not (0.0 < self.m_min < self.m_max):
            raise ValueError(f"need 0 < m_min < m_max, got m_min={self.m_min}, m_max={self.m_max}")
        if not (0.0 < self.b_min_v < self.b_max_v):
            raise ValueError(
                f"need 0 < b_min_v < b_max_v, got b_min_v={self.b_min_v}, b_max_v={self.b_max_v}"
            )
        require_positive("v_limit_v", self.v_limit_v)
        validate_delta(self.delta0, "delta0")


@dataclass(frozen=True)
class ModelFilters:
    """Gm and H as z^-1 polynomials: num[0] == 0 (strictly proper), den[0] == 1."""

    den: tuple[float, ...]
    gm_num: tuple[float, ...]
    h_num: tuple[float, ...]
    closed_loop_poles: tuple[complex, ...]


def design_filters(theta: Theta, kp_v_m: float, ki_v_ms: float, period_s: float) -> ModelFilters:
    """Eqs. (36)-(37) in discrete time with the backward-Euler PI."""
    a = np.r_[1.0, np.asarray(theta[:4], dtype=np.float64)]
    b = np.r_[0.0, np.asarray(theta[4:], dtype=np.float64)]
    nc = np.array([kp_v_m + ki_v_ms * period_s, -kp_v_m])
    dc = np.array([1.0, -1.0])
    # Coefficient lists in ascending powers of z^-1 (both products have length 6).
    gm = np.convolve(nc, b)
    h = np.convolve(dc, b)
    den = np.convolve(dc, a) + gm
    # Poles: roots in z of z^5 D(z^-1), i.e. of the coefficient list read as powers of z.
    poles = np.roots(den)
    if not np.all(np.abs(poles) < 1.0):
        raise ValueError(
            f"PI (kp={kp_v_m}, ki={ki_v_ms}) and theta={theta} give an unstable closed loop; "
            f"pole moduli {np.abs(poles)}"
        )
    if abs(gm[0]) > 0.0 or abs(h[0]) > 0.0:
        raise ValueError("reference filters must be strictly proper")
    return ModelFilters(
        den=tuple(float(x) for x in den),
        gm_num=tuple(float(x) for x in gm),
        h_num=tuple(float(x) for x in h),
        closed_loop_poles=tuple(complex(p) for p in poles),
    )


def _five(c: tuple[float, ...]) -> _Coeffs:
    return (c[1], c[2], c[3], c[4], c[5])


def _steady_state(num: _Coeffs, den: _Coeffs, x0: float, y0: float) -> list[float]:
    """DF2T states of a strictly proper filter at rest with input x0, output y0."""
    s = [0.0] * 5
    acc = 0.0
    for i in range(4, -1, -1):
        acc += num[i] * x0 - den[i] * y0
        s[i] = acc
    return s


def _sigma(norm: float, sigma0: float, m0: float) -> float:
    """Eq. (39)."""
    if norm < m0:
        return 0.0
    if norm < 2.0 * m0:
        return sigma0 * (norm / m0 - 1.0)
    return sigma0


def sigma_flow_norm(norm: float, rate: float, m0: float, dt_s: float) -> float:
    """Exact solution over dt_s of n' = -rate * (sigma(n)/sigma0) * n, Eq. (39).

    ``rate`` = gamma * sigma0. The sigma term only rescales delta_hat, so its
    flow is this scalar ODE in the norm: n' = -rate n for n >= 2 M0, then
    the logistic n' = -(rate/M0) n (n - M0) that approaches M0 from above
    and never crosses it.
    """
    if norm < m0:
        return norm
    t_left = dt_s
    n = norm
    if n >= 2.0 * m0:
        t_hit = math.log(n / (2.0 * m0)) / rate
        if t_hit >= t_left:
            return n * math.exp(-rate * t_left)
        t_left -= t_hit
        n = 2.0 * m0
    return m0 / (1.0 - (1.0 - m0 / n) * math.exp(-rate * t_left))


@dataclass
class MRADICState:
    delta_hat: Delta
    """Estimate adapted every tick."""
    delta_applied: Delta
    """Estimate the inverse uses (== delta_hat in continuous mode)."""
    initialised: bool = False
    e1_m: float = 0.0
    eps_m: float = 0.0
    sign_uc: int = 0
    sign_time_s: float = 0.0
    n_applied: int = 0
    """Stepped mode: how many times delta_applied was refreshed."""


class MRADIC:
    """One axis' adaptive dead-zone inverse; ``step`` returns the valve input v."""

    def __init__(self, params: MRADICParams | None = None) -> None:
        self.params = params if params is not None else MRADICParams()
        p = self.params
        self.filters = design_filters(p.theta, p.kp_v_m, p.ki_v_ms, p.period_s)
        self._den = _five(self.filters.den)
        self._gm = _five(self.filters.gm_num)
        self._h = _five(self.filters.h_num)
        self.reset()

    def reset(self) -> None:
        p = self.params
        self.state = MRADICState(delta_hat=p.delta0, delta_applied=p.delta0)
        self._s_gm = [0.0] * 5
        self._s_hu = [0.0] * 5
        self._s_z = [[0.0] * 5 for _ in range(4)]

    @property
    def delta_hat(self) -> Delta:
        """The estimate the inverse currently uses."""
        return self.state.delta_applied

    def _initialise(self, y_m: float) -> None:
        # At rest at y: the model loop has been steady at this y with u = 0.
        self._s_gm = _steady_state(self._gm, self._den, y_m, y_m)
        self._s_hu = [0.0] * 5
        self._s_z = [[0.0] * 5 for _ in range(4)]
        self.state.initialised = True

    def step(self, u_c_v: float, y_m: float, dt_s: float, adapt: bool = True) -> float:
        """One period: desired plant input u_c (V) and measured y (m) in,
        clamped valve input v (V) out. Adapts delta_hat unless ``adapt`` is False."""
        p = self.params
        st = self.state
        if not st.initialised:
            self._initialise(y_m)
        den = self._den
        s_gm = self._s_gm
        s_hu = self._s_hu
        sz = self._s_z
        # Filter outputs at k depend on inputs up to k-1 only (strictly proper).
        gm_y = s_gm[0]
        h_u = s_hu[0]
        z1, z2, z3, z4 = sz[0][0], sz[1][0], sz[2][0], sz[3][0]

        dh1, dh2, dh3, dh4 = st.delta_hat
        s_y = y_m - gm_y  # S[y] = y/(1 + CG)
        st.e1_m = s_y - h_u
        eps = s_y + dh1 * z1 + dh2 * z2 + dh3 * z3 + dh4 * z4
        st.eps_m = eps
        if adapt:
            k = p.signal_scale
            xi = k * (eps - s_y + h_u)  # delta_hat^T zeta + H[u_c]
            zs1, zs2, zs3, zs4 = k * z1, k * z2, k * z3, k * z4
            es = k * eps
            m2 = 1.0 + zs1 * zs1 + zs2 * zs2 + zs3 * zs3 + zs4 * zs4 + xi * xi
            g = -p.gamma * dt_s * es / m2
            n1 = dh1 + g * zs1
            n2 = dh2 + g * zs2
            n3 = dh3 + g * zs3
            n4 = dh4 + g * zs4
            norm = math.sqrt(n1 * n1 + n2 * n2 + n3 * n3 + n4 * n4)
            if norm >= p.m0:  # sigma-modification: exact flow of the leakage
                shrink = sigma_flow_norm(norm, p.gamma * p.sigma0, p.m0, dt_s) / norm
                n1 *= shrink
                n2 *= shrink
                n3 *= shrink
                n4 *= shrink
            st.delta_hat = self._project(n1, n2, n3, n4)

        # Which estimate the inverse uses.
        sgn = 1 if u_c_v > 0.0 else (-1 if u_c_v < 0.0 else 0)
        if p.update_mode == "continuous":
            st.delta_applied = st.delta_hat
        else:
            if sgn != st.sign_uc:
                st.sign_uc = sgn
                st.sign_time_s = 0.0
            else:
                st.sign_time_s += dt_s
                if st.sign_time_s >= p.hold_s and st.delta_applied != st.delta_hat:
                    st.delta_applied = st.delta_hat
                    st.sign_time_s = 0.0
                    st.n_applied += 1

        # Inverse, Eq. (29), valve clamp, regressor of the applied v, Eq. (30).
        da = st.delta_applied
        v = inverse(u_c_v, da)
        lim = p.v_limit_v
        if v > lim:
            v = lim
        elif v < -lim:
            v = -lim
        if sgn > 0:
            w1, w2, w3, w4 = -v, 1.0, 0.0, 0.0
            u_eff = da[0] * v - da[1]
        elif sgn < 0:
            w1, w2, w3, w4 = 0.0, 0.0, -v, 1.0
            u_eff = da[2] * v - da[3]
        else:
            w1 = w2 = w3 = w4 = 0.0
            u_eff = 0.0

        # Advance the filters with the inputs of tick k.
        n = self._gm
        _df2t_update(s_gm, n, den, y_m, gm_y)
        n = self._h
        _df2t_update(s_hu, n, den, u_eff, h_u)
        _df2t_update(sz[0], n, den, w1, z1)
        _df2t_update(sz[1], n, den, w2, z2)
        _df2t_update(sz[2], n, den, w3, z3)
        _df2t_update(sz[3], n, den, w4, z4)
        return v

    def _project(self, d1: float, d2: float, d3: float, d4: float) -> Delta:
        return project((d1, d2, d3, d4), self.params)


def project(delta: Delta, p: MRADICParams) -> Delta:
    """Clamp slopes to [m_min, m_max] and break-points to [b_min, b_max]
    (right) and [-b_max, -b_min] (left), then rebuild delta."""
    m_r = min(max(delta[0], p.m_min), p.m_max)
    m_l = min(max(delta[2], p.m_min), p.m_max)
    b_r = min(max(delta[1] / m_r, p.b_min_v), p.b_max_v)
    b_l = min(max(delta[3] / m_l, -p.b_max_v), -p.b_min_v)
    return (m_r, m_r * b_r, m_l, m_l * b_l)


def _df2t_update(s: list[float], n: _Coeffs, d: _Coeffs, x: float, y: float) -> None:
    """Advance a strictly proper 5th-order DF2T filter whose output at this
    tick was y = s[0], with input x."""
    s[0] = s[1] + n[0] * x - d[0] * y
    s[1] = s[2] + n[1] * x - d[1] * y
    s[2] = s[3] + n[2] * x - d[2] * y
    s[3] = s[4] + n[3] * x - d[3] * y
    s[4] = n[4] * x - d[4] * y
