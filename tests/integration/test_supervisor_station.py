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
from emulator.plc import PlcOutputs as StationOutputs
from emulator.station import Station
from supervisor.state_machine import Command, SupervisorOutputs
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

    link = StationLink(st, before_run=drive_axis1_out)
    to_running(link)
    out = link.run_until(lambda o: o.state is not S.RUNNING, 2.0)
    assert out.state is S.FAULT and out.tripped == ("LIMIT_MAX_AX1",)
    assert st.truth(1).pos_m >= 0.2 - st.params.plc.limit_margin_m - 1e-3
    t_fault = out.t_s
    link.run_until(lambda o: o.t_s - t_fault > 0.1, 1.0)
    assert abs(st.truth(1).vel_m_s) < 1e-3 and not st.amps[0].enabled
    out = link.scan([Command.reset()])  # still on the switch, but resettable
    assert out.state is S.OFF
