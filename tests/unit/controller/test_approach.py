"""The approach ramp (controller.approach): from the measured start to r(0)."""

from __future__ import annotations

import math

import pytest

from controller.approach import Approach

T = 0.005


@pytest.mark.parametrize(("y1", "y2", "target", "speed", "periods"), [
    (0.010, 0.010, 0.100, 0.02, 900),     # 90 mm at 20 mm/s: 4.5 s
    (0.100, 0.100, 0.020, 0.02, 800),     # downwards
    (0.009, 0.011, 0.100, 0.05, 360),     # from the mean, 10 mm
    (0.1000001, 0.1, 0.1, 0.02, 1),       # tolerance 0: any distance is a period at least
])
def test_the_ramp_takes_whole_periods_at_the_speed(y1: float, y2: float, target: float,
                                                    speed: float, periods: int) -> None:
    a = Approach.plan(y1, y2, target, speed, T)
    assert a.periods == periods
    assert a.duration_s == pytest.approx(periods * T)
    assert a(0) == pytest.approx(0.5 * (y1 + y2))
    assert a(a.periods) == target and a(a.periods + 7) == target
    steps = [abs(a(k + 1) - a(k)) for k in range(a.periods)]
    assert max(steps) <= speed * T + 1e-15  # never faster than the speed
    assert all(math.copysign(1.0, a(k + 1) - a(k)) == math.copysign(1.0, target - a(0))
               for k in range(a.periods - 1))  # monotone towards the target


def test_rods_at_the_start_need_no_approach() -> None:
    a = Approach.plan(0.1004, 0.0995, 0.1, 0.02, T, tolerance_m=0.001)
    assert a.periods == 0 and a.duration_s == 0.0 and a(0) == 0.1


def test_one_rod_outside_the_tolerance_is_an_approach() -> None:
    a = Approach.plan(0.1, 0.098, 0.1, 0.02, T, tolerance_m=0.001)
    assert a.periods > 0 and a(0) == pytest.approx(0.099)


@pytest.mark.parametrize("bad", [dict(speed_m_s=0.0), dict(speed_m_s=-1.0),
                                 dict(period_s=0.0)])
def test_bad_parameters_are_refused(bad: dict[str, float]) -> None:
    kw = dict(y1_m=0.0, y2_m=0.0, target_m=0.1, speed_m_s=0.02, period_s=T) | bad
    with pytest.raises(ValueError):
        Approach.plan(**kw)


def test_a_common_target_gives_both_axes_the_same_ramp() -> None:
    a = Approach.plan(0.01, 0.01, 0.1, 0.02, T)
    assert all(a.pair(k) == (a(k), a(k)) for k in range(0, a.periods + 3, 7))


def test_targets_per_axis_leave_together_and_arrive_together() -> None:
    # from 20 mm: axis 1 to 100 mm (the longer way, at the speed), axis 2 to 60 mm
    a = Approach.plan(0.02, 0.02, 0.100, 0.02, T, target2_m=0.060)
    assert a.periods == 800  # 80 mm at 20 mm/s
    assert a.pair(0) == pytest.approx((0.02, 0.02))
    assert a.pair(a.periods) == (0.100, 0.060) and a.pair(a.periods + 5) == (0.100, 0.060)
    assert a(a.periods) == 0.100  # axis 1's, as without a second target
    steps1 = [a.pair(k + 1)[0] - a.pair(k)[0] for k in range(a.periods)]
    steps2 = [a.pair(k + 1)[1] - a.pair(k)[1] for k in range(a.periods)]
    assert max(steps1) == pytest.approx(0.02 * T) and min(steps1) > 0.0
    assert max(steps2) == pytest.approx(0.01 * T) and min(steps2) > 0.0  # half the way
    # the commanded difference grows linearly from 0 to r1(0) - r2(0)
    diffs = [a.pair(k)[0] - a.pair(k)[1] for k in range(0, a.periods + 1, 100)]
    assert diffs == pytest.approx([0.04 * k / 8 for k in range(9)], abs=1e-12)


def test_rods_at_their_own_targets_need_no_approach() -> None:
    a = Approach.plan(0.1002, 0.0598, 0.1, 0.02, T, tolerance_m=0.001, target2_m=0.06)
    assert a.periods == 0 and a.pair(0) == (0.1, 0.06)
    # the same rods against a common target: axis 2 is 40 mm away
    assert Approach.plan(0.1002, 0.0598, 0.1, 0.02, T, tolerance_m=0.001).periods > 0
