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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from bus.codec import CRC_SIGNAL, Codec
from bus.crc import CHECKSUMS
from bus.decoded import SignalScaling
from bus.messages import ProcessState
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
    @property
    def layouts(self) -> tuple[tuple[str, tuple[tuple[str, Any], ...]], ...]: ...

    def split(self, role: str) -> tuple[str, str] | None: ...

#: Roles whose value is a physical quantity, and which one.
VALUE_ROLES: Mapping[str, str] = {
    "position_ax1": "length", "position_ax2": "length",
    "p1_ax1": "pressure", "p2_ax1": "pressure", "p1_ax2": "pressure", "p2_ax2": "pressure",
    "command_ax1": "voltage", "command_ax2": "voltage",
    "reference": "length", "reference_ax1": "length", "reference_ax2": "length",
}
EXTRA_KINDS = ("enable", "alive", "checksum:<kind>")
#: Heartbeat roles that may be given in the rig's own layout (a table instead of a
#: message name): the rig's heartbeat (read) and the controller's (sent).
LAYOUT_ROLES: Mapping[str, tuple[str, ...]] = {
    "emulator_heartbeat": ("message", "state", "ok", "fault", "timeout_s"),
    "controller_heartbeat": ("message", "state", "states", "fault", "alive"),
}
#: The states the controller's heartbeat carries (bus.messages.ProcessState).
CONTROLLER_STATES = tuple(s.name for s in ProcessState)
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
class RigHeartbeat:
    """The rig's own heartbeat (``emulator_heartbeat`` as a table): the rig may
    be driven while ``state`` is one of ``ok`` (raw values) and ``fault`` (if
    mapped) reads 0; silent for longer than ``timeout_s`` (0: not checked) is a
    fault too."""

    message: str
    state: str
    ok: frozenset[int]
    fault: str
    timeout_s: float

    def describe(self, state: int, fault: int, names: Mapping[int, str]) -> str:
        text = f"{self.message}.{self.state} = {names.get(state, str(state))}"
        return text + (f", {self.fault} = {fault}" if self.fault else "")


@dataclass(frozen=True)
class HeartbeatOut:
    """The controller's heartbeat in the rig's layout (``controller_heartbeat``
    as a table): its state by the signal's value-table names, the fault bits
    (saturated at the signal's highest raw value), an alive counter per frame,
    the message's other signals as ``[signals.extras]`` declares them."""

    message: str
    state: str
    states: Mapping[str, int]
    """Controller state name (``ProcessState``) -> raw value."""
    fault: str
    fault_max: int
    alive: Extra | None
    extras: tuple[Extra, ...]


@dataclass(frozen=True)
class Plan:
    scalings: Mapping[str, Linear]
    """Value role -> physical to SI (only mapped roles)."""
    extras: Mapping[int, tuple[Extra, ...]]
    """Command axis (1, 2) -> its message's other signals."""
    rig_heartbeat: RigHeartbeat | None = None
    heartbeat_out: HeartbeatOut | None = None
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
    layouts = dict(sm.layouts)
    hb_out = None
    out_layout = layouts.get("controller_heartbeat")
    fill: list[tuple[str, dict[str, str]]] = []
    if out_layout is not None:
        keys = dict(out_layout)
        msg = keys.get("message")
        if isinstance(msg, str) and msg in codec.message_names:
            fill.append((msg, {str(keys.get(k)): k for k in ("state", "fault", "alive")
                               if isinstance(keys.get(k), str)}))
    commands, hb_extras = _extras(sm, codec, errors, where, declared, used, fill)
    samples = _sample_extras(sm, codec, errors, where, declared, used, emulator)
    _unused(sm, declared, used, set(samples), {name for name, _ in fill}, errors, where)
    if out_layout is not None:
        hb_out = _heartbeat_out(dict(out_layout), codec, errors, where, hb_extras)
    rig = layouts.get("emulator_heartbeat")
    return Plan(scalings, commands, samples=samples,
                rig_heartbeat=(_rig_heartbeat(dict(rig), codec, errors, where)
                               if rig is not None else None),
                heartbeat_out=hb_out)


