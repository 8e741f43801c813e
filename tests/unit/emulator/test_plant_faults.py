"""Plant faults on the Station: each kind's physical effect, timing, restoration, parsing."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hst

from bus.messages import SupervisorState
from emulator.daq import (
    ADC_MAX_COUNT,
    POS_LSB_M,
    ChannelParams,
    dac_code,
    position_from_counts,
    pressure_from_counts,
)
from emulator.fault_schedule import PlantFaultSchedule
from emulator.plant_faults import (
    KINDS,
    AmpFault,
    CouplingChange,
    DeadzoneDrift,
    EstopPressed,
    FrictionIncrease,
    LoadStep,
    PlantFault,
    PlantFaultError,
    PumpTrip,
    SensorBias,
    SensorDrift,
    SensorNoise,
    SensorSpike,
    SensorStuck,
    SupplyDrop,
    SupplyOverPressure,
    SupplySensorFail,
    ValveHardOver,
    ValveSlow,
    ValveStuck,
)
from emulator.plc import PlcOutputs, all_on
from emulator.process.core import plc_inputs
from emulator.rig import Rig
from emulator.station import Station, StationParams
from supervisor.inputs import SupervisorInputs
from supervisor.interlocks import InterlockParams, trips

PERIOD_S = 0.005
TICKS = 5
Volts = float | Callable[[float], float]


def _station(plant: str = "physics", noise: bool = True, **kw: Any) -> Station:
    params = StationParams(**kw)
    if not noise:
        params = replace(params, daq=replace(params.daq, position=ChannelParams()))
    return Station(params, plant=plant, seed=0, start_pos_m=(0.05, 0.05), pressurised=True)


def _rig(st: Station) -> Rig:
    assert isinstance(st.rig, Rig)
    return st.rig


def _drive(
    st: Station,
    sched: PlantFaultSchedule | None,
    t_from_s: float,
    t_to_s: float,
    v1: Volts = 0.0,
    v2: Volts = 0.0,
    log: list[tuple[float, int, int, float, float]] | None = None,
) -> None:
    """The closed-loop caller's order, per 5 ms period: apply(t), read the ADC, write, advance."""
    for k in range(round(t_from_s / PERIOD_S), round(t_to_s / PERIOD_S)):
        t = k * PERIOD_S
        if sched is not None:
            sched.apply(st, t)
        c1 = st.read_adc(1).pos_counts
        c2 = st.read_adc(2).pos_counts
        if log is not None:
            log.append((t, c1, c2, st.truth(1).pos_m, st.truth(2).pos_m))
        st.write_dac(1, dac_code(v1(t) if callable(v1) else v1))
        st.write_dac(2, dac_code(v2(t) if callable(v2) else v2))
        st.advance_ticks(TICKS)


def _logged(
    faults: Sequence[PlantFault] | None,
    t_to_s: float,
    v1: Volts = 0.0,
    v2: Volts = 0.0,
    **kw: Any,
) -> tuple[Station, np.ndarray]:
    st = _station(**kw)
    sched = None if faults is None else PlantFaultSchedule(faults, seed=3)
    log: list[tuple[float, int, int, float, float]] = []
    _drive(st, sched, 0.0, t_to_s, v1, v2, log)
    return st, np.asarray(log)


def _vel(
    st: Station, sched: PlantFaultSchedule | None, axis: int, t0: float, t1: float, v: float
) -> float:
    y0 = st.truth(axis).pos_m
    _drive(st, sched, t0, t1, v, v)
    return (st.truth(axis).pos_m - y0) / (t1 - t0)


# ---------------------------------------------------------------- no fault = no change


def test_empty_schedule_and_future_faults_are_bit_identical() -> None:
    def p_loop(st: Station, sched: PlantFaultSchedule | None) -> list[int]:
        counts: list[int] = []
        for k in range(240):  # 1.2 s of a P position loop: any perturbation would show
            if sched is not None:
                sched.apply(st, k * PERIOD_S)
            y = [position_from_counts(st.read_adc(a).pos_counts) for a in (1, 2)]
            counts += [st.read_adc(a).pos_counts for a in (1, 2)]
            counts += [st.read_adc(a).ps_counts for a in (1, 2)]
            r = 0.05 + 0.03 * math.sin(2 * math.pi * k * PERIOD_S)
            for a in (1, 2):
                st.write_dac(a, dac_code(max(-10.0, min(10.0, 900.0 * (r - y[a - 1])))))
            st.advance_ticks(TICKS)
        return counts

    future = [
        SensorBias(axis=1, start_s=50.0, bias_m=0.002),
        SensorNoise(axis="both", start_s=50.0, std_m=1e-3),
        ValveStuck(axis=2, start_s=50.0),
        DeadzoneDrift(axis=1, start_s=50.0, b_r_rate_v_s=0.1),
        PumpTrip(axis="both", start_s=50.0),
        LoadStep(axis=1, start_s=50.0, force_n=500.0),
        CouplingChange(start_s=50.0, stiffness_n_m=1e5),
        SupplyDrop(axis=1, start_s=50.0, fraction=0.7),
        ValveSlow(axis=1, start_s=50.0, factor=3.0),
        ValveHardOver(axis=1, start_s=50.0),
        AmpFault(axis=2, start_s=50.0),
        EstopPressed(start_s=50.0),
        SupplyOverPressure(axis=2, start_s=50.0, fraction=1.3),
        SupplySensorFail(axis=1, start_s=50.0),
    ]
    runs = []
    for sched in (None, PlantFaultSchedule([], seed=0), PlantFaultSchedule(future, seed=0)):
        st = _station()
        runs.append((p_loop(st, sched), _rig(st).x.copy(), st.read_inputs()))
    for counts, x, di in runs[1:]:
        assert counts == runs[0][0]
        assert np.array_equal(x, runs[0][1])
        assert di == runs[0][2]


