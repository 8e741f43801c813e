"""The motion limits (controller.limits): defaults from the stroke, checks."""

from __future__ import annotations

import math

import pytest

from controller.limits import Limits


def test_defaults_follow_the_stroke() -> None:
    lim = Limits.from_stroke(0.2)
    assert (lim.position_min_m, lim.position_max_m) == pytest.approx((-0.002, 0.202))
    assert lim.following_max_m == pytest.approx(0.02) and lim.sync_max_m == pytest.approx(0.01)
    big = Limits.from_stroke(0.5)
    assert big.following_max_m == pytest.approx(0.05) and big.position_max_m == pytest.approx(0.505)


def test_given_values_override_the_defaults() -> None:
    lim = Limits.from_stroke(0.2, (0.0, 0.15), following_max_m=0.005, sync_max_m=0.002)
    assert (lim.position_min_m, lim.position_max_m) == (0.0, 0.15)
    assert (lim.following_max_m, lim.sync_max_m) == (0.005, 0.002)


@pytest.mark.parametrize(("pos", "inside"), [(-0.0021, False), (-0.002, True), (0.1, True),
                                             (0.202, True), (0.2021, False),
                                             (math.nan, False)])
def test_the_position_window(pos: float, inside: bool) -> None:
    assert Limits.from_stroke(0.2).in_window(pos) is inside


@pytest.mark.parametrize(("e1", "e2", "es", "over"), [
    (0.0, 0.0, 0.0, (False, False, False)),
    (0.02, -0.02, 0.01, (False, False, False)),      # at the limits: not over
    (0.0201, 0.0, 0.0, (True, False, False)),
    (0.0, -0.0201, 0.0, (False, True, False)),
    (0.0, 0.0, -0.0101, (False, False, True)),
    (math.nan, math.nan, math.nan, (False, False, False)),  # no reference yet
])
def test_what_exceeds(e1: float, e2: float, es: float, over: tuple[bool, bool, bool]) -> None:
    assert Limits.from_stroke(0.2).exceeded(e1, e2, es) == over


@pytest.mark.parametrize("args", [(0.1, 0.1, 0.01, 0.01), (0.0, 0.2, 0.0, 0.01),
                                  (0.0, 0.2, 0.01, -1.0)])
def test_bad_limits_are_refused(args: tuple[float, float, float, float]) -> None:
    with pytest.raises(ValueError):
        Limits(*args)
