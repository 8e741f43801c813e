"""Tracking differentiator (TD), paper Eqs. (61)-(63), Han's ``fhan``.

Continuous form (Eq. 61): v1' = v2, v2' = fhan(v1 - r, v2, r0, h0).
Discrete form used here (Han's, step h = dt_s)::

    fh = fhan(v1 - r, v2, r0, h0)      # with the previous v1, v2
    v1 <- v1 + h * v2
    v2 <- v2 + h * fh

``fhan`` (Eq. 62) is the time-optimal feedback for the double integrator
discretised with step h0; in Eq. 62 the factor printed x_d is r0. Its
output is bounded by r0, so |v2(k+1) - v2(k)| / h <= r0: r0 is the
acceleration bound (m/s^2) and h0 (s) the "filter factor"; h0 larger than
the control period smooths the end of the transition (no chattering, no
overshoot) at the cost of a slightly slower approach.

Defaults and why (rig: ~0.1 m/s at 7 V, ~0.145 m/s at 10 V, PI lag
error ~v/(kp*K) = 5 mm at 0.07 m/s): a bang-bang profile over a distance D
peaks at v = sqrt(r0*D) and takes 2*sqrt(D/r0). A 0 -> 0.1 m step
"in about 0.5-1 s" and a velocity peak below ~0.08 m/s
cannot both hold (0.1 m in 1 s needs at least 0.1 m/s on average), so the
velocity bound wins: r0 = 0.05 m/s^2 gives a peak of 0.071 m/s and the
transition takes ~2.9 s (the 0.1 -> 0.12 m step at 6 s takes ~1.3 s with
a 0.032 m/s peak). h0 = 0.02 s (4 of the paper's 5 ms periods).

The period: the step h is the control period ``dt_s``; r0 and h0 are times
(m/s^2, s), so the design does not move with the period. In fhan's linear
zone (near the end of a transition) the continuous TD is
v1'' = -(v1 - r)/h0^2 - 2 v1'/h0, a double pole at s = -1/h0; Han's
forward-Euler step puts its discrete image at z = 1 - h/h0 (to first order
exp(-h/h0)), stable for h < 2 h0, deadbeat at h = h0; Han's rule h0 >= h
holds for every control period up to 20 ms (the law checks it).

Sign convention: v1 tracks r (m), v2 estimates dr/dt (m/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from paper.checks import require_positive


def _sign(x: float) -> float:
    """Eq. (63): sign with sign(0) = 0."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


def fhan(x1: float, x2: float, r0: float, h0: float) -> float:
    """Han's time-optimal synthesis function, Eq. (62) (x_d read as r0)."""
    d = r0 * h0 * h0
    a0 = h0 * x2
    y = x1 + a0
    a1 = math.sqrt(d * (d + 8.0 * abs(y)))
    a2 = a0 + _sign(y) * (a1 - d) * 0.5
    sy = (_sign(y + d) - _sign(y - d)) * 0.5
    a = (a0 + y - a2) * sy + a2
    sa = (_sign(a + d) - _sign(a - d)) * 0.5
    return -r0 * (a / d - _sign(a)) * sa - r0 * _sign(a)


@dataclass(frozen=True)
class TDParams:
    r0_m_s2: float = 0.05
    """Acceleration bound r0, m/s^2 (see module docstring)."""
    h0_s: float = 0.02
    """Filter factor h0, s (4 of the paper's 5 ms periods; >= the control period)."""

    def __post_init__(self) -> None:
        require_positive("r0_m_s2", self.r0_m_s2)
        require_positive("h0_s", self.h0_s)


@dataclass
class TDState:
    v1_m: float = 0.0
    v2_m_s: float = 0.0
    initialised: bool = False


class TrackingDifferentiator:
    """Smooths a (step) reference; ``step`` returns the smoothed v1 in m."""

    def __init__(self, params: TDParams | None = None) -> None:
        self.params = params if params is not None else TDParams()
        self.state = TDState()

    def reset(self, r_m: float | None = None) -> None:
        """Forget the past; with ``r_m`` start at rest there, otherwise at the
        first reference seen by ``step`` (so a run never starts with a jump)."""
        self.state = TDState()
        if r_m is not None:
            self.state = TDState(v1_m=r_m, v2_m_s=0.0, initialised=True)

    def step(self, r_m: float, dt_s: float) -> float:
        s = self.state
        if not s.initialised:
            s.v1_m, s.v2_m_s, s.initialised = r_m, 0.0, True
            return r_m
        p = self.params
        fh = fhan(s.v1_m - r_m, s.v2_m_s, p.r0_m_s2, p.h0_s)
        s.v1_m += dt_s * s.v2_m_s
        s.v2_m_s += dt_s * fh
        return s.v1_m