# ---------------------------------------------------------------- sensor faults


def test_bias_shifts_the_count_within_one_lsb_and_leaves_the_truth() -> None:
    bias = 0.002
    _, ref = _logged(None, 1.0, 5.0, 5.0)
    _, got = _logged([SensorBias(axis=1, start_s=0.3, end_s=0.7, bias_m=bias)], 1.0, 5.0, 5.0)
    assert np.array_equal(got[:, 3:], ref[:, 3:])  # truth of both axes unchanged
    assert np.array_equal(got[:, 2], ref[:, 2])  # axis 2's reading unchanged
    t = got[:, 0]
    on = (t >= 0.3 - 1e-9) & (t < 0.7 - 1e-9)
    shift_m = (got[:, 1] - ref[:, 1]) * POS_LSB_M
    assert np.all(np.abs(shift_m[on] - bias) <= POS_LSB_M + 1e-12)
    assert np.all(shift_m[~on] == 0.0)  # exact on/off times, restored after end_s


def test_drift_grows_from_start() -> None:
    rate = 0.01  # 10 mm/s
    _, ref = _logged(None, 0.8, 3.0, 3.0)
    _, got = _logged([SensorDrift(axis=2, start_s=0.2, rate_m_s=rate)], 0.8, 3.0, 3.0)
    t = got[:, 0]
    shift_m = (got[:, 2] - ref[:, 2]) * POS_LSB_M
    expected = np.where(t >= 0.2 - 1e-9, rate * (t - 0.2), 0.0)
    assert np.all(np.abs(shift_m - expected) <= POS_LSB_M + 1e-12)
    assert np.array_equal(got[:, 3:], ref[:, 3:])


def test_noise_is_seeded_and_of_the_given_std() -> None:
    std = 0.5e-3  # ten counts
    faults = [SensorNoise(axis=1, start_s=0.1, end_s=1.1, std_m=std)]
    _, ref = _logged(None, 1.2)
    _, a = _logged(faults, 1.2)
    _, b = _logged(faults, 1.2)
    assert np.array_equal(a, b)  # same seed, same samples
    on = (a[:, 0] >= 0.1 - 1e-9) & (a[:, 0] < 1.1 - 1e-9)
    extra_m = (a[:, 1] - ref[:, 1]) * POS_LSB_M
    assert np.std(extra_m[on]) == pytest.approx(std, rel=0.15)
    assert np.all(extra_m[~on] == 0.0)
    assert np.array_equal(a[:, 2], ref[:, 2])  # the DAQ's own noise streams are untouched
    st = _station()
    other = PlantFaultSchedule(faults, seed=4)
    log: list[tuple[float, int, int, float, float]] = []
    _drive(st, other, 0.0, 1.2, log=log)
    assert not np.array_equal(np.asarray(log)[:, 1], a[:, 1])


def test_spike_hits_one_sample_or_a_window() -> None:
    _, ref = _logged(None, 0.5, 4.0, 4.0)
    _, one = _logged([SensorSpike(axis=1, start_s=0.2, spike_m=0.01)], 0.5, 4.0, 4.0)
    d = (one[:, 1] - ref[:, 1]) * POS_LSB_M
    (hit,) = np.nonzero(d)
    assert hit.tolist() == [round(0.2 / PERIOD_S)]  # the sample read at 0.2 s, only that one
    assert d[hit[0]] == pytest.approx(0.01, abs=POS_LSB_M)
    _, win = _logged([SensorSpike(axis=1, start_s=0.2, end_s=0.22, spike_m=0.01)], 0.5, 4.0, 4.0)
    d = (win[:, 1] - ref[:, 1]) * POS_LSB_M
    assert np.nonzero(d)[0].tolist() == [40, 41, 42, 43]  # 0.200, 0.205, 0.210, 0.215 s


@pytest.mark.parametrize("noise", [False, True])
def test_stuck_sensor_holds_its_count_while_the_rod_moves(noise: bool) -> None:
    faults = [SensorStuck(axis=1, start_s=0.1, end_s=0.6)]
    _, got = _logged(faults, 0.8, 6.0, 6.0, noise=noise)
    t, counts, truth = got[:, 0], got[:, 1], got[:, 3]
    on = (t >= 0.1 - 1e-9) & (t < 0.6 - 1e-9)
    held_m = position_from_counts(int(counts[on][0]))
    assert held_m == pytest.approx(truth[on][0], abs=0.2e-3)  # frozen at its value at start
    spread = 0 if not noise else 3  # ADC noise (1.5 mV, 0.6 LSB) still adds on the card
    assert np.ptp(counts[on]) <= spread
    assert truth[on][-1] - truth[on][0] > 0.02  # while the rod went on 20 mm and more
    after = t >= 0.6 - 1e-9
    pos_after = counts[after] * POS_LSB_M
    assert np.all(np.abs(pos_after - truth[after]) < 0.3e-3)  # following the rod again


def test_sensor_faults_work_on_the_arx_plant() -> None:
    _, ref = _logged(None, 0.4, 5.0, 5.0, plant="arx")
    _, got = _logged(
        [SensorBias(axis="both", start_s=0.1, bias_m=-0.001)], 0.4, 5.0, 5.0, plant="arx"
    )
    on = got[:, 0] >= 0.1 - 1e-9
    for col in (1, 2):
        shift = (got[on, col] - ref[on, col]) * POS_LSB_M
        assert np.all(np.abs(shift + 0.001) <= POS_LSB_M + 1e-12)


# ---------------------------------------------------------------- valve faults


