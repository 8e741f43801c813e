"""Codec over the DBC: the one place where CAN bytes become typed values.

The codec never imports or touches a bus: it turns ``(message name, signal
values)`` into a :class:`can.Message` and a received :class:`can.Message` back
into a :class:`Decoded` record, with cantools doing the bit packing.

Contract
--------
- ``encode`` is strict: every signal of the message must be given (except the
  checksum, which the codec computes), no unknown names, values finite and
  inside the DBC range; otherwise :class:`EncodeError` naming the signal.
- ``decode`` rejects, counts and types everything that is not a well-formed
  frame of the DBC: unknown ids raise :class:`UnknownFrame`; a wrong DLC, a bad
  checksum, a known id sent as an extended (29-bit) id, a remote, error or FD
  frame, or a value outside its DBC range raise :class:`DecodeError` (chained
  ``from`` the cantools error where there is one). :meth:`Codec.try_decode`
  is the receive-loop form: it returns ``None`` instead of raising.
- Values: ``Decoded.raw`` holds the integer raw values exactly as on the
  wire (ADC counts, DAC codes, counters); ``Decoded.values`` holds the DBC
  physical values (``raw * factor + offset``: metres, pascals, volts), an
  ``int`` where the DBC scaling is integral and a ``float`` otherwise. Enum
  signals are numbers; their names come from :meth:`Codec.choices`.
  ``encode(..., scaling=False)`` takes raw values (what the DAQ model
  produces: a DAC code is a code, not volts); ``scaling=True`` (default)
  takes physical values.
- Rounding and clamping of physical values to DAQ codes is *not* the codec's
  job (the DAQ model does it); :meth:`Codec.scaling` exposes the DBC factor,
  offset and range for whoever needs them.

Checksum
--------
Every frame a control or safety decision rests on (TICK, DAC_CMD_*, ADC_*,
ADC_P_*, PLC_DO, PLC_DI, HB_*, CTRL_STATUS; the DBC says which) carries a
``CRC8`` signal in its last byte; the codec handles any message with one:
CRC-8/SAE-J1850 (polynomial 0x1D, initial value 0xFF, no reflection, final
XOR 0xFF; check value 0x4B for the ASCII bytes "123456789"), computed over
the 11-bit frame id as two big-endian bytes followed by every payload byte
before the CRC byte. Including the id means a
payload replayed under another id (axis 1 command on the axis 2 id) fails the
check, as in AUTOSAR E2E profile 1's data id.

``Codec(check_crc=False)`` still fills the CRC on encode but does not verify
it on decode: a fault scenario's mutant (``[run] crc_check = false``) shows
what the check protects. Never on a rig: every process that builds such a
codec logs :data:`CRC_OFF_WARNING`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import NoReturn

import can
import cantools
import cantools.database
from cantools.database.can import Database as CanDatabase
from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal as DbcSignal
from cantools.database.errors import Error as CantoolsError

from bus.crc import CRC8_J1850_TABLE, frame_crc
from bus.decoded import (
    FAILURE_COUNTER,
    CodecError,
    CodecStats,
    Decoded,
    DecodeError,
    DecodeFailure,
    EncodeError,
    SignalScaling,
    SignalValue,
    UnknownFrame,
)

DEFAULT_DBC_PATH = Path(__file__).with_name("twinrig.dbc")

#: Name of the checksum signal; the codec fills and checks it.
CRC_SIGNAL = "CRC8"
#: What a process logs when its codec does not verify CRCs (``check_crc=False``).
CRC_OFF_WARNING = ("WARNING: CRC8 CHECK OFF: frames with a bad CRC are decoded and acted on "
                   "(a test's mutant: never on a rig)")



# --------------------------------------------------------------------------- codec


@dataclass(frozen=True)
class _SignalSpec:
    name: str
    scaling: SignalScaling
    integral: bool  # physical value is an int (factor and offset are integers)
    choices: Mapping[int, str]
    # fast path (little-endian signals): bit position, width mask, sign, and
    # the raw values whose physical value is inside the DBC range
    start: int | None = None  # None: big-endian, cantools packs it
    mask: int = 0
    signed: bool = False
    raw_ok: tuple[int, int] = (0, -1)
    phys_ok: tuple[float, float] = (0.0, -1.0)  # the DBC range with _within's tolerance
    identity: bool = False  # integral, factor 1, offset 0: physical is the raw int


@dataclass(frozen=True)
class _MessageSpec:
    message: DbcMessage
    signals: tuple[_SignalSpec, ...]
    crc_byte: int | None
    by_name: Mapping[str, _SignalSpec] = field(default_factory=dict)
    fast: bool = False  # every signal little-endian: packed with int shifts
    crc_seed: int = 0  # CRC state after the two frame-id bytes


def _raw_bounds(sig: DbcSignal) -> tuple[int, int]:
    if sig.is_float:
        raise ValueError(f"signal {sig.name}: float signals are not supported by the codec")
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def _signal_spec(sig: DbcSignal) -> _SignalSpec:
    raw_min, raw_max = _raw_bounds(sig)
    factor, offset = sig.scale, sig.offset
    lo = sig.minimum if sig.minimum is not None else raw_min * factor + offset
    hi = sig.maximum if sig.maximum is not None else raw_max * factor + offset
    choices = {int(k): str(v) for k, v in (sig.choices or {}).items()}
    scaling = SignalScaling(
        factor=float(factor),
        offset=float(offset),
        minimum=float(lo),
        maximum=float(hi),
        unit=sig.unit or "",
        raw_min=raw_min,
        raw_max=raw_max,
    )
    little = sig.byte_order == "little_endian" and scaling.factor != 0.0
    return _SignalSpec(
        name=sig.name,
        scaling=scaling,
        integral=isinstance(factor, int) and isinstance(offset, int),
        choices=MappingProxyType(choices),
        start=sig.start if little else None,
        mask=(1 << sig.length) - 1,
        signed=sig.is_signed,
        raw_ok=_raw_window(scaling) if little else (0, -1),
        phys_ok=(scaling.minimum - abs(scaling.factor) * 1e-6,
                 scaling.maximum + abs(scaling.factor) * 1e-6),
        # (a float holds every int up to 53 bits: wider ones round like cantools')
        identity=(isinstance(factor, int) and isinstance(offset, int)
                  and factor == 1 and offset == 0 and sig.length <= 53),
    )


def _raw_window(sc: SignalScaling) -> tuple[int, int]:
    """The raw values in ``[raw_min, raw_max]`` whose physical value passes
    :func:`_within` (an interval: physical is monotonic in raw), found by
    bisection on the same float expressions the checks use; ``(0, -1)`` if none."""

    def first(pred: Callable[[int], bool], a: int, b: int) -> int:
        # the smallest r in [a, b] with pred(r), pred monotone false->true; b+1 if none
        if not pred(b):
            return b + 1
        while a < b:
            mid = (a + b) // 2
            if pred(mid):
                b = mid
            else:
                a = mid + 1
        return a

    def above(r: int) -> bool:
        return _within(sc.to_physical(r), sc) or sc.to_physical(r) > sc.maximum

    def below(r: int) -> bool:
        return _within(sc.to_physical(r), sc) or sc.to_physical(r) < sc.minimum

    lo_r, hi_r = sc.raw_min, sc.raw_max
    if sc.minimum > sc.maximum:  # an empty range (e.g. [0|0] with a negative factor)
        return (0, -1)
    if sc.factor > 0:  # physical increases with raw
        lo = first(above, lo_r, hi_r)
        hi = first(lambda r: not below(r), lo_r, hi_r) - 1
    else:
        lo = first(below, lo_r, hi_r)
        hi = first(lambda r: not above(r), lo_r, hi_r) - 1
    return (lo, hi) if lo <= hi else (0, -1)


def _message_spec(msg: DbcMessage) -> _MessageSpec:
    why = [what for what, flag in (("an extended id", msg.is_extended_frame),
                                   ("CAN FD", msg.is_fd), ("a container", msg.is_container),
                                   ("multiplexed", msg.is_multiplexed())) if flag]
    if why:
        raise ValueError(f"message {msg.name}: {', '.join(why)}: the codec carries only "
                         f"classical, standard-id, plain messages")
    crc_byte: int | None = None
    signals: list[_SignalSpec] = []
    for sig in sorted(msg.signals, key=lambda s: s.start):
        if sig.name == CRC_SIGNAL:
            if sig.length != 8 or sig.start % 8 != 0 or sig.byte_order != "little_endian":
                raise ValueError(f"message {msg.name}: {CRC_SIGNAL} must be one aligned byte")
            crc_byte = sig.start // 8
            continue
        try:
            signals.append(_signal_spec(sig))
        except ValueError as exc:
            raise ValueError(f"message {msg.name}: {exc}") from None
    seed = 0xFF
    for byte in msg.frame_id.to_bytes(2, "big"):
        seed = CRC8_J1850_TABLE[seed ^ byte]
    return _MessageSpec(
        message=msg,
        signals=tuple(signals),
        crc_byte=crc_byte,
        by_name=MappingProxyType({s.name: s for s in signals}),
        fast=all(s.start is not None for s in signals),
        crc_seed=seed,
    )


class Codec:
    """Encode and decode the frames of one DBC (default: ``bus/twinrig.dbc``).

    Thread-safe: the counters are guarded; the rest is immutable after
    construction.

    Messages whose signals are all little-endian (Intel) are packed and
    unpacked here with integer shifts, several times faster than through
    cantools (the 5 ms path encodes and decodes about ten frames a period);
    big-endian messages, and any input the fast path does not accept as
    valid, go through cantools and the full checks, so errors and results
    are the same either way (``fast=False``: always cantools; the tests
    compare the two on every message).
    """

    def __init__(self, dbc_path: str | Path = DEFAULT_DBC_PATH, *, fast: bool = True,
                 check_crc: bool = True) -> None:
        db = cantools.database.load_file(str(dbc_path), strict=True)
        if not isinstance(db, CanDatabase):
            raise ValueError(f"{dbc_path}: not a CAN database")
        self._db = db
        self._by_name: dict[str, _MessageSpec] = {}
        self._by_id: dict[int, _MessageSpec] = {}
        self._unsupported: dict[str, str] = {}
        for msg in db.messages:
            try:
                spec = _message_spec(msg)
            except ValueError as exc:  # the codec cannot carry it: known, never en/decoded
                self._unsupported[msg.name] = str(exc)
                continue
            self._by_name[msg.name] = spec
            self._by_id[msg.frame_id] = spec
        self._lock = threading.Lock()
        self._counts: dict[str, int] = dict.fromkeys(CodecStats.__dataclass_fields__, 0)
        self._fast = bool(fast)
        self._check_crc = bool(check_crc)

    # ------------------------------------------------------------------ introspection

    @property
    def database(self) -> CanDatabase:
        """The underlying cantools database (read-only use)."""
        return self._db

    @property
    def message_names(self) -> tuple[str, ...]:
        """The messages the codec encodes and decodes (see :meth:`unsupported`)."""
        return tuple(self._by_name)

    def unsupported(self, name: str) -> str | None:
        """Why the codec cannot carry message ``name`` of the DBC (an extended id, CAN
        FD, multiplexed, a float signal...), or ``None``. Such messages load with the
        DBC (a vendor's DBC describes more than one node reads) but are neither
        encoded nor decoded: their frames are :class:`UnknownFrame`."""
        return self._unsupported.get(name)

    def frame_id(self, name: str) -> int:
        return self._spec(name).message.frame_id

    def name_of(self, frame_id: int) -> str | None:
        spec = self._by_id.get(frame_id)
        return spec.message.name if spec else None

    def signal_names(self, name: str) -> tuple[str, ...]:
        """Signals the caller supplies to :meth:`encode` (checksum excluded)."""
        return tuple(s.name for s in self._spec(name).signals)

    def scaling(self, name: str, signal: str) -> SignalScaling:
        return self._signal(name, signal).scaling

    def choices(self, name: str, signal: str) -> Mapping[int, str]:
        """The DBC value table (``VAL_``) of an enum signal; empty if none."""
        return self._signal(name, signal).choices

    def cycle_time_s(self, name: str) -> float | None:
        ms = self._spec(name).message.cycle_time
        return None if ms is None else ms / 1000.0

    @property
    def check_crc(self) -> bool:
        """Whether :meth:`decode` verifies the CRC8 (``False``: a mutant's codec)."""
        return self._check_crc

    def has_checksum(self, name: str) -> bool:
        return self._spec(name).crc_byte is not None

    @property
    def stats(self) -> CodecStats:
        with self._lock:
            return CodecStats(**self._counts)

    # ------------------------------------------------------------------ encode

    def encode(
        self,
        name: str,
        values: Mapping[str, SignalValue | str],
        *,
        scaling: bool = True,
        timestamp: float | None = None,
    ) -> can.Message:
        """Encode ``values`` (physical if ``scaling`` else raw) as message ``name``.

        Enum signals also accept their ``VAL_`` name (e.g. ``"RUNNING"``).
        """
        spec = self._by_name.get(name)
        if spec is None:
            raise EncodeError(name, None, "no such message in the DBC")
        msg = spec.message
        data = _pack(spec, values, scaling) if self._fast and spec.fast else None
        if data is None:
            data = self._encode_checked(spec, name, values, scaling)
        self._count("encoded")
        return can.Message(
            timestamp=time.time() if timestamp is None else timestamp,
            arbitration_id=msg.frame_id,
            is_extended_id=False,
            is_rx=False,
            dlc=msg.length,
            data=data,
        )

    def _encode_checked(self, spec: _MessageSpec, name: str,
                        values: Mapping[str, SignalValue | str], scaling: bool) -> bytes:
        """Every check, the error for any bad input, and cantools' packing."""
        msg = spec.message
        for key in values:
            if key == CRC_SIGNAL and spec.crc_byte is not None:
                raise EncodeError(name, key, "the checksum is computed by the codec")
            if key not in spec.by_name:
                raise EncodeError(name, key, "no such signal in the message")
        raw: dict[str, int] = {}
        for sig in spec.signals:
            if sig.name not in values:
                raise EncodeError(name, sig.name, "missing")
            raw[sig.name] = _to_raw(name, sig, values[sig.name], scaling)
        if spec.crc_byte is not None:
            raw[CRC_SIGNAL] = 0
        try:
            data = bytearray(msg.encode(raw, scaling=False, strict=False))
        except CantoolsError as exc:  # pragma: no cover - ranges are checked above
            raise EncodeError(name, None, str(exc)) from exc
        if spec.crc_byte is not None:
            data[spec.crc_byte] = frame_crc(msg.frame_id, _without(data, spec.crc_byte))
        return bytes(data)

    # ------------------------------------------------------------------ decode

    def decode(self, frame: can.Message) -> Decoded:
        """Decode one frame; raise :class:`UnknownFrame` or :class:`DecodeError`."""
        arb_id = frame.arbitration_id
        spec = self._by_id.get(arb_id)
        if frame.is_error_frame:
            self._fail(arb_id, DecodeFailure.ERROR_FRAME, "error frame", spec)
        if spec is None:
            self._count("unknown")
            raise UnknownFrame(arb_id, frame.is_extended_id)
        msg = spec.message
        if frame.is_extended_id:
            self._fail(arb_id, DecodeFailure.EXTENDED_ID, "29-bit id where 11-bit expected", spec)
        if frame.is_remote_frame:
            self._fail(arb_id, DecodeFailure.REMOTE_FRAME, "remote frame", spec)
        if frame.is_fd:
            self._fail(arb_id, DecodeFailure.FD_FRAME, "CAN FD frame on a classical bus", spec)
        data = bytes(frame.data)
        if self._fast and spec.fast and frame.dlc == len(data) == msg.length:
            raw, phys = self._unpack(spec, data)
        else:
            raw, phys = self._decode_checked(spec, frame, data)
        self._count("decoded")
        return Decoded(
            name=msg.name,
            frame_id=arb_id,
            values=MappingProxyType(phys),
            raw=MappingProxyType(raw),
            timestamp=frame.timestamp,
        )

    def _unpack(self, spec: _MessageSpec, data: bytes) -> tuple[dict[str, int],
                                                                 dict[str, SignalValue]]:
        """The fast path of :meth:`decode` (little-endian message, right length)."""
        arb_id = spec.message.frame_id
        crc_at = spec.crc_byte
        if crc_at is not None and self._check_crc:
            crc = spec.crc_seed
            for i, byte in enumerate(data):
                if i != crc_at:
                    crc = CRC8_J1850_TABLE[crc ^ byte]
            crc ^= 0xFF
            if data[crc_at] != crc:
                self._fail(arb_id, DecodeFailure.BAD_CHECKSUM,
                           f"CRC8 0x{data[crc_at]:02X}, expected 0x{crc:02X}", spec)
        word = int.from_bytes(data, "little")
        raw: dict[str, int] = {}
        phys: dict[str, SignalValue] = {}
        for sig in spec.signals:
            assert sig.start is not None
            r = (word >> sig.start) & sig.mask
            if sig.signed and r > sig.mask >> 1:
                r -= sig.mask + 1
            lo, hi = sig.raw_ok
            if not lo <= r <= hi:
                sc = sig.scaling
                self._fail(arb_id, DecodeFailure.OUT_OF_RANGE,
                           f"{sig.name} = {sc.to_physical(r):g} outside "
                           f"[{sc.minimum:g}, {sc.maximum:g}]", spec)
            raw[sig.name] = r
            if sig.identity:
                phys[sig.name] = r
            else:
                physical = r * sig.scaling.factor + sig.scaling.offset
                phys[sig.name] = round(physical) if sig.integral else physical
        return raw, phys

    def _decode_checked(self, spec: _MessageSpec, frame: can.Message,
                        data: bytes) -> tuple[dict[str, int], dict[str, SignalValue]]:
        """cantools' decode and every check (big-endian messages, wrong lengths)."""
        arb_id = frame.arbitration_id
        msg = spec.message
        try:
            if frame.dlc != len(data):
                raise cantools.database.DecodeError(
                    f"DLC {frame.dlc} does not match {len(data)} data bytes"
                )
            decoded = msg.decode(
                data,
                decode_choices=False,
                scaling=False,
                allow_truncated=False,
                allow_excess=False,
            )
        except CantoolsError as exc:
            failure = (
                DecodeFailure.WRONG_DLC
                if frame.dlc != msg.length or len(data) != msg.length
                else DecodeFailure.BAD_PAYLOAD
            )
            self._fail(arb_id, failure, str(exc), spec, cause=exc)
        if not isinstance(decoded, Mapping):  # pragma: no cover - no container messages
            self._fail(arb_id, DecodeFailure.BAD_PAYLOAD, "container frame", spec)
        if spec.crc_byte is not None and self._check_crc:
            expected = frame_crc(arb_id, _without(data, spec.crc_byte))
            if data[spec.crc_byte] != expected:
                self._fail(
                    arb_id,
                    DecodeFailure.BAD_CHECKSUM,
                    f"CRC8 0x{data[spec.crc_byte]:02X}, expected 0x{expected:02X}",
                    spec,
                )
        raw: dict[str, int] = {}
        phys: dict[str, SignalValue] = {}
        for sig in spec.signals:
            value = decoded[sig.name]
            if not isinstance(value, int):  # pragma: no cover - integer signals only
                self._fail(arb_id, DecodeFailure.BAD_PAYLOAD, f"{sig.name} = {value!r}", spec)
            sc = sig.scaling
            physical = sc.to_physical(value)
            if not _within(physical, sc):
                self._fail(
                    arb_id,
                    DecodeFailure.OUT_OF_RANGE,
                    f"{sig.name} = {physical:g} outside [{sc.minimum:g}, {sc.maximum:g}]",
                    spec,
                )
            raw[sig.name] = value
            phys[sig.name] = round(physical) if sig.integral else physical
        return raw, phys

    def try_decode(self, frame: can.Message) -> Decoded | None:
        """:meth:`decode` for receive loops: ``None`` for unknown or malformed
        frames (still counted in :attr:`stats`)."""
        try:
            return self.decode(frame)
        except CodecError:
            return None

    # ------------------------------------------------------------------ helpers

    def _spec(self, name: str) -> _MessageSpec:
        try:
            return self._by_name[name]
        except KeyError:
            raise KeyError(f"no message {name!r} in the DBC") from None

    def _signal(self, name: str, signal: str) -> _SignalSpec:
        try:
            return self._spec(name).by_name[signal]
        except KeyError:
            raise KeyError(f"no signal {signal!r} in message {name!r}") from None

    def _count(self, counter: str) -> None:
        with self._lock:
            self._counts[counter] += 1

    def _fail(
        self,
        arb_id: int,
        failure: DecodeFailure,
        detail: str,
        spec: _MessageSpec | None,
        cause: BaseException | None = None,
    ) -> NoReturn:
        self._count(FAILURE_COUNTER[failure])
        name = spec.message.name if spec else None
        raise DecodeError(arb_id, failure, detail, name) from cause


def _pack(spec: _MessageSpec, values: Mapping[str, SignalValue | str],
          scaling: bool) -> bytes | None:
    """The fast path of :meth:`Codec.encode`: the frame's bytes if every value
    is a plain number inside its DBC range, else ``None`` (the checked path then
    gives the same bytes or the error)."""
    sigs = spec.signals
    if len(values) != len(sigs):
        return None
    word = 0
    for sig in sigs:
        v = values.get(sig.name)
        kind = type(v)
        if scaling:
            if kind is not float and kind is not int:
                return None
            try:
                fv = float(v)  # type: ignore[arg-type]
            except OverflowError:  # the checked path says what is wrong first
                return None
            if not sig.phys_ok[0] <= fv <= sig.phys_ok[1]:  # also NaN
                return None
            raw = round((fv - sig.scaling.offset) / sig.scaling.factor)
        elif kind is int:
            raw = v  # type: ignore[assignment]
        else:
            return None
        if not sig.raw_ok[0] <= raw <= sig.raw_ok[1]:
            return None
        word |= (raw & sig.mask) << sig.start  # type: ignore[operator]
    data = word.to_bytes(spec.message.length, "little")
    at = spec.crc_byte
    if at is None:
        return data
    crc = spec.crc_seed
    for i, byte in enumerate(data):
        if i != at:
            crc = CRC8_J1850_TABLE[crc ^ byte]
    return data[:at] + bytes((crc ^ 0xFF,)) + data[at + 1:]


def _without(data: bytes | bytearray, index: int) -> bytes:
    return bytes(data[:index]) + bytes(data[index + 1 :])


def _within(physical: float, sc: SignalScaling) -> bool:
    # Same tolerance as cantools' own strict check: the DBC range is written
    # in decimal, the scaled end points are binary floats.
    tol = abs(sc.factor) * 1e-6
    return sc.minimum - tol <= physical <= sc.maximum + tol


def _to_raw(message: str, sig: _SignalSpec, value: object, scaling: bool) -> int:
    sc = sig.scaling
    if isinstance(value, str):
        for number, label in sig.choices.items():
            if label == value:
                return number
        if sig.choices:
            raise EncodeError(
                message, sig.name, f"{value!r} is not one of {sorted(sig.choices.values())}"
            )
        raise EncodeError(message, sig.name, f"expected a number, got {value!r}")
    if not isinstance(value, int | float):
        raise EncodeError(message, sig.name, f"expected a number, got {type(value).__name__}")
    if isinstance(value, float) and not math.isfinite(value):
        raise EncodeError(message, sig.name, f"not finite: {value}")
    if scaling:
        if not _within(float(value), sc):
            raise EncodeError(
                message,
                sig.name,
                f"{value:g} {sc.unit} outside [{sc.minimum:g}, {sc.maximum:g}]".replace("  ", " "),
            )
        raw = round(sc.to_raw(float(value)))
    else:
        if isinstance(value, float) and not value.is_integer():
            raise EncodeError(message, sig.name, f"raw value must be an integer, got {value}")
        raw = int(value)
        if not _within(sc.to_physical(raw), sc):
            raise EncodeError(
                message,
                sig.name,
                f"raw {raw} outside the DBC range [{sc.minimum:g}, {sc.maximum:g}] {sc.unit}",
            )
    if not sc.raw_min <= raw <= sc.raw_max:
        raise EncodeError(message, sig.name, f"raw {raw} does not fit [{sc.raw_min}, {sc.raw_max}]")
    return raw
