"""Interlocks and latched alarms of the supervisor (the PLC's safety program).

Each interlock is a named condition on one scan's input image
(``supervisor.inputs.SupervisorInputs``), armed in a set of sequence states,
with a reaction:

* ``Reaction.ESTOP`` -> state ESTOP: motor contactors open, unloading valves
  de-energised (open: supply to tank), amplifiers disabled, ESTOP_CMD set.
* ``Reaction.FAULT`` -> state FAULT: the same outputs without ESTOP_CMD.

When an armed interlock's cause is present at a scan it trips: its alarm
latches with the scan's time stamp (the first trip's time is kept) and the
state machine goes to FAULT or ESTOP in that same scan. A latched alarm
clears only on an explicit reset, and only once its cause is gone.

"Cause gone" is checked for the ``external`` interlocks (marked x below):
those whose cause does not follow from the supervisor's own outputs. The
others' causes are what the safe outputs themselves produce (no pressure,
pumps stopped, amplifiers disabled, axes held where they stopped, so a sync
error stays), so they could never clear in FAULT; they clear on reset and
are checked again when the sequence arms them again. Alarms of events
(timeouts, the operator's e-stop) clear on reset too. An external
interlock's cause also blocks START from OFF, where it is not armed.

Table (``INTERLOCKS``; N = 1, 2; "active" = PUMP_STARTING, PRESSURISED,
READY, RUNNING, STOPPING)::

    name                  x  cause                                     armed in             reaction
    ESTOP_PRESSED         x  e-stop DI                                 every state          ESTOP
    HEARTBEAT_EMULATOR    x  HB_EMULATOR age > heartbeat_timeout_s     active               ESTOP
    HEARTBEAT_CONTROLLER  x  HB_CONTROLLER age > heartbeat_timeout_s   active               ESTOP
    CONTROLLER_FAULT      x  controller reports FAULT / FAULT_CODE     active               FAULT
    SUPPLY_HIGH_AXN       x  supply_pa > supply_high_pa                every state          FAULT
    SUPPLY_LOW_AXN           pressure switch off or supply_pa < low    PRESSURISED-RUNNING  FAULT
    PUMP_TRIP_AXN            pump-running DI lost                      PRESSURISED-RUNNING  FAULT
    AMP_FEEDBACK_AXN         amplifier-enabled DI lost                 READY, RUNNING       FAULT
    LIMIT_MIN_AXN, LIMIT_MAX end-limit DI, rising edge                 RUNNING              FAULT
    SYNC_ERROR               |y1 - y2| > sync_error_limit_m (or NaN)   READY, RUNNING       FAULT
    SYNC_POSITION            the same from the supervisor's own ADC    READY, RUNNING       FAULT
                             readings (not the controller's report)
    STROKE_AXN               position > stroke_limit_m (own reading)   READY, RUNNING       FAULT
    SENSOR_AXN            x  position reading implausible: jumps       READY, RUNNING       FAULT
                             faster than a rod moves, or frozen under
                             a large valve command (supervisor.plausibility)
    CANOPEN_EMCY          x  a CANopen node has an active EMCY         active               FAULT
    CANOPEN_HEARTBEAT     x  a CANopen node's heartbeat is late        active               ESTOP
                             (both: [canopen] enabled only,
                             supervisor.canopen_watch)

Why the supervisor reads the positions itself: the controller's
CTRL_STATUS rests on the controller's own measurement, so a sensor fault
that misleads the controller also hides the sync error from SYNC_ERROR; a
stuck reading drives its axis at full command towards a stop. SENSOR_AXN
catches the stuck reading itself; SYNC_POSITION and STROKE_AXN the faults
that move one rod away while its reading stays plausible.

Why heartbeats are not armed in OFF: the controller and the emulator may
start after the supervisor; in OFF the outputs are already safe, and a
missing heartbeat blocks START instead. Why the limit
switches trip on the rising edge: the rig's rest position y = 0 is on the
min switch (the step profile starts there), so the level is normal at the
start of a run; running *into* a switch during a profile is the fault.

Timing bound: a cause present at the supervisor's input at time t trips at
the first scan at or after t, i.e. within one supervisor scan (``scan_s``,
10 ms by default). A heartbeat last seen at t_hb is missing from
t_hb + heartbeat_timeout_s on, so the e-stop sequence's DO image is out by
t_hb + heartbeat_timeout_s + scan_s; the emulated PLC applies it at its next
scan (<= 10 ms more) plus the bus latency of one PLC_DO frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import Enum

from bus.messages import SupervisorState as S
from supervisor.inputs import SupervisorInputs


class Reaction(Enum):
    FAULT = "FAULT"
    ESTOP = "ESTOP"


@dataclass(frozen=True)
class InterlockParams:
    heartbeat_timeout_s: float = 0.3  # three HB periods (100 ms, bus/README.md)
    sync_error_limit_m: float = 0.010  # 10 mm; the rig's runs stay below ~2 mm
    supply_low_pa: float = 3.0e6  # analog back-up below the pressure switch (3.5 MPa off)
    supply_high_pa: float = 6.0e6  # above the relief valve at full flow (5.5 MPa)
    stroke_limit_m: float = 0.195  # 5 mm before the max stop; the profiles stay below 0.15 m

    def __post_init__(self) -> None:
        for name in ("heartbeat_timeout_s", "sync_error_limit_m", "supply_low_pa",
                     "supply_high_pa", "stroke_limit_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"InterlockParams.{name} must be a finite number > 0, got {v!r}")
        if not self.supply_low_pa < self.supply_high_pa:
            raise ValueError(
                f"InterlockParams.supply_low_pa ({self.supply_low_pa!r}) must be below "
                f"supply_high_pa ({self.supply_high_pa!r})"
            )


ALL_STATES = frozenset(S)
ACTIVE_STATES = frozenset({S.PUMP_STARTING, S.PRESSURISED, S.READY, S.RUNNING, S.STOPPING})
PRESSURISED_STATES = frozenset({S.PRESSURISED, S.READY, S.RUNNING})
ENABLED_STATES = frozenset({S.READY, S.RUNNING})
RUNNING_STATES = frozenset({S.RUNNING})

Cause = Callable[[SupervisorInputs, InterlockParams], bool]


@dataclass(frozen=True)
class Interlock:
    name: str
    reaction: Reaction
    armed_in: frozenset[S]
    cause: Cause
    text: str
    edge: bool = False  # trips on the rising edge of its cause only
    external: bool = False  # cause independent of our outputs: blocks RESET and START

    def present(self, inputs: SupervisorInputs, params: InterlockParams) -> bool:
        return bool(self.cause(inputs, params))


@dataclass(frozen=True)
class EventAlarm:
    """An alarm latched by the sequence itself; no lasting cause, clears on reset."""

    name: str
    reaction: Reaction
    text: str


def _missing(age_s: float, timeout_s: float) -> bool:
    return not age_s <= timeout_s  # NaN is missing too


def _supply_low(axis: int) -> Cause:
    def cause(i: SupervisorInputs, p: InterlockParams) -> bool:
        switch_ok = i.di.pressure_ok_ax1 if axis == 1 else i.di.pressure_ok_ax2
        ps = i.supply_pa[axis - 1]
        return not switch_ok or (ps is not None and ps < p.supply_low_pa)

    return cause


def _supply_high(axis: int) -> Cause:
    def cause(i: SupervisorInputs, p: InterlockParams) -> bool:
        ps = i.supply_pa[axis - 1]
        return ps is not None and ps > p.supply_high_pa

    return cause


def _sync_error(i: SupervisorInputs, p: InterlockParams) -> bool:
    e = i.sync_error_m
    return e is not None and not abs(e) <= p.sync_error_limit_m


def _sync_position(i: SupervisorInputs, p: InterlockParams) -> bool:
    y1, y2 = i.position_m
    return y1 is not None and y2 is not None and not abs(y1 - y2) <= p.sync_error_limit_m


def _stroke(axis: int) -> Cause:
    def cause(i: SupervisorInputs, p: InterlockParams) -> bool:
        y = i.position_m[axis - 1]
        return y is not None and not y <= p.stroke_limit_m

    return cause


def _sensor(axis: int) -> Cause:
    return lambda i, p: i.sensor_finding[axis - 1] is not None


INTERLOCKS: tuple[Interlock, ...] = (
    Interlock("ESTOP_PRESSED", Reaction.ESTOP, ALL_STATES,
              lambda i, p: i.di.estop_pressed, "e-stop pressed", external=True),
    Interlock("HEARTBEAT_EMULATOR", Reaction.ESTOP, ACTIVE_STATES,
              lambda i, p: _missing(i.hb_age_emulator_s, p.heartbeat_timeout_s),
              "emulator heartbeat lost", external=True),
    Interlock("HEARTBEAT_CONTROLLER", Reaction.ESTOP, ACTIVE_STATES,
              lambda i, p: _missing(i.hb_age_controller_s, p.heartbeat_timeout_s),
              "controller heartbeat lost", external=True),
    Interlock("CONTROLLER_FAULT", Reaction.FAULT, ACTIVE_STATES,
              lambda i, p: i.controller_fault, "controller reports a fault", external=True),
    Interlock("SUPPLY_HIGH_AX1", Reaction.FAULT, ALL_STATES, _supply_high(1),
              "axis 1 supply pressure above limit", external=True),
    Interlock("SUPPLY_HIGH_AX2", Reaction.FAULT, ALL_STATES, _supply_high(2),
              "axis 2 supply pressure above limit", external=True),
    Interlock("SUPPLY_LOW_AX1", Reaction.FAULT, PRESSURISED_STATES, _supply_low(1),
              "axis 1 supply pressure low"),
    Interlock("SUPPLY_LOW_AX2", Reaction.FAULT, PRESSURISED_STATES, _supply_low(2),
              "axis 2 supply pressure low"),
    Interlock("PUMP_TRIP_AX1", Reaction.FAULT, PRESSURISED_STATES,
              lambda i, p: not i.di.pump_running_ax1, "axis 1 pump stopped"),
    Interlock("PUMP_TRIP_AX2", Reaction.FAULT, PRESSURISED_STATES,
              lambda i, p: not i.di.pump_running_ax2, "axis 2 pump stopped"),
    Interlock("AMP_FEEDBACK_AX1", Reaction.FAULT, ENABLED_STATES,
              lambda i, p: not i.di.amp_enabled_ax1, "axis 1 amplifier not enabled"),
    Interlock("AMP_FEEDBACK_AX2", Reaction.FAULT, ENABLED_STATES,
              lambda i, p: not i.di.amp_enabled_ax2, "axis 2 amplifier not enabled"),
    Interlock("LIMIT_MIN_AX1", Reaction.FAULT, RUNNING_STATES,
              lambda i, p: i.di.limit_min_ax1, "axis 1 ran into its min end limit", edge=True),
    Interlock("LIMIT_MAX_AX1", Reaction.FAULT, RUNNING_STATES,
              lambda i, p: i.di.limit_max_ax1, "axis 1 ran into its max end limit", edge=True),
    Interlock("LIMIT_MIN_AX2", Reaction.FAULT, RUNNING_STATES,
              lambda i, p: i.di.limit_min_ax2, "axis 2 ran into its min end limit", edge=True),
    Interlock("LIMIT_MAX_AX2", Reaction.FAULT, RUNNING_STATES,
              lambda i, p: i.di.limit_max_ax2, "axis 2 ran into its max end limit", edge=True),
    Interlock("SYNC_ERROR", Reaction.FAULT, ENABLED_STATES, _sync_error,
              "synchronisation error above limit"),
    Interlock("SYNC_POSITION", Reaction.FAULT, ENABLED_STATES, _sync_position,
              "synchronisation error above limit (the supervisor's own readings)"),
    Interlock("STROKE_AX1", Reaction.FAULT, ENABLED_STATES, _stroke(1),
              "axis 1 beyond its stroke limit"),
    Interlock("STROKE_AX2", Reaction.FAULT, ENABLED_STATES, _stroke(2),
              "axis 2 beyond its stroke limit"),
    Interlock("SENSOR_AX1", Reaction.FAULT, ENABLED_STATES, _sensor(1),
              "axis 1 position reading implausible (jump or frozen)", external=True),
    Interlock("SENSOR_AX2", Reaction.FAULT, ENABLED_STATES, _sensor(2),
              "axis 2 position reading implausible (jump or frozen)", external=True),
    Interlock("CANOPEN_EMCY", Reaction.FAULT, ACTIVE_STATES,
              lambda i, p: i.canopen_emcy is not None, "a CANopen device sent an EMCY",
              external=True),
    Interlock("CANOPEN_HEARTBEAT", Reaction.ESTOP, ACTIVE_STATES,
              lambda i, p: i.canopen_silent is not None, "a CANopen device's heartbeat lost",
              external=True),
)

EVENT_ALARMS: tuple[EventAlarm, ...] = (
    EventAlarm("ESTOP_COMMAND", Reaction.ESTOP, "e-stop commanded by the operator"),
    EventAlarm("PUMP_START_TIMEOUT", Reaction.FAULT, "pump-running DI not seen in time"),
    EventAlarm("PRESSURISE_TIMEOUT", Reaction.FAULT, "pressure switch not made in time"),
    EventAlarm("AMP_ENABLE_TIMEOUT", Reaction.FAULT, "amplifier-enabled DI not seen in time"),
    EventAlarm("STOP_TIMEOUT", Reaction.FAULT, "pumps or amplifiers still on after stop"),
)

BY_NAME: Mapping[str, Interlock] = {il.name: il for il in INTERLOCKS}
EVENTS_BY_NAME: Mapping[str, EventAlarm] = {ev.name: ev for ev in EVENT_ALARMS}
ALARM_NAMES: tuple[str, ...] = tuple(BY_NAME) + tuple(EVENTS_BY_NAME)


def trips(
    state: S,
    inputs: SupervisorInputs,
    prev: SupervisorInputs | None,
    params: InterlockParams,
) -> tuple[Interlock, ...]:
    """The interlocks that trip in this scan (armed in ``state``, cause present;
    edge-triggered ones only if the cause was absent in the previous scan)."""
    out = []
    for il in INTERLOCKS:
        if state not in il.armed_in or not il.present(inputs, params):
            continue
        if il.edge and prev is not None and il.present(prev, params):
            continue
        out.append(il)
    return tuple(out)


def start_blockers(inputs: SupervisorInputs, params: InterlockParams) -> tuple[str, ...]:
    """Names of the external interlocks whose cause is present (START from OFF refused)."""
    return tuple(il.name for il in INTERLOCKS if il.external and il.present(inputs, params))


@dataclass(frozen=True)
class Alarm:
    """A latched alarm: name, reaction, the time it first tripped, and why."""

    name: str
    reaction: Reaction
    t_s: float
    text: str


class AlarmLatch:
    """The latched alarms; cleared by ``reset`` only when no cause remains."""

    def __init__(self) -> None:
        self._latched: dict[str, Alarm] = {}

    def latch(self, name: str, t_s: float) -> Alarm:
        """Latch ``name`` at ``t_s``; an alarm already latched keeps its first time."""
        if name in self._latched:
            return self._latched[name]
        if name in BY_NAME:
            il = BY_NAME[name]
            alarm = Alarm(name, il.reaction, t_s, il.text)
        elif name in EVENTS_BY_NAME:
            ev = EVENTS_BY_NAME[name]
            alarm = Alarm(name, ev.reaction, t_s, ev.text)
        else:
            raise KeyError(f"unknown alarm {name!r}")
        self._latched[name] = alarm
        return alarm

    @property
    def latched(self) -> tuple[Alarm, ...]:
        return tuple(sorted(self._latched.values(), key=lambda a: (a.t_s, a.name)))

    def __contains__(self, name: object) -> bool:
        return name in self._latched

    def __len__(self) -> int:
        return len(self._latched)

    def causes_present(self, inputs: SupervisorInputs, params: InterlockParams) -> tuple[str, ...]:
        """Latched external interlocks whose cause is still present."""
        return tuple(
            a.name
            for a in self.latched
            if a.name in BY_NAME
            and BY_NAME[a.name].external
            and BY_NAME[a.name].present(inputs, params)
        )

    def reset(self, inputs: SupervisorInputs, params: InterlockParams) -> tuple[str, ...]:
        """Clear all alarms if no cause remains; otherwise clear none and return the causes."""
        blocking = self.causes_present(inputs, params)
        if not blocking:
            self._latched.clear()
        return blocking