def test_stuck_open_valve_keeps_the_rod_moving_whatever_the_command() -> None:
    st = _station()
    sched = PlantFaultSchedule([ValveStuck(axis=1, start_s=0.3, end_s=0.6)])
    v_before = _vel(st, sched, 1, 0.0, 0.3, 6.0)
    assert v_before > 0.05
    spool = st.truth(1).spool
    v_stuck = _vel(st, sched, 1, 0.3, 0.6, -6.0)  # the command reverses; the spool does not
    assert st.truth(1).spool == spool
    assert v_stuck == pytest.approx(v_before, rel=0.05)
    assert st.truth(2).vel_m_s < -0.05  # the healthy axis follows the command
    assert _vel(st, sched, 1, 0.6, 0.8, -6.0) < 0.0  # released at end_s


def test_stuck_centred_valve_keeps_the_rod_stopped() -> None:
    st = _station()
    sched = PlantFaultSchedule([ValveStuck(axis=2, start_s=0.1)])
    _drive(st, sched, 0.0, 0.1, 0.0, 0.0)
    assert st.truth(2).spool == 0.0
    _drive(st, sched, 0.1, 0.6, 8.0, 8.0)
    ref = _station()  # the same axis with a healthy valve commanded 0 V
    _drive(ref, None, 0.0, 0.6, 8.0, 0.0)
    assert st.truth(2) == ref.truth(2)  # only the rig's own creep (leakage), < 1 mm
    assert st.truth(1).pos_m > st.truth(2).pos_m + 0.03


def test_slow_valve_multiplies_the_spool_time_constant() -> None:
    factor = 4.0
    st = _station()
    sched = PlantFaultSchedule([ValveSlow(axis=1, start_s=0.05, end_s=0.2, factor=factor)])
    _drive(st, sched, 0.0, 0.1, 0.0, 0.0)
    _drive(st, sched, 0.1, 0.105, 6.0, 6.0)  # one period after a step to 6 V
    x_cmd1 = (6.0 - 2.80) * 1.00 / 10.0
    x_cmd2 = (6.0 - 3.90) * 1.15 / 10.0
    tau1 = st.params.rig.axis1.spool_tau_s * factor
    tau2 = st.params.rig.axis2.spool_tau_s
    assert st.truth(1).spool == pytest.approx(x_cmd1 * (1 - math.exp(-PERIOD_S / tau1)), rel=0.02)
    assert st.truth(2).spool == pytest.approx(x_cmd2 * (1 - math.exp(-PERIOD_S / tau2)), rel=0.02)
    _drive(st, sched, 0.105, 0.2, 6.0, 6.0)
    assert st.rig.params.axis1.spool_tau_s == tau1
    sched.apply(st, 0.2)
    assert st.rig.params == st.params.rig  # healthy again at end_s


def test_deadzone_drift_moves_the_command_at_which_motion_starts() -> None:
    st = _station()
    # axis 1's right break-point 2.8 V -> 3.6 V: 3.3 V no longer opens the valve
    wear = DeadzoneDrift(axis=1, start_s=0.4, end_s=1.2, b_r_target_v=3.6, ramp_s=0.2)
    sched = PlantFaultSchedule([wear])
    assert _vel(st, sched, 1, 0.0, 0.4, 3.3) > 5e-3
    _drive(st, sched, 0.4, 0.5, 3.3, 3.3)
    assert st.rig.params.axis1.deadzone.b_r_v == pytest.approx(2.8 + 0.8 * 0.095 / 0.2)
    _drive(st, sched, 0.5, 0.7, 3.3, 3.3)
    assert st.rig.params.axis1.deadzone.b_r_v == pytest.approx(3.6)  # and holds there
    assert _rig(st).u[0] == 0.0  # the spool command at 3.3 V: inside the band now
    assert abs(_vel(st, sched, 1, 0.7, 1.2, 3.3)) < 1e-3  # no more than the rig's leakage creep
    assert _vel(st, sched, 1, 1.2, 1.5, 3.3) > 5e-3  # healthy break-point after end_s


def test_deadzone_drift_rates_and_limits() -> None:
    f = DeadzoneDrift(axis="both", start_s=1.0, b_r_rate_v_s=0.5, b_l_rate_v_s=0.25)
    assert f.break_points(2.8, -3.0, 0.5) == (2.8, -3.0)
    assert f.break_points(2.8, -3.0, 3.0) == pytest.approx((3.8, -2.5))
    assert f.break_points(2.8, -3.0, 100.0) == (9.99, 0.0)  # clamped to valid dead-zones
    st = _station(plant="arx")  # wear works on the arx plant too
    sched = PlantFaultSchedule([f])
    _drive(st, sched, 0.0, 3.0)
    assert st.rig.params.axis2.deadzone.b_r_v == pytest.approx(3.9 + 0.5 * (3.0 - PERIOD_S - 1.0))


# ---------------------------------------------------------------- supply faults


def test_supply_drop_lowers_velocity_under_the_same_command() -> None:
    st = _station()
    sched = PlantFaultSchedule([SupplyDrop(axis=1, start_s=0.3, end_s=0.6, fraction=0.6)])
    v_healthy = _vel(st, sched, 1, 0.1, 0.3, 6.0)
    v_healthy2 = st.truth(2).vel_m_s
    _drive(st, sched, 0.3, 0.4, 6.0, 6.0)
    v_low = _vel(st, sched, 1, 0.4, 0.55, 6.0)
    p_max = 0.6 * st.params.rig.supply1.p_max_pa
    assert st.truth(1).ps_pa <= p_max + 1.0
    assert v_low < 0.85 * v_healthy
    assert st.truth(2).vel_m_s == pytest.approx(v_healthy2, rel=0.02)
    _drive(st, sched, 0.55, 0.61, 0.0, 0.0)
    assert st.rig.params == st.params.rig
    _drive(st, sched, 0.61, 1.4, 0.0, 0.0)
    assert st.truth(1).ps_pa > 0.95 * st.params.rig.supply1.p_max_pa  # the pump recharges


