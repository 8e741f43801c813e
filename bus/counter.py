"""Rolling counters of the frames that switch something: a receiver takes such a
frame only when its counter moves on.

The CRC-8 (``bus.crc``) catches flipped bits; it does not catch a frame that is
whole but old (a replayed, repeated or frozen frame) or a random frame whose
CRC byte happens to match (1 in 256). The counter does: each sender counts its
frames of that id (``SCAN_CNT`` of PLC_DO and PLC_DI, ``ALIVE_CNT`` of the
heartbeats, ``TICK_LO`` of CTRL_STATUS), and :meth:`RollingCounter.check`
accepts a frame whose counter is 1 to ``max_step`` ahead of the last one
accepted (a few frames may be lost between two). A frame that does not move on
is refused, and its counter kept aside: the next frame that moves on from *it*
is accepted too (the sender restarted and counts from 0 again, at the cost of
one frame), while a single stray frame between two good ones costs nothing
(the next good one moves on from the last good one). So a stuck counter is
refused for as long as it is stuck, and a sender that comes back is followed.

What the receiver does with a refusal is its own: the emulator's PLC I/O keeps
its last good image (its I/O watchdog runs out if no good one comes), the
supervisor keeps its last good input image. :meth:`RollingCounter.check` gives a
line when a run of refusals starts and when it ends, so each is logged once.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class RollingCounter:
    """One id's counter at a receiver (see the module docstring)."""

    name: str
    """What is counted, for the log: ``"PLC_DO SCAN_CNT"``."""
    max_step: int = 8
    modulo: int = 256
    last: int | None = None
    """The counter of the last frame accepted (None: none yet)."""
    refused: int = 0
    """Frames refused in all."""
    refusing: str = ""
    """Why frames are refused now ("": the last one was accepted)."""
    run: int = 0
    """Frames refused since the last accepted one."""
    _aside: int | None = None

    def __post_init__(self) -> None:
        if not 1 <= self.max_step < self.modulo // 2:
            raise ValueError(f"max_step must be within 1..{self.modulo // 2 - 1}, "
                             f"got {self.max_step!r}")

    def step(self, before: int, now: int) -> int:
        """How far ``now`` is ahead of ``before``, modulo the counter's range."""
        return (now - before) % self.modulo

    def check(self, cnt: int) -> tuple[bool, str | None]:
        """Whether a frame with counter ``cnt`` is to be taken, and a line to log when a
        run of refusals starts (why) or ends (how many were refused); None otherwise."""
        last = self.last
        ok = last is None or 1 <= self.step(last, cnt) <= self.max_step
        if not ok and self._aside is not None:
            ok = 1 <= self.step(self._aside, cnt) <= self.max_step  # the sender restarted
        if ok:
            self.last, self._aside = cnt, None
            line = None
            if self.refusing:
                line = (f"{self.name} moves on again ({self.run} frame"
                        f"{'' if self.run == 1 else 's'} refused: {self.refusing})")
            self.refusing, self.run = "", 0
            return True, line
        assert last is not None
        self._aside = cnt
        self.refused += 1
        self.run += 1
        if self.refusing:
            return False, None
        self.refusing = (f"{self.name} stuck at {cnt}" if cnt == last
                         else f"{self.name} jumped {last} -> {cnt}")
        return False, f"frame refused: {self.refusing}"


#: What a process logs when its receivers do not check counters (a mutant's).
COUNTER_OFF_WARNING = ("WARNING: COUNTER CHECK OFF: frames whose counter does not move on are "
                       "acted on (a test's mutant: never on a rig)")
