"""The supervisor's bus side: frames in to the scan's input image, the scan's
outputs to frames (PLC_DO, HB_SUPERVISOR), through the codec: the only part of
the process that knows the DBC. Each scan steps the pure sequence
(:mod:`supervisor.state_machine`, :mod:`supervisor.interlocks`: the
supervisor's core) on that image.

The frames the interlocks act on are taken only when their counter moves on
(``bus.counter``), besides their CRC-8 (the codec's): PLC_DI (``SCAN_CNT``: the
DI image), HB_CONTROLLER (``ALIVE_CNT``: the controller's state and fault code;
its age is refreshed by an accepted one only) and CTRL_STATUS (``TICK_LO``, the
controller's period, up to 64 periods on; the hold before a run carries no
count). A refused frame changes nothing (the last good image stays), is
counted in ``rejected`` and ``refused_counter``, and said once in the log when
the refusals start and when they end."""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can

from bus.codec import Codec
from bus.counter import RollingCounter
from bus.decoded import Decoded
from bus.messages import (
    HOLD_TICK,
    NO_TICK,
    AdcPressures,
    AdcSample,
    CtrlStatus,
    DacCommand,
    DeadZoneEstimate,
    Heartbeat,
    PlcInputs,
    PlcOutputs,
    Process,
    ProcessState,
    SupervisorState,
    from_decoded,
)
from supervisor.canopen_watch import CanopenWatch
from supervisor.inputs import SupervisorInputs
from supervisor.interlocks import ALARM_NAMES
from supervisor.plausibility import SensorWatch
from supervisor.process.bus_watch import BusWatch
from supervisor.process.config import SupervisorProcessConfig
from supervisor.state_machine import (
    Command,
    SupervisorOutputs,
    SupervisorStateMachine,
)
from supervisor.telemetry import (
    AxisTelemetry,
    CanopenNodeTelemetry,
    Telemetry,
    TimingTelemetry,
)

log = logging.getLogger("twinrig.supervisor")

# ---------------------------------------------------------------------------- the node


@dataclass
class _Seen:
    t_s: float = -math.inf


#: Messages whose handling only sets a latest value: read once a scan, the newest.
_LATEST = ("PLC_DI", "ADC_AX1", "ADC_AX2", "ADC_P_AX1", "ADC_P_AX2", "CTRL_STATUS",
           "CTRL_DZ_AX1", "CTRL_DZ_AX2", "DAC_CMD_AX1", "DAC_CMD_AX2")
#: Messages the supervisor does not read (the controller's ticks, its own frames).
_IGNORED = ("TICK", "PLC_DO", "HB_SUPERVISOR")


