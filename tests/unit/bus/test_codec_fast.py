"""The codec's fast path (int shifts for little-endian messages) against cantools.

``Codec(fast=False)`` packs and unpacks every frame through cantools with
every check; the fast codec must give the same bytes, the same decoded values
(types included), and the same error for every input, valid or not.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus.codec import Codec, _raw_window, _within
from bus.decoded import CodecError, SignalScaling

pytestmark = pytest.mark.timeout(120)

FAST = Codec()
SLOW = Codec(fast=False)
NAMES = FAST.message_names
PROFILE = settings(max_examples=300, deadline=None,
                   suppress_health_check=[HealthCheck.too_slow])


def outcome(fn, *args, **kw):  # type: ignore[no-untyped-def]
    """What a call gives: ("ok", value) or ("error", class name, text)."""
    try:
        return ("ok", fn(*args, **kw))
    except (CodecError, KeyError) as exc:
        return ("error", type(exc).__name__, str(exc))


def frame_of(result: tuple) -> tuple:  # type: ignore[type-arg]
    if result[0] != "ok":
        return result
    m = result[1]
    return ("ok", m.arbitration_id, m.dlc, bytes(m.data), m.is_extended_id)


def decoded_of(result: tuple) -> tuple:  # type: ignore[type-arg]
    if result[0] != "ok":
        return result
    d = result[1]
    values = {k: (type(v).__name__, v) for k, v in d.values.items()}
    return ("ok", d.name, d.frame_id, dict(d.raw), values)


def test_the_twinrig_dbc_takes_the_fast_path_for_every_message() -> None:
    # a regression here is silent (cantools still gives the right answer): catch it
    assert all(FAST._by_name[n].fast for n in NAMES)


def draw_message(draw: st.DrawFn, per_signal: Callable[[SignalScaling], st.SearchStrategy[object]]
                 ) -> tuple[str, dict[str, object]]:
    """A message name and a value for each of its signals, drawn by ``per_signal``."""
    name = draw(st.sampled_from(NAMES))
    return name, {sig: draw(per_signal(FAST.scaling(name, sig)))
                  for sig in FAST.signal_names(name)}


def raw_strategy(sc: SignalScaling) -> st.SearchStrategy[object]:
    return st.one_of(
        st.integers(sc.raw_min, sc.raw_max),
        st.integers(sc.raw_min - 3, sc.raw_max + 3),
        st.sampled_from([sc.raw_min, sc.raw_max, 0, 1]),
        st.floats(allow_nan=True, allow_infinity=True),
        st.booleans(),
    )


def physical_strategy(sc: SignalScaling) -> st.SearchStrategy[object]:
    span = sc.maximum - sc.minimum
    return st.one_of(
        st.floats(sc.minimum, sc.maximum),
        st.floats(sc.minimum - 0.01 * span - 1e-9, sc.maximum + 0.01 * span + 1e-9),
        st.sampled_from([sc.minimum, sc.maximum, math.nan, math.inf]),
        st.integers(math.floor(sc.minimum) - 1, math.ceil(sc.maximum) + 1),
    )


@st.composite
def raw_values(draw: st.DrawFn) -> tuple[str, dict[str, object]]:
    name, values = draw_message(draw, raw_strategy)
    if draw(st.integers(0, 9)) == 0 and values:  # a missing or an extra signal
        if draw(st.booleans()):
            values.pop(next(iter(values)))
        else:
            values[draw(st.sampled_from(["CRC8", "NOPE"]))] = 0
    return name, values


@st.composite
def physical_values(draw: st.DrawFn) -> tuple[str, dict[str, object]]:
    return draw_message(draw, physical_strategy)


@PROFILE
@given(raw_values())
def test_encode_raw_equals_cantools(case: tuple[str, dict[str, object]]) -> None:
    name, values = case
    fast = frame_of(outcome(FAST.encode, name, values, scaling=False, timestamp=0.0))
    slow = frame_of(outcome(SLOW.encode, name, values, scaling=False, timestamp=0.0))
    assert fast == slow


@PROFILE
@given(physical_values())
def test_encode_physical_equals_cantools(case: tuple[str, dict[str, object]]) -> None:
    name, values = case
    fast = frame_of(outcome(FAST.encode, name, values, timestamp=0.0))
    slow = frame_of(outcome(SLOW.encode, name, values, timestamp=0.0))
    assert fast == slow


@st.composite
def frames(draw: st.DrawFn) -> can.Message:
    name = draw(st.sampled_from(NAMES))
    length = FAST.database.get_message_by_name(name).length
    if draw(st.booleans()):  # a valid frame, perhaps with a flipped bit
        values = {s: draw(st.integers(FAST.scaling(name, s).raw_min,
                                      FAST.scaling(name, s).raw_max))
                  for s in FAST.signal_names(name)}
        got = outcome(SLOW.encode, name, values, scaling=False)
        data = bytearray(got[1].data) if got[0] == "ok" else bytearray(length)
        if draw(st.booleans()):
            data[draw(st.integers(0, length - 1))] ^= 1 << draw(st.integers(0, 7))
    else:
        data = bytearray(draw(st.binary(min_size=0, max_size=8)))
        if draw(st.booleans()):
            data = bytearray(draw(st.binary(min_size=length, max_size=length)))
    dlc = len(data) if draw(st.integers(0, 7)) else draw(st.integers(0, 8))
    return can.Message(arbitration_id=FAST.frame_id(name), is_extended_id=False,
                       dlc=dlc, data=bytes(data), check=False)


@PROFILE
@given(frames())
def test_decode_equals_cantools(frame: can.Message) -> None:
    assert decoded_of(outcome(FAST.decode, frame)) == decoded_of(outcome(SLOW.decode, frame))


def test_decode_counts_the_same_failures() -> None:
    fast, slow = Codec(), Codec(fast=False)
    good = Codec().encode("ADC_AX1", {"POS_COUNTS": 4095, "PS_COUNTS": 0, "SAMPLE_CNT": 1,
                                      "TICK_LO": 2}, scaling=False)
    bad_crc = bytearray(good.data)
    bad_crc[0] ^= 0x10
    short = bytes(good.data[:5])
    for c in (fast, slow):
        c.decode(good)
        for data in (bytes(bad_crc), short):
            with pytest.raises(CodecError):
                c.decode(can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                                     data=data))
    assert fast.stats == slow.stats
    assert fast.stats.bad_checksum == 1 and fast.stats.wrong_dlc == 1 and fast.stats.decoded == 1


@st.composite
def scalings(draw: st.DrawFn) -> SignalScaling:
    length = draw(st.integers(1, 32))
    signed = draw(st.booleans())
    raw_min, raw_max = ((-(1 << (length - 1)), (1 << (length - 1)) - 1) if signed
                        else (0, (1 << length) - 1))
    factor = draw(st.sampled_from([1.0, 2.0, 0.5, -1.0, -0.25, 2 ** -15, 4.8828125e-05,
                                   2441.40625, 0.1, 1e-3]))
    offset = draw(st.sampled_from([0.0, -10.0, 3.0, 0.1]))
    a = draw(st.floats(-1e6, 1e6))
    b = draw(st.floats(-1e6, 1e6))
    if draw(st.booleans()):  # the range the raw bounds give
        a, b = raw_min * factor + offset, raw_max * factor + offset
    if draw(st.integers(0, 9)) == 0:  # an empty range (minimum above maximum)
        return SignalScaling(factor, offset, max(a, b) + 1.0, min(a, b), "", raw_min, raw_max)
    return SignalScaling(factor, offset, min(a, b), max(a, b), "", raw_min, raw_max)


@PROFILE
@given(scalings(), st.data())
def test_raw_window_is_exactly_the_valid_raw_values(sc: SignalScaling, data: st.DataObject) -> None:
    lo, hi = _raw_window(sc)

    def valid(r: int) -> bool:
        return sc.raw_min <= r <= sc.raw_max and _within(sc.to_physical(r), sc)

    probes = [lo - 1, lo, lo + 1, hi - 1, hi, hi + 1, sc.raw_min, sc.raw_max]
    probes += data.draw(st.lists(st.integers(sc.raw_min - 2, sc.raw_max + 2), max_size=20))
    for r in probes:
        assert (lo <= r <= hi) == valid(r), (r, lo, hi)


BIG_ENDIAN_DBC = """VERSION ""
NS_ :
BS_:
BU_: A
BO_ 256 MIXED: 4 A
 SG_ BE16 : 7|16@0+ (0.5,1) [1|32768.5] "" A
 SG_ LE8 : 16|8@1- (1,0) [-100|100] "" A
