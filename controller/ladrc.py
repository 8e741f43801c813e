"""Error-based LADRC synchronisation controller, paper Eqs. (52)-(57).

Plant seen by the controller (Eq. 52-53), y_e = y1 - y2 in m, u_e in V::

    y_e' = f* + b0 u_e,   x1 = y_e, x2 = f* (total disturbance, m/s)

LESO (Eq. 54) with beta = [2 w_o, w_o^2]; control (Eqs. 56-57)::

    u0  = l_e (0 - z1)
    u_e = (u0 - z2) / b0

Sign convention: u_e is *added* to axis 1's and *subtracted* from axis 2's
position-controller output (Section 4), so a positive y_e (axis 1 ahead)
gives a negative u_e. Paper values: l_e = 20 1/s, w_o = 20 rad/s,
b0 = 1.5 (m/s)/V.

Discretisation ("current observer", zero-order hold; G. Herbst,
Electronics 2013, 2, 246-279, and the pyadrc package). With T = dt_s,
Phi = [[1, T], [0, 1]], Gamma = [b0 T, 0]::

    predict:  z^- = Phi z(k-1) + Gamma u(k-1)
    correct:  z(k) = z^- + L (y_e(k) - z1^-)
    L = [1 - beta^2, (1 - beta)^2 / T],  beta = exp(-w_o T)

which places both observer-error poles at z = exp(-w_o T) (the exact
image of the continuous double pole at -w_o), stable for any w_o > 0.
u(k-1) is the *applied*, clamped u_e: clamping with the observer seeing
the clamped value is the anti-windup (z2 absorbs what the clamp took).

``EulerLESO`` is the naive forward-Euler discretisation of Eq. (54), whose
error poles sit at 1 - w_o T: unstable for w_o > 2/T (400 rad/s at 5 ms).
It exists only to show that in a test.

Bumpless enable: z1 = y_e, z2 = -l_e y_e - b0 u_applied, so the first
output equals the value applied at the switch (0 by default).

Units note on b0: with y_e in metres and u_e in volts the actual input gain
of Eq. (52) is the sum of the two axes' velocity gains, about
0.0146 + 0.0146 = 0.029 (m/s)/V for Table 1 (``sync_input_gain``). The
paper's b0 = 1.5 is ~50 times that, which makes LADRC-SC a gentle
controller here (effective PI gains ~b/b0 of the design); b0 near
``sync_input_gain`` gives the designed loop. The default stays the paper's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from paper.arx import velocity_gain


def sync_input_gain(theta1: tuple[float, ...], theta2: tuple[float, ...], period_s: float) -> float:
    """b of Eq. (52) in (m/s)/V from two integrating ARX models (ffrls.py).

    Velocity gain of one axis: B(1) / (T * A'(1)) with A(q) = (1 - q) A'(q),
    A'(1) = -(a1 + 2 a2 + 3 a3 + 4 a4). u_e enters axis 1 with + and axis 2
    with -, so y_e' = (K1 + K2) u_e + ...
    """
    return velocity_gain(theta1, period_s) + velocity_gain(theta2, period_s)


def equivalent_pi(params: LADRCParams, dt_s: float) -> tuple[float, float]:
    """The PI (kp in V/m, ki in V/(m s)) that LADRC-SC is, as a linear controller.

    Unclamped, the LESO and the law of Eqs. (54)-(57) are linear in y_e, so
    together they are one transfer function from -y_e to u_e; in continuous
    time, with beta = [2 w_o, w_o^2] and p = l_e + 2 w_o::

        C(s) = [(l_e b1 + b2) s + b2 l_e] / [b0 s (s + p)]
             = (Kc + Ki / s) / (1 + s / p),
        Kc = (l_e b1 + b2) / (b0 p),   Ki = b2 l_e / (b0 p)

    a PI behind a first-order lag at p rad/s. Below p, C(jw) = Kc - Ki/p +
    Ki/(jw) + O(w): the equivalent PI is kp = Kc - Ki/p, ki = Ki (its step
    response is the asymptote of LADRC's, the ramp delayed by 1/p). At the
    5 ms period the discretisation (the current observer above) moves the
    gains by a few per cent, so the gains returned are those of the discrete controller:
    the asymptote u_e(t) = Kp e0 + Ki e0 t of its response to a step e0 of
    -y_e, once the lag and the observer have settled (8 / min(w_o, p) s),
    fitted over the following 0.1 s. A PI with these gains (``PIDSync``)
    answers the same step with the same asymptote: the same linear strength
    at low frequency, without the lag. (In ``controller.pi.PI``'s backward
    Euler form, whose step response is kp + ki (t + T): kp is the asymptote's
    intercept less ki T.)"""
    ladrc = LADRC(replace(params, u_limit_v=1e9), auto_enable=False)  # unclamped
    ladrc.enable(0.0)
    e0 = 1e-3  # 1 mm; linear, so any size gives the same gains
    settle = 8.0 / min(params.w_o, params.l_e + 2.0 * params.w_o)
    n_fit = max(20, round(0.1 / dt_s))
    n0 = max(1, math.ceil(settle / dt_s))
    t, u = [], []
    for k in range(n0 + n_fit):
        out = ladrc.step(-e0, dt_s)
        if k >= n0:
            t.append(k * dt_s)
            u.append(out / e0)
    slope = (u[-1] - u[0]) / (t[-1] - t[0])
    intercept = u[0] - slope * t[0]
    return intercept - slope * dt_s, slope


@dataclass(frozen=True)
class LADRCParams:
    l_e: float = 20.0
    """Controller gain l_e, 1/s (Eq. 57)."""
    w_o: float = 20.0
    """Observer bandwidth w_o, rad/s (beta = [2 w_o, w_o^2])."""
    b0: float = 1.5
    """Input-gain estimate b0, (m/s)/V (Eq. 52)."""
    u_limit_v: float = 3.0
    """Clamp on |u_e|, V: the sync term may not take over the valve."""

    def __post_init__(self) -> None:
        for name in ("l_e", "w_o", "b0", "u_limit_v"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")


@dataclass
class LESOState:
    z1_m: float = 0.0
    z2_m_s: float = 0.0
    u_prev_v: float = 0.0
    enabled: bool = False


class LADRC:
    """LESO in current-observer (ZOH-exact) form plus the Eq. (56)-(57) law."""

    def __init__(self, params: LADRCParams | None = None, *, auto_enable: bool = True) -> None:
        self.params = params if params is not None else LADRCParams()
        self.auto_enable = auto_enable
        self.state = LESOState()
        self._dt_s = -1.0
        self._l1 = 0.0
        self._l2 = 0.0

    def reset(self) -> None:
        self.state = LESOState()

    def enable(self, y_e_m: float, u_applied_v: float = 0.0) -> None:
        """Switch on bumplessly: the next output continues from ``u_applied_v``."""
        p = self.params
        u = min(max(u_applied_v, -p.u_limit_v), p.u_limit_v)
        self.state = LESOState(
            z1_m=y_e_m, z2_m_s=-p.l_e * y_e_m - p.b0 * u, u_prev_v=u, enabled=True
        )

    def disable(self) -> None:
        """Output 0 from now on; ``enable`` re-initialises the observer."""
        self.state = LESOState(enabled=False)

    def _gains(self, dt_s: float) -> None:
        beta = math.exp(-self.params.w_o * dt_s)
        self._l1 = 1.0 - beta * beta
        self._l2 = (1.0 - beta) * (1.0 - beta) / dt_s
        self._dt_s = dt_s

    def step(self, y_e_m: float, dt_s: float) -> float:
        """One period: measurement y_e(k) in, clamped u_e(k) in V out."""
        s = self.state
        if not s.enabled:
            if not self.auto_enable:
                return 0.0
            # Enabled at this tick: the state already matches y_e(k), u = 0.
            self.enable(y_e_m, 0.0)
            return 0.0
        if dt_s != self._dt_s:
            self._gains(dt_s)
        p = self.params
        # Predict with the applied u(k-1), then correct with y_e(k).
        z1 = s.z1_m + dt_s * (s.z2_m_s + p.b0 * s.u_prev_v)
        z2 = s.z2_m_s
        innov = y_e_m - z1
        z1 += self._l1 * innov
        z2 += self._l2 * innov
        u = (p.l_e * (0.0 - z1) - z2) / p.b0
        lim = p.u_limit_v
        if u > lim:
            u = lim
        elif u < -lim:
            u = -lim
        s.z1_m = z1
        s.z2_m_s = z2
        s.u_prev_v = u
        return u


class EulerLESO:
    """Forward-Euler LESO + the same law: for the stability comparison only.

    z(k) = z(k-1) + T * f(z(k-1), u(k-1), y_e(k-1)) with f the right-hand side
    of Eq. (54): observer-error poles at 1 - w_o T (double).
    """

    def __init__(self, params: LADRCParams | None = None) -> None:
        self.params = params if params is not None else LADRCParams()
        self.state = LESOState()
        self._y_prev_m = 0.0

    def reset(self) -> None:
        self.state = LESOState()
        self._y_prev_m = 0.0

    def enable(self, y_e_m: float, u_applied_v: float = 0.0) -> None:
        p = self.params
        self.state = LESOState(
            z1_m=y_e_m,
            z2_m_s=-p.l_e * y_e_m - p.b0 * u_applied_v,
            u_prev_v=u_applied_v,
            enabled=True,
        )
        self._y_prev_m = y_e_m

    def step(self, y_e_m: float, dt_s: float) -> float:
        s = self.state
        if not s.enabled:
            self.enable(y_e_m, 0.0)
            return 0.0
        p = self.params
        e = s.z1_m - self._y_prev_m
        z1 = s.z1_m + dt_s * (s.z2_m_s - 2.0 * p.w_o * e + p.b0 * s.u_prev_v)
        z2 = s.z2_m_s + dt_s * (-p.w_o * p.w_o * e)
        u = (p.l_e * (0.0 - z1) - z2) / p.b0
        u = min(max(u, -p.u_limit_v), p.u_limit_v)
        s.z1_m, s.z2_m_s, s.u_prev_v = z1, z2, u
        self._y_prev_m = y_e_m
        return u