def test_supply_drop_by_value_and_its_floor() -> None:
    st = _station()
    sched = PlantFaultSchedule([SupplyDrop(axis="both", start_s=0.0, p_supply_pa=3.0e6)])
    _drive(st, sched, 0.0, 0.1)
    assert st.truth(1).ps_pa <= 3.0e6 + 1.0 and st.truth(2).ps_pa <= 3.0e6 + 1.0
    low = PlantFaultSchedule([SupplyDrop(axis=2, start_s=0.0, p_supply_pa=0.2e6)])
    with pytest.raises(PlantFaultError, match=r"faults\[0\] supply_drop: .*override"):
        low.apply(_station(), 0.0)


def test_pump_trip_drops_pump_running_and_the_pressure_decays() -> None:
    st = _station()
    sched = PlantFaultSchedule([PumpTrip(axis=1, start_s=0.05, end_s=1.3)])
    _drive(st, sched, 0.0, 0.05, 0.0, 0.0)
    assert st.read_inputs().pump_running_1 and st.read_inputs().pressure_ok_1
    _drive(st, sched, 0.05, 0.08, 0.0, 0.0)
    di = st.read_inputs()
    assert not di.pump_running_1 and di.pump_running_2  # within a few PLC scans
    _drive(st, sched, 0.08, 0.2, 0.0, 0.0)
    # at rest the check valve holds the line (the relief only takes it down to its crack)
    assert st.truth(1).ps_pa > st.params.rig.supply1.relief_crack_pa
    # moving the rod out and back empties the accumulator
    _drive(st, sched, 0.2, 1.3, lambda t: 10.0 if t < 0.8 else -10.0, 0.0)
    assert st.truth(1).ps_pa < st.params.plc.pressure_off_pa
    assert not st.read_inputs().pressure_ok_1 and st.read_inputs().pressure_ok_2
    _drive(st, sched, 1.3, 1.75, 0.0, 0.0)  # reset at end_s: the motor runs up again
    assert st.read_inputs().pump_running_1


def test_pump_trip_on_the_arx_plant() -> None:
    st = _station(plant="arx")
    sched = PlantFaultSchedule([PumpTrip(axis="both", start_s=0.05)])
    _drive(st, sched, 0.0, 1.0, 6.0, 6.0)
    di = st.read_inputs()
    assert not (di.pump_running_1 or di.pump_running_2 or di.pressure_ok_1 or di.pressure_ok_2)
    y = st.truth(1).pos_m
    _drive(st, sched, 1.0, 1.2, 6.0, 6.0)
    assert st.truth(1).pos_m == y  # without pressure nothing moves


# ---------------------------------------------------------------- mechanical faults


# ---------------------------------------------------------------- amplifier, e-stop, supply


def _amps_off() -> PlcOutputs:
    """Pumps on, supply held, both amplifiers disabled."""
    return replace(all_on(), amp_enable_1=False, amp_enable_2=False)


def test_hard_over_drives_the_rod_whatever_the_command_the_enable_and_the_watchdog() -> None:
    st = _station()
    sched = PlantFaultSchedule([ValveHardOver(axis=1, start_s=0.05, end_s=0.6),
                                ValveHardOver(axis=2, start_s=0.05, end_s=0.6, volts=-8.0)])
    _drive(st, sched, 0.0, 0.05)
    y1 = st.truth(1).pos_m
    assert st.valve_input_v(1) == 0.0 and abs(st.truth(1).vel_m_s) < 0.005
    _drive(st, sched, 0.05, 0.15, v1=-5.0, v2=5.0)  # commanded the other way
    assert st.valve_input_v(1) == 10.0 and st.valve_input_v(2) == -8.0
    assert st.truth(1).vel_m_s > 0.1 and st.truth(2).vel_m_s < -0.05
    st.write_outputs(_amps_off())  # disabled: the failed output stage is past the enable
    _drive(st, sched, 0.15, 0.2)
    assert st.valve_input_v(1) == 10.0 and not st.read_inputs().amp_enabled_1
    st.advance_ticks(50)  # no commands for 50 ms: past the watchdog too
    assert st.amps[0].timed_out and st.valve_input_v(1) == 10.0
    assert st.truth(1).pos_m > y1 + 0.02
    # the supervisor's FAULT dumps the supply: pumps off, unloading valves open; the rod stops
    st.write_outputs(PlcOutputs())
    st.advance_ticks(300)
    assert st.valve_input_v(1) == 10.0
    assert st.truth(1).ps_pa < 1.0e6 and abs(st.truth(1).vel_m_s) < 1e-3
    stopped = st.truth(1).pos_m
    st.write_outputs(all_on())
    _drive(st, sched, 0.6, 0.65)  # ended: the amplifier passes its command again
    assert st.valve_input_v(1) == 0.0 and st.valve_input_v(2) == 0.0
    assert st.truth(1).pos_m == pytest.approx(stopped, abs=1e-3)


def test_amp_fault_centres_the_spool_and_drops_the_enabled_input() -> None:
    st = _station()
    sched = PlantFaultSchedule([AmpFault(axis=1, start_s=0.05, end_s=0.3)])
    _drive(st, sched, 0.0, 0.05, 5.0, 5.0)
    assert st.read_inputs().amp_enabled_1 and st.valve_input_v(1) == pytest.approx(5.0, abs=1e-3)
    _drive(st, sched, 0.05, 0.1, 5.0, 5.0)
    di = st.read_inputs()
    assert not di.amp_enabled_1 and di.amp_enabled_2  # at the next PLC scan
    assert st.valve_input_v(1) == 0.0 and abs(st.truth(1).spool) < 0.01  # on its springs
    assert abs(st.truth(1).vel_m_s) < 0.005 < st.truth(2).vel_m_s  # axis 2 moves on
    _drive(st, sched, 0.3, 0.33, 5.0, 5.0)  # cleared: enabled again, its command through
    assert st.read_inputs().amp_enabled_1 and st.valve_input_v(1) == pytest.approx(5.0, abs=1e-3)


