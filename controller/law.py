"""One control period of the whole scheme, paper Sections 3-4 (Figures 5-6).

Per tick, with r the reference and y1, y2 the measured positions (m)::

    r_td = TD[r]                                    Eqs. (61)-(62), optional
    y_e  = y1 - y2                                  Eq. (21)
    u_e  = SYNC[y_e]       none: 0 | pid: PI on -y_e | ladrc: Eqs. (54)-(57)
    u_ci = PI_i[r_td - y_i] (+ r_td' / K_i)         Eq. (28) (+ optional feedforward)
    v1   = N1^-1(u_c1 + u_e),  v2 = N2^-1(u_c2 - u_e)   Eq. (29), Section 4
    v_i  = clamp(v_i, +-10 V)

With a reference per axis (``step(..., r2_m=...)``, a per-axis profile) each
axis has its own TD and PI on its own r_i, and the sync loop holds the
commanded difference instead of zero: y_e = (y1 - y2) - (r1_td - r2_td).
Without ``r2_m`` both axes share r (the paper's scheme, exactly as above).

Sign conventions: positive error / command extends the rod; u_e is added to
axis 1 and subtracted from axis 2, so y_e > 0 (axis 1 ahead) makes
v1 smaller relative to v2. The inverse is the MRADIC (``adaptive``, which
adapts on u_ci +- u_e, the signal it actually inverts), the fixed initial
estimate (``fixed``) or none.

Velocity feedforward (``feedforward=True``, not in the paper): the PI alone
follows a ramp r' only with a lag error r' / (k_p K_i), about 3 mm for the
sine of Section 5.2 (K_i ~ 0.015 (m/s)/V is the identified velocity gain of
axis i, `ffrls.velocity_gain`). Adding r_td' / K_i (the TD's derivative, or
the backward difference of r without TD) to u_ci removes that lag; the PI
then only corrects what the model gets wrong.

Anti-windup across the blocks: before the PI runs, the law computes the range
of u the inverse can still deliver with the valve at +-10 V (DZ_hat(+-10)
for an inverse, +-10 V without) minus the sync term, and passes it to the PI,
whose conditional integration then stops at the saturation that actually
happens downstream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from controller.deadzone_inverse import Delta, FixedInverse, FixedInverseParams, inverse
from controller.ladrc import LADRC, LADRCParams
from controller.mradic import DELTA10, DELTA20, MRADIC, MRADICParams
from controller.pi import PI, PIParams
from controller.pid_sync import NoSync, PIDSync, PIDSyncParams, SyncController
from controller.td import TDParams, TrackingDifferentiator
from paper.arx import PAPER_PERIOD_S, TABLE1_G1, TABLE1_G2, Theta, velocity_gain
from paper.checks import require_positive
from paper.names import Inverse, Sync

SyncMode = Sync
InverseMode = Inverse
_NO_DELTA: Delta = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class LawParams:
    sync: SyncMode = "ladrc"
    inverse: InverseMode = "adaptive"
    use_td: bool = True
    feedforward: bool = False
    hold_band_v: float = 0.0
    """|u| below this (V) is treated as u = 0 (Eq. 29: valve centred); 0 = off."""
    """Add the velocity feedforward r' / K_i to each PI output (see module docstring)."""
    theta1: Theta = TABLE1_G1
    theta2: Theta = TABLE1_G2
    """Identified ARX models (ffrls.py convention) of axis 1 and 2."""
    delta10: Delta = DELTA10
    delta20: Delta = DELTA20
    """Initial (adaptive) or fixed dead-zone estimates per axis."""
    period_s: float = PAPER_PERIOD_S
    """Control period: the MRADIC filters and the feedforward's velocity gains are
    designed for it (``step``'s dt_s drives the PI, LESO, TD and the adaptive law's
    integration; a driver passes this period)."""
    theta_period_s: float = PAPER_PERIOD_S
    """The period theta1/theta2 are discrete at (Table 1: the paper's 5 ms); must be
    ``period_s`` (``paper.arx.resample_arx`` makes a model of another period fit)."""
    v_limit_v: float = 10.0
    pi: PIParams = field(default_factory=PIParams)
    ladrc: LADRCParams = field(default_factory=LADRCParams)
    pid: PIDSyncParams = field(default_factory=PIDSyncParams)
    td: TDParams = field(default_factory=TDParams)
    mradic: MRADICParams = field(default_factory=MRADICParams)
    """Adaptive-law settings; its theta, delta0, kp, ki, period_s and
    v_limit_v are replaced per axis by the fields above."""

    def __post_init__(self) -> None:
        if self.sync not in ("none", "pid", "ladrc"):
            raise ValueError(f"sync must be 'none', 'pid' or 'ladrc', got {self.sync!r}")
        if self.inverse not in ("adaptive", "fixed", "none"):
            raise ValueError(f"inverse must be 'adaptive', 'fixed' or 'none', got {self.inverse!r}")
        require_positive("period_s", self.period_s)
        if abs(self.theta_period_s - self.period_s) > 1e-9:
            raise ValueError(f"theta1/theta2 are discrete at {self.theta_period_s} s but "
                             f"period_s is {self.period_s} s: resample them "
                             f"(paper.arx.resample_arx) or identify at {self.period_s} s")
        if self.use_td and self.td.h0_s < self.period_s:
            raise ValueError(f"td.h0_s = {self.td.h0_s} s must be >= period_s = "
                             f"{self.period_s} s (Han's fhan: h0 >= h)")
        if not (math.isfinite(self.hold_band_v) and 0.0 <= self.hold_band_v < 1.0):
            raise ValueError(f"hold_band_v must be within [0, 1) V, got {self.hold_band_v}")
        require_positive("v_limit_v", self.v_limit_v)
        # Fail early on bad thetas / deltas (the per-axis parameter objects validate).
        self.axis_mradic(1)
        self.axis_mradic(2)

    def axis_mradic(self, axis: int) -> MRADICParams:
        """The MRADIC parameters of ``axis`` (1 or 2)."""
        if axis not in (1, 2):
            raise ValueError(f"axis must be 1 or 2, got {axis}")
        return replace(
            self.mradic,
            theta=self.theta1 if axis == 1 else self.theta2,
            delta0=self.delta10 if axis == 1 else self.delta20,
            kp_v_m=self.pi.kp_v_m,
            ki_v_ms=self.pi.ki_v_ms,
            period_s=self.period_s,
            v_limit_v=self.v_limit_v,
        )


