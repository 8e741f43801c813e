"""Section 5 reference trajectories, and profiles of samples (a profile file's)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.td import TDParams
from controller.trajectories import (
    SLOPE_SEGMENTS,
    STROKE_M,
    by_name,
    feasibility,
    from_samples,
    sine,
    slope,
    step,
)


@pytest.mark.parametrize(
    ("traj", "t", "r"),
    [
        (sine(), 0.0, 0.1),
        (sine(), 2.0, 0.15),  # sin(pi/2)
        (sine(), 6.0, 0.05),  # sin(3 pi/2)
        (sine(), 1.0, 0.1 + 0.05 * math.sin(0.25 * math.pi)),
        (sine(offset_m=0.06), 6.0, 0.01),
        (step(), 0.999, 0.0),
        (step(), 1.0, 0.1),
        (step(), 5.999, 0.1),
        (step(), 6.0, 0.12),
        (step(), 100.0, 0.12),
        (slope(), 0.5, 0.02),
        (slope(), 3.0, 0.03),  # 2 s into +0.005 m/s
        (slope(), 5.5, 0.04),
        (slope(), 8.0, 0.06),  # 2 s into +0.010 m/s
        (slope(), 13.0, 0.11),  # 2 s into +0.015 m/s
        (slope(), 16.0, 0.14),
        (slope(), 18.0, 0.115),  # 1 s into -0.025 m/s
        (slope(), 21.0, 0.075),  # 1 s into -0.015 m/s
        (slope(), 26.0, 0.035),  # 2 s into -0.005 m/s
        (slope(), 30.0, 0.02),
        (slope(), -1.0, 0.02),
    ],
)
def test_values_at_chosen_times(traj: object, t: float, r: float) -> None:
    assert traj(t) == pytest.approx(r, abs=1e-12)  # type: ignore[operator]


@pytest.mark.parametrize(("name", "duration"), [("sine", 20.0), ("step", 12.0), ("slope", 30.0)])
def test_durations_names_and_stroke(name: str, duration: float) -> None:
    traj = by_name(name)
    assert traj.name == name
    assert traj.duration_s == duration
    values = [traj(t) for t in np.arange(-1.0, duration + 1.0, 0.005)]
    assert min(values) >= 0.0
    assert max(values) <= STROKE_M


def test_slope_has_the_paper_velocities() -> None:
    traj = slope()
    vels = []
    t = 0.0
    for dur, _ in SLOPE_SEGMENTS:
        mid = t + dur / 2
        vels.append((traj(mid + 0.01) - traj(mid - 0.01)) / 0.02)
        t += dur
    ramps = [round(v, 6) for v in vels if abs(v) > 1e-9]
    assert ramps == [0.005, 0.01, 0.015, -0.025, -0.015, -0.005]


@pytest.mark.parametrize(
    "make",
    [lambda: sine(offset_m=0.02), lambda: step(levels_m=(0.0, 0.1, 0.3)), lambda: slope(0.1)],
)
def test_out_of_stroke_rejected(make: object) -> None:
    with pytest.raises(ValueError, match="stroke"):
        make()  # type: ignore[operator]


def test_unknown_name_rejected() -> None:
    with pytest.raises(ValueError, match="ramp"):
        by_name("ramp")


# --------------------------------------------------------------------------- profiles of samples


@st.composite
def samples(draw: st.DrawFn) -> tuple[list[float], list[float], list[float]]:
    """Strictly increasing times from >= 0 (gaps down to 1 us) and values in the stroke."""
    n = draw(st.integers(2, 30))
    t0 = draw(st.floats(0.0, 5.0))
    gaps = draw(st.lists(st.floats(1e-6, 3.0), min_size=n - 1, max_size=n - 1))
    t = [t0]
    for g in gaps:
        t.append(t[-1] + g)
    r = draw(st.lists(st.floats(0.0, STROKE_M), min_size=n, max_size=n))
    query = draw(st.lists(st.floats(-1.0, t[-1] + 2.0), min_size=1, max_size=40))
    return t, r, query + t  # at the samples themselves too


@settings(max_examples=300, deadline=None)
@given(samples())
def test_a_profile_interpolates_as_numpy_interp(case: tuple[list[float], list[float],
                                                            list[float]]) -> None:
    t, r, query = case
    traj = from_samples("file", t, r)
    want = np.interp(query, t, r)  # linear, the first value before, the last after
    got = np.array([traj(q) for q in query])
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12)
    assert traj.duration_s == t[-1]


@settings(max_examples=100, deadline=None)
@given(samples(), st.floats(-0.05, 0.05))
def test_a_per_axis_profile_interpolates_each_axis(
        case: tuple[list[float], list[float], list[float]], shift: float) -> None:
    t, r, query = case
    r2 = [v + shift for v in r]
    traj = from_samples("file", t, r, r2)
    assert traj.per_axis
    for q in query:
        r1q, r2q = traj.pair(q)
        assert r1q == traj(q)
        assert r2q == pytest.approx(float(np.interp(q, t, r2)), abs=1e-12)


def test_a_common_profile_gives_both_axes_the_same() -> None:
    traj = from_samples("file", [0.0, 1.0], [0.02, 0.04])
    assert not traj.per_axis and traj.pair(0.5) == (traj(0.5), traj(0.5))
    assert not by_name("step").per_axis and by_name("step").pair(2.0) == (0.1, 0.1)


@pytest.mark.parametrize(("t", "r", "word"), [
    ([0.0], [0.1], "at least two"),
    ([0.0, 1.0], [0.1], "at least two"),
    ([0.0, math.nan], [0.1, 0.1], "finite"),
    ([0.0, 1.0], [0.1, math.inf], "finite"),
    ([-0.5, 1.0], [0.1, 0.1], "start at 0"),
    ([0.0, 1.0, 1.0], [0.1, 0.1, 0.1], "increase"),
])
def test_from_samples_refuses_what_is_not_a_profile(t: list[float], r: list[float],
                                                    word: str) -> None:
    with pytest.raises(ValueError, match=word):
        from_samples("file", t, r)


TOP_M_S = 0.146  # Table 1's velocity gains at 10 V


def test_a_ramp_faster_than_the_axes_without_td_falls_behind_by_the_excess() -> None:
    # 0.3 m/s for 0.5 s: an axis at 0.146 m/s falls (0.3 - 0.146) * 0.5 = 77 mm behind
    traj = from_samples("file", [0.0, 0.5, 1.0], [0.02, 0.17, 0.17])
    why = feasibility(traj, 0.005, traj.duration_s, None, TOP_M_S, 0.02)
    assert why is not None
    assert "by t = 0.50 s" in why and "axis 1" in why and "300 mm/s" in why
    assert "146 mm/s" in why and "77.0 mm behind" in why and "limit of 20 mm" in why
    assert feasibility(traj, 0.005, traj.duration_s, None, TOP_M_S, 0.08) is None


def test_the_tracking_differentiator_makes_a_staircase_feasible() -> None:
    # steps of up to 100 mm: the TD's peak speed sqrt(r0 D) = 71 mm/s is within the top speed;
    # without it each step is a jump no axis follows
    traj = from_samples("file", [0.0, 1.0, 1.001, 5.0, 5.001, 9.0],
                        [0.02, 0.02, 0.12, 0.12, 0.05, 0.05])
    assert feasibility(traj, 0.005, traj.duration_s, TDParams(), TOP_M_S, 0.02) is None
    assert feasibility(traj, 0.005, traj.duration_s, None, TOP_M_S, 0.02) is not None
    fast_td = TDParams(r0_m_s2=5.0)  # a TD that hardly smooths: the steps are too fast again
    why = feasibility(traj, 0.005, traj.duration_s, fast_td, TOP_M_S, 0.02)
    assert why is not None and why.startswith("by t = 1.") and "axis 1" in why


def test_feasibility_sees_axis_2_of_a_per_axis_profile() -> None:
    traj = from_samples("file", [0.0, 0.5, 1.0], [0.05, 0.05, 0.05], [0.02, 0.17, 0.17])
    why = feasibility(traj, 0.005, 1.0, None, TOP_M_S, 0.02)
    assert why is not None and "axis 2" in why


def test_within_the_top_speed_nothing_falls_behind() -> None:
    traj = by_name("slope")  # at most 25 mm/s
    assert feasibility(traj, 0.005, traj.duration_s, None, TOP_M_S, 1e-6) is None


def test_a_full_stroke_step_is_too_fast_only_for_slow_axes() -> None:
    # the TD crosses 200 mm at up to sqrt(0.05 * 0.2) = 100 mm/s: fine at 146 mm/s,
    # 50 mm behind an axis that tops out at 50 mm/s
    traj = from_samples("file", [0.0, 1.0, 1.001, 20.0], [0.0, 0.0, 0.2, 0.2])
    assert feasibility(traj, 0.005, 20.0, TDParams(), TOP_M_S, 0.02) is None
    why = feasibility(traj, 0.005, 20.0, TDParams(), 0.05, 0.02)
    assert why is not None and "up to 99 mm/s" in why and "(50 mm/s at full valve" in why
