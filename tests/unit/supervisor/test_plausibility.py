"""supervisor.plausibility: jumps and frozen readings, and what a healthy axis does not trip."""

from __future__ import annotations

import math

import pytest

from supervisor.plausibility import COUNT_M, PlausibilityParams, SensorWatch

DT = 0.005


def _run(watch: SensorWatch, ys: list[float], volts: float, t0: float = 0.0) -> float:
    t = t0
    for y in ys:
        watch.command(t, volts)
        watch.reading(t, y)
        t += DT
    return t - DT


def test_a_rod_at_full_speed_is_no_jump_and_a_broken_wire_is() -> None:
    w = SensorWatch()
    # 0.15 m/s, the fastest rod, plus 3 counts of noise each way
    ys = [0.1 + 0.15 * DT * k + (3 if k % 2 else -3) * COUNT_M / 2 for k in range(200)]
    t = _run(w, ys, 10.0)
    assert w.finding(t) is None and w.jumps == 0
    w.reading(t + DT, 0.0)  # the signal wire breaks: 0 V
    assert w.finding(t + DT) == "jump" and w.jumps == 1
    assert w.finding(t + DT + 0.49) == "jump"  # held for the supervisor's scans
    assert w.finding(t + DT + 0.51) is None


def test_the_jump_bound_uses_the_time_between_samples() -> None:
    w = SensorWatch()
    w.reading(0.0, 0.10)
    w.reading(0.010, 0.1025, dt_s=0.010)  # 2.5 mm in two samples: 0.25 m/s, allowed
    assert w.finding(0.010) is None
    w.reading(0.011, 0.1050, dt_s=0.005)  # 2.5 mm in one sample: 0.5 m/s
    assert w.finding(0.011) == "jump"
    v = SensorWatch()
    v.reading(0.0, 0.1)
    v.reading(0.005, math.nan)
    assert v.finding(0.005) == "jump"


def test_a_reading_that_does_not_move_under_a_large_command_is_frozen() -> None:
    w = SensorWatch()
    noisy_still = [0.1 + (k % 3 - 1) * COUNT_M for k in range(40)]  # 3 counts of spread
    t = _run(w, noisy_still[:19], 6.0)  # 90 ms: not yet
    assert w.finding(t) is None
    t = _run(w, noisy_still[19:22], 6.0, t + DT)
    assert w.finding(t) == "frozen" and w.freezes == 1


@pytest.mark.parametrize("volts", [4.9, -4.9, 0.0])
def test_a_still_reading_under_a_small_command_is_not_frozen(volts: float) -> None:
    w = SensorWatch()
    t = _run(w, [0.1] * 200, volts)  # at rest, or inside a valve's dead-zone
    assert w.finding(t) is None


def test_frozen_looks_at_the_last_window_only() -> None:
    """The rod moved, then the reading stuck: found 0.1 s after it stuck."""
    w = SensorWatch()
    moving = [0.1 + 0.04 * DT * k for k in range(40)]
    t = _run(w, moving, -7.0)
    stuck = [moving[-1]] * 20  # the last moving reading is the stuck value too
    t = _run(w, stuck[:17], -7.0, t + DT)  # 85 ms: the window still holds the motion
    assert w.finding(t) is None
    t = _run(w, stuck[17:], -7.0, t + DT)  # 100 ms
    assert w.finding(t) == "frozen"


def test_a_command_dropping_below_the_threshold_restarts_the_window() -> None:
    w = SensorWatch()
    t = _run(w, [0.1] * 15, 6.0)
    t = _run(w, [0.1], 1.0, t + DT)
    t = _run(w, [0.1] * 15, 6.0, t + DT)
    assert w.finding(t) is None


def test_params_are_checked() -> None:
    with pytest.raises(ValueError, match="frozen_s must be a finite number > 0"):
        PlausibilityParams(frozen_s=0.0)


def test_a_command_that_stopped_coming_is_no_command() -> None:
    """The controller died after a large command: the valves are centred, the rod
    stops, and its still reading is no fault (the heartbeat interlock handles it)."""
    w = SensorWatch()
    t = _run(w, [0.1] * 5, 8.0)
    for k in range(1, 60):  # readings go on, commands do not
        w.reading(t + k * DT, 0.1)
    assert w.finding(t + 59 * DT) is None


def test_a_stalled_daq_is_not_a_frozen_sensor() -> None:
    """Commands keep coming, the samples repeat their counter (no new sample): the
    frozen window counts the sensor's own time, which stands still."""
    w = SensorWatch()
    t = _run(w, [0.1 + 0.01 * DT * k for k in range(5)], 7.0)
    y = 0.1 + 0.01 * DT * 4
    for k in range(1, 60):
        w.command(t + k * DT, 7.0)
        w.reading(t + k * DT, y, dt_s=0.0)
    assert w.finding(t + 59 * DT) is None
    for k in range(60, 85):  # samples again, but the reading stays: a stuck sensor
        w.command(t + k * DT, 7.0)
        w.reading(t + k * DT, y, dt_s=DT)
    assert w.finding(t + 84 * DT) == "frozen"


def test_a_frozen_window_needs_readings_across_it() -> None:
    """One reading after a long gap of the sensor's clock is no frozen window."""
    w = SensorWatch()
    w.command(0.0, 7.0)
    w.reading(0.0, 0.1)
    w.command(0.01, 7.0)
    w.reading(0.01, 0.1, dt_s=0.2)  # 200 ms of samples in one step: the window has 2
    assert w.finding(0.01) is None
