"""Hypothesis: every receive path survives any frame, counts it, and only valid frames act.

The receive paths: ``EmulatorNode.handle`` (both clocks), ``ControllerIO.handle``
and the realtime ``Session.drain`` around it, ``BusSupervisor.handle`` and
``BusSupervisor.scan`` with a recv callback. Frames are random (11- and 29-bit
ids, every DBC id, DLCs and data lengths that disagree with the DBC, remote,
error and FD frames) or near-valid (a valid frame with one bit flipped, a
wrong CRC, an out-of-range enum, the wrong flags, DLC or length, another id),
and valid frames duplicated and out of order.

Whether a frame must be accepted is decided by an oracle written here from
the DBC (its own bit unpacking and a bitwise CRC-8/SAE-J1850), not by the
codec under test. Properties, per process:

- no exception escapes the handler;
- accounting: the codec's ``decoded + unknown + malformed`` equals the frames
  fed, the node's ``frames_in`` equals the frames the oracle accepts and its
  ``rejected`` the ones it refuses (plus, in the lockstep emulator, valid TICKs
  out of sequence, which it also counts as rejected);
- a refused frame changes no state the process acts on (snapshot before and
  after), and a twin fed only the accepted frames ends in the same state;
- a valid frame after 100 garbage frames is applied.

The oracle decides by the DBC (layout, ranges, CRC); the receivers' counter
check of the frames that switch something (``bus.counter``: a duplicated or
replayed PLC_DO is refused although its CRC is right) is off here and held by
``tests/unit/bus/test_counter.py`` and the bus sides' own tests.
"""

from __future__ import annotations

import atexit
import copy
import dataclasses
import math
import shutil
import tempfile
from collections.abc import Iterator
from io import StringIO
from pathlib import Path
from typing import Any

import can
import cantools
import cantools.database
import pytest
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus.codec import DEFAULT_DBC_PATH, Codec
from bus.decoded import CodecStats
from bus.messages import AdcSample, DacCommand, Heartbeat, PlcInputs, Process, ProcessState
from controller.process.bus_side import ControllerIO
from controller.process.session import Session
from emulator.daq import dac_volts
from emulator.process.driver import EmulatorNode
from runtime.config import Config, load_config
from supervisor.process.bus_side import BusSupervisor
from supervisor.process.config import SupervisorProcessConfig

pytestmark = pytest.mark.timeout(120)

