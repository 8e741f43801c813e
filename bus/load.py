"""Worst-case bus load of the DBC at its bit rate.

Frame length with worst-case bit stuffing (Davis, Burns, Bril, Lukkien,
"Controller Area Network (CAN) schedulability analysis: refuted, revisited
and revised", Real-Time Systems 35, 2007, Eq. 2 with the 3-bit interframe
space included):

    bits(n) = g + 8 n + 13 + floor((g + 8 n - 1) / 4)

with n data bytes and g = 34 control bits exposed to stuffing for an 11-bit
id (SOF, id, RTR, IDE, r0, DLC, 15-bit CRC), g = 54 for a 29-bit id; the 13
bits that are never stuffed are CRC delimiter, ACK slot and delimiter, EOF
and interframe space. An 8-byte standard frame is at most 135 bits.

Load = sum over messages of bits / cycle time, divided by the bit rate. The
bit rate comes from the DBC ``Baudrate`` attribute (1 Mbit/s here); every
message must carry ``GenMsgCycleTime`` (ms).

Run ``python -m bus.load`` for the table. :func:`measured_load` gives the
same figure for recorded traffic (``make bench`` records a realtime run).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import can
import cantools
from cantools.database.can import Database as CanDatabase

from bus.codec import DEFAULT_DBC_PATH

DEFAULT_BITRATE = 1_000_000


def frame_bits_worst_case(n_data_bytes: int, extended_id: bool = False) -> int:
    """Bits on the wire for a classical data frame with worst-case stuffing."""
    if not 0 <= n_data_bytes <= 8:
        raise ValueError(f"n_data_bytes must be 0..8 for classical CAN, got {n_data_bytes}")
    g = 54 if extended_id else 34
    stuffed = g + 8 * n_data_bytes
    return stuffed + 13 + (stuffed - 1) // 4


@dataclass(frozen=True)
class MessageLoad:
    name: str
    frame_id: int
    dlc: int
    cycle_s: float
    frame_bits: int

    @property
    def bits_per_s(self) -> float:
        return self.frame_bits / self.cycle_s


@dataclass(frozen=True)
class BusLoad:
    bitrate: int
    messages: tuple[MessageLoad, ...]

    @property
    def bits_per_s(self) -> float:
        return sum(m.bits_per_s for m in self.messages)

    @property
    def load(self) -> float:
        """Worst-case load as a fraction of the bit rate (0.2 = 20 %)."""
        return self.bits_per_s / self.bitrate

    def table(self) -> str:
        rows = [
            f"{'message':<14} {'id':>5} {'dlc':>3} {'cycle':>8} {'bits':>5} {'kbit/s':>7}",
        ]
        for m in self.messages:
            rows.append(
                f"{m.name:<14} 0x{m.frame_id:03X} {m.dlc:>3} {m.cycle_s * 1e3:>6.0f}ms"
                f" {m.frame_bits:>5} {m.bits_per_s / 1e3:>7.2f}"
            )
        rows.append(
            f"total {self.bits_per_s / 1e3:.2f} kbit/s at {self.bitrate / 1e6:g} Mbit/s"
            f" = {100 * self.load:.2f} % (worst-case stuffing)"
        )
        return "\n".join(rows)


@dataclass(frozen=True)
class MeasuredLoad:
    """Traffic of a recording, at worst-case stuffing."""

    frames: int
    span_s: float
    bits: int
    bitrate: int

    @property
    def load(self) -> float:
        """Fraction of the bit rate (0.2 = 20 %)."""
        return self.bits / self.span_s / self.bitrate if self.span_s > 0 else 0.0


def measured_load(frames: Iterable[can.Message], bitrate: int = DEFAULT_BITRATE) -> MeasuredLoad:
    """The load ``frames`` (e.g. a recorded bus log) put on a bus of ``bitrate``:
    every frame's worst-case stuffed bits over the time from the first to the last."""
    n = bits = 0
    first = last = 0.0
    for msg in frames:
        if n == 0:
            first = msg.timestamp
        last = msg.timestamp
        bits += frame_bits_worst_case(len(msg.data), msg.is_extended_id)
        n += 1
    return MeasuredLoad(frames=n, span_s=last - first, bits=bits, bitrate=bitrate)


def bitrate_of(db: CanDatabase) -> int:
    attrs = db.dbc.attributes if db.dbc is not None else {}
    if "Baudrate" in attrs:
        return int(attrs["Baudrate"].value)
    return DEFAULT_BITRATE


def compute_bus_load(dbc: str | Path | CanDatabase = DEFAULT_DBC_PATH) -> BusLoad:
    """Worst-case load of every message of ``dbc`` at its cycle time."""
    if isinstance(dbc, CanDatabase):
        db = dbc
    else:
        loaded = cantools.database.load_file(str(dbc), strict=True)
        if not isinstance(loaded, CanDatabase):
            raise ValueError(f"{dbc}: not a CAN database")
        db = loaded
    loads = []
    for msg in sorted(db.messages, key=lambda m: m.frame_id):
        if not msg.cycle_time:
            raise ValueError(f"message {msg.name} has no GenMsgCycleTime")
        loads.append(
            MessageLoad(
                name=msg.name,
                frame_id=msg.frame_id,
                dlc=msg.length,
                cycle_s=msg.cycle_time / 1000.0,
                frame_bits=frame_bits_worst_case(msg.length, msg.is_extended_frame),
            )
        )
    return BusLoad(bitrate=bitrate_of(db), messages=tuple(loads))


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    print(compute_bus_load(args[0] if args else DEFAULT_DBC_PATH).table())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
