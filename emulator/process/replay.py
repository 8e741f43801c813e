"""A recorded plant: the emulator's side of a lockstep recording, answered tick by tick.

`twinrig emulator --replay RUN.log` (or ``.blf``) stands in for the rig:
a lockstep controller connected to it gets, for its TICK k, exactly the ADC
frames the emulator sent in answer to TICK k when the recording was made
(and, before its first tick, the initial samples). So a controller run
against the recording of a run with the same thetas and settings repeats it
period for period: a regression test of a controller against recorded plant
data, no physics in the loop (e.g. a new version of the law, or the same
law on another machine, must command what the recorded one commanded).

What is taken from the recording: for each tick k, the first ADC_AXn and
ADC_P_AXn frames that echo k in TICK_LO (unwrapped in recording order; one
of each: a resent tick's repeated answers are skipped); the frames echoing
0xFFFF before any tick are the initial samples. Heartbeats
are the replayer's own (HB_EMULATOR, RUNNING). A TICK beyond the recording
is not answered (the controller's lockstep timeout then ends its run with a
clear message) and is counted.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import can

from bus.codec import Codec

ANSWER_MESSAGES = ("ADC_AX1", "ADC_AX2", "ADC_P_AX1", "ADC_P_AX2")
NO_TICK = 0xFFFF


class ReplayError(ValueError):
    """The recording cannot stand in for the plant (missing, unreadable, no answers)."""


@dataclass
class RecordedPlant:
    initial: list[can.Message] = field(default_factory=list)
    answers: dict[int, list[can.Message]] = field(default_factory=dict)
    source: str = ""

    @property
    def ticks(self) -> int:
        return len(self.answers)

    def answer(self, tick: int) -> list[can.Message] | None:
        return self.answers.get(tick)


def load_recorded_plant(path: str | Path, codec: Codec | None = None) -> RecordedPlant:
    """Group the emulator's answers of a recording by the controller's ticks."""
    p = Path(path)
    if not p.exists():
        raise ReplayError(f"recording {str(p)!r} not found")
    codec = codec or Codec()
    try:
        with can.LogReader(str(p)) as reader:
            frames = list(reader)
    except (OSError, ValueError) as exc:
        raise ReplayError(f"cannot read recording {str(p)!r}: {exc}") from None
    return group_answers(frames, codec, str(p))


def group_answers(frames: Iterable[can.Message], codec: Codec, source: str = "") -> RecordedPlant:
    """Answers keyed by the tick they echo (TICK_LO, unwrapped in recording order):
    frames from the controller and the emulator reach a recorder over different
    links, so a TICK and its answer may be recorded in either order."""
    ids = {codec.frame_id(n): n for n in ANSWER_MESSAGES}
    plant = RecordedPlant(source=source)
    groups: dict[int, dict[str, can.Message]] = {}
    initial: dict[str, can.Message] = {}
    base: int | None = None  # the newest unwrapped tick seen
    for msg in frames:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            continue
        name = ids.get(msg.arbitration_id)
        if name is None:
            continue
        d = codec.try_decode(msg)
        if d is None:
            continue
        echo = int(d.raw["TICK_LO"])
        if echo == NO_TICK and base is None:
            initial.setdefault(name, msg)
            continue
        if base is None:
            k = echo
        else:
            k = (base & ~0xFFFF) | echo
            if k < base - 0x8000:
                k += 0x10000
            elif k > base + 0x8000:
                k -= 0x10000
        base = k if base is None else max(base, k)
        groups.setdefault(k, {}).setdefault(name, msg)
    for k in sorted(groups):
        g = groups[k]
        if len(g) == len(ANSWER_MESSAGES):
            plant.answers[k] = [g[n] for n in ANSWER_MESSAGES]
    if len(initial) != len(ANSWER_MESSAGES) or not plant.answers:
        raise ReplayError(f"{source or 'the recording'}: no lockstep answers in it (record "
                          f"a lockstep run: twinrig experiment --clock lockstep --record "
                          f"FILE.log)")
    plant.initial = [initial[n] for n in ANSWER_MESSAGES]
    return plant
