"""The controller's motion limits: position window, following error per axis,
sync error (the issue's "safety, always on"; no supervisor needed).

Pure: :class:`Limits` is checked once per period against the law's record of
that period (``e_i = r_td - y_i``, the tracking error against the law's
smoothed reference; ``e_s = y1 - y2``, the sync error of paper eq. (1)). The
controller process turns a limit exceeded into a latched fault (0 V).

Defaults follow from the stroke S: position window -0.01 S .. 1.01 S (a
sensor at its rail or a broken wire reads outside), following error S / 10,
sync error S / 20 (0.2 m: 20 mm and 10 mm, an order of magnitude above the
shipped scenarios' tracking and sync errors, below what a dead valve or a
runaway axis reaches in a second).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Limits:
    position_min_m: float
    position_max_m: float
    following_max_m: float
    sync_max_m: float

    def __post_init__(self) -> None:
        if not self.position_min_m < self.position_max_m:
            raise ValueError(f"position window {self.position_min_m}..{self.position_max_m} m "
                             f"is empty")
        if not (self.following_max_m > 0.0 and self.sync_max_m > 0.0):
            raise ValueError(f"following_max_m={self.following_max_m} and "
                             f"sync_max_m={self.sync_max_m} must be > 0")

    @classmethod
    def from_stroke(cls, stroke_m: float, window_m: tuple[float, ...] = (),
                    following_max_m: float = 0.0, sync_max_m: float = 0.0) -> Limits:
        """The limits of a ``stroke_m`` rig; an empty window or a 0 limit is the default."""
        lo, hi = window_m if window_m else (-0.01 * stroke_m, 1.01 * stroke_m)
        return cls(lo, hi, following_max_m or stroke_m / 10.0, sync_max_m or stroke_m / 20.0)

    def in_window(self, pos_m: float) -> bool:
        return self.position_min_m <= pos_m <= self.position_max_m

    def exceeded(self, e1_m: float, e2_m: float, es_m: float) -> tuple[bool, bool, bool]:
        """(axis 1 following, axis 2 following, sync) over their limits. A NaN
        error (no reference yet) exceeds nothing: the finite check of the law's
        output is a fault of its own."""
        return (abs(e1_m) > self.following_max_m, abs(e2_m) > self.following_max_m,
                abs(es_m) > self.sync_max_m)
