"""The Zenoh plugin's wire format: one CAN frame per payload, or a batch of them.

One frame (little-endian ``struct``, 15-byte header + data)::

    u8 version (1) | f64 send time (s, epoch) | u32 arbitration id |
    u8 flags (bit0 extended, bit1 remote, bit2 error, bit3 FD, bit4 BRS,
    bit5 ESI) | u8 dlc | data (0..64 bytes)

A batch of two or more::

    u8 version (2) | u8 count | count x (u8 size | a version-1 frame of size bytes)

Keys: ``<channel>/<id>``, the id in upper-case hex, 3 digits for 11-bit ids,
8 for 29-bit ids (:func:`frame_key`). Pure: no Zenoh import.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Final

import can

WIRE_VERSION: Final = 1
BATCH_VERSION: Final = 2
_HEADER = struct.Struct("<BdIBB")
_EXTENDED, _REMOTE, _ERROR, _FD, _BRS, _ESI = (1 << i for i in range(6))


def pack_frame(msg: can.Message, timestamp: float) -> bytes:
    """Serialise one frame (see module docstring for the layout)."""
    flags = (
        (_EXTENDED if msg.is_extended_id else 0)
        | (_REMOTE if msg.is_remote_frame else 0)
        | (_ERROR if msg.is_error_frame else 0)
        | (_FD if msg.is_fd else 0)
        | (_BRS if msg.bitrate_switch else 0)
        | (_ESI if msg.error_state_indicator else 0)
    )
    header = _HEADER.pack(WIRE_VERSION, timestamp, msg.arbitration_id, flags, msg.dlc)
    return header + bytes(msg.data)


def unpack_frame(payload: bytes, channel: str | None = None) -> can.Message:
    """Inverse of :func:`pack_frame`; ``ValueError`` on anything malformed."""
    if len(payload) < _HEADER.size:
        raise ValueError(f"frame payload of {len(payload)} bytes is shorter than the header")
    version, timestamp, arb_id, flags, dlc = _HEADER.unpack_from(payload)
    if version != WIRE_VERSION:
        raise ValueError(f"unsupported wire version {version}")
    data = payload[_HEADER.size :]
    is_fd = bool(flags & _FD)
    if len(data) > (64 if is_fd else 8) or flags >> 6:
        raise ValueError("invalid frame flags or data length")
    extended = bool(flags & _EXTENDED)
    if arb_id > (0x1FFFFFFF if extended else 0x7FF):
        raise ValueError(f"arbitration id 0x{arb_id:X} out of range")
    return can.Message(
        timestamp=timestamp,
        arbitration_id=arb_id,
        is_extended_id=extended,
        is_remote_frame=bool(flags & _REMOTE),
        is_error_frame=bool(flags & _ERROR),
        is_fd=is_fd,
        bitrate_switch=bool(flags & _BRS),
        error_state_indicator=bool(flags & _ESI),
        dlc=dlc,
        data=data,
        channel=channel,
        check=False,
    )


def pack_batch(frames: Sequence[bytes]) -> bytes:
    """Frames packed by :func:`pack_frame` as one batch payload (2..255 frames)."""
    if not 2 <= len(frames) <= 255:
        raise ValueError(f"a batch holds 2..255 frames, got {len(frames)}")
    parts = [bytes((BATCH_VERSION, len(frames)))]
    for f in frames:
        parts.append(bytes((len(f),)))
        parts.append(f)
    return b"".join(parts)


def unpack_batch(payload: bytes, channel: str | None = None) -> list[can.Message]:
    """Inverse of :func:`pack_batch`; ``ValueError`` on anything malformed."""
    if len(payload) < 2 or payload[0] != BATCH_VERSION:
        raise ValueError("not a frame batch")
    count = payload[1]
    if count < 2:
        raise ValueError(f"a batch of {count} frames")
    out = []
    pos = 2
    for _ in range(count):
        if pos >= len(payload):
            raise ValueError("frame batch truncated")
        size = payload[pos]
        end = pos + 1 + size
        if end > len(payload):
            raise ValueError("frame batch truncated")
        out.append(unpack_frame(payload[pos + 1 : end], channel))
        pos = end
    if pos != len(payload):
        raise ValueError("trailing bytes after a frame batch")
    return out


def frame_key(channel: str, arbitration_id: int, is_extended_id: bool) -> str:
    return (
        f"{channel}/{arbitration_id:08X}" if is_extended_id else f"{channel}/{arbitration_id:03X}"
    )
