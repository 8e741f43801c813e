"""The supervisor's sequence: a pure state machine stepped once per PLC scan.

No I/O, no clock: ``step(t_s, inputs, commands)`` takes the scan's time, its
latched input image and the operator commands received since the last scan,
and returns the DO image, the state and the latched alarms. States are the
HB_SUPERVISOR ``STATE`` enum, ``bus.messages.SupervisorState``::

      OFF --> PUMP_STARTING --> PRESSURISED --> READY <--> RUNNING
       ^           |                 |            |           |
       |           +-----------------+---- STOP --+-----------+
       |                             v
       +------------------------ STOPPING
      (any) --> FAULT | ESTOP --RESET--> OFF

    from             event                                           to
    OFF              START (permissives met)                         PUMP_STARTING
    PUMP_STARTING    pressure switches made on both axes             PRESSURISED
    PRESSURISED      START (amps on), then amp-enabled DI both axes  READY
    READY            START with a profile selected                   RUNNING
    RUNNING          the profile's duration has elapsed              READY
    PUMP_STARTING,   STOP                                            STOPPING
      PRESSURISED,
      READY, RUNNING
    STOPPING         pump-running and amp-enabled DI off             OFF
    any              interlock with FAULT reaction, sequence timeout FAULT
    any              e-stop DI, heartbeat loss, ESTOP command        ESTOP
    FAULT, ESTOP     RESET once no latched alarm's cause remains     OFF

Order inside one scan: (1) interlocks armed in the current state are
evaluated on the inputs and latch their alarms (``supervisor.interlocks``);
an ESTOP reaction wins over FAULT; (2) the commands, in order, each giving a
``CommandResult``; (3) the sequence advances on the inputs (or a sequence
timeout latches an alarm); (4) if (2) or (3) changed the state, the
interlocks armed in the new state are evaluated on the same inputs; (5) the
DO image of the resulting state. So the state changes only at a scan,
always with that scan's inputs, and a state in which an armed level
interlock's cause is present is never output.

DO image per state (``bus.messages.PlcOutputs``: motor contactor, unloading
valve energised = closed, amplifier enable, ESTOP_CMD), per axis:

    OFF, STOPPING, FAULT   all off (unloading valve open: supply to tank)
    ESTOP                  all off, ESTOP_CMD set
    PUMP_STARTING          motor on; unloading valve closed once that axis'
                           pump-running DI is seen (the pump runs up unloaded)
    PRESSURISED            motors on, unloading valves closed; amps on after START
    READY, RUNNING         motors on, unloading valves closed, amps on

START means "next stage": from OFF it starts the pumps, from PRESSURISED it
enables the amplifiers, from READY it runs the selected profile. A profile
has a duration; RUNNING returns to READY when it has elapsed (the operator
runs it again or stops). The controller follows HB_SUPERVISOR: it starts the
profile's reference when the state becomes RUNNING (``profile_t_s`` = 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

from bus.messages import PlcOutputs
from bus.messages import SupervisorState as S
from supervisor.inputs import SupervisorInputs, amps_enabled, pressures_ok, pumps_running
from supervisor.interlocks import (
    BY_NAME,
    Alarm,
    AlarmLatch,
    InterlockParams,
    Reaction,
    start_blockers,
    trips,
)
from supervisor.plausibility import PlausibilityParams


@dataclass(frozen=True)
class Profile:
    """A reference the controller runs; the name is the controller's scenario."""

    name: str
    duration_s: float

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("Profile.name must not be empty")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0.0):
            raise ValueError(f"Profile.duration_s must be finite and > 0, got {self.duration_s!r}")


# Durations of controller.trajectories (Section 5), checked by the unit tests.
DEFAULT_PROFILES: tuple[Profile, ...] = (
    Profile("sine", 20.0),
    Profile("step", 12.0),
    Profile("slope", 30.0),
)