"""


def test_a_big_endian_message_goes_through_cantools_and_matches(tmp_path: Path) -> None:
    path = tmp_path / "mixed.dbc"
    path.write_text(BIG_ENDIAN_DBC)
    fast, slow = Codec(path), Codec(path, fast=False)
    assert not fast._by_name["MIXED"].fast
    for values in ({"BE16": 1.0, "LE8": -100}, {"BE16": 32768.5, "LE8": 100},
                   {"BE16": 1234.5, "LE8": 7}):
        a, b = fast.encode("MIXED", values), slow.encode("MIXED", values)
        assert bytes(a.data) == bytes(b.data)
        assert dict(fast.decode(a).values) == values



ODD_DBC = """VERSION ""
NS_ :
BS_:
BU_: A
BO_ 256 NEG: 1 A
 SG_ S : 0|8@1+ (-1,0) [0|0] "" A
BO_ 257 WIDE: 8 A
 SG_ W : 0|64@1+ (1,0) [0|18446744073709551615] "" A
"""


def test_odd_signals_decode_as_cantools_does(tmp_path: Path) -> None:
    """A negative factor with a [0|0] range (cantools: no range, the codec: an
    empty one) and a 64-bit identity signal (wider than a float's 53 bits)."""
    path = tmp_path / "odd.dbc"
    path.write_text(ODD_DBC)
    fast, slow = Codec(path), Codec(path, fast=False)
    frames = [can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes([5])),
              can.Message(arbitration_id=0x101, is_extended_id=False,
                          data=((1 << 53) + 1).to_bytes(8, "little"))]
    for frame in frames:
        assert decoded_of(outcome(fast.decode, frame)) == decoded_of(outcome(slow.decode, frame))


def test_a_huge_number_and_a_wrong_key_give_the_checked_error() -> None:
    values = {"DAC_CODE": 10 ** 400, "SEQ": 0, "NOPE": 0}
    fast = frame_of(outcome(FAST.encode, "DAC_CMD_AX1", values, timestamp=0.0))
    assert fast == frame_of(outcome(SLOW.encode, "DAC_CMD_AX1", values, timestamp=0.0))
    assert fast[0] == "error" and "NOPE" in fast[2]