def test_estop_opens_the_relay_at_once_and_the_supply_vents() -> None:
    st = _station()
    sched = PlantFaultSchedule([EstopPressed(start_s=0.05, end_s=0.5)])
    _drive(st, sched, 0.0, 0.05, 5.0, -5.0)
    assert not st.read_inputs().estop
    _drive(st, sched, 0.05, 0.055, 5.0, -5.0)  # one period: the relay acted at its start
    assert st.valve_input_v(1) == 0.0 and st.valve_input_v(2) == 0.0
    _drive(st, sched, 0.055, 0.3, 5.0, -5.0)
    di = st.read_inputs()
    assert di.estop and not di.amp_enabled_1 and not di.amp_enabled_2
    assert not di.pump_running_1 and not di.pump_running_2
    # the unloading valves open: below 10 bar within the vent time of the supply (~0.18 s)
    assert max(st.truth(1).ps_pa, st.truth(2).ps_pa) < 1.0e6
    assert all(abs(st.truth(a).spool) < 0.01 for a in (1, 2))
    _drive(st, sched, 0.5, 0.52)  # released: the PLC reports it; the outputs are the program's
    assert not st.read_inputs().estop and not st.plc.estop_pressed


def test_supply_over_pressure_raises_the_supply_to_its_new_setting() -> None:
    st = _station()
    sched = PlantFaultSchedule([SupplyOverPressure(axis=1, start_s=0.0, end_s=1.5,
                                                   fraction=1.4)])
    healthy = st.params.rig.supply1.p_max_pa
    _drive(st, sched, 0.0, 1.5)
    assert st.truth(1).ps_pa == pytest.approx(1.4 * healthy, rel=0.02)
    assert st.truth(2).ps_pa == pytest.approx(healthy, rel=0.01)
    assert pressure_from_counts(st.read_adc(1).ps_counts) == pytest.approx(1.4 * healthy,
                                                                           rel=0.02)
    _drive(st, sched, 1.5, 1.7)  # the relief works again: back down at once
    assert st.truth(1).ps_pa == pytest.approx(healthy, rel=0.01)
    low = PlantFaultSchedule([SupplyOverPressure(axis=1, start_s=0.0, p_supply_pa=5.0e6)])
    with pytest.raises(PlantFaultError, match=r"faults\[0\] supply_over_pressure: .*above"):
        low.apply(_station(), 0.0)
    with pytest.raises(PlantFaultError, match=r"\(supply_drop, supply_over_pressure\) overlap"):
        PlantFaultSchedule([SupplyDrop(axis=1, start_s=0.0, fraction=0.5),
                            SupplyOverPressure(axis="both", start_s=1.0, fraction=1.2)])


def test_supply_sensor_fail_reads_its_value_while_the_supply_stays() -> None:
    st = _station()
    sched = PlantFaultSchedule([SupplySensorFail(axis=1, start_s=0.05, end_s=0.1),
                                SupplySensorFail(axis=2, start_s=0.05, end_s=0.1,
                                                 reads_pa=10.0e6)])
    healthy = st.params.rig.supply1.p_max_pa
    _drive(st, sched, 0.0, 0.045)  # the last scan at 0.045 s: before the fault
    assert pressure_from_counts(st.read_adc(1).ps_counts) == pytest.approx(healthy, rel=0.01)
    _drive(st, sched, 0.045, 0.06)
    s1, s2 = st.read_adc(1), st.read_adc(2)
    # broken wire: 0 V, shorted: full scale, with the ADC input's own noise (3 mV: ~1 count)
    assert s1.ps_counts <= 5 and s2.ps_counts >= ADC_MAX_COUNT - 5
    assert s1.pos_counts > 0  # the other channels are untouched
    assert st.truth(1).ps_pa == pytest.approx(healthy, rel=0.01)
    di = st.read_inputs()
    assert di.pressure_ok_1 and di.pressure_ok_2  # the pressure switches are their own devices
    # what the supervisor makes of those readings: 0 fails safe (low), full scale is high
    inputs = SupervisorInputs(di=plc_inputs(di, 0),
                              supply_pa=(pressure_from_counts(s1.ps_counts),
                                         pressure_from_counts(s2.ps_counts)))
    names = {il.name for il in trips(SupervisorState.RUNNING, inputs, None, InterlockParams())}
    assert {"SUPPLY_LOW_AX1", "SUPPLY_HIGH_AX2"} <= names
    assert not names & {"SUPPLY_LOW_AX2", "SUPPLY_HIGH_AX1"}
    _drive(st, sched, 0.1, 0.11)
    assert pressure_from_counts(st.read_adc(1).ps_counts) == pytest.approx(healthy, rel=0.01)
    assert pressure_from_counts(st.read_adc(2).ps_counts) == pytest.approx(healthy, rel=0.01)


def test_load_step_slows_extension() -> None:
    st = _station(load_force_n=(100.0, 0.0))
    sched = PlantFaultSchedule([LoadStep(axis=1, start_s=0.3, end_s=0.7, force_n=4000.0)])
    v_before = _vel(st, sched, 1, 0.1, 0.3, 6.0)
    _drive(st, sched, 0.3, 0.4, 6.0, 6.0)
    assert _rig(st).load_force_n(1) == 4100.0  # added to the station's own load
    v_loaded = _vel(st, sched, 1, 0.4, 0.7, 6.0)
    assert v_loaded < 0.8 * v_before
    sched.apply(st, 0.7)
    assert _rig(st).load_force_n(1) == 100.0 and _rig(st).load_force_n(2) == 0.0


