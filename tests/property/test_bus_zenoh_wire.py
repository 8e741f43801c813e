"""Hypothesis: the ZenohBus wire format round-trips and rejects garbage with ValueError."""

from __future__ import annotations

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.zenoh_wire import pack_frame, unpack_frame

pytestmark = pytest.mark.timeout(60)


@st.composite
def messages(draw: st.DrawFn) -> can.Message:
    extended = draw(st.booleans())
    fd = draw(st.booleans())
    remote = not fd and draw(st.booleans())
    arb_id = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    if remote:
        return can.Message(
            arbitration_id=arb_id,
            is_extended_id=extended,
            is_remote_frame=True,
            dlc=draw(st.integers(0, 8)),
        )
    data = draw(st.binary(max_size=64 if fd else 8))
    if fd:
        data = data.ljust(
            next(
                n for n in (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64) if n >= len(data)
            ),
            b"\x00",
        )
    return can.Message(
        arbitration_id=arb_id,
        is_extended_id=extended,
        is_fd=fd,
        data=data,
        bitrate_switch=fd and draw(st.booleans()),
        error_state_indicator=fd and draw(st.booleans()),
    )


@settings(max_examples=300, deadline=None)
@given(messages(), st.floats(0, 2e9, allow_nan=False))
def test_round_trip(msg: can.Message, ts: float) -> None:
    back = unpack_frame(pack_frame(msg, ts))
    assert back.timestamp == ts
    assert back.equals(msg, timestamp_delta=None, check_channel=False, check_direction=False)


@settings(max_examples=1000, deadline=None)
@given(st.binary(max_size=90))
def test_unpack_garbage_only_value_error(payload: bytes) -> None:
    try:
        msg = unpack_frame(payload)
    except ValueError:
        return
    assert len(msg.data) <= 64
