"""The supervisor closed around the emulated station in one process (10 ms scans, station time).

The sequence takes the time the emulated power units need (motor run-up,
accumulator charge), and the station's e-stop, a lost heartbeat and an end
limit each bring the rig to its safe state with the stated bounds.
"""

from __future__ import annotations

import math

import pytest

from bus.messages import SupervisorState as S
from emulator.daq import dac_code
from emulator.fault_schedule import PlantFaultSchedule
from emulator.plant_faults import PlantFault, SensorStuck, SensorWireBreak
from emulator.plc import PlcOutputs as StationOutputs
from emulator.station import Station
from supervisor.interlocks import InterlockParams
from supervisor.state_machine import (
    Command,
    SupervisorOutputs,
    SupervisorParams,
    SupervisorStateMachine,
)
from twinrig.station_link import StationLink

pytestmark = pytest.mark.timeout(60)

SCAN_S = 0.010
PLC_SCAN_S = 0.010


def expected_times(station: Station) -> tuple[float, float]:
    """(motor run-up to the pump-running threshold, accumulator charge to the pressure switch)
    from the station's parameters: first-order motor, full pump flow into the line
    compliance and the polytropic accumulator above its precharge."""
    sup = station.params.rig.supply1
    plc = station.params.plc
    t_run_up = -sup.motor_tau_s * math.log(1.0 - plc.pump_running_speed)
    line = sup.line_volume_m3 / sup.bulk_modulus_pa * plc.pressure_on_pa
    ratio = sup.accumulator_precharge_pa / plc.pressure_on_pa
    acc = sup.accumulator_volume_m3 * (1.0 - ratio ** (1.0 / sup.accumulator_polytropic))
    return t_run_up, (line + acc) / sup.pump_flow_m3_s


def _state(s: S):  # type: ignore[no-untyped-def]
    return lambda out: out.state is s


def to_running(link: StationLink, profile: str = "step") -> SupervisorOutputs:
    link.run_until(_state(S.PRESSURISED), 5.0, [Command.select_profile(profile), Command.start()])
    link.run_until(_state(S.READY), 1.0, [Command.start()])
    return link.run_until(_state(S.RUNNING), 0.1, [Command.start()])


def test_sequence_takes_the_physical_time_of_pumps_and_accumulators() -> None:
    st = Station(pressurised=False, start_pos_m=(0.05, 0.05))
    link = StationLink(st)
    t_run_up, t_charge = expected_times(st)
    assert st.truth(1).ps_pa == 0.0 and not st.read_inputs().pump_running_1

    out = link.scan([Command.select_profile("step"), Command.start()])
    t_start = out.t_s
    assert out.state is S.PUMP_STARTING and not out.do.unload_valve_ax1
    out = link.run_until(lambda o: o.do.unload_valve_ax1 and o.do.unload_valve_ax2, 3.0)
    t_closed = out.t_s
    out = link.run_until(_state(S.PRESSURISED), 5.0)
    t_pressurised = out.t_s
    out = link.run_until(_state(S.READY), 1.0, [Command.start()])
    t_ready_cmd = t_pressurised + SCAN_S
    t_ready = out.t_s

    # the pumps run up unloaded: the valves close once the PLC reports them running
    # (DO applied at the PLC's next scan, DI latched at the one after, read at our next scan)
    assert t_run_up <= t_closed - t_start <= t_run_up + 2 * PLC_SCAN_S + SCAN_S
    # accumulators charge at pump flow; the motor's last 10 % of run-up costs a few percent
    assert t_charge <= t_pressurised - t_closed <= 1.05 * t_charge + 2 * PLC_SCAN_S + SCAN_S
    assert 0.9 < t_pressurised - t_start < 2.0  # and it is not instantaneous: ~1.3 s
    assert st.truth(1).ps_pa > 4.0e6 and st.truth(2).ps_pa > 4.0e6
    # amplifiers enabled and confirmed within two PLC scans and one of ours
    assert t_ready - t_ready_cmd <= 2 * PLC_SCAN_S + SCAN_S
    assert st.amps[0].enabled and st.amps[1].enabled
    # nothing moved: the controller is not in this loop, the watchdog centres the valves
    assert st.truth(1).pos_m == pytest.approx(0.05, abs=1e-4)

    # run, then stop: pumps and amplifiers off, back to OFF after the motor run-down
    out = link.run_until(_state(S.RUNNING), 0.1, [Command.start()])
    assert out.profile == "step"
    out = link.scan([Command.stop()])
    assert out.state is S.STOPPING and out.do == out.do.__class__(scan_cnt=out.do.scan_cnt)
    t_stop = out.t_s
    out = link.run_until(_state(S.OFF), 1.0)
    assert out.t_s - t_stop <= 0.1 and out.alarms == ()
    assert st.plc.applied == StationOutputs()
    link.run_until(lambda o: st.truth(1).ps_pa < 0.5e6, 1.0)  # unloading valves drain the supply