def test_friction_increase_slows_the_rod_and_is_undone() -> None:
    st = _station()
    sched = PlantFaultSchedule([FrictionIncrease(axis=1, start_s=0.3, end_s=0.7, factor=10.0)])
    v_before = _vel(st, sched, 1, 0.1, 0.3, 6.0)
    v2_before = st.truth(2).vel_m_s
    _drive(st, sched, 0.3, 0.4, 6.0, 6.0)
    ax = st.rig.params.axis1
    healthy = st.params.rig.axis1
    assert (ax.viscous_n_s_m, ax.coulomb_n, ax.stribeck_n) == (
        10 * healthy.viscous_n_s_m, 10 * healthy.coulomb_n, 10 * healthy.stribeck_n)
    v_worn = _vel(st, sched, 1, 0.4, 0.7, 6.0)
    assert v_worn < 0.9 * v_before
    assert st.truth(2).vel_m_s == pytest.approx(v2_before, rel=0.02)  # axis 2 untouched
    sched.apply(st, 0.7)
    assert st.rig.params == st.params.rig


def test_coupling_change_makes_y1_minus_y2_respond() -> None:
    def sync_error(faults: list[PlantFault]) -> float:
        st = _station()
        sched = PlantFaultSchedule(faults)
        _drive(st, sched, 0.0, 0.6, 6.0, 6.0)
        return abs(st.truth(1).pos_m - st.truth(2).pos_m)

    free = sync_error([])
    coupled = sync_error([CouplingChange(start_s=0.0, stiffness_n_m=2e6, damping_n_s_m=2e4)])
    assert free > 0.004  # the axes differ on purpose
    assert coupled < 0.2 * free
    st = _station()
    sched = PlantFaultSchedule([CouplingChange(start_s=0.1, end_s=0.2, stiffness_n_m=2e6)])
    _drive(st, sched, 0.0, 0.15, 6.0, 6.0)
    assert st.rig.params.coupling.stiffness_n_m == 2e6
    _drive(st, sched, 0.15, 0.25, 6.0, 6.0)
    assert st.rig.params == st.params.rig


# ---------------------------------------------------------------- timing, restoration


def test_active_switches_at_exact_times() -> None:
    f = SensorBias(axis=1, start_s=3.0, end_s=5.0, bias_m=0.001)
    g = SensorSpike(axis=2, start_s=3.0, spike_m=0.001)
    sched = PlantFaultSchedule([f, g])
    assert sched.active(2.995) == ()
    assert sched.active(600 * PERIOD_S) == (f, g)
    assert sched.active(3.0) == (f, g)
    assert sched.active(3.005) == (f,)  # a one-sample spike is listed for one period
    assert sched.active(999 * PERIOD_S) == (f,)
    assert sched.active(1000 * PERIOD_S) == ()
    assert sched.active(5.0) == ()
    assert PlantFaultSchedule([PumpTrip(axis=1, start_s=1.0)]).active(1e9) != ()


def test_everything_is_restored_when_the_faults_end() -> None:
    faults: list[PlantFault] = [
        SensorStuck(axis=1, start_s=0.1, end_s=0.3),
        SensorBias(axis="both", start_s=0.1, end_s=0.3, bias_m=0.001),
        ValveStuck(axis="both", start_s=0.1, end_s=0.3),
        ValveSlow(axis=2, start_s=0.1, end_s=0.3, factor=2.0),
        DeadzoneDrift(axis="both", start_s=0.1, end_s=0.3, b_l_rate_v_s=1.0),
        SupplyDrop(axis=1, start_s=0.1, end_s=0.3, fraction=0.8),
        PumpTrip(axis=2, start_s=0.1, end_s=0.3),
        LoadStep(axis="both", start_s=0.1, end_s=0.3, force_n=-300.0),
        CouplingChange(start_s=0.1, end_s=0.3, stiffness_n_m=1e5, damping_n_s_m=1e3),
    ]
    st = _station()
    sched = PlantFaultSchedule(faults)
    _drive(st, sched, 0.0, 0.2, 5.0, 5.0)
    assert st.rig.params != st.params.rig and st.daq[0].pos_fault is not None
    assert not st.read_inputs().pump_running_2
    _drive(st, sched, 0.2, 0.305, 5.0, -5.0)
    assert _rig(st).u[4 + 1] == 1.0  # axis 2's motor contactor acts again: the motor runs up
    _drive(st, sched, 0.305, 0.7, 5.0, -5.0)
    assert st.rig.params == st.params.rig
    for a in (1, 2):  # the sensor hooks pass the position through unchanged now
        hook = st.daq[a - 1].pos_fault
        assert hook is not None and hook(st.t_s, 0.1234) == 0.1234
    assert _rig(st).load_force_n(1) == 0.0 and _rig(st).load_force_n(2) == 0.0
    assert st.read_inputs().pump_running_2
    assert st.truth(2).spool < 0.0  # the spool follows its command again
    assert sched.active(0.3) == ()


def test_apply_per_io_tick_switches_on_the_millisecond() -> None:
    st = _station()
    sched = PlantFaultSchedule([ValveStuck(axis=1, start_s=0.102)])
    spool = []
    for k in range(110):
        sched.apply(st, k * 1e-3)
        spool.append(st.truth(1).spool)
        st.write_dac(1, dac_code(6.0 if k < 95 else -6.0))  # the spool is on its way
        st.tick()
    assert spool[101] != spool[102]
    assert spool[102:] == [spool[102]] * 8


# ---------------------------------------------------------------- construction, parsing