class BusSupervisor:
    """Frames in, one scan, frames out; no sockets of its own (``recv``/``send`` are given)."""

    def __init__(self, cfg: SupervisorProcessConfig, codec: Codec,
                 recv: Callable[[], can.Message | None], send: Callable[[can.Message], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.codec = codec
        self.machine = SupervisorStateMachine(cfg.sequence)
        self._recv = recv
        self._send = send
        self._clock = clock
        self.di = PlcInputs()
        self._hb = {Process.EMULATOR: _Seen(), Process.CONTROLLER: _Seen()}
        self.controller_state: ProcessState | None = None
        self.controller_fault_code = 0
        self._fault_in_scan = False
        self.sync_error_m: float | None = None
        # the supervisor's own reading of the positions, and their plausibility
        self.position_m: dict[int, float | None] = {1: None, 2: None}
        self._sample_cnt: dict[int, int | None] = {1: None, 2: None}
        self._reading_t = {1: -math.inf, 2: -math.inf}
        self.watch = {a: SensorWatch(cfg.sequence.plausibility) for a in (1, 2)}
        self._axis = {1: AxisTelemetry(), 2: AxisTelemetry()}
        self.valve_v: dict[int, float] = {1: NAN, 2: NAN}  # the newest command seen per axis
        #: The control loop's timing as seen from here (for the HMI; None = not watched).
        self.bus_watch = BusWatch(cfg.controller_period_s) if cfg.hmi.enabled else None
        #: The CANopen network, listened to (``[canopen] enabled``; None otherwise).
        self.canopen = (CanopenWatch(dict(cfg.canopen_nodes), cfg.canopen_heartbeat_timeout_s)
                        if cfg.canopen_nodes else None)
        self.frames_in = 0
        self.rejected = 0  # unknown or malformed (the codec's stats say which)
        self.superseded = 0  # a newer valid frame of the same id came in the same scan
        self.ignored = 0  # frames the supervisor does not read (commands, ticks)
        self.frames_out = 0
        self.counters: dict[str, RollingCounter] = {} if not cfg.counter_check else {
            "PLC_DI": RollingCounter("PLC_DI SCAN_CNT"),
            "HB_CONTROLLER": RollingCounter("HB_CONTROLLER ALIVE_CNT"),
            "CTRL_STATUS": RollingCounter("CTRL_STATUS TICK_LO", max_step=64,
                                          modulo=1 << 16)}
        ids = {n: codec.frame_id(n) for n in codec.message_names}
        # read once a scan, the newest valid frame: each only sets the latest value
        self._latest_ids = {ids[n] for n in _LATEST if n in ids}
        self._ignored_ids = {ids[n] for n in _IGNORED if n in ids}
        self._cmd_id = ids.get("DAC_CMD_AX1")
        self._sample_id = ids.get("ADC_AX1")
        self.inputs = SupervisorInputs()
        self._last_do: PlcOutputs | None = None
        self._t_hb = -math.inf
        self._alive = 0
        #: Called once with the controller's period counter from its first
        #: CTRL_STATUS of a run (a fault run's clock anchors on it: run time 0
        #: is the controller's period 0).
        self.on_run_tick: Callable[[int], None] | None = None

    # ---- in ----
    def drain(self) -> None:
        """Everything received since the last scan. Per id of ``_LATEST`` only the
        newest frame the codec accepts is decoded (older ones are ``superseded``; a
        refused newer one does not hide a valid older one); the commands and ticks
        are not read (``ignored``); heartbeats and the rest in arrival order."""
        frames: list[can.Message] = []
        while (msg := self._recv()) is not None:
            frames.append(msg)
        if not frames:
            return
        decoded = self._watch(frames) if self.bus_watch is not None else {}
        chosen: dict[int, tuple[int, Decoded]] = {}  # id -> (index, its decoding)
        skip: set[int] = set()
        co = self.canopen
        for i in range(len(frames) - 1, -1, -1):
            msg = frames[i]
            fid = msg.arbitration_id
            if msg.is_extended_id:
                continue
            if co is not None and fid in co.ids:  # in arrival order, below
                skip.add(i)
                continue
            if fid in self._ignored_ids:
                self.ignored += 1
                skip.add(i)
            elif fid in self._latest_ids:
                skip.add(i)
                if fid in chosen:
                    self.superseded += 1
                    continue
                d = decoded[i] if i in decoded else self.codec.try_decode(msg)
                if d is None:
                    self.rejected += 1
                else:
                    chosen[fid] = (i, d)
        newest = {i: d for i, d in chosen.values()}
        if co is not None:
            t = self._clock()
            for msg in frames:
                if not msg.is_extended_id:
                    co.frame(msg.arbitration_id, bytes(msg.data), t)
        for i, msg in enumerate(frames):
            if i in newest:
                self._apply(newest[i], self._clock())
            elif i not in skip:
                self.handle(msg, self._clock())

    def _watch(self, frames: Sequence[can.Message]) -> dict[int, Decoded | None]:
        """Every frame to the bus watch; axis 1's commands and samples with their TICK_LO
        (decoded here, once: the scan reuses the newest, returned by index)."""
        watch = self.bus_watch
        assert watch is not None
        decoded: dict[int, Decoded | None] = {}
        for i, msg in enumerate(frames):
            watch.frame(msg, msg.timestamp)
            fid = msg.arbitration_id
            if (fid == self._cmd_id or fid == self._sample_id) and not msg.is_extended_id:
                d = decoded[i] = self.codec.try_decode(msg)
                if d is None:
                    continue
                tick = int(d.raw["TICK_LO"])
                if fid == self._cmd_id:
                    watch.command(tick, msg.timestamp)
                else:
                    watch.sample(tick, msg.timestamp)
        return decoded

    def handle(self, msg: can.Message, t_s: float) -> None:
        d = self.codec.try_decode(msg)
        if d is None:
            self.rejected += 1
            return
        self._apply(d, t_s)

    def _apply(self, d: Decoded, t_s: float) -> None:
        try:
            rec = from_decoded(d)
        except (KeyError, ValueError):  # a frame of the DBC without a record, or a bad enum
            self.frames_in += 1
            self.rejected += 1
            return
        if not self._moves_on(rec):
            self.rejected += 1
            return
        self.frames_in += 1
        if isinstance(rec, PlcInputs):
            self.di = rec
        elif isinstance(rec, Heartbeat) and rec.process in self._hb:
            self._hb[rec.process].t_s = t_s
            if rec.process is Process.CONTROLLER:
                assert isinstance(rec.state, ProcessState)
                self.controller_state = rec.state
                self.controller_fault_code = rec.fault_code
                # a FAULT heartbeat followed by a cleared one within one scan still counts
                self._fault_in_scan |= rec.state is ProcessState.FAULT or rec.fault_code != 0
        elif isinstance(rec, CtrlStatus):
            self.sync_error_m = rec.sync_err_m
            if self.on_run_tick is not None and rec.tick_lo not in (NO_TICK, HOLD_TICK):
                self.on_run_tick(rec.tick_lo)
                self.on_run_tick = None
        elif isinstance(rec, AdcSample):
            self._reading(rec.axis, float(d.values["POS_COUNTS"]), rec.sample_cnt, t_s)
            ax = self._axis[rec.axis]
            self._axis[rec.axis] = dataclasses.replace(
                ax, pos_m=float(d.values["POS_COUNTS"]), supply_pa=float(d.values["PS_COUNTS"]))
        elif isinstance(rec, AdcPressures):
            ax = self._axis[rec.axis]
            self._axis[rec.axis] = dataclasses.replace(
                ax, p1_pa=float(d.values["P1_COUNTS"]), p2_pa=float(d.values["P2_COUNTS"]))
        elif isinstance(rec, DacCommand):
            self.valve_v[rec.axis] = float(d.values["DAC_CODE"])
            self.watch[rec.axis].command(t_s, self.valve_v[rec.axis])
        elif isinstance(rec, DeadZoneEstimate):
            self._axis[rec.axis] = dataclasses.replace(self._axis[rec.axis], deadzone=rec.theta)

    def _moves_on(self, rec: object) -> bool:
        """The counter of a frame the interlocks act on moves on (module docstring)."""
        if not self.counters:
            return True
        if isinstance(rec, PlcInputs):
            counter, cnt = self.counters["PLC_DI"], rec.scan_cnt
        elif isinstance(rec, Heartbeat) and rec.process is Process.CONTROLLER:
            counter, cnt = self.counters["HB_CONTROLLER"], rec.alive_cnt
        elif isinstance(rec, CtrlStatus) and rec.tick_lo not in (NO_TICK, HOLD_TICK):
            counter, cnt = self.counters["CTRL_STATUS"], rec.tick_lo
        else:
            return True
        ok, line = counter.check(cnt)
        if line is not None:
            log.warning("supervisor: %s", line)
        return ok

    @property
    def refused_counter(self) -> int:
        """Frames refused because their counter did not move on."""
        return sum(c.refused for c in self.counters.values())

    def _reading(self, axis: int, pos_m: float, sample_cnt: int, t_s: float) -> None:
        """A position sample: the sample counter gives the time since the last one (the
        supervisor sees only the newest sample of each scan, and its scans jitter)."""
        self.position_m[axis] = pos_m  # the newest to arrive, as the telemetry's
        last = self._sample_cnt[axis]
        self._sample_cnt[axis] = sample_cnt
        steps = None if last is None else (sample_cnt - last) % 256  # 0: the same sample
        period = self.cfg.sequence.plausibility.sample_s
        dt = None if steps is None else steps * period
        t_last = self._reading_t[axis]
        if dt is not None and t_s - t_last > 128 * period:  # the counter may have wrapped
            dt = t_s - t_last
        elif steps is not None and steps > 128:  # an older sample than the last one:
            self._sample_cnt[axis] = last  # not a reading to judge; the newer one stays
            return
        self._reading_t[axis] = t_s
        watch = self.watch[axis]
        before = (watch.jumps, watch.freezes)
        watch.reading(t_s, pos_m, dt)
        if (watch.jumps, watch.freezes) != before:
            log.warning("supervisor: axis %d position reading implausible: %s", axis, watch.detail)

    def controller_done(self) -> bool:
        """The controller said it is stopping or stopped (its run is over)."""
        return self.controller_state in (ProcessState.STOPPING, ProcessState.STOPPED)

    def latch_inputs(self, t_s: float) -> SupervisorInputs:
        ps = tuple(None if math.isnan(self._axis[a].supply_pa) else self._axis[a].supply_pa
                   for a in (1, 2))
        return SupervisorInputs(
            di=self.di,
            supply_pa=(ps[0], ps[1]),
            hb_age_emulator_s=max(0.0, t_s - self._hb[Process.EMULATOR].t_s),
            hb_age_controller_s=max(0.0, t_s - self._hb[Process.CONTROLLER].t_s),
            controller_fault=(self.controller_state is ProcessState.FAULT
                              or self.controller_fault_code != 0 or self._fault_in_scan),
            sync_error_m=self.sync_error_m,
            position_m=(self.position_m[1], self.position_m[2]),
            sensor_finding=(self.watch[1].finding(t_s), self.watch[2].finding(t_s)),
            canopen_emcy=None if self.canopen is None else self.canopen.active_emcy(),
            canopen_silent=None if self.canopen is None else self.canopen.silent(t_s),
        )

    # ---- one scan ----
    def scan(self, commands: Sequence[Command] = ()) -> SupervisorOutputs:
        self.drain()
        t = self._clock()
        self.inputs = self.latch_inputs(t)
        self._fault_in_scan = False
        out = self.machine.step(t, self.inputs, commands)
        bits = dataclasses.replace(out.do, scan_cnt=0)
        if bits != self._last_do or out.scan_cnt % self.cfg.do_every_scans == 0:
            self._emit(out.do.to_message(self.codec))
            self._last_do = bits
        if t - self._t_hb >= self.cfg.heartbeat_s - 1e-6:
            self._t_hb = t
            self._alive = (self._alive + 1) & 0xFF
            self._emit(Heartbeat(Process.SUPERVISOR, SupervisorState(out.state), self._alive,
                                 fault_code(out)).to_message(self.codec))
        return out

    def _emit(self, msg: can.Message) -> None:
        try:
            self._send(msg)
            self.frames_out += 1
            if self.bus_watch is not None:
                self.bus_watch.frame(msg, time.time())
        except can.CanError as exc:  # a full queue or a lost link: the next scan retries
            log.warning("supervisor: send failed: %s", exc)

    def telemetry(self, timing: TimingTelemetry | None = None) -> Telemetry:
        co: tuple[CanopenNodeTelemetry, ...] = ()
        if self.canopen is not None:
            t = self._clock()
            co = tuple(CanopenNodeTelemetry(
                v.role, v.node_id, v.nmt_state,
                t - v.heartbeat_t_s if math.isfinite(v.heartbeat_t_s) else NAN,
                v.boot_ups, v.emcy_count, v.last_emcy) for v in self.canopen.nodes.values())
        return Telemetry(axis1=self._axis[1], axis2=self._axis[2],
                         sync_error_m=NAN if self.sync_error_m is None else self.sync_error_m,
                         timing=timing or TimingTelemetry(), canopen=co,
                         canopen_syncs=0 if self.canopen is None else self.canopen.syncs)


NAN = math.nan


def fault_code(out: SupervisorOutputs) -> int:
    """HB_SUPERVISOR FAULT_CODE: 1 + index of the first latched alarm in ALARM_NAMES; 0 = none."""
    if not out.alarms:
        return 0
    return 1 + ALARM_NAMES.index(out.alarms[0].name)


