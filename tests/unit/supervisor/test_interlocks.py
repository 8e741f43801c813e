"""Every interlock: trips where armed, latches with its time, safe outputs, reset rules."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

import supervisor.interlocks as il_mod
from bus.messages import PlcOutputs
from bus.messages import SupervisorState as S
from supervisor.inputs import SupervisorInputs
from supervisor.interlocks import (
    ALARM_NAMES,
    BY_NAME,
    INTERLOCKS,
    AlarmLatch,
    InterlockParams,
    Reaction,
    trips,
)
from supervisor.state_machine import Command, SupervisorParams, SupervisorStateMachine
from tests.unit.supervisor.helpers import DI_ENABLED, DI_IN, DI_OFF, Driver, healthy

# (interlock, state it is armed in, what the inputs look like with its cause present)
CAUSES: list[tuple[str, S, dict[str, object]]] = [
    ("ESTOP_PRESSED", S.RUNNING, {"di": replace(DI_ENABLED, estop_pressed=True)}),
    ("ESTOP_PRESSED", S.OFF, {"di": replace(DI_OFF, estop_pressed=True)}),
    ("HEARTBEAT_EMULATOR", S.RUNNING, {"hb_age_emulator_s": 0.31}),
    ("HEARTBEAT_EMULATOR", S.PUMP_STARTING, {"hb_age_emulator_s": math.inf}),
    ("HEARTBEAT_CONTROLLER", S.RUNNING, {"hb_age_controller_s": 0.31}),
    ("HEARTBEAT_CONTROLLER", S.STOPPING, {"hb_age_controller_s": math.nan}),
    ("CONTROLLER_FAULT", S.READY, {"controller_fault": True}),
    ("SUPPLY_HIGH_AX1", S.OFF, {"supply_pa": (6.1e6, 5e6)}),
    ("SUPPLY_HIGH_AX2", S.RUNNING, {"supply_pa": (5e6, 6.1e6)}),
    ("SUPPLY_LOW_AX1", S.RUNNING, {"di": replace(DI_ENABLED, pressure_ok_ax1=False)}),
    ("SUPPLY_LOW_AX1", S.PRESSURISED, {"supply_pa": (2.9e6, 5e6)}),
    ("SUPPLY_LOW_AX2", S.READY, {"di": replace(DI_ENABLED, pressure_ok_ax2=False)}),
    ("PUMP_TRIP_AX1", S.RUNNING, {"di": replace(DI_ENABLED, pump_running_ax1=False)}),
    ("PUMP_TRIP_AX2", S.PRESSURISED, {"di": replace(DI_IN[S.PRESSURISED], pump_running_ax2=False)}),
    ("AMP_FEEDBACK_AX1", S.RUNNING, {"di": replace(DI_ENABLED, amp_enabled_ax1=False)}),
    ("AMP_FEEDBACK_AX2", S.READY, {"di": replace(DI_ENABLED, amp_enabled_ax2=False)}),
    ("LIMIT_MIN_AX1", S.RUNNING, {"di": replace(DI_ENABLED, limit_min_ax1=True)}),
    ("LIMIT_MAX_AX1", S.RUNNING, {"di": replace(DI_ENABLED, limit_max_ax1=True)}),
    ("LIMIT_MIN_AX2", S.RUNNING, {"di": replace(DI_ENABLED, limit_min_ax2=True)}),
    ("LIMIT_MAX_AX2", S.RUNNING, {"di": replace(DI_ENABLED, limit_max_ax2=True)}),
    ("SYNC_ERROR", S.RUNNING, {"sync_error_m": 0.0101}),
    ("SYNC_ERROR", S.READY, {"sync_error_m": -0.0101}),
    ("SYNC_ERROR", S.RUNNING, {"sync_error_m": math.nan}),
    # the supervisor's own readings, whatever the controller reports
    ("SYNC_POSITION", S.RUNNING, {"position_m": (0.1, 0.0899), "sync_error_m": 0.0}),
    ("SYNC_POSITION", S.READY, {"position_m": (0.05, 0.0601)}),
    ("STROKE_AX1", S.RUNNING, {"position_m": (0.1951, 0.19)}),
    ("STROKE_AX2", S.READY, {"position_m": (0.19, 0.1951)}),
    ("SENSOR_AX1", S.RUNNING, {"sensor_finding": ("jump", None)}),
    ("SENSOR_AX2", S.RUNNING, {"sensor_finding": (None, "frozen")}),
    ("CANOPEN_EMCY", S.RUNNING, {"canopen_emcy": "node 0x11 (valve_ax1) EMCY 0x8250"}),
    ("CANOPEN_HEARTBEAT", S.READY, {"canopen_silent": "node 0x30 (io) heartbeat never"}),
]


def test_every_interlock_has_a_cause_row() -> None:
    assert {name for name, _, _ in CAUSES} == set(BY_NAME)
    assert len(set(ALARM_NAMES)) == len(ALARM_NAMES)
    for il in INTERLOCKS:  # and a row in the module's table
        stem = il.name.removesuffix("_AX1").removesuffix("_AX2")
        assert stem in (il_mod.__doc__ or ""), il.name


@pytest.mark.parametrize(("name", "state", "cause"), CAUSES,
                         ids=[f"{n}-{s.name}" for n, s, _ in CAUSES])
def test_interlock_trips_latches_and_resets(name: str, state: S, cause: dict[str, object]) -> None:
    il = BY_NAME[name]
    d = Driver()
    d.to(state)
    t_trip = d.t_s
    out = d.scan(healthy(**{"di": DI_IN[state], **cause}))
    expected = S.ESTOP if il.reaction is Reaction.ESTOP else S.FAULT
    assert out.state is expected
    assert name in out.tripped and out.alarm_names == (name,)
    assert out.alarms[0].t_s == t_trip and out.alarms[0].reaction is il.reaction
    # safe outputs in the very scan that tripped
    assert replace(out.do, scan_cnt=0) == PlcOutputs(estop_cmd=expected is S.ESTOP)
    # the alarm stays latched without a reset, also when the cause goes away
    out = d.scan(healthy(DI_OFF))
    assert out.state is expected and out.alarm_names == (name,)
    # reset while the cause is present: refused for external causes only
    still = healthy(replace(DI_OFF, estop_pressed=name == "ESTOP_PRESSED"),
                    **{k: v for k, v in cause.items() if k != "di"})
    out = d.scan(still, Command.reset())
    if il.external:
        assert not out.results[0].accepted and name in out.results[0].reason
        assert out.state is expected and out.alarm_names == (name,)
        out = d.scan(healthy(DI_OFF), Command.reset())
    assert out.results[0].accepted and out.state is S.OFF and out.alarms == ()


# (interlock, a state it is not armed in, its cause)
NOT_ARMED = [
    ("HEARTBEAT_CONTROLLER", S.OFF, {"hb_age_controller_s": math.inf}),
    ("HEARTBEAT_EMULATOR", S.OFF, {"hb_age_emulator_s": math.inf}),
    ("CONTROLLER_FAULT", S.OFF, {"controller_fault": True}),
    ("SUPPLY_LOW_AX1", S.PUMP_STARTING, {"supply_pa": (0.0, 0.0)}),
    ("SUPPLY_LOW_AX1", S.STOPPING, {"supply_pa": (0.0, 0.0)}),
    ("PUMP_TRIP_AX1", S.STOPPING, {"di": replace(DI_ENABLED, pump_running_ax1=False)}),
    ("AMP_FEEDBACK_AX1", S.PRESSURISED, {}),
    ("LIMIT_MIN_AX1", S.READY, {"di": replace(DI_ENABLED, limit_min_ax1=True)}),
    ("SYNC_ERROR", S.PRESSURISED, {"sync_error_m": 0.05}),
    ("SYNC_ERROR", S.RUNNING, {"sync_error_m": None}),
    ("SYNC_POSITION", S.RUNNING, {"position_m": (0.1, None)}),
    ("SYNC_POSITION", S.PRESSURISED, {"position_m": (0.1, 0.0)}),
    ("STROKE_AX1", S.PRESSURISED, {"position_m": (0.199, 0.199)}),
    ("SENSOR_AX2", S.PRESSURISED, {"sensor_finding": (None, "frozen")}),
]


@pytest.mark.parametrize(("name", "state", "cause"), NOT_ARMED,
                         ids=[f"{n}-{s.name}" for n, s, _ in NOT_ARMED])
def test_interlock_not_armed(name: str, state: S, cause: dict[str, object]) -> None:
    d = Driver()
    d.to(state)
    out = d.scan(healthy(**{"di": DI_IN[state], **cause}))
    assert out.state is state and out.alarms == ()


def test_limit_switch_trips_on_the_rising_edge_only() -> None:
    d = Driver()
    d.to(S.READY)
    on_switch = replace(DI_ENABLED, limit_min_ax1=True)
    d.scan(healthy(on_switch))  # resting on the min switch in READY
    out = d.scan(healthy(on_switch), Command.start())
    assert out.state is S.RUNNING  # the profile starts from the rest position
    out = d.scan(healthy(DI_ENABLED))  # leaves the switch
    out = d.scan(healthy(on_switch))  # runs back into it
    assert out.state is S.FAULT and out.tripped == ("LIMIT_MIN_AX1",)
    out = d.scan(healthy(replace(DI_OFF, limit_min_ax1=True)), Command.reset())
    assert out.state is S.OFF  # held on the switch, yet resettable


def test_heartbeat_trip_within_one_scan_of_the_timeout() -> None:
    timeout = 0.25
    d = Driver(SupervisorStateMachine(SupervisorParams(
        interlocks=InterlockParams(heartbeat_timeout_s=timeout))))
    d.to(S.RUNNING)
    t_last_hb = d.t_s - 0.003  # between two scans
    while d.sm.state is S.RUNNING:
        out = d.scan(healthy(DI_ENABLED, hb_age_controller_s=d.t_s - t_last_hb))
    assert out.state is S.ESTOP and out.tripped == ("HEARTBEAT_CONTROLLER",)
    assert timeout < out.t_s - t_last_hb <= timeout + 0.010
    assert not (out.do.amp_enable_ax1 or out.do.amp_enable_ax2)
    assert not (out.do.unload_valve_ax1 or out.do.unload_valve_ax2)  # open: supply to tank


def test_simultaneous_trips_latch_together_and_estop_wins() -> None:
    d = Driver()
    d.to(S.RUNNING)
    out = d.scan(healthy(DI_ENABLED, sync_error_m=0.02, hb_age_emulator_s=1.0,
                         controller_fault=True))
    assert out.state is S.ESTOP
    assert set(out.tripped) == {"SYNC_ERROR", "HEARTBEAT_EMULATOR", "CONTROLLER_FAULT"}
    assert len({a.t_s for a in out.alarms}) == 1


def test_trips_function_directly() -> None:
    p = InterlockParams()
    prev = SupervisorInputs(di=DI_ENABLED)
    now = SupervisorInputs(di=replace(DI_ENABLED, limit_max_ax2=True), sync_error_m=0.001)
    assert [il.name for il in trips(S.RUNNING, now, prev, p)] == [
        "HEARTBEAT_EMULATOR", "HEARTBEAT_CONTROLLER", "LIMIT_MAX_AX2"]
    assert [il.name for il in trips(S.RUNNING, now, now, p)] == [
        "HEARTBEAT_EMULATOR", "HEARTBEAT_CONTROLLER"]
    assert trips(S.OFF, now, prev, p) == ()


def test_alarm_latch() -> None:
    latch = AlarmLatch()
    a = latch.latch("SYNC_ERROR", 1.0)
    assert latch.latch("SYNC_ERROR", 2.0) is a and a.t_s == 1.0
    latch.latch("ESTOP_COMMAND", 0.5)
    assert [x.name for x in latch.latched] == ["ESTOP_COMMAND", "SYNC_ERROR"]
    with pytest.raises(KeyError, match="NOPE"):
        latch.latch("NOPE", 0.0)
    assert latch.reset(SupervisorInputs(), InterlockParams()) == () and len(latch) == 0


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"heartbeat_timeout_s": 0.0}, "heartbeat_timeout_s"),
        ({"sync_error_limit_m": math.nan}, "sync_error_limit_m"),
        ({"supply_low_pa": 7e6}, "below"),
    ],
)
def test_params_are_validated(kw: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        InterlockParams(**kw)


def test_inputs_validated() -> None:
    with pytest.raises(ValueError, match="hb_age_controller_s"):
        SupervisorInputs(hb_age_controller_s=-1.0)
    with pytest.raises(ValueError, match="two entries"):
        SupervisorInputs(supply_pa=(1.0,))  # type: ignore[arg-type]


def test_a_bypassed_interlock_does_not_trip_and_the_others_still_do() -> None:
    d = Driver(SupervisorStateMachine(SupervisorParams(bypass=("SYNC_POSITION",))))
    d.to(S.RUNNING)
    out = d.scan(healthy(DI_ENABLED, position_m=(0.1, 0.05)))
    assert out.state is S.RUNNING and out.alarms == ()
    out = d.scan(healthy(DI_ENABLED, position_m=(0.1, 0.05), sync_error_m=0.05))
    assert out.state is S.FAULT and out.tripped == ("SYNC_ERROR",)
    with pytest.raises(ValueError, match="bypass: unknown interlocks"):
        SupervisorParams(bypass=("NO_SUCH",))
