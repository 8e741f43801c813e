"""PI position controller, paper Eq. (28): C(s) = kp + ki/s.

Discretisation (backward Euler, the same C(z) that ``mradic`` uses to build
its reference model)::

    I(k) = I(k-1) + ki * dt_s * e(k)
    u(k) = clamp(kp * e(k) + I(k))      ->  C(z) = kp + ki*T / (1 - z^-1)

Sign convention: ``e = r - y`` in metres, a positive error gives a positive
(extending) valve command in volts.

Anti-windup is conditional integration (clamping), done in ``step``: the
integrator is not advanced in a tick whose unsaturated output lies beyond
a limit while the error would push it further out. The integrator itself
is also kept within the output limits. A caller that knows a tighter
achievable range (e.g. the law, after the dead-zone inverse and the +-10 V
valve clamp) passes it as ``lo_v``/``hi_v`` so the same rule applies to
the saturation that actually happens downstream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from paper.checks import require_non_negative, require_positive


@dataclass(frozen=True)
class PIParams:
    kp_v_m: float = 900.0
    """Proportional gain, V/m (paper Section 5.3)."""
    ki_v_ms: float = 20.0
    """Integral gain, V/(m s) (paper Section 5.3)."""
    u_max_v: float = 10.0
    """Symmetric output limit, V (DAC / valve range)."""
    anti_windup: bool = True
    """Conditional integration; False only to demonstrate windup in tests."""

    def __post_init__(self) -> None:
        require_non_negative("kp_v_m", self.kp_v_m)
        require_non_negative("ki_v_ms", self.ki_v_ms)
        require_positive("u_max_v", self.u_max_v)


@dataclass
class PIState:
    integral_v: float = 0.0
    last_error_m: float = 0.0
    last_output_v: float = 0.0
    saturated: bool = False


class PI:
    """Discrete PI with output clamp and conditional-integration anti-windup."""

    def __init__(self, params: PIParams | None = None) -> None:
        self.params = params if params is not None else PIParams()
        self.state = PIState()

    def reset(self) -> None:
        self.state = PIState()

    def step(
        self,
        error_m: float,
        dt_s: float,
        lo_v: float = -math.inf,
        hi_v: float = math.inf,
    ) -> float:
        """One control period: returns the clamped command in V.

        ``lo_v``/``hi_v`` may narrow (never widen) the +-u_max_v limits.
        """
        p = self.params
        s = self.state
        u_max = p.u_max_v
        hi = hi_v if hi_v < u_max else u_max
        lo = lo_v if lo_v > -u_max else -u_max
        if lo > hi:  # inconsistent external range: fall back to its midpoint
            lo = hi = 0.5 * (lo + hi)
        u_p = p.kp_v_m * error_m
        i_new = s.integral_v + p.ki_v_ms * dt_s * error_m
        u_raw = u_p + i_new
        if u_raw > hi:
            u = hi
            saturated = True
            # Anti-windup: hold the integrator while the error pushes outward.
            if p.anti_windup and error_m > 0.0:
                i_new = s.integral_v
        elif u_raw < lo:
            u = lo
            saturated = True
            if p.anti_windup and error_m < 0.0:
                i_new = s.integral_v
        else:
            u = u_raw
            saturated = False
        if p.anti_windup:
            if i_new > u_max:
                i_new = u_max
            elif i_new < -u_max:
                i_new = -u_max
        s.integral_v = i_new
        s.last_error_m = error_m
        s.last_output_v = u
        s.saturated = saturated
        return u

    def track(self, u_applied_v: float) -> None:
        """Bumpless transfer: set the integrator so that, with the last error,
        the output equals ``u_applied_v`` (clamped to the limits)."""
        p = self.params
        u = min(max(u_applied_v, -p.u_max_v), p.u_max_v)
        i = u - p.kp_v_m * self.state.last_error_m
        self.state.integral_v = min(max(i, -p.u_max_v), p.u_max_v)
        self.state.last_output_v = u
