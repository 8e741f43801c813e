"""An excitation that determines the parameters `twinrig fit` estimates, one axis.

Pure: a policy from the measured position to the valve command, one call per
control period; no I/O, no clock. The segments, in order:

1. a staircase through the dead-zone in both directions: each magnitude of
   ``stair_v`` held ``stair_s`` extending, then the same retracting (the
   break-points and the slopes on either side of them: which magnitudes move
   the rod, and how fast);
2. steps of both signs at the amplitudes of ``step_v``, each held ``step_s``
   (the valve gain per direction at large openings, the spool and hydraulic
   transients, the friction at speed);
3. a closed-loop segment of ``relay_s``: random levels (``relay_v``), each
   held 40..150 ms, whose sign is random while the rod is within
   ``band_m`` of mid-stroke and points back towards it outside (a relay
   position loop: rich in transients, never near a stop).

Before each move of segments 1 and 2 the rod is brought back to mid-stroke
when it is more than ``band_m`` away: a bang-bang move at ``recentre_v``
(beyond any plausible dead-zone) until it crosses mid-stroke, then 0 V for
0.1 s, so that no segment runs into an end stop.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class ExcitationSpec:
    stair_v: tuple[float, ...] = (1.0, 2.0, 2.6, 3.2, 3.8, 4.4, 5.0, 5.8, 6.6)
    stair_s: float = 0.2
    step_v: tuple[float, ...] = (7.0, 10.0, 5.5)
    step_s: float = 0.12
    relay_v: tuple[float, float] = (4.5, 8.5)
    relay_hold_s: tuple[float, float] = (0.04, 0.15)
    relay_s: float = 3.0
    mid_m: float = 0.1
    band_m: float = 0.03
    recentre_v: float = 6.5
    settle_s: float = 0.1
    recentre_max_s: float = 2.0

    def __post_init__(self) -> None:
        if not all(0.0 < v <= 10.0 for v in (*self.stair_v, *self.step_v, *self.relay_v,
                                              self.recentre_v)):
            raise ValueError("ExcitationSpec: every voltage must be within (0, 10] V")
        for name in ("stair_s", "step_s", "relay_s", "settle_s", "recentre_max_s", "band_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ExcitationSpec.{name} must be > 0")

    def scaled(self, factor: float) -> ExcitationSpec:
        """The same excitation with every duration times ``factor`` (a longer record)."""
        return replace(self, stair_s=self.stair_s * factor, step_s=self.step_s * factor,
                       relay_s=self.relay_s * factor)

    def nominal_s(self) -> float:
        """Its length without the recentring moves."""
        return 2 * len(self.stair_v) * self.stair_s + 2 * len(self.step_v) * self.step_s \
            + self.relay_s


@dataclass
class Excitation:
    """One axis' excitation: :meth:`command` each period, until :attr:`done`."""

    spec: ExcitationSpec
    period_s: float
    seed: int = 0
    done: bool = False
    _moves: list[tuple[float, int]] = field(default_factory=list)
    _left: int = 0
    _level: float = 0.0
    _recentring: bool = False
    _recentre_periods: int = 0
    _below: bool = False
    _settle: int = 0
    _relay_left: int = 0
    _in_moves: bool = True

    def __post_init__(self) -> None:
        s, p = self.spec, self.period_s
        self._rng = np.random.default_rng(self.seed)
        for v in s.stair_v:
            self._moves += [(v, self._n(s.stair_s)), (-v, self._n(s.stair_s))]
        for v in s.step_v:
            self._moves += [(v, self._n(s.step_s)), (-v, self._n(s.step_s))]
        self._relay_left = self._n(s.relay_s)
        self._settle_n = self._n(s.settle_s)
        self._recentre_max = self._n(s.recentre_max_s)
        assert p > 0.0

    def _n(self, seconds: float) -> int:
        return max(1, round(seconds / self.period_s))

    def command(self, pos_m: float) -> float:
        """The valve command [V] for the period that starts with the measured ``pos_m``."""
        s = self.spec
        if self.done:
            return 0.0
        if self._recentring:
            return self._recentre(pos_m)
        if self._left > 0 and self._in_moves:  # segments 1 and 2 (the relay counts its own)
            self._left -= 1
            return self._level
        if self._moves:
            if abs(pos_m - s.mid_m) > s.band_m:
                self._recentring, self._below = True, pos_m < s.mid_m
                self._recentre_periods, self._settle = 0, 0
                return self._recentre(pos_m)
            self._level, n = self._moves.pop(0)
            self._left = n - 1
            return self._level
        if self._relay_left > 0:
            self._relay_left -= 1
            if self._left <= 0 or self._in_moves:
                self._in_moves = False
                lo, hi = (self._n(x) for x in s.relay_hold_s)
                self._left = int(self._rng.integers(lo, hi + 1))
                magnitude = float(self._rng.uniform(*s.relay_v))
                if pos_m > s.mid_m + s.band_m:
                    sign = -1.0
                elif pos_m < s.mid_m - s.band_m:
                    sign = 1.0
                else:
                    sign = 1.0 if self._rng.random() < 0.5 else -1.0
                self._level = sign * magnitude
            self._left -= 1
            return self._level
        self.done = True
        return 0.0

    def _recentre(self, pos_m: float) -> float:
        s = self.spec
        self._recentre_periods += 1
        if self._settle == 0 and (pos_m < s.mid_m) == self._below \
                and self._recentre_periods < self._recentre_max:
            return s.recentre_v if self._below else -s.recentre_v
        self._settle += 1
        if self._settle >= self._settle_n:
            self._recentring = False
        return 0.0
