"""The approach: from where the rods are to the profile's start, together.

A profile (``controller.trajectories``) starts at r(0) wherever the rods
are; on a rig they are wherever the last run, or the operator, left them.
The approach is one ramp, common to both axes, from the measured start
s = (y1 + y2) / 2 to r(0) at ``speed_m_s``; the law tracks it like any
reference (its sync loop holds the axes together on the way), and the
profile's time starts when the ramp arrives::

    r_a(t) = s + sign(r0 - s) * min(speed * (t + T_a), |r0 - s|),  -T_a <= t < 0
    T_a    = ceil(|r0 - s| / speed / T) * T                          (whole periods)

in profile time t (negative during the approach). Rods already within
``tolerance_m`` of r(0) (both of them) need none: zero periods, the profile
runs exactly as without an approach (the lockstep runs of the paper start the
emulator at r(0)).

A profile with a reference per axis starts at (r1(0), r2(0)): both axes leave
s together and arrive together, the one with the longer way at ``speed_m_s``,
the other at the same fraction of its way per period (the commanded
difference grows linearly from 0 to r1(0) - r2(0); :meth:`Approach.pair`).

Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Approach:
    start_m: float
    target_m: float
    speed_m_s: float
    periods: int
    """Whole control periods of the approach (0: none)."""
    period_s: float
    target2_m: float | None = None
    """Axis 2's target where it differs from axis 1's (a per-axis profile)."""

    def __post_init__(self) -> None:
        if not self.speed_m_s > 0.0:
            raise ValueError(f"speed_m_s={self.speed_m_s} must be > 0")
        if not self.period_s > 0.0 or self.periods < 0:
            raise ValueError(f"period_s={self.period_s}, periods={self.periods}")

    @classmethod
    def plan(cls, y1_m: float, y2_m: float, target_m: float, speed_m_s: float,
             period_s: float, tolerance_m: float = 0.0,
             target2_m: float | None = None) -> Approach:
        """The approach from measured (y1, y2) to ``target_m`` = r(0) (and axis 2
        to ``target2_m`` = r2(0), if given)."""
        if not (speed_m_s > 0.0 and period_s > 0.0):
            raise ValueError(f"speed_m_s={speed_m_s} and period_s={period_s} must be > 0")
        start = 0.5 * (y1_m + y2_m)
        t2 = target_m if target2_m is None else target2_m
        if max(abs(y1_m - target_m), abs(y2_m - t2)) <= tolerance_m:
            return cls(target_m, target_m, speed_m_s, 0, period_s, target2_m)
        way = max(abs(target_m - start), abs(t2 - start))
        periods = math.ceil(way / speed_m_s / period_s - 1e-9)
        return cls(start, target_m, speed_m_s, max(periods, 1), period_s, target2_m)

    @property
    def duration_s(self) -> float:
        return self.periods * self.period_s

    def __call__(self, k: int) -> float:
        """The reference of approach period k (0 .. periods-1); the target after."""
        if k >= self.periods:
            return self.target_m
        dist = self.target_m - self.start_m
        travelled = min(self.speed_m_s * k * self.period_s, abs(dist))
        return self.start_m + math.copysign(travelled, dist)

    def pair(self, k: int) -> tuple[float, float]:
        """(r1, r2) of approach period k; (:meth:`__call__`, the same) without a
        target of axis 2's own."""
        if self.target2_m is None:
            r = self(k)
            return r, r
        if k >= self.periods:
            return self.target_m, self.target2_m
        d1, d2 = self.target_m - self.start_m, self.target2_m - self.start_m
        way = max(abs(d1), abs(d2))
        frac = min(self.speed_m_s * k * self.period_s / way, 1.0) if way > 0.0 else 1.0
        return self.start_m + d1 * frac, self.start_m + d2 * frac