def _layout_signal(keys: Mapping[str, Any], key: str, codec: Codec, errors: list[str],
                   here: str, required: bool) -> str:
    """The signal named by ``keys[key]`` in the layout's message ("" if absent or bad)."""
    value = keys.get(key, "")
    msg = keys.get("message", "")
    if value == "" and not required:
        return ""
    if not isinstance(value, str) or not value:
        errors.append(f"{here}: {key} must name a signal of {msg}, got {value!r}")
        return ""
    if value not in codec.signal_names(msg):
        errors.append(f"{here}: {key}: message {msg} has no signal {value!r} (has: "
                      f"{', '.join(codec.signal_names(msg))})")
        return ""
    return value


def _layout_keys(role: str, keys: Mapping[str, Any], codec: Codec, errors: list[str],
                 where: str) -> str | None:
    """The layout's message if the table is usable (its mistakes appended)."""
    here = f"{where} {role}"
    unknown = sorted(set(keys) - set(LAYOUT_ROLES[role]))
    if unknown:
        errors.append(f"{here}: unknown key {unknown[0]!r} (valid: "
                      f"{', '.join(LAYOUT_ROLES[role])})")
    msg = keys.get("message")
    if not isinstance(msg, str) or not msg:
        errors.append(f"{here}: message (the rig's heartbeat message) is required")
        return None
    if msg not in codec.message_names:
        return None  # the role check said why
    return msg