@dataclass(frozen=True)
class SupervisorParams:
    scan_s: float = 0.010  # as the emulated S7-315 (emulator.plc.PlcParams.scan_s)
    pump_start_timeout_s: float = 2.0  # motor run-up to 90 % takes ~0.35 s
    pressurise_timeout_s: float = 5.0  # accumulator charge to the switch takes ~0.9 s
    amp_enable_timeout_s: float = 0.1  # DO -> PLC scan -> DI: two or three scans
    stop_timeout_s: float = 2.0  # motor run-down below 90 % takes ~20 ms
    interlocks: InterlockParams = field(default_factory=InterlockParams)
    plausibility: PlausibilityParams = field(default_factory=PlausibilityParams)
    profiles: tuple[Profile, ...] = DEFAULT_PROFILES
    #: Interlocks switched off (never on a rig with people near it): for the fault
    #: matrix's mutants, which show that a scenario fails without its protection.
    bypass: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = [n for n in self.bypass if n not in BY_NAME]
        if unknown:
            raise ValueError(f"bypass: unknown interlocks {unknown} (valid: "
                             f"{', '.join(BY_NAME)})")
        for name in ("scan_s", "pump_start_timeout_s", "pressurise_timeout_s",
                     "amp_enable_timeout_s", "stop_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ValueError(f"SupervisorParams.{name} must be a finite number > 0, got {v!r}")
        names = [p.name for p in self.profiles]
        if len(set(names)) != len(names):
            raise ValueError(f"SupervisorParams.profiles has duplicate names: {names!r}")

    def profile(self, name: str) -> Profile | None:
        return next((p for p in self.profiles if p.name == name), None)


class CommandKind(Enum):
    START = "START"
    STOP = "STOP"
    RESET = "RESET"
    ESTOP = "ESTOP"
    SELECT_PROFILE = "SELECT_PROFILE"


@dataclass(frozen=True)
class Command:
    kind: CommandKind
    profile: str | None = None  # SELECT_PROFILE only

    @classmethod
    def start(cls) -> Command:
        return cls(CommandKind.START)

    @classmethod
    def stop(cls) -> Command:
        return cls(CommandKind.STOP)

    @classmethod
    def reset(cls) -> Command:
        return cls(CommandKind.RESET)

    @classmethod
    def estop(cls) -> Command:
        return cls(CommandKind.ESTOP)

    @classmethod
    def select_profile(cls, name: str) -> Command:
        return cls(CommandKind.SELECT_PROFILE, name)


@dataclass(frozen=True)
class CommandResult:
    command: Command
    accepted: bool
    reason: str  # why refused, or what it did
    state: S  # the state right after the command


@dataclass(frozen=True)
class SupervisorOutputs:
    """Everything one scan produces."""

    t_s: float
    scan_cnt: int
    state: S
    do: PlcOutputs
    alarms: tuple[Alarm, ...]
    tripped: tuple[str, ...]  # alarms newly latched in this scan
    profile: str | None  # selected profile
    profile_t_s: float | None  # time into the running profile (RUNNING only)
    phase: str  # what the sequence waits for, for operators
    results: tuple[CommandResult, ...] = ()

    @property
    def alarm_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.alarms)


