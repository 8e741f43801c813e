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