def _raw_state(codec: Codec, msg: str, sig: str, value: Any) -> int | None:
    """A state given as a value-table name or a raw number."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        lo, hi = raw_window(codec.scaling(msg, sig))
        return value if lo <= value <= hi else None
    if isinstance(value, str):
        for number, label in codec.choices(msg, sig).items():
            if label == value:
                return int(number)
    return None


def _state_names(codec: Codec, msg: str, sig: str) -> str:
    table = codec.choices(msg, sig)
    return f" (its values: {', '.join(table.values())})" if table else " (it has no value table)"


def _layout_head(role: str, keys: dict[str, Any], codec: Codec, errors: list[str],
                 where: str) -> tuple[str, str, str, str] | None:
    """(where, message, state signal, fault signal) of a heartbeat layout table."""
    here = f"{where} {role}"
    msg = _layout_keys(role, keys, codec, errors, where)
    if msg is None:
        return None
    return (here, msg, _layout_signal(keys, "state", codec, errors, here, required=True),
            _layout_signal(keys, "fault", codec, errors, here, required=False))


def _rig_heartbeat(keys: dict[str, Any], codec: Codec, errors: list[str],
                   where: str) -> RigHeartbeat | None:
    head = _layout_head("emulator_heartbeat", keys, codec, errors, where)
    if head is None:
        return None
    here, msg, state, fault = head
    ok_given = keys.get("ok")
    ok: set[int] = set()
    if state:
        if not isinstance(ok_given, list) or not ok_given:
            errors.append(f"{here}: ok must list the states in which the rig may be driven"
                          f"{_state_names(codec, msg, state)}")
        else:
            for v in ok_given:
                raw = _raw_state(codec, msg, state, v)
                if raw is None:
                    errors.append(f"{here}: ok: {v!r} is not a state of {msg}.{state}"
                                  f"{_state_names(codec, msg, state)}")
                else:
                    ok.add(raw)
    timeout = keys.get("timeout_s", 0.5)
    if isinstance(timeout, bool) or not isinstance(timeout, int | float) \
            or not math.isfinite(timeout) or timeout < 0.0:
        errors.append(f"{here}: timeout_s must be a number >= 0 (0: not checked), "
                      f"got {timeout!r}")
        timeout = 0.0
    if not state or not ok:
        return None
    return RigHeartbeat(msg, state, frozenset(ok), fault, float(timeout))


def _heartbeat_out(keys: dict[str, Any], codec: Codec, errors: list[str], where: str,
                   extras: tuple[Extra, ...]) -> HeartbeatOut | None:
    head = _layout_head("controller_heartbeat", keys, codec, errors, where)
    if head is None:
        return None
    here, msg, state, fault = head
    alive_sig = _layout_signal(keys, "alive", codec, errors, here, required=False)
    given = keys.get("states", {})
    if not isinstance(given, dict):
        errors.append(f"{here}: states must be a table (controller state = the rig's name)")
        given = {}
    for name in given:
        if name not in CONTROLLER_STATES:
            errors.append(f"{here}: states: {name!r} is not a controller state "
                          f"({', '.join(CONTROLLER_STATES)})")
    states: dict[str, int] = {}
    if state:
        missing = []
        for name in CONTROLLER_STATES:
            raw = _raw_state(codec, msg, state, given.get(name, name))
            if raw is None:
                missing.append(name)
            else:
                states[name] = raw
        if missing:
            errors.append(f"{here}: {msg}.{state} has no value for the controller's "
                          f"{', '.join(missing)}: map them in states = {{ {missing[0]} = "
                          f"\"...\" }}{_state_names(codec, msg, state)}")
    fault_max = raw_window(codec.scaling(msg, fault))[1] if fault else 0
    alive = None
    if alive_sig:
        alive = _declared(codec, msg, alive_sig, "alive", errors, f"{here}: alive")
    if not state or len(states) != len(CONTROLLER_STATES):
        return None
    return HeartbeatOut(msg, state, states, fault, fault_max, alive, extras)


def _mapped(sm: SignalMap, role: str, codec: Codec) -> tuple[str, str] | None:
    split = sm.split(role)
    if split is None or split[0] not in codec.message_names \
            or split[1] not in codec.signal_names(split[0]):
        return None
    return split


def _extras(sm: SignalMap, codec: Codec, errors: list[str], where: str,
            declared: dict[str, Any], used: set[str],
            more: Sequence[tuple[str, dict[str, str]]] = (),
            ) -> tuple[dict[int, tuple[Extra, ...]], tuple[Extra, ...]]:
    """The other signals of the command messages (per axis) and of ``more``'s
    messages (name, {signal the role fills: its key}; the controller's heartbeat
    in the rig's layout), from ``[signals.extras]``."""
    out: dict[int, tuple[Extra, ...]] = {}
    undeclared: dict[str, list[str]] = {}  # one line per signal name, both axes
    targets: list[tuple[int, str, dict[str, Any]]] = []
    for axis in (1, 2):
        split = _mapped(sm, f"command_ax{axis}", codec)
        if split is not None:
            targets.append((axis, split[0], {split[1]: None, sm.command_seq: "alive",
                                             sm.command_tick: "tick"}))
    for name, roles in more:
        targets.append((0, name, dict.fromkeys(roles)))
    other: tuple[Extra, ...] = ()
    for axis, name, own in targets:
        extras: list[Extra] = []
        for sig in codec.signal_names(name):
            key = f"{name}.{sig}"
            if sig in own:
                if own[sig] is None:
                    continue
                value: Any = own[sig]
                key = f"command_{'seq' if value == 'alive' else 'tick'} {sig}"
            elif key in declared:
                used.add(key)
                value = declared[key]
            elif sig in declared:
                used.add(sig)
                value = declared[sig]
                key = sig  # one line for both command messages
            elif axis == 0 and sig == CRC_SIGNAL and codec.has_checksum(name):
                continue  # the codec fills it
            else:
                undeclared.setdefault(sig, []).append(f"{name}.{sig}")
                continue
            if axis == 0 and value == "tick":
                errors.append(f"{where} extras: {key}: \"tick\" is for command messages")
                continue
            extra = _extra(codec, name, sig, value, errors, f"{where} extras: {key}")
            if extra is not None:
                extras.append(extra)
        checks = [e for e in extras if e.kind == "checksum"]
        if len(checks) > 1:
            errors.append(f"{where} extras: {name} has more than one checksum "
                          f"({', '.join(e.signal for e in checks)})")
        if axis:
            out[axis] = tuple(extras)
        else:
            other = tuple(extras)
    for sig, where_all in undeclared.items():
        errors.append(f"{where} extras: {', '.join(where_all)} has no declared value: give "
                      f"it one in [signals.extras] ({sig} = a constant, "
                      f"{', '.join(repr(k) for k in EXTRA_KINDS)})")
    return out, other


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
            heartbeats: set[str], errors: list[str], where: str) -> None:
    commands = {s[0] for s in (sm.split("command_ax1"), sm.split("command_ax2")) if s}
    for key in declared:
        if key in used:
            continue
        msg, dot, sig = key.rpartition(".")
        if dot and msg not in commands | samples | heartbeats:
            errors.append(f"{where} extras: {key}: {msg} is not a mapped command message "
                          f"({', '.join(sorted(commands))}), sample message "
                          f"({', '.join(sorted(samples))}) or heartbeat "
                          f"({', '.join(sorted(heartbeats))})")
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
