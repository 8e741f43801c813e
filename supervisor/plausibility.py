"""Plausibility of a position sensor, judged by the supervisor from its own readings.

The controller cannot tell a stuck or broken position sensor from a rod at
rest: its loop acts on the reading, and a stuck reading makes it drive the
rod away at full command. The supervisor sees the same ADC frames and the
controller's valve commands (DAC_CMD_AXn) and checks what no healthy axis
does:

* ``jump``: the reading moved faster than the rod can,
  |dy| > max_speed_m_s dt + jump_margin_m between two readings dt apart
  (a broken wire reads 0 V = 0 mm or full scale at once; a loose connector
  spikes).
* ``frozen``: the valve has been commanded beyond ``frozen_command_v`` (well
  past any valve's dead-zone, here 2.4-3.9 V) for at least ``frozen_s`` and
  the readings of the last ``frozen_s`` lie within ``frozen_band_m``, both
  counted in the sensor's own time (its sample counter: a DAQ that stalls
  sends no new samples, and its plant time stands still too): a healthy axis
  would have moved several millimetres (at 5 V the rods run 38-68 mm/s, so
  4-7 mm in 0.1 s; ``frozen_band_m`` is 0.4 mm).
  A rod held by an end stop does not move either; reaching a stop under a
  large command is a fault of its own. Only fresh commands count: when they
  stop (the controller died) the amplifiers centre the valves.

A finding stays present for ``hold_s`` after it was made, so that a
supervisor scan (every 10 ms) sees it; the interlock that reads it latches
the alarm. Pure: the caller passes the times.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

#: One count of the 12-bit position ADC over the 200 mm stroke.
COUNT_M = 0.2 / 4095
#: A frozen window needs this many readings (the supervisor sees one every scan, 10 ms).
FROZEN_MIN_READINGS = 5


@dataclass(frozen=True)
class PlausibilityParams:
    max_speed_m_s: float = 0.3  # twice the fastest rod: 10 V gives ~0.15 m/s (Table 1)
    jump_margin_m: float = 4 * COUNT_M  # ADC noise and a sample's timing jitter
    frozen_command_v: float = 5.0
    frozen_s: float = 0.1
    frozen_band_m: float = 8 * COUNT_M  # ADC noise spreads a still reading over ~3 counts
    hold_s: float = 0.5
    sample_s: float = 0.001  # the DAQ scans at 1 kHz; SAMPLE_CNT counts its scans
    #: A command older than this is no command: the controller stopped sending (it
    #: died or was stopped), the amplifiers' watchdog centred the valves (15 ms).
    command_fresh_s: float = 0.03

    def __post_init__(self) -> None:
        for name in ("max_speed_m_s", "jump_margin_m", "frozen_command_v", "frozen_s",
                     "frozen_band_m", "hold_s", "sample_s", "command_fresh_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"PlausibilityParams.{name} must be a finite number > 0, "
                                 f"got {v!r}")


class SensorWatch:
    """One axis: feed it each new reading and each valve command; ask ``finding``."""

    def __init__(self, params: PlausibilityParams | None = None) -> None:
        self.params = params or PlausibilityParams()
        self._last: tuple[float, float] | None = None  # (t, y) of the last reading
        #: The sensor's own clock: the sum of the readings' dt (sample counter), so a
        #: stalled DAQ (no new samples, plant time standing) never looks frozen.
        self._sensor_t = 0.0
        self._high_since: float | None = None  # sensor time the command went high
        self._recent: deque[tuple[float, float]] = deque()  # (sensor t, y) of the window
        self._cmd_t_s = -math.inf  # when the last command came (the caller's clock)
        self._cmd_v = 0.0
        self.detail = ""  # what the last finding saw, for the log
        self._found: tuple[str, float] | None = None  # (what, when)
        self.jumps = 0
        self.freezes = 0

    def reading(self, t_s: float, pos_m: float, dt_s: float | None = None) -> None:
        """A new reading at ``t_s``; ``dt_s``: the time since the previous reading
        by the sensor's own clock (e.g. its sample counter), else ``t_s`` differences."""
        p = self.params
        if not math.isfinite(pos_m):
            self._flag("jump", t_s)
            return
        if self._last is not None:
            t0, y0 = self._last
            dt = max(0.0, t_s - t0) if dt_s is None else dt_s
            self._sensor_t += dt
            if abs(pos_m - y0) > p.max_speed_m_s * dt + p.jump_margin_m:
                self._flag("jump", t_s)
                self.jumps += 1
                self.detail = (f"jump {1e3 * y0:.2f} -> {1e3 * pos_m:.2f} mm in "
                               f"{1e3 * dt:.1f} ms")
        self._last = (t_s, pos_m)
        if self._high_since is not None and t_s - self._cmd_t_s > p.command_fresh_s:
            self._high_since = None  # no command lately: the valves are centred
        if self._high_since is None:
            return
        now = self._sensor_t
        recent = self._recent
        recent.append((now, pos_m))
        # keep one reading at or before the window's start: the window spans frozen_s
        while len(recent) > 1 and recent[1][0] <= now - p.frozen_s + 1e-9:
            recent.popleft()
        spans = now - recent[0][0] >= p.frozen_s - 1e-9
        if (now - self._high_since >= p.frozen_s - 1e-9 and spans
                and len(recent) >= FROZEN_MIN_READINGS):
            ys = [y for _, y in recent]
            if max(ys) - min(ys) <= p.frozen_band_m:
                if self._found is None or self._found[0] != "frozen":
                    self.freezes += 1
                    self.detail = (f"frozen at {1e3 * pos_m:.2f} mm for "
                                   f"{1e3 * (now - recent[0][0]):.0f} ms of samples under a "
                                   f"command of {self._cmd_v:+.2f} V (beyond "
                                   f"{p.frozen_command_v:g} V for "
                                   f"{1e3 * (now - self._high_since):.0f} ms)")
                self._flag("frozen", t_s)

    def command(self, t_s: float, volts: float) -> None:
        self._cmd_t_s = t_s
        self._cmd_v = volts
        if abs(volts) >= self.params.frozen_command_v:
            if self._high_since is None:
                self._high_since = self._sensor_t
                self._recent.clear()
        else:
            self._high_since = None

    def finding(self, t_s: float) -> str | None:
        """"jump" or "frozen" if found within the last ``hold_s``, else None."""
        if self._found is None or t_s - self._found[1] > self.params.hold_s:
            return None
        return self._found[0]

    def _flag(self, what: str, t_s: float) -> None:
        self._found = (what, t_s)