def test_from_mapping_builds_and_round_trips() -> None:
    entries = [
        {"kind": "sensor_bias", "axis": 1, "start_s": 3.0, "end_s": 5.0, "bias_m": 0.002},
        {"kind": "pump_trip", "axis": "both", "start_s": 1},
        {"kind": "coupling_change", "start_s": 2.0, "stiffness_n_m": 1e5},
        {"kind": "deadzone_drift", "axis": 2, "start_s": 0.0, "b_r_target_v": 4.2, "ramp_s": 10},
        {"kind": "supply_drop", "axis": 1, "start_s": 0.5, "p_supply_pa": 3.5e6},
    ]
    sched = PlantFaultSchedule.from_mapping(entries, seed=7)
    assert sched.faults[0] == SensorBias(axis=1, start_s=3.0, end_s=5.0, bias_m=0.002)
    assert sched.faults[1] == PumpTrip(axis="both", start_s=1.0)
    assert isinstance(sched.faults[1].start_s, float)
    again = PlantFaultSchedule.from_mapping([f.as_mapping() for f in sched.faults])
    assert again.faults == sched.faults
    with pytest.raises(PlantFaultError, match=r"^plant_faults\[0\] pump_trip: unknown key 'at'"):
        PlantFaultSchedule.from_mapping(
            [{"kind": "pump_trip", "axis": 1, "at": 1.0}], name="plant_faults"
        )


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ({"axis": 1, "start_s": 0.0}, r"faults\[1\]: missing key 'kind'"),
        (
            {"kind": "sensor_bais", "axis": 1, "start_s": 0.0},
            r"faults\[1\]: unknown kind 'sensor_bais'",
        ),
        (
            {"kind": "sensor_bias", "axis": 1, "start_s": 0.0, "bias": 1e-3},
            r"faults\[1\] sensor_bias: unknown key 'bias' "
            r"\(allowed: axis, bias_m, end_s, start_s\)",
        ),
        (
            {"kind": "sensor_bias", "axis": 1, "start_s": 0.0},
            r"faults\[1\] sensor_bias: missing key 'bias_m'",
        ),
        (
            {"kind": "sensor_bias", "axis": 1, "start_s": 0.0, "bias_m": "2mm"},
            r"faults\[1\] sensor_bias: bias_m must be a finite number, got '2mm'",
        ),
        (
            {"kind": "sensor_bias", "axis": 1, "start_s": 0.0, "bias_m": True},
            r"bias_m must be a finite",
        ),
        (
            {"kind": "sensor_bias", "axis": 3, "start_s": 0.0, "bias_m": 1e-3},
            r"faults\[1\] sensor_bias: axis must be 1, 2 or \"both\", got 3",
        ),
        (
            {"kind": "pump_trip", "axis": 1.0, "start_s": 0.0},
            r"faults\[1\] pump_trip: axis must be 1, 2 or \"both\", got 1.0",
        ),
        ({"kind": "pump_trip", "axis": 1, "start_s": -1.0}, r"pump_trip: start_s must be >= 0"),
        (
            {"kind": "pump_trip", "axis": 1, "start_s": 2.0, "end_s": 2.0},
            r"end_s must be after start_s",
        ),
        ({"kind": "pump_trip", "axis": 1, "start_s": math.nan}, r"start_s must be a finite number"),
        ({"kind": "sensor_noise", "axis": 1, "start_s": 0.0, "std_m": 0.0}, r"std_m must be > 0"),
        ({"kind": "valve_slow", "axis": 1, "start_s": 0.0, "factor": 0.5}, r"factor must be >= 1"),
        (
            {"kind": "coupling_change", "axis": 1, "start_s": 0.0, "stiffness_n_m": 1.0},
            r"coupling_change: axis must be \"both\"",
        ),
        (
            {"kind": "coupling_change", "start_s": 0.0, "stiffness_n_m": 1e12},
            r"stiffness_n_m must be <= 1e\+08",
        ),
        (
            {"kind": "supply_drop", "axis": 1, "start_s": 0.0},
            r"fraction or p_supply_pa: give exactly one",
        ),
        (
            {"kind": "supply_drop", "axis": 1, "start_s": 0.0, "fraction": 0.5, "p_supply_pa": 3e6},
            r"give exactly one",
        ),
        (
            {"kind": "supply_drop", "axis": 1, "start_s": 0.0, "fraction": 1.5},
            r"fraction must be <= 1",
        ),
        ({"kind": "deadzone_drift", "axis": 1, "start_s": 0.0}, r"deadzone_drift: b_r_rate_v_s or"),
        (
            {"kind": "deadzone_drift", "axis": 1, "start_s": 0.0, "b_r_target_v": 4.0},
            r"ramp_s is needed",
        ),
        (
            {
                "kind": "deadzone_drift",
                "axis": 1,
                "start_s": 0.0,
                "b_l_target_v": 1.0,
                "ramp_s": 1.0,
            },
            r"b_l_target_v must be <= 0",
        ),
        (
            {"kind": "sensor_spike", "axis": 1, "start_s": 0.0, "spike_m": 0},
            r"spike_m must not be 0",
        ),
        ("sensor_bias", r"faults\[1\]: must be a table, got str"),
        (
            {"kind": "valve_hard_over", "axis": 1, "start_s": 0.0, "volts": 12.0},
            r"faults\[1\] valve_hard_over: volts must be <= 10, got 12.0",
        ),
        (
            {"kind": "valve_hard_over", "axis": 1, "start_s": 0.0, "volts": -10.5},
            r"valve_hard_over: volts must be >= -10",
        ),
        (
            {"kind": "valve_hard_over", "axis": 1, "start_s": 0.0, "volts": 0},
            r"valve_hard_over: volts must not be 0",
        ),
        (
            {"kind": "amp_fault", "axis": 1, "start_s": 0.0, "volts": 0.0},
            r"faults\[1\] amp_fault: unknown key 'volts'",
        ),
        (
            {"kind": "estop_pressed", "axis": 1, "start_s": 0.0},
            r"faults\[1\] estop_pressed: axis must be \"both\" \(one e-stop",
        ),
        (
            {"kind": "supply_over_pressure", "axis": 1, "start_s": 0.0, "fraction": 0.9},
            r"supply_over_pressure: fraction must be > 1, got 0.9",
        ),
        (
            {"kind": "supply_over_pressure", "axis": 1, "start_s": 0.0},
            r"supply_over_pressure: fraction or p_supply_pa: give exactly one",
        ),
        (
            {"kind": "supply_sensor_fail", "axis": 1, "start_s": 0.0, "reads_pa": 2e7},
            r"supply_sensor_fail: reads_pa must be <= 1e\+07",
        ),
        (
            {"kind": "supply_sensor_fail", "axis": 1, "start_s": 0.0, "reads_m": 0.0},
            r"supply_sensor_fail: unknown key 'reads_m'",
        ),
    ],
)
def test_parser_errors_name_the_entry_and_the_key(entry: Any, message: str) -> None:
    good = {"kind": "pump_trip", "axis": 1, "start_s": 0.0}
    with pytest.raises(PlantFaultError, match=message) as info:
        PlantFaultSchedule.from_mapping([good, entry])
    assert "\n" not in str(info.value)
    assert isinstance(info.value, ValueError)


