"""Rig.advance_commanded (the fit's plant runs) is the tick-by-tick rig, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from emulator.openloop import run_commands
from emulator.params import RigParams
from emulator.rig import Rig


def test_commanded_ticks_equal_the_tick_by_tick_rig() -> None:
    rng = np.random.default_rng(2)
    volts = np.repeat(rng.uniform(-10.0, 10.0, 120), 5)  # a new level every 5 ms
    a, b = Rig(start_pos_m=(0.1, 0.1)), Rig(start_pos_m=(0.1, 0.1))
    out = a.advance_commanded(2, volts, 1e-3)
    for i, v in enumerate(volts):
        b.set_valve_input(2, float(v))
        b.advance(1e-3)
        y, p1, p2, _ = b.sensed(2)
        assert (out[i] == (y, p1, p2)).all(), i
    np.testing.assert_array_equal(a.x, b.x)
    assert a.valve_input_v(2) == b.valve_input_v(2)
    assert a.t_s == pytest.approx(b.t_s, abs=1e-12)


def test_run_commands_settles_then_starts_where_asked() -> None:
    """At 0 V the chambers' leakage lets the rod creep until friction holds it: a
    rig that stood for a second creeps less afterwards, from where it was asked."""
    params = RigParams()
    pos, _, _ = run_commands(params, 1, np.zeros(1000), 1e-3, 0.05, settle_s=1.0)
    fresh, _, _ = run_commands(params, 1, np.zeros(1000), 1e-3, 0.05)
    assert pos[0] == 0.05 and fresh[0] == 0.05
    assert 0.0 < pos[-1] - pos[0] < 0.5 * (fresh[-1] - fresh[0])
    longer, _, _ = run_commands(params, 1, np.zeros(1000), 1e-3, 0.05, settle_s=4.0)
    assert longer[-1] - longer[0] < 0.1 * (pos[-1] - pos[0])
    _, p1, p2 = run_commands(params, 1, np.zeros(3), 1e-3, 0.05,
                             start_pressures_pa=(1.5e6, 2.0e6))
    assert (p1[0], p2[0]) == (1.5e6, 2.0e6)
