"""Reference trajectories of paper Section 5, as pure functions of t (s) -> m.

* ``sine``: r = offset_m + 0.05 sin(0.25 pi t), 20 s (Section 5.2). The paper's
  sine goes negative; ``offset_m`` (default 0.1 m, mid-stroke) keeps it in
  0.05..0.15 m inside the 0..0.2 m stroke.
* ``step``: 0 -> 0.1 m at 1 s, 0.1 -> 0.12 m at 6 s, 12 s (Section 5.3). This
  is the raw step; the law smooths it with the tracking differentiator.
* ``slope``: ramps at +0.005, +0.01, +0.015 m/s extending, then -0.025,
  -0.015, -0.005 m/s retracting, with holds between (Section 5.3).
  Segment table (start time s, duration s, velocity m/s; r starts at 0.02 m)::

      0   1   0       hold 0.020
      1   4  +0.005   0.020 -> 0.040
      5   1   0       hold 0.040
      6   4  +0.010   0.040 -> 0.080
      10  1   0       hold 0.080
      11  4  +0.015   0.080 -> 0.140
      15  2   0       hold 0.140
      17  2  -0.025   0.140 -> 0.090
      19  1   0       hold 0.090
      20  3  -0.015   0.090 -> 0.045
      23  1   0       hold 0.045
      24  5  -0.005   0.045 -> 0.020
      29  1   0       hold 0.020
                      duration 30 s, range 0.02..0.14 m

Before t = 0 a trajectory returns its start value, after its duration its
final value.

Besides Section 5's, a profile of samples (:func:`from_samples`, what a
profile file holds: ``runtime.profile``): linear between samples, held after
the last, common to both axes or one per axis (:meth:`Trajectory.pair`).
:func:`feasibility` says, before a run, where such a profile asks for more
than the axes can do within the following-error limit.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from itertools import pairwise

from controller.td import TDParams, TrackingDifferentiator

STROKE_M = 0.2


@dataclass(frozen=True)
class Trajectory:
    name: str
    duration_s: float
    fn: Callable[[float], float]
    fn2: Callable[[float], float] | None = None
    """Axis 2's reference where it differs from axis 1's (a per-axis profile);
    ``None``: ``fn`` is both axes'."""

    def __call__(self, t_s: float) -> float:
        """Axis 1's reference (both axes' unless :attr:`per_axis`)."""
        return self.fn(t_s)

    @property
    def per_axis(self) -> bool:
        return self.fn2 is not None

    def pair(self, t_s: float) -> tuple[float, float]:
        """(r1, r2) at ``t_s``."""
        r1 = self.fn(t_s)
        return r1, (r1 if self.fn2 is None else self.fn2(t_s))


def sine(offset_m: float = 0.1, amplitude_m: float = 0.05, duration_s: float = 20.0) -> Trajectory:
    """r = offset + 0.05 sin(0.25 pi t) (Section 5.2)."""
    if not (offset_m - amplitude_m >= 0.0 and offset_m + amplitude_m <= STROKE_M):
        raise ValueError(
            f"offset_m={offset_m} +- amplitude_m={amplitude_m} leaves the 0..{STROKE_M} m stroke"
        )
    w = 0.25 * math.pi

    def fn(t_s: float) -> float:
        t = min(max(t_s, 0.0), duration_s)
        return offset_m + amplitude_m * math.sin(w * t)

    return Trajectory("sine", duration_s, fn)


def step(
    levels_m: tuple[float, float, float] = (0.0, 0.1, 0.12),
    times_s: tuple[float, float] = (1.0, 6.0),
    duration_s: float = 12.0,
) -> Trajectory:
    """Raw two-step reference (Section 5.3)."""
    if not all(0.0 <= x <= STROKE_M for x in levels_m):
        raise ValueError(f"levels_m={levels_m} leave the 0..{STROKE_M} m stroke")
    if not (0.0 <= times_s[0] <= times_s[1] <= duration_s):
        raise ValueError(f"times_s={times_s} must be ordered within duration_s={duration_s}")
    r0, r1, r2 = levels_m
    t1, t2 = times_s

    def fn(t_s: float) -> float:
        if t_s < t1:
            return r0
        if t_s < t2:
            return r1
        return r2

    return Trajectory("step", duration_s, fn)


SLOPE_SEGMENTS: tuple[tuple[float, float], ...] = (
    (1.0, 0.0),
    (4.0, 0.005),
    (1.0, 0.0),
    (4.0, 0.010),
    (1.0, 0.0),
    (4.0, 0.015),
    (2.0, 0.0),
    (2.0, -0.025),
    (1.0, 0.0),
    (3.0, -0.015),
    (1.0, 0.0),
    (5.0, -0.005),
    (1.0, 0.0),
)
"""(duration s, velocity m/s) of each segment of ``slope``."""