def test_schedule_level_errors() -> None:
    with pytest.raises(PlantFaultError, match=r"faults: must be a list of tables"):
        PlantFaultSchedule.from_mapping({"kind": "pump_trip"})  # type: ignore[arg-type]
    with pytest.raises(
        PlantFaultError, match=r"faults\[0\] and faults\[1\] \(valve_slow\) overlap"
    ):
        PlantFaultSchedule(
            [
                ValveSlow(axis=1, start_s=1.0, end_s=3.0, factor=2.0),
                ValveSlow(axis="both", start_s=2.0, factor=3.0),
            ]
        )
    PlantFaultSchedule(
        [  # one after the other, or on the other axis: fine
            ValveSlow(axis=1, start_s=1.0, end_s=2.0, factor=2.0),
            ValveSlow(axis=1, start_s=2.0, factor=3.0),
            ValveSlow(axis=2, start_s=1.5, factor=3.0),
        ]
    )
    with pytest.raises(
        PlantFaultError, match=r"faults\[0\] valve_stuck: not modelled by the 'arx'"
    ):
        PlantFaultSchedule([ValveStuck(axis=1, start_s=5.0)]).apply(_station(plant="arx"), 0.0)
    sched = PlantFaultSchedule([PumpTrip(axis=1, start_s=5.0)])
    sched.apply(_station(), 0.0)
    with pytest.raises(PlantFaultError, match="one station"):
        sched.apply(_station(), 0.005)
    with pytest.raises(PlantFaultError, match="seed"):
        PlantFaultSchedule([], seed=-1)


@pytest.mark.parametrize("apply_first", [True, False])
def test_emulator_process_order_sees_the_same_faulty_samples(apply_first: bool) -> None:
    """Lockstep emulator: ticks one by one; the samples of t published before or after
    apply(t). Sensor faults act by scan time, so the samples (the one-sample spike and
    the stuck value included) are those of the in-process order."""
    faults: list[PlantFault] = [
        SensorSpike(axis=1, start_s=0.1, spike_m=0.005),
        SensorStuck(axis=2, start_s=0.15, end_s=0.25),
        SensorNoise(axis=1, start_s=0.2, std_m=2e-4),
        SensorDrift(axis=2, start_s=0.05, rate_m_s=0.02),
        DeadzoneDrift(axis=1, start_s=0.0, b_r_rate_v_s=2.0),
        LoadStep(axis=2, start_s=0.12, end_s=0.2, force_n=2000.0),
    ]
    _, ref = _logged(faults, 0.3, 5.0, 5.0)
    st = _station()
    sched = PlantFaultSchedule(faults, seed=3)
    rows = []
    for k in range(round(0.3 / PERIOD_S)):
        if apply_first:
            sched.apply(st, k * PERIOD_S)
        c1, c2 = st.read_adc(1).pos_counts, st.read_adc(2).pos_counts  # publish_samples
        rows.append((k * PERIOD_S, c1, c2, st.truth(1).pos_m, st.truth(2).pos_m))
        if not apply_first:
            sched.apply(st, k * PERIOD_S)  # lockstep_advance: apply, then the ticks
        st.write_dac(1, dac_code(5.0))
        st.write_dac(2, dac_code(5.0))
        for _ in range(TICKS):
            st.tick()
    assert np.array_equal(np.asarray(rows), ref)


_VALUES = hst.one_of(
    hst.none(),
    hst.booleans(),
    hst.integers(-3, 3),
    hst.floats(allow_nan=True, allow_infinity=True),
    hst.sampled_from(["both", "1", ""]),
    hst.lists(hst.integers(), max_size=2),
)


@settings(max_examples=300, deadline=None)
@given(
    kind=hst.sampled_from([*KINDS, "nope", 3]),
    entry=hst.dictionaries(
        hst.sampled_from(
            [
                "axis",
                "start_s",
                "end_s",
                "bias_m",
                "rate_m_s",
                "std_m",
                "spike_m",
                "factor",
                "b_r_rate_v_s",
                "b_l_target_v",
                "ramp_s",
                "fraction",
                "p_supply_pa",
                "force_n",
                "stiffness_n_m",
                "damping_n_s_m",
                "extra",
            ]
        ),
        _VALUES,
        max_size=6,
    ),
)
def test_parser_never_fails_otherwise(kind: object, entry: dict[str, object]) -> None:
    """Any table gives a fault that round-trips, or one PlantFaultError line."""
    try:
        sched = PlantFaultSchedule.from_mapping([{"kind": kind, **entry}])
    except PlantFaultError as e:
        assert "\n" not in str(e) and str(e).startswith("faults[0]")
        return
    (f,) = sched.faults
    assert PlantFaultSchedule.from_mapping([f.as_mapping()]).faults == (f,)
