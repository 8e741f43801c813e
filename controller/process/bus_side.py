"""The controller's bus side: frames to typed readings and back, through the
signal map (config ``[signals]``): the only part of the process that knows the DBC."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import TextIO

import can

from bus.codec import Codec
from bus.counter import RollingCounter
from bus.decoded import Decoded
from bus.messages import HOLD_TICK, ProcessState, SupervisorState, SyncMode
from runtime.config import Config
from runtime.signalplan import Extra, checksum_byte, count_raw, raw_window, resolve
from runtime.units import Linear

#: HB_SUPERVISOR STATE while the supervisor runs a profile.
SUPERVISOR_RUNNING = int(SupervisorState.RUNNING)



# --------------------------------------------------------------------------- bus side


@dataclass
class Reading:
    value: float
    echo: int | None
    arrival: float  # time.time() when the frame reached this process's bus
    fresh: float = math.nan
    """When the first frame with this ``echo`` arrived: a sample that still echoes an
    old command (a frozen or replayed frame) ages from there, whatever its arrival."""


@dataclass(frozen=True)
class _CommandPlan:
    name: str
    template: dict[str, int]
    signal: str
    window: tuple[int, int, float, float]
    si: Linear | None  # None: the DBC's unit is V
    dynamic: tuple[Extra, ...]  # alive, tick, enable: filled per period
    checksum: tuple[Extra, int] | None  # the checksum signal, the frame id


@dataclass
class _Role:
    role: str
    signal: str


class ControllerIO:
    """The controller's view of the bus through the signal map (config ``[signals]``)."""

    def __init__(self, cfg: Config, codec: Codec, log: TextIO | None = None) -> None:
        self.cfg = cfg
        self.codec = codec
        self.log = log
        sm = cfg.signals
        errors: list[str] = []
        self.plan = resolve(sm, codec, errors, cfg.source)
        if errors:  # load_config refused these; a Config built by hand may not have been
            raise ValueError(errors[0])
        self._si = {role: lin for role, lin in self.plan.scalings.items() if not lin.identity}
        self.driving = False
        """The controller drives (its last heartbeat said RUNNING): what ``"enable"``
        command signals carry."""
        self._by_msg: dict[str, list[_Role]] = {}
        for role in ("position_ax1", "position_ax2", "position_tick_ax1", "position_tick_ax2",
                     "p1_ax1", "p2_ax1", "p1_ax2", "p2_ax2", "pressure_tick_ax1",
                     "pressure_tick_ax2", "reset", "reference", "reference_ax1",
                     "reference_ax2"):
            split = sm.split(role)
            if split is not None:
                self._by_msg.setdefault(split[0], []).append(_Role(role, split[1]))
        self.readings: dict[str, Reading] = {}
        self.reset_requests = 0
        """Changes of the mapped ``reset`` signal from 0 to non-zero so far."""
        self._reset_level = False
        self.has_pressures = bool(sm.p1_ax1 and sm.p1_ax2)
        self.has_echo = bool(sm.position_tick_ax1 and sm.position_tick_ax2)
        self.has_pressure_echo = self.has_pressures and bool(
            sm.pressure_tick_ax1 and sm.pressure_tick_ax2)
        self.emulator_state: int | None = None
        self.emulator_fault = 0
        self.emulator_seen = 0.0
        self.rig_heartbeat = self.plan.rig_heartbeat
        """The rig's own heartbeat (a layout table), checked every period; None:
        twinrig's HB_EMULATOR (the supervisor judges it)."""
        self.rig_ok = True
        """The last rig heartbeat's state is one it may be driven in, its fault 0."""
        self.supervisor_state: int | None = None
        self.supervisor_seen = 0.0
        #: HB_SUPERVISOR starts and stops a gated run: taken only when its ALIVE_CNT
        #: moves on (``bus.counter``), a refused one counted here, not in ``rejected``
        self.supervisor_counter = RollingCounter("HB_SUPERVISOR ALIVE_CNT") \
            if cfg.bus.counter_check else None
        self.frames_in = 0
        self.rejected = 0
        self._first_echo: dict[int, dict[int, float]] = {}  # tick_lo -> axis -> arrival
        self._cmd: dict[int, tuple[str, str]] = {}
        for axis in (1, 2):
            split = sm.split(f"command_ax{axis}")
            assert split is not None
            self._cmd[axis] = split
        self._seq = 0
        self.superseded = 0  # older frames of an id a newer valid frame replaced, never decoded
        self.ignored = 0  # frames of ids the controller does not read (other nodes' traffic)
        # the ids whose frames the controller reads (others are not decoded)
        pos = [sm.split(f"position_ax{a}") for a in (1, 2)]
        self.position_ids = [codec.frame_id(p[0]) for p in pos if p is not None]
        self.wanted_ids = {codec.frame_id(name) for name in self._by_msg}
        for hb in (sm.emulator_heartbeat, sm.supervisor_heartbeat):
            if hb:
                self.wanted_ids.add(codec.frame_id(hb))
        # the ids this controller sends: any of them received is another node's
        own = [sm.split(r) for r in ("command_ax1", "command_ax2", "tick")]
        self.own_ids = {codec.frame_id(p[0]) for p in own if p is not None} | {
            codec.frame_id(n) for n in (sm.controller_heartbeat, sm.status, sm.deadzone_ax1,
                                        sm.deadzone_ax2) if n}
        self.own_id_frames = 0  # valid frames of those ids received (check_own)
        self._plans()

    # ------------------------------------------------------------------ in

    def check_own(self, msg: can.Message) -> bool:
        """True (and counted in ``own_id_frames``) if ``msg`` is a valid frame of an
        id this controller sends: a bus never delivers a node's own frames
        (receive_own_messages is off), so another node sends it (a second
        controller left on the bus). Never decoded into the cache."""
        if msg.is_extended_id or msg.arbitration_id not in self.own_ids:
            return False
        if self.codec.try_decode(msg) is None:
            return False
        self.own_id_frames += 1
        return True

    def receive(self, msg: can.Message) -> bool:
        """A frame off the bus, for both clocks: one of an id the controller does
        not read (other nodes' traffic, any 29-bit id) is counted as ignored and
        never decoded, so it can never count towards ``FAULT_DECODE``; the others
        go to :meth:`handle`. True if it was decoded into the cache."""
        if msg.is_extended_id or msg.arbitration_id not in self.wanted_ids:
            self.ignored += 1
            self.check_own(msg)
            return False
        return self.handle(msg)

    def handle(self, msg: can.Message) -> bool:
        """Decode ``msg`` into the cache; False if the codec refused it (counted)."""
        d = self.codec.try_decode(msg)
        if d is None:
            self.rejected += 1
            return False
        self.frames_in += 1
        roles = self._by_msg.get(d.name)
        if roles is not None:
            self._readings(d, roles, msg.timestamp)
        elif d.name == self.cfg.signals.emulator_heartbeat:
            rig = self.rig_heartbeat
            if rig is None:
                self.emulator_state = int(d.raw.get("STATE", 0))
                self.emulator_fault = int(d.raw.get("FAULT_CODE", 0))
            else:
                self.emulator_state = int(d.raw[rig.state])
                self.emulator_fault = int(d.raw[rig.fault]) if rig.fault else 0
                self.rig_ok = self.emulator_state in rig.ok and self.emulator_fault == 0
            self.emulator_seen = time.monotonic()
        elif d.name == self.cfg.signals.supervisor_heartbeat:
            counter = self.supervisor_counter
            if counter is not None and "ALIVE_CNT" in d.raw:
                ok, line = counter.check(int(d.raw["ALIVE_CNT"]))
                if line is not None and self.log is not None:
                    self.log.write(f"controller: {line}\n")
                    self.log.flush()
                if not ok:
                    return True  # decoded (no decode error), not acted on
            self.supervisor_state = int(d.raw.get("STATE", 0))
            self.supervisor_seen = time.monotonic()
        return True

    def _readings(self, d: Decoded, roles: list[_Role], arrival: float) -> None:
        echo: int | None = None
        for r in roles:
            if r.role.startswith(("position_tick", "pressure_tick")):
                echo = int(d.raw[r.signal])
        for r in roles:
            if r.role == "reset":
                pressed = float(d.values[r.signal]) != 0.0
                if pressed and not self._reset_level:
                    self.reset_requests += 1
                self._reset_level = pressed
            elif not r.role.startswith(("position_tick", "pressure_tick")):
                old = self.readings.get(r.role)
                fresh = arrival
                if (echo is not None and echo < HOLD_TICK and old is not None
                        and old.echo == echo):
                    fresh = old.fresh
                value = float(d.values[r.signal])
                lin = self._si.get(r.role)
                if lin is not None:  # the DBC's unit to SI (twinrig.dbc's are SI already)
                    value = value * lin.factor + lin.offset
                self.readings[r.role] = Reading(value, echo, arrival, fresh)
                if echo is not None and r.role.startswith("position_ax"):
                    axis = int(r.role[-1])
                    self._first_echo.setdefault(echo, {}).setdefault(axis, arrival)

    def position(self, axis: int) -> Reading | None:
        return self.readings.get(f"position_ax{axis}")

    def reference(self) -> tuple[Reading, Reading] | None:
        """The latest reference (scenario ``bus``): (axis 1's, axis 2's), the same
        reading twice when one signal is both axes'; ``None`` until it came."""
        common = self.readings.get("reference")
        if common is not None:
            return common, common
        r1, r2 = self.readings.get("reference_ax1"), self.readings.get("reference_ax2")
        return None if r1 is None or r2 is None else (r1, r2)

    def pressure(self, name: str) -> float:
        r = self.readings.get(name)
        return math.nan if r is None else r.value

    def answered(self, tick_lo: int) -> bool:
        """Both positions (and pressures, if mapped) reflect the command of ``tick_lo``."""
        roles = ["position_ax1", "position_ax2"]
        if self.has_pressure_echo:
            roles += ["p1_ax1", "p1_ax2"]
        for role in roles:
            r = self.readings.get(role)
            if r is None or r.echo != tick_lo:
                return False
        return True

    def answer_arrival(self, tick_lo: int) -> float | None:
        """When the first samples of both axes reflecting ``tick_lo`` arrived."""
        got = self._first_echo.get(tick_lo)
        if got is None or len(got) < 2:
            return None
        return max(got.values())

    def forget_echo(self, tick_lo: int) -> None:
        self._first_echo.pop(tick_lo, None)
        if len(self._first_echo) > 64:  # answers that never completed
            for key in list(self._first_echo)[:-8]:
                del self._first_echo[key]

    # ------------------------------------------------------------------ out

    def _plans(self) -> None:
        """What the 5 ms path encodes, worked out once: per command frame the
        template (constants in place), the code window, the unit's map and the
        extras filled per period; the tick frame's."""
        sm, codec = self.cfg.signals, self.codec
        self._cmd_plan: dict[int, _CommandPlan] = {}
        for axis in (1, 2):
            name, sig = self._cmd[axis]
            template = dict.fromkeys(codec.signal_names(name), 0)
            extras = self.plan.extras.get(axis, ())
            for e in extras:
                if e.kind == "constant":
                    template[e.signal] = e.raw
            checks = [e for e in extras if e.kind == "checksum"]
            self._cmd_plan[axis] = _CommandPlan(
                name, template, sig, self._code_window(name, sig),
                self._si.get(f"command_ax{axis}"),
                tuple(e for e in extras if e.kind in ("alive", "tick", "enable")),
                (checks[0], codec.frame_id(name)) if checks else None)
        self._tick_plan: tuple[str, dict[str, int], str, int] | None = None
        split = sm.split("tick")
        if split is not None:
            name, sig = split
            template = dict.fromkeys(codec.signal_names(name), 0)
            per = sm.split("tick_period_us")
            if per is not None and per[0] == name:
                template[per[1]] = round(self.cfg.timing.period_s * 1e6)
            self._tick_plan = (name, template, sig, codec.scaling(name, sig).raw_max)
        self._hb_template: dict[str, int] = {}
        self._hb_dynamic: tuple[Extra, ...] = ()  # alive (its own and extras'), enable
        self._hb_checksum: tuple[Extra, int] | None = None
        out = self.plan.heartbeat_out
        if out is not None:
            self._hb_template = dict.fromkeys(codec.signal_names(out.message), 0)
            for e in out.extras:
                if e.kind == "constant":
                    self._hb_template[e.signal] = e.raw
                elif e.kind == "checksum":
                    self._hb_checksum = (e, codec.frame_id(out.message))
            self._hb_dynamic = tuple(e for e in (out.alive, *out.extras)
                                     if e is not None and e.kind in ("alive", "enable"))

    def _code_window(self, name: str, sig: str) -> tuple[int, int, float, float]:
        """(lowest code, highest code, factor, offset) of a command signal."""
        sc = self.codec.scaling(name, sig)
        lo, hi = raw_window(sc)
        return lo, hi, sc.factor, sc.offset

    def command_messages(self, v1: float, v2: float, tick: int) -> list[can.Message]:
        out = []
        self._seq += 1
        seq = self._seq
        on = self.driving
        for axis, volts in ((1, v1), (2, v2)):
            plan = self._cmd_plan[axis]
            raw = plan.template.copy()
            if plan.si is not None:  # volts to the DBC's unit (a % of the full scale...)
                volts = plan.si.from_si(0.0 if volts != volts else volts)
            raw[plan.signal] = _to_code(plan.window, volts)
            _fill(raw, plan.dynamic, seq, tick, on)
            out.append(_checked(self.codec.encode(plan.name, raw, scaling=False),
                                plan.checksum))
        return out

    def command_volts(self, volts: float, axis: int = 1) -> float:
        """The voltage the code sent for ``volts`` stands for (DBC scaling and unit)."""
        plan = self._cmd_plan[axis]
        physical = volts if plan.si is None else plan.si.from_si(volts)
        sent = self.codec.scaling(plan.name, plan.signal).to_physical(
            _to_code(plan.window, physical))
        return sent if plan.si is None else plan.si.to_si(sent)

    def tick_message(self, k: int) -> can.Message | None:
        plan = self._tick_plan
        if plan is None:
            return None
        name, template, sig, mask = plan
        raw = template.copy()
        raw[sig] = k & mask
        return self.codec.encode(name, raw, scaling=False)

    def rig_heartbeat_text(self) -> str:
        """The rig heartbeat's last state and fault, by the DBC's names."""
        rig = self.rig_heartbeat
        if rig is None or self.emulator_state is None:
            return "no rig heartbeat"
        names = self.codec.choices(rig.message, rig.state)
        return rig.describe(self.emulator_state, self.emulator_fault, names)

    def heartbeat(self, state: str, alive: int, fault: int = 0) -> can.Message | None:
        self.driving = state == "RUNNING"
        name = self.cfg.signals.controller_heartbeat
        if not name:
            return None
        out = self.plan.heartbeat_out
        if out is None:
            return self.codec.encode(name, {"STATE": int(ProcessState[state]),
                                            "ALIVE_CNT": alive & 0xFF, "FAULT_CODE": fault},
                                     scaling=False)
        raw = self._hb_template.copy()
        raw[out.state] = out.states[state]
        if out.fault:
            raw[out.fault] = min(fault, out.fault_max)  # any fault reads non-zero
        _fill(raw, self._hb_dynamic, alive, 0, self.driving)
        return _checked(self.codec.encode(name, raw, scaling=False), self._hb_checksum)

    def status(self, sync: str, sync_err_m: float, tick: int) -> can.Message | None:
        name = self.cfg.signals.status
        if not name:
            return None
        mode = {"none": SyncMode.NONE, "pid": SyncMode.PID, "ladrc": SyncMode.LADRC}[sync]
        err = min(max(sync_err_m, -8.388608), 8.388607) if sync_err_m == sync_err_m else 0.0
        return self.codec.encode(name, {"MODE": int(mode), "SYNC_ERR": err,
                                        "TICK_LO": tick & 0xFFFF})

    def deadzone(self, axis: int, delta: tuple[float, ...]) -> can.Message | None:
        name = getattr(self.cfg.signals, f"deadzone_ax{axis}")
        if not name:
            return None
        vals = [min(max(round(v, 3), -32.768), 32.767) if v == v else 0.0 for v in delta]
        return self.codec.encode(name, dict(zip(("M_R", "M_R_B_R", "M_L", "M_L_B_L"), vals,
                                                strict=True)))