def slope(start_m: float = 0.02) -> Trajectory:
    """Piecewise-linear multi-slope reference (Section 5.3), 30 s."""
    knots: list[tuple[float, float, float]] = []  # (t_start, r_start, velocity)
    t, r = 0.0, start_m
    for dur, vel in SLOPE_SEGMENTS:
        knots.append((t, r, vel))
        t += dur
        r += dur * vel
    duration = t
    lowest = min(min(k[1] for k in knots), r)
    highest = max(max(k[1] for k in knots), r)
    if not (lowest >= 0.0 and highest <= STROKE_M):
        raise ValueError(f"start_m={start_m} takes the slope profile out of the stroke")

    def fn(t_s: float) -> float:
        tc = min(max(t_s, 0.0), duration)
        for t0, r0, vel in reversed(knots):
            if tc >= t0:
                return r0 + vel * (tc - t0)
        return start_m

    return Trajectory("slope", duration, fn)


def by_name(name: str) -> Trajectory:
    """``sine``, ``step`` or ``slope`` with the defaults above."""
    table: dict[str, Callable[[], Trajectory]] = {"sine": sine, "step": step, "slope": slope}
    try:
        return table[name]()
    except KeyError:
        raise ValueError(
            f"unknown trajectory name {name!r}; expected one of {sorted(table)}"
        ) from None


def _linear(t_s: tuple[float, ...], r_m: tuple[float, ...]) -> Callable[[float], float]:
    """r(t) linear between the samples, the first value before them, the last after."""
    first, last = t_s[0], t_s[-1]

    def fn(t: float) -> float:
        if t <= first:
            return r_m[0]
        if t >= last:
            return r_m[-1]
        i = bisect_right(t_s, t)  # t_s[i - 1] <= t < t_s[i]
        t0 = t_s[i - 1]
        r0 = r_m[i - 1]
        return r0 + (r_m[i] - r0) * (t - t0) / (t_s[i] - t0)

    return fn


def from_samples(name: str, t_s: Iterable[float], r1_m: Iterable[float],
                 r2_m: Iterable[float] | None = None) -> Trajectory:
    """The profile through the samples (t_i, r_i): linear between them, held after
    the last; lasts until the last sample. ``r2_m``: axis 2's own samples at the
    same times (a per-axis profile)."""
    ts = tuple(float(v) for v in t_s)
    cols = [tuple(float(v) for v in r1_m)] + ([] if r2_m is None else
                                              [tuple(float(v) for v in r2_m)])
    if len(ts) < 2 or any(len(c) != len(ts) for c in cols):
        raise ValueError(f"a profile needs at least two samples, each with t and r; got "
                         f"{len(ts)} times and {[len(c) for c in cols]} values")
    if not all(math.isfinite(v) for c in (ts, *cols) for v in c):
        raise ValueError("a profile's samples must be finite numbers")
    if ts[0] < 0.0 or any(b <= a for a, b in pairwise(ts)):
        raise ValueError("a profile's t must start at 0 or later and increase")
    fn2 = None if r2_m is None else _linear(ts, cols[1])
    return Trajectory(name, ts[-1], _linear(ts, cols[0]), fn2)


def feasibility(traj: Trajectory, period_s: float, duration_s: float, td: TDParams | None,
                top_speed_m_s: float, following_max_m: float) -> str | None:
    """Where the profile asks for more than the axes can do: ``None`` if nothing,
    else one line saying when, how fast and how far behind.

    A kinematic bound, period by period: the law's reference (the tracking
    differentiator's output with ``td``, the profile itself without) against
    an axis that follows it exactly but no faster than ``top_speed_m_s``
    (its identified velocity gain at full valve). The distance it falls behind
    is a lower bound of the following error the run would see (the PI's own
    lag comes on top); over ``following_max_m`` the run would trip that limit
    (``controller.limits``), so it is said before the run instead. A jump
    between two samples is what the tracking differentiator smooths (its
    acceleration bound r0): a staircase passes when its steps' peak speed
    sqrt(r0 * D) is within the top speed."""
    if not (period_s > 0.0 and top_speed_m_s > 0.0 and following_max_m > 0.0):
        raise ValueError(f"period_s={period_s}, top_speed_m_s={top_speed_m_s} and "
                         f"following_max_m={following_max_m} must be > 0")
    n = max(1, round(duration_s / period_s))
    tds = [TrackingDifferentiator(td), TrackingDifferentiator(td)] if td is not None else []
    y = list(traj.pair(0.0))
    prev = list(y)
    fastest = [0.0, 0.0]  # the reference's highest speed so far, per axis
    worst, worst_k, worst_axis, worst_speed = 0.0, 0, 1, 0.0
    step_max = top_speed_m_s * period_s
    for k in range(n):
        r = traj.pair(k * period_s)
        for i in (0, 1):
            ref = tds[i].step(r[i], period_s) if tds else r[i]
            fastest[i] = max(fastest[i], abs(ref - prev[i]) / period_s)
            prev[i] = ref
            y[i] += max(-step_max, min(step_max, ref - y[i]))
            behind = abs(ref - y[i])
            if behind > worst:
                worst, worst_k, worst_axis, worst_speed = behind, k, i + 1, fastest[i]
    if worst <= following_max_m:
        return None
    return (f"by t = {worst_k * period_s:.2f} s the reference of axis {worst_axis} moves at "
            f"up to {worst_speed * 1e3:.0f} mm/s, faster than the axes' top speed "
            f"({top_speed_m_s * 1e3:.0f} mm/s at full valve, from the identified models): "
            f"they would fall {worst * 1e3:.1f} mm behind, over the following-error limit "
            f"of {following_max_m * 1e3:g} mm")