class SupervisorStateMachine:
    def __init__(self, params: SupervisorParams | None = None) -> None:
        self.params = params if params is not None else SupervisorParams()
        self.alarms = AlarmLatch()
        self.state = S.OFF
        self.profile: str | None = None
        self.scan_cnt = 0
        self.t_s = -math.inf
        self._prev: SupervisorInputs | None = None
        self._inputs = SupervisorInputs()
        self._state_t0 = 0.0  # when the current state (or its current phase) began
        self._unload_closed = [False, False]  # PUMP_STARTING: per-axis valve closed
        self._unload_t0 = 0.0  # when the last unloading valve closed
        self._enabling = False  # PRESSURISED: amps commanded on, waiting for the DI
        self._run_t0 = 0.0
        self._phase = "stopped"
        self.last = self._outputs(0.0, ())

    # ---- the scan ----
    def step(self, t_s: float, inputs: SupervisorInputs,
             commands: Sequence[Command] = ()) -> SupervisorOutputs:
        if not math.isfinite(t_s) or t_s < self.t_s:
            raise ValueError(
                f"t_s must be finite and non-decreasing, got {t_s!r} after {self.t_s!r}")
        self.t_s = t_s
        self._inputs = inputs
        tripped: list[str] = []

        # (1) interlocks armed in the state the scan begins in
        self._check(t_s, inputs, tripped)
        checked = self.state
        # (2) commands
        results = tuple(self._command(c, t_s, tripped) for c in commands)
        # (3) sequence
        self._advance(t_s, inputs, tripped)
        # (4) a new state is checked with the same inputs before it is output
        if self.state is not checked:
            self._check(t_s, inputs, tripped)

        self._prev = inputs
        self.scan_cnt += 1
        self.last = self._outputs(t_s, tuple(tripped), results)
        return self.last

    def _check(self, t_s: float, inputs: SupervisorInputs, tripped: list[str]) -> None:
        hits = tuple(il for il in trips(self.state, inputs, self._prev, self.params.interlocks)
                     if il.name not in self.params.bypass)
        for il in hits:
            if il.name not in self.alarms:
                tripped.append(il.name)
            self.alarms.latch(il.name, t_s)
        if hits:
            self._trip(any(il.reaction is Reaction.ESTOP for il in hits), t_s)
            self._phase = "reset required: " + ", ".join(a.name for a in self.alarms.latched)

    def _trip(self, estop: bool, t_s: float) -> None:
        if estop:
            self._enter(S.ESTOP, t_s)
        elif self.state is not S.ESTOP:
            self._enter(S.FAULT, t_s)

    def _latch_event(self, name: str, t_s: float, tripped: list[str]) -> None:
        if name not in self.alarms:
            tripped.append(name)
        alarm = self.alarms.latch(name, t_s)
        self._trip(alarm.reaction is Reaction.ESTOP, t_s)

    def _enter(self, state: S, t_s: float) -> None:
        if state is not self.state:
            self.state = state
            self._state_t0 = t_s
        self._enabling = False
        if state is not S.PUMP_STARTING:
            self._unload_closed = [False, False]

    # ---- commands ----
    def _command(self, cmd: Command, t_s: float, tripped: list[str]) -> CommandResult:
        accepted, reason = self._apply(cmd, t_s, tripped)
        return CommandResult(cmd, accepted, reason, self.state)

    def _apply(self, cmd: Command, t_s: float, tripped: list[str]) -> tuple[bool, str]:
        st = self.state
        k = cmd.kind
        if k is CommandKind.ESTOP:
            self._latch_event("ESTOP_COMMAND", t_s, tripped)
            return True, "e-stop"
        if k is CommandKind.RESET:
            if st not in (S.FAULT, S.ESTOP):
                return True, "nothing to reset"
            blocking = self.alarms.reset(self._inputs, self.params.interlocks)
            if blocking:
                return False, "cause still present: " + ", ".join(blocking)
            self._enter(S.OFF, t_s)
            return True, "reset"
        if k is CommandKind.STOP:
            if st in (S.PUMP_STARTING, S.PRESSURISED, S.READY, S.RUNNING):
                self._enter(S.STOPPING, t_s)
                return True, "stopping"
            return True, f"already safe ({st.name})"
        if k is CommandKind.SELECT_PROFILE:
            if st is S.RUNNING:
                return False, "cannot change the profile while running"
            if cmd.profile is None or self.params.profile(cmd.profile) is None:
                known = ", ".join(p.name for p in self.params.profiles)
                return False, f"unknown profile {cmd.profile!r} (known: {known})"
            self.profile = cmd.profile
            return True, f"profile {cmd.profile}"
        # START: the next stage of the sequence
        if st is S.OFF:
            blocking = tuple(n for n in start_blockers(self._inputs, self.params.interlocks)
                             if n not in self.params.bypass)
            if blocking:
                return False, "start blocked: " + ", ".join(blocking)
            self._enter(S.PUMP_STARTING, t_s)
            return True, "starting pumps"
        if st is S.PRESSURISED:
            if self._enabling:
                return True, "already enabling amplifiers"
            self._enabling = True
            self._state_t0 = t_s
            return True, "enabling amplifiers"
        if st is S.READY:
            if self.profile is None:
                return False, "no profile selected"
            self._enter(S.RUNNING, t_s)
            self._run_t0 = t_s
            return True, f"running {self.profile}"
        if st in (S.FAULT, S.ESTOP):
            names = ", ".join(a.name for a in self.alarms.latched)
            return False, f"{st.name}: reset first ({names})"
        return False, f"busy ({st.name})"

    # ---- sequence ----
    def _advance(self, t_s: float, inputs: SupervisorInputs, tripped: list[str]) -> None:
        p = self.params
        st = self.state
        dt = t_s - self._state_t0
        di = inputs.di
        if st is S.OFF:
            self._phase = "stopped"
        elif st is S.PUMP_STARTING:
            running = pumps_running(di)
            for i in (0, 1):
                if running[i] and not self._unload_closed[i]:
                    self._unload_closed[i] = True
                    self._unload_t0 = t_s
            if not all(self._unload_closed):
                self._phase = "pumps running up"
                if dt > p.pump_start_timeout_s:
                    self._latch_event("PUMP_START_TIMEOUT", t_s, tripped)
            elif all(pressures_ok(di)):
                self._enter(S.PRESSURISED, t_s)
                self._phase = "pressurised"
            else:
                self._phase = "charging accumulators"
                if t_s - self._unload_t0 > p.pressurise_timeout_s:
                    self._latch_event("PRESSURISE_TIMEOUT", t_s, tripped)
        elif st is S.PRESSURISED:
            if not self._enabling:
                self._phase = "pressurised"
            elif all(amps_enabled(di)):
                self._enter(S.READY, t_s)
                self._phase = "ready"
            else:
                self._phase = "enabling amplifiers"
                if dt > p.amp_enable_timeout_s:
                    self._latch_event("AMP_ENABLE_TIMEOUT", t_s, tripped)
        elif st is S.READY:
            self._phase = "ready"
        elif st is S.RUNNING:
            prof = p.profile(self.profile) if self.profile is not None else None
            if prof is None or t_s - self._run_t0 >= prof.duration_s:
                self._enter(S.READY, t_s)
                self._phase = "profile complete"
            else:
                self._phase = f"running {prof.name}"
        elif st is S.STOPPING:
            if not any(pumps_running(di)) and not any(amps_enabled(di)):
                self._enter(S.OFF, t_s)
                self._phase = "stopped"
            else:
                self._phase = "pumps and amplifiers stopping"
                if dt > p.stop_timeout_s:
                    self._latch_event("STOP_TIMEOUT", t_s, tripped)
        else:
            self._phase = "reset required: " + ", ".join(a.name for a in self.alarms.latched)

    # ---- outputs ----
    def do_image(self) -> PlcOutputs:
        st = self.state
        if st is S.PUMP_STARTING:
            return PlcOutputs(motor_contactor_ax1=True, motor_contactor_ax2=True,
                              unload_valve_ax1=self._unload_closed[0],
                              unload_valve_ax2=self._unload_closed[1],
                              scan_cnt=self.scan_cnt & 0xFF)
        if st in (S.PRESSURISED, S.READY, S.RUNNING):
            amps = st is not S.PRESSURISED or self._enabling
            return PlcOutputs(True, True, True, True, amps, amps, False, self.scan_cnt & 0xFF)
        return PlcOutputs(estop_cmd=st is S.ESTOP, scan_cnt=self.scan_cnt & 0xFF)

    def _outputs(self, t_s: float, tripped: tuple[str, ...],
                 results: tuple[CommandResult, ...] = ()) -> SupervisorOutputs:
        running = self.state is S.RUNNING
        return SupervisorOutputs(
            t_s=t_s,
            scan_cnt=self.scan_cnt,
            state=self.state,
            do=self.do_image(),
            alarms=self.alarms.latched,
            tripped=tripped,
            profile=self.profile,
            profile_t_s=t_s - self._run_t0 if running else None,
            phase=self._phase,
            results=results,
        )