FUZZ = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
FEW = settings(max_examples=12, deadline=None,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

_DB = cantools.database.load_file(str(DEFAULT_DBC_PATH), strict=True)
assert isinstance(_DB, Database)
BY_ID: dict[int, DbcMessage] = {m.frame_id: m for m in _DB.messages}
BY_NAME: dict[str, DbcMessage] = {m.name: m for m in _DB.messages}
IDS = sorted(BY_ID)
NAMES = sorted(BY_NAME)
CRC = "CRC8"
ENUM_SIGNALS = {"STATE", "MODE"}


# --------------------------------------------------------------------------- the oracle


def crc8_j1850(data: bytes) -> int:
    """Bitwise CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF): not the codec's table."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


assert crc8_j1850(b"123456789") == 0x4B  # the catalogue check value


def _get(data: bytes, start: int, length: int, signed: bool) -> int:
    value = (int.from_bytes(data, "little") >> start) & ((1 << length) - 1)
    if signed and value >> (length - 1):
        value -= 1 << length
    return value


def _crc_of(frame_id: int, data: bytes, crc_byte: int) -> int:
    return crc8_j1850(frame_id.to_bytes(2, "big") + data[:crc_byte] + data[crc_byte + 1:])


def raw_bounds(msg: DbcMessage, name: str) -> tuple[int, int]:
    """The raw values whose physical value is inside the DBC range."""
    sig = msg.get_signal_by_name(name)
    lo_bits = -(1 << (sig.length - 1)) if sig.is_signed else 0
    hi_bits = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    lo = math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-6)
    hi = math.floor((sig.maximum - sig.offset) / sig.scale + 1e-6)
    return max(lo, lo_bits), min(hi, hi_bits)


def must_accept(frame: can.Message) -> bool:
    """True iff ``frame`` is a well-formed frame of the DBC (module docstring)."""
    if frame.is_error_frame or frame.is_remote_frame or frame.is_fd or frame.is_extended_id:
        return False
    msg = BY_ID.get(frame.arbitration_id)
    if msg is None:
        return False
    data = bytes(frame.data)
    if frame.dlc != msg.length or len(data) != msg.length:
        return False
    for sig in msg.signals:
        raw = _get(data, sig.start, sig.length, sig.is_signed)
        if sig.name == CRC:
            if raw != _crc_of(msg.frame_id, data, sig.start // 8):
                return False
            continue
        lo, hi = raw_bounds(msg, sig.name)
        if not lo <= raw <= hi:
            return False
    return True


def pack(name: str, raw: dict[str, int], *, fix_crc: bool = True,
         frame_id: int | None = None) -> can.Message:
    """Pack raw values by hand (no range check); the CRC is computed unless told not to."""
    msg = BY_NAME[name]
    word = 0
    for sig in msg.signals:
        if sig.name != CRC:
            word |= (raw[sig.name] & ((1 << sig.length) - 1)) << sig.start
    data = bytearray(word.to_bytes(msg.length, "little"))
    arb = msg.frame_id if frame_id is None else frame_id
    crc_sig = next((s for s in msg.signals if s.name == CRC), None)
    if crc_sig is not None and fix_crc:
        data[crc_sig.start // 8] = _crc_of(arb, bytes(data), crc_sig.start // 8)
    return can.Message(arbitration_id=arb, is_extended_id=False, dlc=msg.length,
                       data=bytes(data), timestamp=1000.0)


def signals(name: str) -> list[str]:
    return [s.name for s in BY_NAME[name].signals if s.name != CRC]


# --------------------------------------------------------------------------- strategies


def rare() -> st.SearchStrategy[bool]:
    return st.integers(0, 5).map(lambda x: x == 0)


@st.composite
def raw_values(draw: st.DrawFn, name: str) -> dict[str, int]:
    msg = BY_NAME[name]
    return {s: draw(st.integers(*raw_bounds(msg, s))) for s in signals(name)}


@st.composite
def valid_frame(draw: st.DrawFn, names: tuple[str, ...] | list[str] = NAMES) -> can.Message:
    name = draw(st.sampled_from(sorted(names)))
    return pack(name, draw(raw_values(name)))


@st.composite
def random_frame(draw: st.DrawFn) -> can.Message:
    extended = draw(rare())
    top = 0x1FFFFFFF if extended else 0x7FF
    arb = draw(st.one_of(st.sampled_from(IDS), st.integers(0, top)))
    fd = draw(rare())
    data = draw(st.binary(max_size=64 if fd else 8))
    dlc = draw(st.one_of(st.just(len(data)), st.integers(0, 15)))
    return can.Message(arbitration_id=arb, is_extended_id=extended, is_fd=fd,
                       is_remote_frame=draw(rare()), is_error_frame=draw(rare()),
                       dlc=dlc, data=data, timestamp=1000.0, check=False)


@st.composite
def near_valid_frame(draw: st.DrawFn) -> can.Message:
    """A valid frame of one message, then one thing wrong with it."""
    name = draw(st.sampled_from(NAMES))
    msg = BY_NAME[name]
    raw = draw(raw_values(name))
    good = pack(name, raw)
    data = bytearray(good.data)
    how = draw(st.sampled_from(["flip", "crc", "enum", "dlc", "length", "flag", "other_id"]))
    if how == "crc" and any(s.name == CRC for s in msg.signals):
        crc_byte = next(s.start // 8 for s in msg.signals if s.name == CRC)
        data[crc_byte] ^= draw(st.integers(1, 255))
        return _with(good, data=bytes(data))
    if how == "enum" and ENUM_SIGNALS & set(raw):
        sig = sorted(ENUM_SIGNALS & set(raw))[0]
        hi = raw_bounds(msg, sig)[1]
        raw[sig] = draw(st.integers(hi + 1, 255))
        return pack(name, raw)
    if how == "dlc":
        return _with(good, dlc=draw(st.integers(0, 15).filter(lambda d: d != msg.length)))
    if how == "length":
        new = draw(st.one_of(st.just(bytes(data[:draw(st.integers(0, len(data) - 1))])),
                             st.binary(min_size=1, max_size=8 - len(data) or 1)
                             .map(lambda extra: bytes(data) + extra)))
        keep_dlc = draw(st.booleans())
        return _with(good, data=new, dlc=msg.length if keep_dlc else len(new))
    if how == "flag":
        flag = draw(st.sampled_from(["is_extended_id", "is_remote_frame", "is_error_frame",
                                     "is_fd"]))
        return _with(good, **{flag: True})
    if how == "other_id":
        others = [m.frame_id for m in _DB.messages if m.frame_id != msg.frame_id]
        return _with(good, arbitration_id=draw(st.sampled_from(others)))
    bit = draw(st.integers(0, 8 * len(data) - 1))
    data[bit // 8] ^= 1 << (bit % 8)
    return _with(good, data=bytes(data))


def _with(frame: can.Message, **changes: Any) -> can.Message:
    fields = dict(arbitration_id=frame.arbitration_id, is_extended_id=frame.is_extended_id,
                  is_remote_frame=frame.is_remote_frame, is_error_frame=frame.is_error_frame,
                  is_fd=frame.is_fd, dlc=frame.dlc, data=bytes(frame.data),
                  timestamp=frame.timestamp)
    fields.update(changes)
    return can.Message(check=False, **fields)


def any_frame(names: tuple[str, ...] | list[str] = NAMES) -> st.SearchStrategy[can.Message]:
    return st.one_of(random_frame(), near_valid_frame(), valid_frame(names))


GARBAGE = st.one_of(random_frame(), near_valid_frame()).filter(lambda f: not must_accept(f))


def garbage() -> st.SearchStrategy[can.Message]:
    """Frames the oracle refuses: random ones and valid ones with a defect."""
    return GARBAGE


def hundred_garbage() -> st.SearchStrategy[list[can.Message]]:
    """100 refused frames: 20 drawn, each repeated 5 times (drawing 100 composite
    frames per example would cost most of the file's time budget)."""
    return st.lists(GARBAGE, min_size=20, max_size=20).map(lambda fs: fs * 5)


def defects(name: str) -> list[can.Message]:
    """Every single-defect variant of a valid frame of ``name``: each bit flipped, each
    wrong CRC byte value (CRC messages), each wrong DLC, truncated and extended data,
    each frame flag, out-of-range enum values, the payload under every other id."""
    msg = BY_NAME[name]
    raw = {s: raw_bounds(msg, s)[0] for s in signals(name)}
    good = pack(name, raw)
    data = bytes(good.data)
    out = [good]
    for bit in range(8 * len(data)):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        out.append(_with(good, data=bytes(flipped)))
    crc = next((s.start // 8 for s in msg.signals if s.name == CRC), None)
    if crc is not None:
        for value in range(256):
            if value != data[crc]:
                wrong = bytearray(data)
                wrong[crc] = value
                out.append(_with(good, data=bytes(wrong)))
    out += [_with(good, dlc=d) for d in range(16) if d != msg.length]
    out += [_with(good, data=data[:n], dlc=n) for n in range(len(data))]
    out += [_with(good, data=data + b"\0" * (9 - len(data)), dlc=9),
            _with(good, data=data + b"\0", dlc=msg.length)]
    out += [_with(good, **{flag: True}) for flag in ("is_extended_id", "is_remote_frame",
                                                     "is_error_frame", "is_fd")]
    for sig in ENUM_SIGNALS & set(raw):
        out += [pack(name, {**raw, sig: v}) for v in range(raw_bounds(msg, sig)[1] + 1, 256)]
    out += [_with(good, arbitration_id=i) for i in IDS if i != msg.frame_id]
    out += [_with(good, arbitration_id=i) for i in (0, 0x7FF, msg.frame_id + 0x800)]
    return out


def frame_lists(names: tuple[str, ...] | list[str] = NAMES,
                max_size: int = 60) -> st.SearchStrategy[list[can.Message]]:
    """Random and near-valid frames with valid ones, some repeated (duplicates)."""
    base = st.lists(any_frame(names), max_size=max_size)

    @st.composite
    def with_dups(draw: st.DrawFn) -> list[can.Message]:
        frames = draw(base)
        for _ in range(draw(st.integers(0, 3)) if frames else 0):
            i, j = draw(st.integers(0, len(frames) - 1)), draw(st.integers(0, len(frames)))
            frames.insert(j, frames[i])
        return frames

    return with_dups()


def test_the_oracle_agrees_with_hand_built_frames() -> None:
    """The oracle itself: a valid frame of every message is accepted, each defect refused."""
    for name in NAMES:
        msg = BY_NAME[name]
        raw = {s: raw_bounds(msg, s)[0] for s in signals(name)}
        good = pack(name, raw)
        assert must_accept(good), name
        assert not must_accept(_with(good, is_extended_id=True))
        assert not must_accept(_with(good, dlc=msg.length - 1))
        assert not must_accept(_with(good, data=bytes(good.data) + b"\0", dlc=msg.length + 1))
        if any(s.name == CRC for s in msg.signals):
            data = bytearray(good.data)
            data[-1] ^= 1
            assert not must_accept(_with(good, data=bytes(data)))
    assert not must_accept(pack("HB_CONTROLLER", {"STATE": 6, "ALIVE_CNT": 0, "FAULT_CODE": 0}))
    assert must_accept(pack("HB_SUPERVISOR", {"STATE": 7, "ALIVE_CNT": 0, "FAULT_CODE": 0}))
    assert not must_accept(pack("CTRL_STATUS", {"MODE": 3, "SYNC_ERR": 0, "TICK_LO": 0}))


# --------------------------------------------------------------------------- helpers


def canon(x: Any) -> Any:
    """A comparable form of a state snapshot (NaN == NaN, dicts unordered)."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return (type(x).__name__, canon({f.name: getattr(x, f.name)
                                         for f in dataclasses.fields(x)}))
    if isinstance(x, dict):
        return tuple(sorted((repr(k), canon(v)) for k, v in x.items()))
    if isinstance(x, list | tuple):
        return tuple(canon(v) for v in x)
    if isinstance(x, float) and math.isnan(x):
        return "nan"
    return x


def codec_total(before: CodecStats, after: CodecStats) -> tuple[int, int]:
    """(decoded, unknown + malformed) between two snapshots."""
    return (after.decoded - before.decoded,
            after.unknown + after.malformed - before.unknown - before.malformed)


class ListBus(can.BusABC):
    """Sends are recorded; receives come from ``queue``."""

    def __init__(self) -> None:
        self.sent: list[can.Message] = []
        self.queue: list[can.Message] = []
        super().__init__(channel="list")

    def __del__(self) -> None:
        self.shutdown()  # nothing to close; keeps python-can from warning at collection

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.queue.pop(0) if self.queue else None), False


_CONFIGS: dict[str, Config] = {
    clock: load_config(None, {"emulator.clock": clock, "bus.counter_check": False})
    for clock in ("lockstep", "realtime")
}


# --------------------------------------------------------------------------- emulator


# Codecs are shared between examples (building one loads the DBC); tests compare
# the codec's counters before and after.
_EMU_CODECS = [Codec(), Codec()]


def emulator(clock: str, twin: bool = False) -> EmulatorNode:
    return EmulatorNode(_CONFIGS[clock], ListBus(), _EMU_CODECS[twin], StringIO())


def emu_state(node: EmulatorNode) -> Any:
    """What the emulator acts on: DAC commands (held and pending), the DO image, the
    lockstep tick bookkeeping, the controller's state, and the plant itself."""
    st_ = node.station
    return canon({
        "amps": [(a.command_v, a.last_command_t_s, a.enabled) for a in st_.amps],
        "valve_v": [st_.valve_input_v(1), st_.valve_input_v(2)],
        "do": st_.plc.commanded,
        "pending": copy.deepcopy(node._pending_codes),
        "tick_req": node._tick_req,
        "served": node.served_tick,
        "latched": dict(node._latched),
        "controller_state": node.controller_state,
        "ticks": st_.ticks,
        "applied_tick_lo": list(node.applied_tick_lo),
        "truth": [st_.truth(1), st_.truth(2)],
    })


def feed_emulator(node: EmulatorNode, frames: list[can.Message]) -> int:
    """Feed ``frames`` as ``run_lockstep``/``run_realtime`` do, checking each; returns
    the number of valid frames the node refused (out-of-sequence TICKs)."""
    protocol_rejects = 0
    for frame in frames:
        ok = must_accept(frame)
        before, n_in, n_rej = emu_state(node), node.stats.frames_in, node.stats.rejected
        node.handle(frame)
        d_in, d_rej = node.stats.frames_in - n_in, node.stats.rejected - n_rej
        if not ok:
            assert (d_in, d_rej) == (0, 1), frame
            assert emu_state(node) == before, frame
            continue
        assert d_in == 1, frame
        if d_rej:
            # only a TICK out of sequence is refused after decoding, and it changes nothing
            assert d_rej == 1 and frame.arbitration_id == BY_NAME["TICK"].frame_id, frame
            assert node.cfg.emulator.clock == "lockstep"
            assert emu_state(node) == before, frame
            protocol_rejects += 1
        if node.cfg.emulator.clock == "lockstep":
            while node.lockstep_ready():
                node.lockstep_advance()
        else:
            node.realtime_tick(1)
    return protocol_rejects


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
@FUZZ
@given(frames=frame_lists())
def test_emulator_counts_every_frame_and_refused_frames_change_nothing(
        clock: str, frames: list[can.Message]) -> None:
    node, twin = emulator(clock), emulator(clock, twin=True)
    stats0 = node.codec.stats
    protocol_rejects = feed_emulator(node, frames)
    accepted = sum(map(must_accept, frames))
    decoded, refused = codec_total(stats0, node.codec.stats)
    assert decoded + refused == len(frames)
    assert node.stats.frames_in == decoded == accepted
    assert node.stats.rejected == refused + protocol_rejects == len(frames) - accepted \
        + protocol_rejects
    feed_emulator(twin, [f for f in frames if must_accept(f)])
    assert emu_state(twin) == emu_state(node)


@st.composite
def lockstep_run(draw: st.DrawFn) -> tuple[list[can.Message], list[can.Message], list[int]]:
    """(perturbed, clean, codes of the last period): ``n`` periods of TICK k +
    DAC_CMD_AX1/2(k), each period's frames shuffled and some duplicated, retries of
    the previous period (its TICK and commands again), garbage in between."""
    n = draw(st.integers(1, 6))
    clean: list[can.Message] = []
    noisy: list[can.Message] = []
    previous: list[can.Message] = []
    codes = [0, 0]
    for k in range(n):
        codes = [draw(st.integers(0, 0xFFFF)) for _ in (1, 2)]
        period = [pack("TICK", {"TICK_CNT": k, "PERIOD_US": 5000})] + [
            pack(f"DAC_CMD_AX{a}", {"DAC_CODE": codes[a - 1], "SEQ": k & 0xFF, "TICK_LO": k})
            for a in (1, 2)]
        clean += period
        shuffled = list(draw(st.permutations(period)))
        for _ in range(draw(st.integers(0, 2))):
            shuffled.insert(draw(st.integers(0, len(shuffled))), draw(st.sampled_from(period)))
        retries = draw(st.lists(st.sampled_from(previous), max_size=3)) if previous else []
        for frame in retries + shuffled:
            noisy += draw(st.lists(garbage(), max_size=2))
            noisy.append(frame)
        previous = period
    return noisy, clean, codes


@FEW
@given(run=lockstep_run())
def test_lockstep_emulator_survives_reordering_duplicates_and_retries(
        run: tuple[list[can.Message], list[can.Message], list[int]]) -> None:
    noisy, clean, codes = run
    node, twin = emulator("lockstep"), emulator("lockstep", twin=True)
    assert feed_emulator(node, noisy) == 0  # within a period any order works
    feed_emulator(twin, clean)
    n = len(clean) // 3
    assert node.stats.periods == n and node.served_tick == n - 1
    assert [a.command_v for a in node.station.amps] == [dac_volts(c) for c in codes]
    assert emu_state(node) == emu_state(twin)  # the same plant, to the bit


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
@FEW
@given(junk=hundred_garbage(), code=st.integers(0, 0xFFFF),
       axis=st.sampled_from([1, 2]))
def test_emulator_applies_a_dac_command_after_100_garbage_frames(
        clock: str, junk: list[can.Message], code: int, axis: int) -> None:
    node = emulator(clock)
    feed_emulator(node, junk)
    assert node.stats.rejected == 100 and node.stats.frames_in == 0
    assert node.station.ticks == 0 and node.controller_state is None
    cmd = DacCommand(axis, code, 0, 0).to_message(node.codec)  # type: ignore[arg-type]
    feed_emulator(node, [cmd])
    amp = node.station.amps[axis - 1]
    assert node.stats.frames_in == 1
    assert amp.command_v == dac_volts(code) and amp.last_command_t_s is not None
    if clock == "realtime":  # latched at the expiry, on the valve for the tick
        assert node.station.valve_input_v(axis) == dac_volts(code)


# --------------------------------------------------------------------------- controller


CONTROLLER_CFG = load_config(None)
_CTL_CODECS = [Codec(), Codec()]


def ctl_state(io: ControllerIO) -> Any:
    """What the controller acts on: the latest-value cache (positions, pressures, echoes),
    the round-trip bookkeeping and the heartbeats it watches."""
    return canon({
        "readings": copy.deepcopy(io.readings),
        "first_echo": copy.deepcopy(io._first_echo),
        "emulator": (io.emulator_state, io.emulator_fault, io.emulator_seen),
        "supervisor": (io.supervisor_state, io.supervisor_seen),
    })


def ctl_state_untimed(io: ControllerIO) -> Any:
    """``ctl_state`` without the monotonic arrival times (for twins)."""
    return canon({"readings": copy.deepcopy(io.readings),
                  "first_echo": copy.deepcopy(io._first_echo),
                  "emulator": (io.emulator_state, io.emulator_fault, io.emulator_seen > 0),
                  "supervisor": (io.supervisor_state, io.supervisor_seen > 0)})


def feed_controller(io: ControllerIO, frames: list[can.Message]) -> None:
    for frame in frames:
        ok = must_accept(frame)
        before, n_in, n_rej = ctl_state(io), io.frames_in, io.rejected
        io.handle(frame)
        assert (io.frames_in - n_in, io.rejected - n_rej) == ((1, 0) if ok else (0, 1)), frame
        if not ok:
            assert ctl_state(io) == before, frame
            continue
        name = BY_ID[frame.arbitration_id].name
        if name.startswith("ADC_AX"):
            axis = int(name[-1])
            pos = io.position(axis)
            counts = _get(bytes(frame.data), 0, 12, False)
            scale = BY_NAME[name].get_signal_by_name("POS_COUNTS").scale
            assert pos is not None and pos.value == pytest.approx(counts * scale)
            assert pos.echo == _get(bytes(frame.data), 32, 16, False)
        elif name == "HB_EMULATOR":
            assert io.emulator_state == frame.data[0]


@FUZZ
@given(frames=frame_lists())
def test_controller_counts_every_frame_and_refused_frames_change_nothing(
        frames: list[can.Message]) -> None:
    codec = _CTL_CODECS[0]
    io, twin = ControllerIO(CONTROLLER_CFG, codec), ControllerIO(CONTROLLER_CFG, _CTL_CODECS[1])
    stats0 = codec.stats
    feed_controller(io, frames)
    accepted = sum(map(must_accept, frames))
    decoded, refused = codec_total(stats0, codec.stats)
    assert decoded + refused == len(frames)
    assert io.frames_in == decoded == accepted and io.rejected == refused
    feed_controller(twin, [f for f in frames if must_accept(f)])
    assert ctl_state_untimed(twin) == ctl_state_untimed(io)


@FEW
@given(junk=hundred_garbage(),
       counts=st.integers(0, 4095), tick_lo=st.integers(0, 0xFFFF), axis=st.sampled_from([1, 2]))
def test_controller_takes_a_position_after_100_garbage_frames(
        junk: list[can.Message], counts: int, tick_lo: int, axis: int) -> None:
    io = ControllerIO(CONTROLLER_CFG, _CTL_CODECS[0])
    feed_controller(io, junk)
    assert io.rejected == 100 and io.readings == {} and io.emulator_state is None
    sample = AdcSample(axis, counts, 0, 0, tick_lo)  # type: ignore[arg-type]
    feed_controller(io, [sample.to_message(io.codec)])
    pos = io.position(axis)
    assert pos is not None and pos.echo == tick_lo
    assert pos.value == io.codec.scaling(f"ADC_AX{axis}", "POS_COUNTS").to_physical(counts)


_OUT = Path(tempfile.mkdtemp(prefix="twinrig-fuzz-"))  # the sessions' trace.csv
atexit.register(shutil.rmtree, _OUT, True)
SESSION_CFG = load_config(None, {"controller.clock": "realtime", "controller.identify_axis": 1})


def _drain(frames: list[can.Message], echo_path: bool) -> Session:
    """One ``Session.drain`` of ``frames`` on a realtime session (identification core: no
    thetas needed). ``echo_path``: a command is out (period 0 sent, not yet answered), so
    position frames are handled in arrival order, as in every period of a run."""
    bus = ListBus()
    s = Session(SESSION_CFG, _OUT, bus, StringIO())
    s.trace.close()
    if echo_path:
        s._sent_at[0] = 0.0
        s.last_tick = 0
    bus.queue = list(frames)
    s.drain()
    return s


@FUZZ
@given(frames=frame_lists(max_size=30), echo_path=st.booleans())
def test_controller_drain_never_raises_and_never_takes_a_refused_frame(
        frames: list[can.Message], echo_path: bool) -> None:
    s = _drain(frames, echo_path)
    c = s.io
    accepted = {f.arbitration_id for f in frames if must_accept(f)}
    for role in c.readings:  # every reading in the cache comes from an accepted frame
        split = s.cfg.signals.split(role)
        assert split is not None and BY_NAME[split[0]].frame_id in accepted, role
    assert c.frames_in <= sum(map(must_accept, frames))
    assert c.rejected <= len(frames) - sum(map(must_accept, frames))


@FEW
@given(junk=st.lists(garbage(), min_size=1, max_size=5), counts=st.integers(0, 4095))
def test_controller_drain_echo_path_takes_a_position_followed_by_garbage(
        junk: list[can.Message], counts: int) -> None:
    """In a run (a command out), position frames are decoded in arrival order: a
    corrupted frame of the same id after a valid sample does not hide it."""
    fid = BY_NAME["ADC_AX1"].frame_id
    same_id = [f for f in (_with(j, arbitration_id=fid) for j in junk) if not must_accept(f)]
    sample = pack("ADC_AX1", {"POS_COUNTS": counts, "PS_COUNTS": 0, "SAMPLE_CNT": 0,
                              "TICK_LO": 0})
    pos = _drain([sample, *same_id], echo_path=True).io.position(1)
    assert pos is not None and pos.value == pytest.approx(
        counts * BY_NAME["ADC_AX1"].get_signal_by_name("POS_COUNTS").scale)


@FUZZ
@given(frames=frame_lists(max_size=30), echo_path=st.booleans())
def test_controller_drain_accounts_for_every_frame(frames: list[can.Message],
                                                   echo_path: bool) -> None:
    c = _drain(frames, echo_path).io
    assert c.frames_in + c.rejected + c.superseded + c.ignored == len(frames)


HIDDEN = {
    "ADC_P_AX1": {"P1_COUNTS": 1234, "P2_COUNTS": 2345, "SAMPLE_CNT": 7, "TICK_LO": 0},
    "HB_EMULATOR": {"STATE": 2, "ALIVE_CNT": 3, "FAULT_CODE": 0},
    "HB_SUPERVISOR": {"STATE": 4, "ALIVE_CNT": 3, "FAULT_CODE": 0},
}


@FUZZ
@given(name=st.sampled_from(sorted(HIDDEN)), junk=st.lists(garbage(), min_size=1, max_size=3))
def test_controller_drain_takes_a_valid_frame_followed_by_garbage(
        name: str, junk: list[can.Message]) -> None:
    fid = BY_NAME[name].frame_id
    same_id = [f for f in (_with(j, arbitration_id=fid) for j in junk) if not must_accept(f)]
    if not same_id:
        same_id = [_with(junk[0], arbitration_id=fid, is_error_frame=True)]
    c = _drain([pack(name, HIDDEN[name]), *same_id], echo_path=True).io
    if name == "ADC_P_AX1":
        assert c.pressure("p1_ax1") == pytest.approx(
            1234 * BY_NAME[name].get_signal_by_name("P1_COUNTS").scale)
    elif name == "HB_EMULATOR":
        assert c.emulator_state == 2
    else:
        assert c.supervisor_state == 4


# --------------------------------------------------------------------------- supervisor


SUP_CFG = SupervisorProcessConfig(opcua_enabled=False, counter_check=False)
CHECK_CODEC = Codec()  # decodes for the assertions, not for the node


class Feed:
    """A recv callback over a list and a settable clock."""

    def __init__(self) -> None:
        self.frames: list[can.Message] = []
        self.t_s = 0.0

    def recv(self) -> can.Message | None:
        return self.frames.pop(0) if self.frames else None

    def clock(self) -> float:
        return self.t_s


_SUP_CODECS = [Codec(), Codec()]


def supervisor(twin: bool = False) -> tuple[BusSupervisor, Feed, list[can.Message]]:
    feed, sent = Feed(), []
    node = BusSupervisor(SUP_CFG, _SUP_CODECS[twin], feed.recv, sent.append, feed.clock)
    return node, feed, sent


def sup_state(node: BusSupervisor) -> Any:
    """What the supervisor acts on: the DI image, heartbeat times, the controller's
    state and fault, the sync error, the per-axis telemetry (supply pressure)."""
    return canon({
        "di": node.di,
        "hb": {p.name: s.t_s for p, s in node._hb.items()},
        "controller": (node.controller_state, node.controller_fault_code),
        "sync": node.sync_error_m,
        "axis": dict(node._axis),
    })


def feed_supervisor(node: BusSupervisor, frames: list[can.Message], t_s: float = 1.0) -> None:
    for frame in frames:
        ok = must_accept(frame)
        before, n_in, n_rej = sup_state(node), node.frames_in, node.rejected
        node.handle(frame, t_s)
        assert (node.frames_in - n_in, node.rejected - n_rej) == ((1, 0) if ok else (0, 1)), \
            frame
        if not ok:
            assert sup_state(node) == before, frame
            continue
        name = BY_ID[frame.arbitration_id].name
        if name == "PLC_DI":
            assert node.di == PlcInputs.from_decoded(CHECK_CODEC.decode(frame))
        elif name in ("HB_EMULATOR", "HB_CONTROLLER"):
            assert node._hb[Process[name[3:]]].t_s == t_s


@FUZZ
@given(frames=frame_lists())
def test_supervisor_counts_every_frame_and_refused_frames_change_nothing(
        frames: list[can.Message]) -> None:
    (node, _, _), (twin, _, _) = supervisor(), supervisor(twin=True)
    stats0 = node.codec.stats
    feed_supervisor(node, frames)
    accepted = sum(map(must_accept, frames))
    decoded, refused = codec_total(stats0, node.codec.stats)
    assert decoded + refused == len(frames)
    assert node.frames_in == decoded == accepted and node.rejected == refused
    feed_supervisor(twin, [f for f in frames if must_accept(f)])
    assert sup_state(twin) == sup_state(node)


def _chunks(frames: list[can.Message], cuts: list[int]) -> Iterator[list[can.Message]]:
    start = 0
    for cut in sorted(c % (len(frames) + 1) for c in cuts):
        yield frames[start:cut]
        start = max(start, cut)
    yield frames[start:]


@FUZZ
@given(frames=frame_lists(), cuts=st.lists(st.integers(0, 1000), max_size=5))
def test_supervisor_scans_garbage_like_silence(frames: list[can.Message],
                                                cuts: list[int]) -> None:
    """``scan`` drains the bus (``BusSupervisor.drain``): a twin that only received
    the accepted frames latches the same inputs, steps to the same outputs, sends
    the same frames."""
    (node, feed, sent), (twin, twin_feed, twin_sent) = supervisor(), supervisor(twin=True)
    total = 0
    for scan, chunk in enumerate(_chunks(frames, cuts)):
        feed.frames, twin_feed.frames = list(chunk), [f for f in chunk if must_accept(f)]
        feed.t_s = twin_feed.t_s = 0.01 * scan
        out, twin_out = node.scan(), twin.scan()
        total += len(chunk)
        # every frame counted once (of a latest-value id only the newest is read)
        assert node.frames_in + node.rejected + node.superseded + node.ignored == total
        assert node.inputs == twin.inputs and canon(out) == canon(twin_out)
    assert node.frames_in == twin.frames_in and twin.rejected == 0
    assert [bytes(m.data) for m in sent] == [bytes(m.data) for m in twin_sent]


@FEW
@given(junk=hundred_garbage(), data=st.data())
def test_supervisor_takes_inputs_and_heartbeats_after_100_garbage_frames(
        junk: list[can.Message], data: st.DataObject) -> None:
    node, feed, _ = supervisor()
    feed.frames = list(junk)
    feed.t_s = 0.5
    node.scan()
    # garbage of ids the supervisor does not read (ticks, commands) is not decoded
    assert node.rejected + node.ignored + node.superseded == 100 and node.frames_in == 0
    assert node.inputs.hb_age_emulator_s == math.inf and node.inputs.di == PlcInputs()
    di = data.draw(st.builds(PlcInputs, *[st.booleans()] * 11, scan_cnt=st.integers(0, 255)))
    hb = Heartbeat(Process.EMULATOR, data.draw(st.sampled_from(ProcessState)), 1)
    feed.frames = [*data.draw(st.lists(garbage(), max_size=5)), di.to_message(node.codec),
                   hb.to_message(node.codec)]
    feed.t_s = 0.51
    node.scan()
    assert node.inputs.di == di and node.inputs.hb_age_emulator_s == 0.0


def test_the_strategies_reach_every_kind_of_frame() -> None:
    seen_ids: set[int] = set()
    kinds: set[str] = set()

    @settings(max_examples=300, deadline=None, database=None)
    @given(frame=any_frame())
    def collect(frame: can.Message) -> None:
        seen_ids.add(frame.arbitration_id)
        for flag in ("is_extended_id", "is_remote_frame", "is_error_frame", "is_fd"):
            if getattr(frame, flag):
                kinds.add(flag)
        kinds.add("valid" if must_accept(frame) else "refused")
        if frame.arbitration_id in BY_ID and frame.dlc != BY_ID[frame.arbitration_id].length:
            kinds.add("wrong_dlc")

    collect()
    assert len(seen_ids & set(IDS)) >= len(IDS) // 2 and seen_ids - set(IDS)
    assert kinds >= {"is_extended_id", "is_remote_frame", "is_error_frame", "is_fd", "valid",
                     "refused", "wrong_dlc"}



# --------------------------------------------------------------------------- tables


@pytest.mark.parametrize("name", NAMES)
def test_every_defect_of_every_message_in_every_process(name: str) -> None:
    """Deterministic complement of the fuzzing: each single defect of each DBC
    message, fed to each receive path (the ``feed_*`` helpers check every frame)."""
    frames = defects(name)
    refused = sum(not must_accept(f) for f in frames)
    assert must_accept(frames[0]) and refused > 0
    if any(s.name == CRC for s in BY_NAME[name].signals):  # CRC-8 catches every 1-bit error
        n_bits = 8 * BY_NAME[name].length
        assert not any(map(must_accept, frames[1:1 + n_bits + 255]))
    for clock in ("lockstep", "realtime"):
        node = emulator(clock)
        feed_emulator(node, frames)
        assert node.stats.frames_in == len(frames) - refused
    c = ControllerIO(CONTROLLER_CFG, _CTL_CODECS[0])
    feed_controller(c, frames)
    assert (c.frames_in, c.rejected) == (len(frames) - refused, refused)
    sup, _, _ = supervisor()
    feed_supervisor(sup, frames)
    assert (sup.frames_in, sup.rejected) == (len(frames) - refused, refused)
