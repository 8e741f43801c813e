"""What the codec gives and raises: decoded frames, per-message statistics,
a signal's scaling, and the codec's errors (one line each)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum

SignalValue = int | float
RawValues = Mapping[str, int]
PhysValues = Mapping[str, SignalValue]


# --------------------------------------------------------------------------- errors


class CodecError(Exception):
    """Base of the codec's errors."""


class EncodeError(CodecError, ValueError):
    """A message could not be encoded; ``signal`` names the offending signal
    (``None`` when the message itself is the problem, e.g. an unknown name)."""

    def __init__(self, message_name: str, signal: str | None, reason: str) -> None:
        self.message_name = message_name
        self.signal = signal
        self.reason = reason
        where = f"{message_name}.{signal}" if signal is not None else message_name
        super().__init__(f"cannot encode {where}: {reason}")


class DecodeFailure(StrEnum):
    """Why a frame with a known id was rejected."""

    WRONG_DLC = "wrong_dlc"
    BAD_CHECKSUM = "bad_checksum"
    EXTENDED_ID = "extended_id"
    REMOTE_FRAME = "remote_frame"
    ERROR_FRAME = "error_frame"
    FD_FRAME = "fd_frame"
    OUT_OF_RANGE = "out_of_range"
    BAD_PAYLOAD = "bad_payload"


class DecodeError(CodecError):
    """A malformed frame: known id, but not a valid frame of the DBC."""

    def __init__(
        self, arbitration_id: int, failure: DecodeFailure, detail: str, name: str | None = None
    ) -> None:
        self.arbitration_id = arbitration_id
        self.failure = failure
        self.detail = detail
        self.message_name = name
        label = f"{name} (0x{arbitration_id:03X})" if name else f"0x{arbitration_id:X}"
        super().__init__(f"malformed frame {label}: {failure.value}: {detail}")


class UnknownFrame(CodecError):
    """A frame whose id is not in the DBC."""

    def __init__(self, arbitration_id: int, is_extended_id: bool) -> None:
        self.arbitration_id = arbitration_id
        self.is_extended_id = is_extended_id
        width = 8 if is_extended_id else 3
        super().__init__(f"unknown frame id 0x{arbitration_id:0{width}X}")


# --------------------------------------------------------------------------- records


@dataclass(frozen=True)
class Decoded:
    """One decoded frame.

    ``raw``: integer wire values (counts, codes, counters, enum numbers).
    ``values``: DBC physical values (``raw * factor + offset``).
    ``timestamp``: the :class:`can.Message` timestamp (seconds).
    The checksum signal is verified and left out of both mappings.
    """

    name: str
    frame_id: int
    values: PhysValues
    raw: RawValues
    timestamp: float


@dataclass(frozen=True)
class CodecStats:
    """Counters since the codec was created (a snapshot)."""

    encoded: int = 0
    decoded: int = 0
    unknown: int = 0
    wrong_dlc: int = 0
    bad_checksum: int = 0
    bad_frame_type: int = 0
    out_of_range: int = 0
    bad_payload: int = 0

    @property
    def malformed(self) -> int:
        return (
            self.wrong_dlc
            + self.bad_checksum
            + self.bad_frame_type
            + self.out_of_range
            + self.bad_payload
        )


#: The CodecStats counter each decode failure counts in.
FAILURE_COUNTER: Mapping[DecodeFailure, str] = {
    DecodeFailure.WRONG_DLC: "wrong_dlc",
    DecodeFailure.BAD_CHECKSUM: "bad_checksum",
    DecodeFailure.EXTENDED_ID: "bad_frame_type",
    DecodeFailure.REMOTE_FRAME: "bad_frame_type",
    DecodeFailure.ERROR_FRAME: "bad_frame_type",
    DecodeFailure.FD_FRAME: "bad_frame_type",
    DecodeFailure.OUT_OF_RANGE: "out_of_range",
    DecodeFailure.BAD_PAYLOAD: "bad_payload",
}


@dataclass(frozen=True)
class SignalScaling:
    """DBC scaling of one signal: ``physical = raw * factor + offset``."""

    factor: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    raw_min: int
    raw_max: int

    def to_physical(self, raw: int) -> float:
        return raw * self.factor + self.offset

    def to_raw(self, physical: float) -> float:
        """Unrounded, unclamped inverse; rounding/clamping is the caller's policy."""
        return (physical - self.offset) / self.factor
