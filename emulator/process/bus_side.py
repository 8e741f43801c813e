"""The emulator's bus sides: CAN frames to the typed frames of the core
(``bus.messages``) and back: the only part of the process that knows the DBC.

- :class:`TwinrigSide`: ``bus/twinrig.dbc``, where the typed frames are the
  messages (raw ADC counts and DAC codes, as the paper's DAQ cards). PLC_DO
  switches the pumps, the unloading valves and the amplifiers: besides its
  CRC-8 (the codec's) its ``SCAN_CNT`` must move on (``bus.counter``); a frame
  whose counter does not is refused (the PLC I/O keeps the last good image; its
  I/O watchdog runs out when no good one comes), counted (``refused_counter``)
  and said once in the log when the refusals start and when they end.
- :class:`VendorSide`: the rig presented through another DBC and the signal map
  (config ``[signals]``, worked out by :func:`runtime.signalplan.resolve`,
  the same plan the controller encodes with). Out: the positions (and the
  pressures, where mapped) in the DBC's units and layout, the other signals
  of those messages as declared (constants, alive counters, checksums). In:
  the valve commands, in the DBC's unit (V, mV, % of ``command_full_scale_v``),
  checked as an amplifier with a CAN interface checks them: a declared
  checksum must match, the alive counter must move on by 1 (or 2: one frame
  lost), a declared constant must hold its value. A command that fails is
  ignored (the amplifier keeps its last good one until the command watchdog
  centres the spool: ``[emulator] command_timeout_s``), said once in the log
  when it starts and ends and counted. A mapped ``"enable"`` signal at 0 is a
  0 V command (a disabled amplifier centres its spool). The tick (lockstep)
  and the heartbeats only where their roles are mapped.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TextIO

import can

from bus.codec import Codec
from bus.counter import RollingCounter
from bus.decoded import Decoded, SignalScaling
from bus.messages import (
    HOLD_TICK,
    NO_TICK,
    AdcPressures,
    AdcSample,
    Axis,
    DacCommand,
    Frame,
    Heartbeat,
    PlcOutputs,
    Process,
    ProcessState,
    Tick,
    from_decoded,
)
from emulator.daq import dac_code, position_from_counts, pressure_from_counts
from runtime.config import Config
from runtime.signalplan import (
    SAMPLE_ROLES,
    Extra,
    alive_step,
    checksum_byte,
    checksum_ok,
    count_raw,
    raw_window,
    resolve,
)
from runtime.units import IDENTITY, Linear

#: An alive counter may move on by this much (2: one command frame lost).
ALIVE_MAX_STEP = 2
#: A vendor DBC without a cycle time on its position message: samples every 5 ms.
DEFAULT_SAMPLE_CYCLE_S = 0.005


class TwinrigSide:
    """``bus/twinrig.dbc``: each typed frame is one of its messages (PLC_DO's counter
    checked: the module docstring)."""

    def __init__(self, codec: Codec, log: TextIO | None = None,
                 check_counter: bool = True) -> None:
        self.codec = codec
        self.log = log
        self.plc_do = RollingCounter("PLC_DO SCAN_CNT") if check_counter else None

    def decode(self, msg: can.Message) -> Frame | None:
        """The typed frame of ``msg``, or None when the codec refuses it or PLC_DO's
        counter does not move on."""
        d = self.codec.try_decode(msg)
        if d is None:
            return None
        frame = from_decoded(d)
        if isinstance(frame, PlcOutputs) and self.plc_do is not None:
            ok, line = self.plc_do.check(frame.scan_cnt)
            if line is not None and self.log is not None:
                self.log.write(f"emulator: {line}\n")
                self.log.flush()
            if not ok:
                return None
        return frame

    def encode(self, frames: Sequence[Frame]) -> list[can.Message]:
        return [r.to_message(self.codec) for r in frames]

    def counters(self) -> dict[str, int]:
        return {} if self.plc_do is None else {"refused_counter": self.plc_do.refused}

    def ignored(self, msg: can.Message) -> bool:
        """``msg`` was not refused but not meant for the emulator (never here: twinrig's
        DBC is the whole bus contract)."""
        return False


# --------------------------------------------------------------------------- vendor DBC


@dataclass(frozen=True)
class _Command:
    axis: Axis
    name: str
    signal: str
    si: Linear
    alive: Extra | None
    enable: Extra | None
    constants: tuple[Extra, ...]
    checksum: Extra | None


@dataclass(frozen=True)
class _Field:
    signal: str
    role: str
    window: tuple[int, int]
    scaling: SignalScaling
    si: Linear


@dataclass
class _Sample:
    name: str
    frame_id: int
    fields: tuple[_Field, ...]
    template: dict[str, int]
    alive: tuple[Extra, ...]
    checksum: Extra | None
    sent: int = 0


@dataclass
class _AxisIn:
    alive: int | None = None
    refusing: str = ""  # why its commands are ignored now ("": accepted)
    refused_run: int = 0
    enabled: bool | None = None


@dataclass
class VendorCounters:
    refused_checksum: int = 0
    refused_alive: int = 0
    refused_constant: int = 0
    refused_enable: int = 0
    disabled_commands: int = 0
    ignored: int = 0  # frames of ids the emulator does not read


@dataclass
class VendorSide:
    """The rig through a vendor DBC and the signal map (see the module docstring)."""

    cfg: Config
    codec: Codec
    log: TextIO
    lockstep: bool = False
    counts: VendorCounters = field(default_factory=VendorCounters)

    def __post_init__(self) -> None:
        sm, codec = self.cfg.signals, self.codec
        errors: list[str] = []
        plan = resolve(sm, codec, errors, self.cfg.source, emulator=True)
        if errors:  # load_config(process="emulator") refused these; a hand-built Config may not
            raise ValueError(errors[0])
        self._commands: dict[int, _Command] = {}
        axes: tuple[Axis, Axis] = (1, 2)
        for axis in axes:
            split = sm.split(f"command_ax{axis}")
            assert split is not None
            extras = plan.extras.get(axis, ())

            def one(kind: str, extras: tuple[Extra, ...] = extras) -> Extra | None:
                found = [e for e in extras if e.kind == kind]
                return found[0] if found else None

            self._commands[codec.frame_id(split[0])] = _Command(
                axis, split[0], split[1], plan.scalings.get(f"command_ax{axis}", IDENTITY),
                one("alive"), one("enable"),
                tuple(e for e in extras if e.kind == "constant"), one("checksum"))
        self._axes = {1: _AxisIn(), 2: _AxisIn()}
        self._pair = 0
        self._in_pair: set[int] = set()
        self._tick: tuple[int, str] | None = None
        self._tick_k = -1  # lockstep: the newest TICK, unwrapped
        split = sm.split("tick")
        if split is not None:
            self._tick = (codec.frame_id(split[0]), split[1])
            self._tick_mod = codec.scaling(*split).raw_max + 1
        self._controller_hb = codec.frame_id(sm.controller_heartbeat) \
            if sm.controller_heartbeat else None
        self._samples = self._sample_plans(plan.scalings, plan.samples)
        self._si: dict[str, float] = {}  # role -> its newest SI value
        self._echo: dict[str, int] = {}  # tick role -> the newest tick echoed
        self.has_pressures = any(f.role.startswith(("p1_", "p2_"))
                                 for s in self._samples for f in s.fields)
        self._hb = self._heartbeat_plan()

    # ------------------------------------------------------------------ in

    def decode(self, msg: can.Message) -> Frame | None:
        """The typed frame a vendor frame stands for: a command (checked; None when the
        amplifier would ignore it), the tick, the controller's heartbeat; None for
        every other frame (counted as ignored, never decoded)."""
        if msg.is_extended_id:
            self.counts.ignored += 1
            return None
        cmd = self._commands.get(msg.arbitration_id)
        if cmd is not None:
            d = self.codec.try_decode(msg)
            return None if d is None else self._command(cmd, d, msg)
        if self._tick is not None and msg.arbitration_id == self._tick[0]:
            d = self.codec.try_decode(msg)
            return None if d is None else self._on_tick(int(d.raw[self._tick[1]]))
        if msg.arbitration_id == self._controller_hb:
            d = self.codec.try_decode(msg)
            if d is None:
                return None
            try:
                state = ProcessState(int(d.raw.get("STATE", 0)))
            except ValueError:
                return None
            return Heartbeat(Process.CONTROLLER, state, int(d.raw.get("ALIVE_CNT", 0)) & 0xFF,
                             int(d.raw.get("FAULT_CODE", 0)) & 0xFF)
        self.counts.ignored += 1
        return None

    def _on_tick(self, raw: int) -> Tick:
        # the signal may be narrower than twinrig's 32-bit count: unwrap it
        k = self._tick_k
        k = raw if k < 0 else k + (raw - k) % self._tick_mod
        self._tick_k = k
        return Tick(k, round(self.cfg.timing.period_s * 1e6))

    def _command(self, cmd: _Command, d: Decoded, msg: can.Message) -> DacCommand | None:
        ax = self._axes[cmd.axis]
        raw = d.raw
        why = ""
        if cmd.checksum is not None and not checksum_ok(cmd.checksum, msg.arbitration_id,
                                                         msg.data):
            why = f"checksum {cmd.checksum.signal} wrong"
            self.counts.refused_checksum += 1
        if not why and cmd.alive is not None:
            now = int(raw[cmd.alive.signal])
            before, ax.alive = ax.alive, now
            if before is not None:
                step = alive_step(cmd.alive, before, now)
                if not 1 <= step <= ALIVE_MAX_STEP:
                    why = (f"alive counter {cmd.alive.signal} stuck at {now}" if step == 0
                           else f"alive counter {cmd.alive.signal} jumped {before} -> {now}")
                    self.counts.refused_alive += 1
        if not why:
            for e in cmd.constants:
                if raw[e.signal] != e.raw:
                    why = f"{e.signal} = {raw[e.signal]}, not the declared {e.raw}"
                    self.counts.refused_constant += 1
                    break
        enabled = True
        if not why and cmd.enable is not None:
            value = int(raw[cmd.enable.signal])
            if value not in (cmd.enable.lo, cmd.enable.hi):
                why = f"{cmd.enable.signal} = {value}, neither 0 nor 1"
                self.counts.refused_enable += 1
            enabled = value == cmd.enable.hi
        if why != ax.refusing:
            self._say_refusal(cmd.axis, ax, why)
        if why:
            ax.refused_run += 1
            return None
        if enabled != ax.enabled and cmd.enable is not None:
            self.log.write(f"emulator: axis {cmd.axis} amplifier "
                           f"{'enabled' if enabled else 'disabled'} by {cmd.enable.signal}"
                           f"{'' if enabled else ': spool centred (0 V)'}\n")
            self.log.flush()
        ax.enabled = enabled
        volts = cmd.si.to_si(float(d.values[cmd.signal])) if enabled else 0.0
        if not enabled:
            self.counts.disabled_commands += 1
        seq = 0 if cmd.alive is None else int(raw[cmd.alive.signal])
        return DacCommand(cmd.axis, dac_code(volts), seq & 0xFF, self._tick_lo(cmd.axis))

    def _say_refusal(self, axis: int, ax: _AxisIn, why: str) -> None:
        if why:
            self.log.write(f"emulator: axis {axis} command ignored: {why} (the spool is "
                           f"centred when no valid command came for "
                           f"{self.cfg.emulator.command_timeout_s * 1e3:.0f} ms)\n")
        else:
            self.log.write(f"emulator: axis {axis} commands valid again "
                           f"({ax.refused_run} ignored: {ax.refusing})\n")
            ax.refused_run = 0
        self.log.flush()
        ax.refusing = why

    def _tick_lo(self, axis: int) -> int:
        """The tick a command belongs to. Lockstep: the TICK before it (a controller
        sends a period's TICK first); realtime: the period counted on arrival (a
        second command of an axis starts the next one), so that both axes' commands
        of a period carry the same tick, as the core expects."""
        if self.lockstep:
            return NO_TICK if self._tick_k < 0 else self._tick_k & 0xFFFF
        if axis in self._in_pair:
            self._pair = (self._pair + 1) % HOLD_TICK
            self._in_pair.clear()
        self._in_pair.add(axis)
        return self._pair

    # ------------------------------------------------------------------ out

    def _sample_plans(self, scalings: Mapping[str, Linear],
                      extras: Mapping[str, tuple[Extra, ...]]) -> list[_Sample]:
        sm, codec = self.cfg.signals, self.codec
        by_msg: dict[str, list[_Field]] = {}
        for role in SAMPLE_ROLES:
            split = sm.split(role)
            if split is None:
                continue
            sc = codec.scaling(*split)
            by_msg.setdefault(split[0], []).append(
                _Field(split[1], role, raw_window(sc), sc, scalings.get(role, IDENTITY)))
        out = []
        for name, fields_ in by_msg.items():
            template = {s: raw_window(codec.scaling(name, s))[0] for s in codec.signal_names(name)}
            mine: tuple[Extra, ...] = extras.get(name, ())
            for e in mine:
                if e.kind == "constant":
                    template[e.signal] = e.raw
            checks = [e for e in mine if e.kind == "checksum"]
            out.append(_Sample(name, codec.frame_id(name), tuple(fields_), template,
                               tuple(e for e in mine if e.kind == "alive"),
                               checks[0] if checks else None))
        return out

    def _heartbeat_plan(self) -> tuple[str, dict[str, int]] | None:
        name = self.cfg.signals.emulator_heartbeat
        if not name:
            return None
        return name, {s: raw_window(self.codec.scaling(name, s))[0]
                      for s in self.codec.signal_names(name)}

    def sample_cycle_ticks(self) -> int:
        """1 ms ticks between two sample frames of each message."""
        s = self.cfg.emulator.sample_cycle_s
        if s == 0.0:
            pos = self.cfg.signals.split("position_ax1")
            dbc = self.codec.cycle_time_s(pos[0]) if pos is not None else None
            s = dbc if dbc else DEFAULT_SAMPLE_CYCLE_S
        return max(1, round(s / 0.001))

    def encode(self, frames: Sequence[Frame]) -> list[can.Message]:
        """The vendor messages for what the core sends: each sample message that
        carries a value of ``frames`` (its other roles at their newest values), the
        heartbeat where mapped; the rest (PLC inputs) has no place on this bus."""
        touched: set[str] = set()
        out: list[can.Message] = []
        for f in frames:
            if isinstance(f, AdcSample):
                self._si[f"position_ax{f.axis}"] = position_from_counts(f.pos_counts)
                self._echo[f"position_tick_ax{f.axis}"] = f.tick_lo
                touched |= {f"position_ax{f.axis}", f"position_tick_ax{f.axis}"}
            elif isinstance(f, AdcPressures):
                self._si[f"p1_ax{f.axis}"] = pressure_from_counts(f.p1_counts)
                self._si[f"p2_ax{f.axis}"] = pressure_from_counts(f.p2_counts)
                self._echo[f"pressure_tick_ax{f.axis}"] = f.tick_lo
                touched |= {f"p1_ax{f.axis}", f"p2_ax{f.axis}", f"pressure_tick_ax{f.axis}"}
            elif isinstance(f, Heartbeat) and self._hb is not None:
                name, template = self._hb
                raw = dict(template)
                for sig, v in (("STATE", int(f.state)), ("FAULT_CODE", f.fault_code),
                               ("ALIVE_CNT", f.alive_cnt)):
                    if sig in raw:
                        raw[sig] = v
                out.append(self.codec.encode(name, raw, scaling=False))
        for s in self._samples:
            if any(fl.role in touched for fl in s.fields):
                out.append(self._sample_message(s))
        return out

    def _sample_message(self, s: _Sample) -> can.Message:
        raw = dict(s.template)
        for fl in s.fields:
            lo, hi = fl.window
            if "tick" in fl.role:
                echo = self._echo.get(fl.role, NO_TICK)
                raw[fl.signal] = lo + echo % (hi - lo + 1)
                continue
            si = self._si.get(fl.role, math.nan)
            if si != si:
                raw[fl.signal] = lo
                continue
            r = round(fl.scaling.to_raw(fl.si.from_si(si)))
            raw[fl.signal] = lo if r < lo else (hi if r > hi else r)
        for e in s.alive:
            raw[e.signal] = count_raw(e, s.sent)
        s.sent += 1
        msg = self.codec.encode(s.name, raw, scaling=False)
        if s.checksum is not None:
            msg.data[s.checksum.byte] = checksum_byte(s.checksum, s.frame_id, msg.data)
        return msg

    def counters(self) -> dict[str, int]:
        return dict(vars(self.counts))

    def ignored(self, msg: can.Message) -> bool:
        """``msg`` is another node's traffic (an id the emulator does not read), not a
        refused frame."""
        return msg.is_extended_id or (
            msg.arbitration_id not in self._commands and msg.arbitration_id not in (
                self._controller_hb, None if self._tick is None else self._tick[0]))