def _fill(raw: dict[str, int], dynamic: tuple[Extra, ...], n: int, tick: int,
          on: bool) -> None:
    """The per-frame extras into ``raw``: an ``"alive"`` counter's ``n``-th value, the
    tick echo, ``"enable"`` (``lo``/``hi``: the raw of 0 and of 1)."""
    for e in dynamic:
        if e.kind == "alive":
            raw[e.signal] = count_raw(e, n)
        elif e.kind == "tick":
            raw[e.signal] = count_raw(e, tick)
        else:
            raw[e.signal] = e.hi if on else e.lo


def _checked(msg: can.Message, checksum: tuple[Extra, int] | None) -> can.Message:
    """``msg`` with its declared checksum byte filled (the signal, the frame id)."""
    if checksum is not None:
        e, frame_id = checksum
        msg.data[e.byte] = checksum_byte(e, frame_id, msg.data)
    return msg


def _to_code(window: tuple[int, int, float, float], physical: float) -> int:
    """The DAQ policy on the command side: nearest code, clamped to the signal's
    range (NaN: the code of 0 V, spool centred)."""
    lo_raw, hi_raw, factor, offset = window
    if physical != physical:
        physical = 0.0
    raw = round((physical - offset) / factor)
    return lo_raw if raw < lo_raw else (hi_raw if raw > hi_raw else int(raw))


