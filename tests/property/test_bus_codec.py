"""Hypothesis: codec round-trip within DBC resolution, and decode never crashes."""

from __future__ import annotations

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bus.codec import Codec
from bus.decoded import DecodeError, EncodeError, UnknownFrame

pytestmark = pytest.mark.timeout(60)

CODEC = Codec()
NAMES = CODEC.message_names
SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _raw_in_range(name: str, signal: str) -> st.SearchStrategy[int]:
    sc = CODEC.scaling(name, signal)
    lo = max(sc.raw_min, int(-(-(sc.minimum - sc.offset) // sc.factor)))
    hi = min(sc.raw_max, int((sc.maximum - sc.offset) // sc.factor))
    return st.integers(lo, hi)


@st.composite
def raw_message(draw: st.DrawFn) -> tuple[str, dict[str, int]]:
    name = draw(st.sampled_from(NAMES))
    return name, {s: draw(_raw_in_range(name, s)) for s in CODEC.signal_names(name)}


@st.composite
def physical_message(draw: st.DrawFn) -> tuple[str, dict[str, float]]:
    name = draw(st.sampled_from(NAMES))
    values = {}
    for s in CODEC.signal_names(name):
        sc = CODEC.scaling(name, s)
        values[s] = draw(st.floats(sc.minimum, sc.maximum, allow_nan=False))
    return name, values


@SETTINGS
@given(raw_message())
def test_raw_round_trip_is_exact(case: tuple[str, dict[str, int]]) -> None:
    name, raw = case
    msg = CODEC.encode(name, raw, scaling=False)
    d = CODEC.decode(msg)
    assert d.name == name and dict(d.raw) == raw


@SETTINGS
@given(physical_message())
def test_physical_round_trip_within_resolution(case: tuple[str, dict[str, float]]) -> None:
    name, values = case
    d = CODEC.decode(CODEC.encode(name, values))
    for s, v in values.items():
        step = abs(CODEC.scaling(name, s).factor)
        assert abs(d.values[s] - v) <= step / 2 + 1e-9 * max(1.0, abs(v)), s


@SETTINGS
@given(
    st.sampled_from(NAMES),
    st.dictionaries(
        st.sampled_from(["DAC_CODE", "SEQ", "STATE", "SYNC_ERR", "M_R", "NOPE", "CRC8"]),
        st.one_of(st.integers(-(2**40), 2**40), st.floats(), st.text(max_size=3), st.none()),
        max_size=5,
    ),
)
def test_encode_either_succeeds_or_raises_encode_error(
    name: str, values: dict[str, object]
) -> None:
    try:
        CODEC.encode(name, values)  # type: ignore[arg-type]
    except EncodeError as e:
        assert e.message_name == name
    # any other exception type fails the test


frames = st.builds(
    can.Message,
    arbitration_id=st.one_of(
        st.sampled_from([CODEC.frame_id(n) for n in NAMES]), st.integers(0, 0x1FFFFFFF)
    ),
    is_extended_id=st.booleans(),
    is_remote_frame=st.booleans(),
    is_error_frame=st.booleans(),
    is_fd=st.booleans(),
    data=st.binary(max_size=8),
    check=st.just(False),
)


@settings(max_examples=1000, deadline=None)
@given(frames, st.one_of(st.none(), st.integers(0, 15)))
def test_decode_fuzz_only_typed_errors(msg: can.Message, dlc: int | None) -> None:
    if dlc is not None:
        msg.dlc = dlc
    before = CODEC.stats
    try:
        d = CODEC.decode(msg)
    except UnknownFrame:
        after = CODEC.stats
        assert (after.unknown - before.unknown, after.malformed - before.malformed) == (1, 0)
    except DecodeError as e:
        after = CODEC.stats
        assert (after.unknown - before.unknown, after.malformed - before.malformed) == (0, 1)
        assert e.arbitration_id == msg.arbitration_id
    else:
        assert d.name in NAMES and CODEC.stats.decoded == before.decoded + 1
    # the receive-loop form never raises
    CODEC.try_decode(msg)
