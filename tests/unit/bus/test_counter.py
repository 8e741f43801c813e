"""bus.counter: a frame is taken when its counter moves on (1..max_step), a stray
frame costs nothing, a restarted sender is followed after one frame."""

from __future__ import annotations

import pytest

from bus.counter import RollingCounter

CASES = [
    # counters in, what is taken
    ("in order", [0, 1, 2, 3], [True, True, True, True]),
    ("lost frames within the step", [10, 12, 20, 28], [True, True, True, True]),
    ("one step too far", [10, 19], [True, False]),
    ("wraps at 256", [254, 255, 0, 3], [True, True, True, True]),
    ("stuck: refused while stuck", [5, 6, 6, 6, 6, 7], [True, True, False, False, False, True]),
    ("a stray frame between two good ones", [40, 41, 200, 42, 43], [True, True, False, True, True]),
    ("an old frame replayed", [40, 41, 42, 39, 43], [True, True, True, False, True]),
    ("the sender restarted at 0", [180, 181, 0, 1, 2], [True, True, False, True, True]),
    ("a stray frame stuck, then good again", [9, 100, 100, 10], [True, False, False, True]),
]


@pytest.mark.parametrize(("what", "counts", "taken"), CASES, ids=[c[0] for c in CASES])
def test_counter(what: str, counts: list[int], taken: list[bool]) -> None:
    c = RollingCounter("PLC_DO SCAN_CNT")
    assert [c.check(n)[0] for n in counts] == taken
    assert c.refused == taken.count(False)


def test_each_run_of_refusals_is_said_once_at_its_start_and_its_end() -> None:
    c = RollingCounter("PLC_DI SCAN_CNT")
    lines = [c.check(n)[1] for n in (1, 2, 2, 2, 2, 3, 4, 9 + 200)]
    assert lines == [None, None, "frame refused: PLC_DI SCAN_CNT stuck at 2", None, None,
                     "PLC_DI SCAN_CNT moves on again (3 frames refused: PLC_DI SCAN_CNT "
                     "stuck at 2)", None, "frame refused: PLC_DI SCAN_CNT jumped 4 -> 209"]
    assert c.refusing == "PLC_DI SCAN_CNT jumped 4 -> 209" and c.run == 1


def test_a_counter_with_another_range() -> None:
    c = RollingCounter("CTRL_STATUS TICK_LO", max_step=64, modulo=1 << 16)
    assert [c.check(n)[0] for n in (65534, 0, 2, 2, 66, 200)] == [True, True, True, False,
                                                                   True, False]
    with pytest.raises(ValueError, match="max_step"):
        RollingCounter("x", max_step=128)
