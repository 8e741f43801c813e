"""The emulator's bus side: CAN frames to the typed frames of the bus contract
(``bus.messages``) and back, through the codec: the only part of the process
that knows the DBC."""

from __future__ import annotations

from collections.abc import Sequence

import can

from bus.codec import Codec
from bus.messages import Frame, from_decoded


def decode(codec: Codec, msg: can.Message) -> Frame | None:
    """The typed frame of ``msg``, or None when the codec refuses it."""
    d = codec.try_decode(msg)
    return None if d is None else from_decoded(d)


def encode(codec: Codec, frames: Sequence[Frame]) -> list[can.Message]:
    return [r.to_message(codec) for r in frames]
