"""The signal map (config ``[signals]``) against the DBC, worked out once at load.

Two things the 5 ms path must not decide per frame:

- **Units.** Each value role (positions, pressures, commands) carries a
  quantity; its DBC signal's unit gives the map to SI (:mod:`runtime.units`),
  unless the role states ``scale``/``offset`` itself (``si = physical * scale
  + offset``). A command in ``%`` is a fraction of ``command_full_scale_v``.
- **Command extras.** Every signal of a mapped command message other than the
  command itself gets a declared value (``[signals.extras]``, keyed by
  ``SIGNAL``, for every command message that has it, or ``MESSAGE.SIGNAL``):

  - a number: a constant physical value; a string from the signal's value
    table (``VAL_``): that constant;
  - ``"enable"``: 1 while the controller drives (heartbeat RUNNING), else 0;
  - ``"alive"``: +1 per command period, wrapping within the signal's DBC range
    (a 4-bit ``[0|14]`` counter goes 14 -> 0), the same on both axes;
  - ``"checksum:<kind>"``: a byte over the rest of the payload
    (``bus.crc.CHECKSUMS``).

  ``command_seq`` names an ``"alive"`` signal and ``command_tick`` the
  signal that echoes the period's tick (wrapping within its range); the
  codec's own ``CRC8`` is filled by the codec.

- **Sample extras** (the emulator presenting the rig through a vendor DBC): the
  other signals of the messages that carry the positions and pressures, in
  the same table: a constant, ``"alive"`` (+1 per frame of that message) or a
  checksum; required only of the emulator (``resolve(..., emulator=True)``),
  checked whenever given. The same :class:`Extra` the controller fills is
  what the emulator verifies on the commands it receives (:func:`count_raw`,
  :func:`alive_step`, :func:`checksum_ok`).

:func:`resolve` appends one line per mistake to ``errors`` (all of them, not
the first) and returns what it could work out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from bus.codec import CRC_SIGNAL, Codec
from bus.crc import CHECKSUMS
from bus.decoded import SignalScaling
from runtime.units import IDENTITY, Linear, UnitError, to_si


class SignalMap(Protocol):
    """What a plan reads of ``runtime.config.SignalMap`` (a protocol, so this
    module needs nothing of the config's)."""

    @property
    def scaling(self) -> tuple[tuple[str, float, float], ...]: ...
    @property
    def extras(self) -> tuple[tuple[str, Any], ...]: ...
    @property
    def command_full_scale_v(self) -> float: ...
    @property
    def command_seq(self) -> str: ...
    @property
    def command_tick(self) -> str: ...

    def split(self, role: str) -> tuple[str, str] | None: ...

#: Roles whose value is a physical quantity, and which one.
VALUE_ROLES: Mapping[str, str] = {
    "position_ax1": "length", "position_ax2": "length",
    "p1_ax1": "pressure", "p2_ax1": "pressure", "p1_ax2": "pressure", "p2_ax2": "pressure",
    "command_ax1": "voltage", "command_ax2": "voltage",
}
EXTRA_KINDS = ("enable", "alive", "checksum:<kind>")
SAMPLE_KINDS = ("alive", "checksum:<kind>")
#: The roles whose messages the emulator sends (a vendor DBC's sample messages).
SAMPLE_ROLES = ("position_ax1", "position_ax2", "position_tick_ax1", "position_tick_ax2",
                "p1_ax1", "p2_ax1", "p1_ax2", "p2_ax2", "pressure_tick_ax1",
                "pressure_tick_ax2")


@dataclass(frozen=True)
class Extra:
    """How one other signal of a command message is filled (raw values)."""

    signal: str
    kind: str  # "constant" | "enable" | "alive" | "tick" | "checksum"
    raw: int = 0  # constant
    lo: int = 0  # alive, tick: the raw range it wraps within; enable: raw of 0
    hi: int = 0  # alive, tick; enable: raw of 1
    checksum: str = ""
    byte: int = 0  # checksum: its byte in the payload


@dataclass(frozen=True)
class Plan:
    scalings: Mapping[str, Linear]
    """Value role -> physical to SI (only mapped roles)."""
    extras: Mapping[int, tuple[Extra, ...]]
    """Command axis (1, 2) -> its message's other signals."""
    samples: Mapping[str, tuple[Extra, ...]] = field(default_factory=dict)
    """Sample message (positions, pressures) -> its declared other signals."""


def count_raw(e: Extra, n: int) -> int:
    """The ``n``-th value of an ``"alive"`` or ``"tick"`` signal: wraps within its window."""
    return e.lo + n % (e.hi - e.lo + 1)


def alive_step(e: Extra, before: int, now: int) -> int:
    """How far an alive counter moved from ``before`` to ``now`` (0: it stood still),
    modulo its window."""
    return (now - before) % (e.hi - e.lo + 1)


def checksum_byte(e: Extra, frame_id: int, data: bytes | bytearray) -> int:
    """The byte a ``"checksum:<kind>"`` signal carries for ``data`` (its own byte left out)."""
    return CHECKSUMS[e.checksum](frame_id, bytes(data[:e.byte]) + bytes(data[e.byte + 1:]))


def checksum_ok(e: Extra, frame_id: int, data: bytes | bytearray) -> bool:
    return len(data) > e.byte and data[e.byte] == checksum_byte(e, frame_id, data)


def raw_window(sc: SignalScaling) -> tuple[int, int]:
    """The raw values whose physical value lies in the DBC range (and fit the bits)."""
    lo_raw = math.ceil(sc.to_raw(sc.minimum) - 1e-9)
    hi_raw = math.floor(sc.to_raw(sc.maximum) + 1e-9)
    if lo_raw > hi_raw:
        lo_raw, hi_raw = hi_raw, lo_raw
    return max(lo_raw, sc.raw_min), min(hi_raw, sc.raw_max)


def resolve(sm: SignalMap, codec: Codec, errors: list[str], src: str, *,
            emulator: bool = False) -> Plan:
    """Units and extras of ``sm`` on ``codec``'s DBC; mistakes appended to ``errors``
    (the roles' own names were checked before: unmapped or unknown ones are skipped).
    ``emulator``: the emulator sends the sample messages, so every other signal of
    them needs a declared value too."""
    where = f"{src}: [signals]"
    stated = {role: Linear(scale, offset) for role, scale, offset in sm.scaling}
    scalings: dict[str, Linear] = {}
    for role, quantity in VALUE_ROLES.items():
        split = _mapped(sm, role, codec)
        if split is None:
            continue
        if role in stated:
            scalings[role] = stated[role]
            continue
        unit = codec.scaling(*split).unit
        try:
            scalings[role] = to_si(unit, quantity, full_scale_v=sm.command_full_scale_v)
        except UnitError as exc:
            errors.append(f"{where} {role}: {split[0]}.{split[1]}: {exc}; fix the DBC's unit "
                          f"or state the role's scale/offset ({role} = {{ signal = "
                          f"\"{split[0]}.{split[1]}\", scale = ..., offset = ... }})")
            scalings[role] = IDENTITY
    for role in stated:
        if role not in VALUE_ROLES:
            errors.append(f"{where} {role}: scale/offset only apply to "
                          f"{', '.join(VALUE_ROLES)}")
    declared: dict[str, Any] = dict(sm.extras)
    used: set[str] = set()
    commands = _extras(sm, codec, errors, where, declared, used)
    samples = _sample_extras(sm, codec, errors, where, declared, used, emulator)
    _unused(sm, declared, used, set(samples), errors, where)
    return Plan(scalings, commands, samples)


def _mapped(sm: SignalMap, role: str, codec: Codec) -> tuple[str, str] | None:
    split = sm.split(role)
    if split is None or split[0] not in codec.message_names \
            or split[1] not in codec.signal_names(split[0]):
        return None
    return split


def _extras(sm: SignalMap, codec: Codec, errors: list[str], where: str,
            declared: dict[str, Any], used: set[str]) -> dict[int, tuple[Extra, ...]]:
    out: dict[int, tuple[Extra, ...]] = {}
    undeclared: dict[str, list[str]] = {}  # one line per signal name, both axes
    for axis in (1, 2):
        split = _mapped(sm, f"command_ax{axis}", codec)
        if split is None:
            continue
        name, command = split
        extras: list[Extra] = []
        for sig in codec.signal_names(name):
            if sig == command:
                continue
            key = f"{name}.{sig}"
            if sig == sm.command_seq:
                value: Any = "alive"
                key = f"command_seq {sig}"
            elif sig == sm.command_tick:
                value = "tick"
                key = f"command_tick {sig}"
            elif key in declared:
                used.add(key)
                value = declared[key]
            elif sig in declared:
                used.add(sig)
                value = declared[sig]
                key = sig  # one line for both command messages
            else:
                undeclared.setdefault(sig, []).append(f"{name}.{sig}")
                continue
            extra = _extra(codec, name, sig, value, errors, f"{where} extras: {key}")
            if extra is not None:
                extras.append(extra)
        checks = [e for e in extras if e.kind == "checksum"]
        if len(checks) > 1:
            errors.append(f"{where} extras: {name} has more than one checksum "
                          f"({', '.join(e.signal for e in checks)})")
        out[axis] = tuple(extras)
    for sig, where_all in undeclared.items():
        errors.append(f"{where} extras: {', '.join(where_all)} has no declared value: give "
                      f"it one in [signals.extras] ({sig} = a constant, "
                      f"{', '.join(repr(k) for k in EXTRA_KINDS)})")
    return out


def _sample_extras(sm: SignalMap, codec: Codec, errors: list[str], where: str,
                   declared: dict[str, Any], used: set[str],
                   required: bool) -> dict[str, tuple[Extra, ...]]:
    """The other signals of the messages the emulator sends (positions, pressures)."""
    roles: dict[str, set[str]] = {}  # message -> its signals that roles carry
    broken: set[str] = set()  # a role names a signal it lacks (said already): no follow-ups
    for role in SAMPLE_ROLES:
        split = _mapped(sm, role, codec)
        if split is not None:
            roles.setdefault(split[0], set()).add(split[1])
        elif (named := sm.split(role)) is not None:
            broken.add(named[0])
    for name in broken:
        roles.pop(name, None)
    out: dict[str, tuple[Extra, ...]] = {}
    undeclared: dict[str, list[str]] = {}
    for name, carried in roles.items():
        extras: list[Extra] = []
        for sig in codec.signal_names(name):
            if sig in carried:
                continue
            key = f"{name}.{sig}"
            if key not in declared and sig not in declared:
                undeclared.setdefault(sig, []).append(key)
                continue
            if key not in declared:
                key = sig
            used.add(key)
            value = declared[key]
            here = f"{where} extras: {key}"
            if value in ("enable", "tick"):
                line = (f"{here}: {value!r} is for a command message; the rig sends {sig} "
                        f"(a constant, {', '.join(map(repr, SAMPLE_KINDS))})")
                if line not in errors:  # (a bare key: one line for every message)
                    errors.append(line)
                continue
            extra = _extra(codec, name, sig, value, errors, here)
            if extra is not None:
                extras.append(extra)
        if len([e for e in extras if e.kind == "checksum"]) > 1:
            errors.append(f"{where} extras: {name} has more than one checksum")
        out[name] = tuple(extras)
    if required:
        for sig, keys in undeclared.items():
            errors.append(f"{where} extras: {', '.join(keys)} has no declared value: the "
                          f"emulator sends it; give it one in [signals.extras] ({sig} = a "
                          f"constant, {', '.join(repr(k) for k in SAMPLE_KINDS)})")
    return out


def _unused(sm: SignalMap, declared: dict[str, Any], used: set[str], samples: set[str],
            errors: list[str], where: str) -> None:
    commands = {s[0] for s in (sm.split("command_ax1"), sm.split("command_ax2")) if s}
    for key in declared:
        if key in used:
            continue
        msg, dot, sig = key.rpartition(".")
        if dot and msg not in commands | samples:
            errors.append(f"{where} extras: {key}: {msg} is not a mapped command message "
                          f"({', '.join(sorted(commands))}) or sample message "
                          f"({', '.join(sorted(samples))})")
        else:
            errors.append(f"{where} extras: {key}: no mapped command message has a signal "
                          f"{sig!r} to fill (or it is the command, command_seq or "
                          f"command_tick)")


def _extra(codec: Codec, name: str, sig: str, value: Any, all_errors: list[str],
           here: str) -> Extra | None:
    errors: list[str] = []
    extra = _declared(codec, name, sig, value, errors, here)
    all_errors += [e for e in errors if e not in all_errors]  # (the other axis said it)
    return extra


def _declared(codec: Codec, name: str, sig: str, value: Any, errors: list[str],
              here: str) -> Extra | None:
    sc = codec.scaling(name, sig)
    lo, hi = raw_window(sc)
    rng = f"[{sc.minimum:g}|{sc.maximum:g}]"
    if value in ("alive", "tick"):
        if lo > hi:
            errors.append(f"{here}: its DBC range {rng} holds no raw value to count")
            return None
        return Extra(sig, str(value), lo=lo, hi=hi)
    if value == "enable":
        raws = [_raw_of(sc, v) for v in (0.0, 1.0)]
        if None in raws:
            errors.append(f"{here}: \"enable\" needs 0 and 1 in its DBC range {rng}")
            return None
        return Extra(sig, "enable", lo=int(raws[0] or 0), hi=int(raws[1] or 0))
    if isinstance(value, str) and value.startswith("checksum:"):
        kind = value.partition(":")[2]
        if kind not in CHECKSUMS:
            errors.append(f"{here}: unknown checksum {kind!r} (known: {', '.join(CHECKSUMS)})")
            return None
        dbc_sig = codec.database.get_message_by_name(name).get_signal_by_name(sig)
        if dbc_sig.length != 8 or dbc_sig.is_signed or (lo, hi) != (0, 255) or (
                dbc_sig.byte_order == "little_endian" and dbc_sig.start % 8 != 0) or (
                dbc_sig.byte_order == "big_endian" and dbc_sig.start % 8 != 7):
            errors.append(f"{here}: a checksum must be one whole unsigned byte, raw 0..255")
            return None
        if codec.has_checksum(name):
            errors.append(f"{here}: {name} already carries the codec's {CRC_SIGNAL}")
            return None
        return Extra(sig, "checksum", checksum=kind, byte=dbc_sig.start // 8)
    if isinstance(value, str):
        table = codec.choices(name, sig)
        for number, label in table.items():
            if label == value:
                return Extra(sig, "constant", raw=number)
        kinds = ", ".join(repr(k) for k in EXTRA_KINDS)
        names = f", or one of its values {', '.join(table.values())}" if table else ""
        errors.append(f"{here}: {value!r} is neither {kinds}{names}")
        return None
    if isinstance(value, bool):
        value = int(value)
    if isinstance(value, int | float):
        raw = _raw_of(sc, float(value))
        if raw is None:
            errors.append(f"{here}: constant {value:g} is not a value its DBC range {rng} "
                          f"(step {sc.factor:g}) holds")
            return None
        return Extra(sig, "constant", raw=raw)
    errors.append(f"{here}: must be a number or a string, got {value!r}")
    return None


def _raw_of(sc: SignalScaling, physical: float) -> int | None:
    """The raw value of ``physical`` if the signal holds it exactly (within 1e-6 steps)."""
    if not math.isfinite(physical):
        return None
    raw_f = sc.to_raw(physical)
    raw = round(raw_f)
    lo, hi = raw_window(sc)
    if abs(raw - raw_f) > 1e-6 or not lo <= raw <= hi:
        return None
    return raw