def test_station_estop_latches_estop_and_blocks_reset_until_released() -> None:
    st = Station(pressurised=False)
    link = StationLink(st)
    to_running(link)
    st.press_estop()  # the relay opens everything at once, the PLC reports it at its next scan
    assert not st.amps[0].enabled and not st.amps[1].enabled
    t_press = st.t_s
    out = link.run_until(_state(S.ESTOP), 0.05)
    assert out.t_s - t_press <= PLC_SCAN_S + SCAN_S
    assert "ESTOP_PRESSED" in out.alarm_names and out.do.estop_cmd
    out = link.scan([Command.reset()])
    assert out.state is S.ESTOP and not out.results[0].accepted
    assert "ESTOP_PRESSED" in out.results[0].reason
    st.press_estop(False)
    link.run_until(lambda o: not st.read_inputs().estop, 0.05)
    out = link.scan([Command.reset()])
    assert out.state is S.OFF and out.alarms == ()
    # and the rig can be brought up again
    to_running(link)


@pytest.mark.parametrize("process", ["controller", "emulator"])
def test_heartbeat_loss_runs_the_estop_sequence_within_timeout_plus_one_scan(process: str) -> None:
    st = Station(pressurised=False)
    link = StationLink(st)
    to_running(link)
    link.run_for(1.2)
    t_last_hb = link.kill(process)
    timeout = link.machine.params.interlocks.heartbeat_timeout_s
    out = link.run_until(lambda o: o.state is not S.RUNNING, 1.0)
    assert out.state is S.ESTOP and out.tripped == (f"HEARTBEAT_{process.upper()}",)
    assert out.alarms[0].t_s == out.t_s
    assert timeout < out.t_s - t_last_hb <= timeout + SCAN_S + 1e-9
    # the DO image reaches the hardware at the PLC's next scan
    t_do = out.t_s
    while st.amps[0].enabled or st.amps[1].enabled:
        link.scan()
    assert st.t_s - t_do <= PLC_SCAN_S + SCAN_S
    assert st.plc.applied == StationOutputs()
    assert st.valve_input_v(1) == 0.0 and st.valve_input_v(2) == 0.0
    # reset is refused until the heartbeat is back
    out = link.scan([Command.reset()])
    assert not out.results[0].accepted
    link.revive(process)
    out = link.scan([Command.reset()])
    assert out.state is S.OFF


def test_running_into_an_end_limit_faults_and_stops_the_axis() -> None:
    st = Station(pressurised=False, start_pos_m=(0.17, 0.05))

    def drive_axis1_out(station: Station, out: SupervisorOutputs) -> None:
        if out.state is S.RUNNING:  # an open-loop 7 V command, refreshed every scan
            station.write_dac(1, dac_code(7.0))

    # the stroke limit (5 mm before the stop) and the sync limit on the readings (the
    # rods start 120 mm apart) off: the end-limit switch is the last line
    params = SupervisorParams(interlocks=InterlockParams(stroke_limit_m=0.25,
                                                         sync_error_limit_m=1.0))
    link = StationLink(st, SupervisorStateMachine(params), before_run=drive_axis1_out)
    to_running(link)
    out = link.run_until(lambda o: o.state is not S.RUNNING, 2.0)
    assert out.state is S.FAULT and out.tripped == ("LIMIT_MAX_AX1",)
    assert st.truth(1).pos_m >= 0.2 - st.params.plc.limit_margin_m - 1e-3
    t_fault = out.t_s
    link.run_until(lambda o: o.t_s - t_fault > 0.1, 1.0)
    assert abs(st.truth(1).vel_m_s) < 1e-3 and not st.amps[0].enabled
    out = link.scan([Command.reset()])  # still on the switch, but resettable
    assert out.state is S.OFF


def test_the_stroke_limit_stops_a_runaway_rod_before_the_end_switch() -> None:
    st = Station(pressurised=False, start_pos_m=(0.17, 0.05))

    def drive_axis1_out(station: Station, out: SupervisorOutputs) -> None:
        if out.state is S.RUNNING:
            station.write_dac(1, dac_code(7.0))

    # the sync limit on the readings off: the rods start 120 mm apart
    params = SupervisorParams(interlocks=InterlockParams(sync_error_limit_m=1.0))
    link = StationLink(st, SupervisorStateMachine(params), before_run=drive_axis1_out)
    to_running(link)
    out = link.run_until(lambda o: o.state is not S.RUNNING, 2.0)
    # a healthy, fast-moving rod is not taken for a faulty sensor
    assert out.state is S.FAULT and out.tripped == ("STROKE_AX1",)
    t_fault = out.t_s
    link.run_until(lambda o: o.t_s - t_fault > 0.2, 1.0)
    assert st.truth(1).pos_m < 0.2 - st.params.plc.limit_margin_m  # never reached the switch
    assert not st.read_inputs().limit_max_1


