"""Worst-case bus load computed from the DBC."""

from __future__ import annotations

import pytest

from bus.load import compute_bus_load, frame_bits_worst_case

pytestmark = pytest.mark.timeout(30)


@pytest.mark.parametrize(
    ("n", "extended", "bits"),
    [(0, False, 55), (1, False, 65), (8, False, 135), (0, True, 80), (8, True, 160)],
)
def test_worst_case_frame_bits(n: int, extended: bool, bits: int) -> None:
    # Davis et al. 2007: 8-byte standard frame 135 bits, extended 160 bits.
    assert frame_bits_worst_case(n, extended) == bits


def test_rejects_fd_lengths() -> None:
    with pytest.raises(ValueError, match=r"0\.\.8"):
        frame_bits_worst_case(12)


def test_bus_load_below_half() -> None:
    load = compute_bus_load()
    assert load.bitrate == 1_000_000
    assert len(load.messages) == 15
    assert 0.0 < load.load < 0.5, load.table()


def test_load_is_sum_of_frames() -> None:
    load = compute_bus_load()
    tick = next(m for m in load.messages if m.name == "TICK")
    assert tick.frame_bits == 125 and tick.cycle_s == pytest.approx(0.005)
    assert load.bits_per_s == pytest.approx(sum(m.frame_bits / m.cycle_s for m in load.messages))
    assert "total" in load.table()


def test_measured_load_of_a_known_traffic() -> None:
    import can

    from bus.load import measured_load

    # 1000 frames/s of 8 bytes (135 bits each) and 1000 of 2 bytes (75 bits), for 1 s
    frames = []
    for i in range(1001):
        frames.append(can.Message(timestamp=i * 1e-3, arbitration_id=0x10, data=bytes(8),
                                  is_extended_id=False))
        if i < 1000:
            frames.append(can.Message(timestamp=i * 1e-3 + 5e-4, arbitration_id=0x11,
                                      data=bytes(2), is_extended_id=False))
    m = measured_load(frames, bitrate=1_000_000)
    assert m.frames == 2001 and m.span_s == 1.0
    assert m.bits == 1001 * frame_bits_worst_case(8) + 1000 * frame_bits_worst_case(2)
    assert abs(m.load - (1001 * 135 + 1000 * 75) / 1e6) < 1e-12
    assert measured_load([], 1_000_000).load == 0.0