@dataclass(frozen=True)
class LawSnapshot:
    """Internals of the last ``step`` (SI units), for traces."""

    r_m: float
    r_td_m: float
    rd_td_m_s: float
    y_e_m: float
    u_e_v: float
    u_c1_v: float
    u_c2_v: float
    v1_v: float
    v2_v: float
    delta1: Delta
    delta2: Delta
    """Dead-zone estimates in use (zeros for inverse='none')."""
    e1_1_m: float
    e1_2_m: float
    """MRADIC model errors e1 = y - y_m (0 unless inverse='adaptive')."""


class SyncLaw:
    """PI + dead-zone inverse per axis, synchronisation controller, TD."""

    def __init__(self, params: LawParams | None = None) -> None:
        self.params = params if params is not None else LawParams()
        p = self.params
        self._pi1 = PI(p.pi)
        self._pi2 = PI(p.pi)
        self._td = TrackingDifferentiator(p.td)
        self._sync: SyncController
        if p.sync == "ladrc":
            self._sync = LADRC(p.ladrc)
        elif p.sync == "pid":
            self._sync = PIDSync(p.pid)
        else:
            self._sync = NoSync()
        self._adaptive = p.inverse == "adaptive"
        self._mr1 = MRADIC(p.axis_mradic(1)) if self._adaptive else None
        self._mr2 = MRADIC(p.axis_mradic(2)) if self._adaptive else None
        self._fx1 = FixedInverse(FixedInverseParams(p.delta10)) if p.inverse == "fixed" else None
        self._fx2 = FixedInverse(FixedInverseParams(p.delta20)) if p.inverse == "fixed" else None
        self._last = (0.0,) * 9
        self._inv_k1 = 1.0 / velocity_gain(p.theta1, p.period_s)
        self._inv_k2 = 1.0 / velocity_gain(p.theta2, p.period_s)
        self._r_prev: float | None = None
        self._td2 = TrackingDifferentiator(p.td)  # axis 2's, for a per-axis reference
        self._r2_prev: float | None = None
        self._r2 = (0.0, 0.0)  # (r2, r2_td) of the last step

    def reset(self) -> None:
        self._pi1.reset()
        self._pi2.reset()
        self._td.reset()
        self._td2.reset()
        self._r2_prev = None
        self._r2 = (0.0, 0.0)
        self._sync.reset()
        for m in (self._mr1, self._mr2):
            if m is not None:
                m.reset()
        self._last = (0.0,) * 9
        self._r_prev = None

    def restart(self) -> None:
        """After a reset fault, before the law drives again: every state starts
        afresh (PI integrators, TD, sync observer, the adaptive law's filters,
        which initialise at rest on the next measurement), except what the
        dead-zone inverse has learnt: its estimates carry on."""
        learnt = [(m, m.state.delta_hat, m.state.delta_applied)
                  for m in (self._mr1, self._mr2) if m is not None]
        self.reset()
        for m, hat, applied in learnt:
            m.state.delta_hat, m.state.delta_applied = hat, applied

    @staticmethod
    def safe_output() -> tuple[float, float]:
        """Valve commands for a safe state: spools centred."""
        return (0.0, 0.0)

    def _delta(self, axis: int) -> Delta:
        m = self._mr1 if axis == 1 else self._mr2
        if m is not None:
            return m.delta_hat
        f = self._fx1 if axis == 1 else self._fx2
        return f.delta if f is not None else _NO_DELTA

    def step(self, r_m: float, y1_m: float, y2_m: float, dt_s: float,
             r2_m: float | None = None) -> tuple[float, float]:
        """One control period; returns (v1_v, v2_v), each within +-v_limit_v.
        ``r2_m``: axis 2's own reference (``r_m`` is then axis 1's)."""
        p = self.params
        lim = p.v_limit_v
        r_td = self._td.step(r_m, dt_s) if p.use_td else r_m
        if r2_m is None:
            r2_td = r_td
            y_e = y1_m - y2_m
        else:
            r2_td = self._td2.step(r2_m, dt_s) if p.use_td else r2_m
            y_e = (y1_m - y2_m) - (r_td - r2_td)
        self._r2 = (r_m if r2_m is None else r2_m, r2_td)
        u_e = self._sync.step(y_e, dt_s)

        d1 = self._delta(1)
        d2 = self._delta(2)
        # What each inverse can still deliver with the valve at +-lim.
        if d1[0] > 0.0:
            hi1, lo1 = d1[0] * lim - d1[1], -d1[2] * lim - d1[3]
            hi2, lo2 = d2[0] * lim - d2[1], -d2[2] * lim - d2[3]
        else:
            hi1 = hi2 = lim
            lo1 = lo2 = -lim
        ff1 = ff2 = 0.0
        if p.feedforward:
            if p.use_td:
                rd = self._td.state.v2_m_s
            else:
                rd = 0.0 if self._r_prev is None else (r_m - self._r_prev) / dt_s
            self._r_prev = r_m
            rd2 = rd
            if r2_m is not None:
                if p.use_td:
                    rd2 = self._td2.state.v2_m_s
                else:
                    rd2 = 0.0 if self._r2_prev is None else (r2_m - self._r2_prev) / dt_s
                self._r2_prev = r2_m
            ff1 = rd * self._inv_k1
            ff2 = rd2 * self._inv_k2
        u_c1 = ff1 + self._pi1.step(r_td - y1_m, dt_s, lo1 - u_e - ff1, hi1 - u_e - ff1)
        u_c2 = ff2 + self._pi2.step(r2_td - y2_m, dt_s, lo2 + u_e - ff2, hi2 + u_e - ff2)
        u1 = u_c1 + u_e
        u2 = u_c2 - u_e
        eps = p.hold_band_v
        if eps > 0.0:  # centre the valve for tiny commands instead of jumping across the band
            if -eps < u1 < eps:
                u1 = 0.0
            if -eps < u2 < eps:
                u2 = 0.0

        if self._mr1 is not None and self._mr2 is not None:
            v1 = self._mr1.step(u1, y1_m, dt_s)
            v2 = self._mr2.step(u2, y2_m, dt_s)
        elif self._fx1 is not None:
            v1 = inverse(u1, d1)
            v2 = inverse(u2, d2)
        else:
            v1, v2 = u1, u2
        if v1 > lim:
            v1 = lim
        elif v1 < -lim:
            v1 = -lim
        if v2 > lim:
            v2 = lim
        elif v2 < -lim:
            v2 = -lim
        self._last = (r_m, r_td, self._td.state.v2_m_s, y_e, u_e, u_c1, u_c2, v1, v2)
        return v1, v2

    def reference2(self) -> tuple[float, float]:
        """(r2, r2_td) of the last ``step``: axis 2's reference and its smoothed
        value (axis 1's when the axes share one)."""
        return self._r2

    def trace_values(self) -> tuple[float, ...]:
        """Cheap flat view of the last step for per-tick traces:
        (r_td, u_e, u_c1, u_c2, *delta1, *delta2)."""
        last = self._last
        return (last[1], last[4], last[5], last[6], *self._delta(1), *self._delta(2))

    def snapshot(self) -> LawSnapshot:
        """The internals of the last ``step`` (built on demand, not per tick)."""
        r, r_td, rd, y_e, u_e, u_c1, u_c2, v1, v2 = self._last
        e1_1 = self._mr1.state.e1_m if self._mr1 is not None else 0.0
        e1_2 = self._mr2.state.e1_m if self._mr2 is not None else 0.0
        return LawSnapshot(
            r_m=r,
            r_td_m=r_td,
            rd_td_m_s=rd if self.params.use_td else 0.0,
            y_e_m=y_e,
            u_e_v=u_e,
            u_c1_v=u_c1,
            u_c2_v=u_c2,
            v1_v=v1,
            v2_v=v2,
            delta1=self._delta(1),
            delta2=self._delta(2),
            e1_1_m=e1_1,
            e1_2_m=e1_2,
        )