def _pi_loop(faults: list[PlantFault], t_fault: float,  # type: ignore[no-untyped-def]
             params: SupervisorParams | None = None):
    """Both axes on a PI position loop (what the controller does) on the measured
    positions, the setpoint ramping up from mid-stroke; plant faults from t_fault
    after the start of the run."""
    from emulator.daq import position_from_counts

    st = Station(pressurised=False, start_pos_m=(0.08, 0.08))
    schedule = PlantFaultSchedule(faults)
    integral = {1: 0.0, 2: 0.0}
    t0: list[float] = []

    def control(station: Station, out: SupervisorOutputs) -> None:
        if out.state is not S.RUNNING:
            return
        if not t0:
            t0.append(station.t_s)
        t_run = station.t_s - t0[0]
        schedule.apply(station, t_run - t_fault + faults[0].start_s)
        r = 0.08 + 0.04 * t_run
        for a in (1, 2):
            e = r - position_from_counts(station.read_adc(a).pos_counts)
            integral[a] += e * SCAN_S
            v = max(-10.0, min(10.0, 400.0 * e + 4000.0 * integral[a]))
            station.write_dac(a, dac_code(v))

    link = StationLink(st, SupervisorStateMachine(params or SupervisorParams()),
                       before_run=control)
    to_running(link)
    return st, link


@pytest.mark.parametrize("sync_limit_m", [0.010, 1.0])
def test_a_stuck_sensor_faults_the_rig_before_its_rod_reaches_the_stop(
        sync_limit_m: float) -> None:
    """The loop drives the stuck axis at full command; the controller cannot tell.
    Here axis 1 keeps following the setpoint, so the readings part and SYNC_POSITION
    may trip first; with a synchronising controller pulling axis 1 towards the stuck
    reading (limit off here) the supervisor still sees a reading that does not move
    under a large command."""
    params = SupervisorParams(interlocks=InterlockParams(sync_error_limit_m=sync_limit_m))
    st, link = _pi_loop([SensorStuck(axis=2, start_s=1.0)], t_fault=0.5, params=params)
    out = link.run_until(lambda o: o.state is not S.RUNNING, 3.0)
    expected = {"SENSOR_AX2", "SYNC_POSITION"} if sync_limit_m < 0.1 else {"SENSOR_AX2"}
    assert out.state is S.FAULT and len(out.tripped) == 1 and out.tripped[0] in expected
    at_trip = st.truth(2).pos_m
    t_fault = out.t_s
    link.run_until(lambda o: o.t_s - t_fault > 0.3, 1.0)
    assert st.truth(2).pos_m < 0.195 and at_trip < 0.195
    assert abs(st.truth(2).vel_m_s) < 1e-3  # valves centred, pumps off


@pytest.mark.parametrize("reads_m", [0.0, 0.2])
def test_a_broken_sensor_wire_faults_the_rig_in_one_scan(reads_m: float) -> None:
    _, link = _pi_loop([SensorWireBreak(axis=1, start_s=1.0, reads_m=reads_m)], t_fault=0.3)
    out = link.run_until(lambda o: o.state is not S.RUNNING, 2.0)
    assert out.state is S.FAULT and "SENSOR_AX1" in out.tripped
    assert link.watch[1].jumps == 1 and link.watch[2].jumps == 0


def test_the_sync_limit_on_the_supervisors_own_readings() -> None:
    """One rod driven away, no controller reporting a sync error: SYNC_POSITION trips
    when the readings are 10 mm apart."""
    st = Station(pressurised=False, start_pos_m=(0.1, 0.1))

    def drive_axis1_out(station: Station, out: SupervisorOutputs) -> None:
        if out.state is S.RUNNING:
            station.write_dac(1, dac_code(6.0))

    link = StationLink(st, before_run=drive_axis1_out)
    to_running(link)
    out = link.run_until(lambda o: o.state is not S.RUNNING, 2.0)
    assert out.state is S.FAULT and out.tripped == ("SYNC_POSITION",)
    y1, y2 = link.inputs.position_m
    assert y1 is not None and y2 is not None
    # within one scan of the rod's travel past 10 mm (at most ~0.1 m/s x 10 ms)
    assert 0.010 < y1 - y2 < 0.010 + 0.0015
