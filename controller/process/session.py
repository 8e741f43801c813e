"""One controller run on the bus: the bus, the bus side, the core, the trace
file and the timing record, and the safety chain that every period passes
through (both clocks drive the same :class:`Session`; see :mod:`.driver`).

Scenario ``bus``: the ready wait waits for the reference too; each period
takes the latest reference frame's value (:meth:`Session.take_reference`).
One older than ``timing.max_sample_age_s`` (realtime; none at all, either
clock) is stale: the last value holds, and 100 ms (``STALE_FAULT_S``) of stale
periods in a row latch ``FAULT_REFERENCE_STALE``; a value outside the stroke
(within the position window) is never used: ``FAULT_REFERENCE_RANGE`` at once.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import can
import numpy as np

from bus.codec import CRC_OFF_WARNING
from bus.counter import COUNTER_OFF_WARNING
from bus.faults import FaultyBus, counts_dict
from bus.messages import HOLD_TICK, NO_TICK
from bus.send import send_all
from bus.zenoh_bus import ZenohBus
from controller.limits import Limits
from controller.process.bus_side import SUPERVISOR_RUNNING, ControllerIO, Reading
from controller.process.canopen_master import CanopenIO, CanopenMaster, MasterSettings
from controller.process.core import TRACE_COLUMNS, ControllerCore, IdentifyCore, checked_command
from paper.arx import PAPER_PERIOD_S
from runtime.common import CsvStream, RuntimeFailure
from runtime.config import Config
from runtime.output import write_json
from runtime.stats import Percentiles

if TYPE_CHECKING:
    from runtime.faults import ProcessFaults



RESEND_AFTER_S = 0.5
HEARTBEAT_PERIODS = 20  # timing.heartbeat_s (100 ms) at the paper's 5 ms; a run: Session.hb_periods
FAULT_STALE, FAULT_DECODE, FAULT_POSITION, FAULT_LAW, FAULT_OWN_IDS = 1, 2, 4, 8, 16
FAULT_FOLLOWING_AX1, FAULT_FOLLOWING_AX2, FAULT_SYNC = 32, 64, 128
FAULT_REFERENCE_STALE, FAULT_RIG, FAULT_REFERENCE_RANGE = 256, 512, 1024
FAULT_DEVICE = 2048
FAULT_NAMES = {FAULT_STALE: "samples stale", FAULT_DECODE: "decode errors",
               FAULT_POSITION: "position out of range", FAULT_LAW: "law output not finite",
               FAULT_OWN_IDS: "another node sends my ids",
               FAULT_FOLLOWING_AX1: "axis 1 following error over its limit",
               FAULT_FOLLOWING_AX2: "axis 2 following error over its limit",
               FAULT_SYNC: "sync error over its limit",
               FAULT_REFERENCE_STALE: "reference stale",
               FAULT_RIG: "the rig's heartbeat reports a fault",
               FAULT_REFERENCE_RANGE: "reference out of range",
               FAULT_DEVICE: "a CANopen device faulted or fell silent"}
#: Valid frames of ids this controller sends, received from the bus, that make
#: ``FAULT_OWN_IDS``: a bus delivers none of a node's own frames (python-can's
#: receive_own_messages is off on every transport here), so each one is
#: another node's; three, not one, so that a stray frame (a random id that
#: happens to decode) is not a second controller.
OWN_ID_FRAMES_FAULT = 3
#: Rejected frames of the controller's own input ids per second above which it holds 0 V.
MAX_BAD_FRAMES_PER_S = 200
#: Stale for this long in a row is a fault (each stale period commands 0 V anyway):
#: 20 periods at the paper's 5 ms (``STALE_FAULT_PERIODS``); a run counts
#: ``periods_in(STALE_FAULT_S, period)``.
STALE_FAULT_S = 0.1
#: CTRL_STATUS goes out with every period's burst this often (each second period at 5 ms).
STATUS_EVERY_S = 0.01


def periods_in(duration_s: float, period_s: float) -> int:
    """Whole control periods (at least one) that make ``duration_s``."""
    return max(1, round(duration_s / period_s))


STALE_FAULT_PERIODS = periods_in(STALE_FAULT_S, PAPER_PERIOD_S)


# --------------------------------------------------------------------------- drivers


@dataclass
class Timing:
    lateness: Percentiles = field(default_factory=Percentiles)
    compute: Percentiles = field(default_factory=Percentiles)
    round_trip: Percentiles = field(default_factory=Percentiles)
    sensor_age: Percentiles = field(default_factory=Percentiles)
    ticks: int = 0
    missed: int = 0
    stale: int = 0
    scheduler: str = "SCHED_OTHER"
    gc: dict[str, float | int] = field(default_factory=dict)
    unanswered: int = 0
    resent: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0  # of the whole process (every thread) during the run loop
    loop_cpu_s: float = 0.0  # of those, the run loop's own thread


def transport_kind(url: str) -> str:
    base = url.split("?", 1)[0]
    return base if base.startswith("socketcan") else base.split(":", 1)[0]


class Session:
    """One run: bus, IO, core, trace file, timing; shared by both drivers."""

    def __init__(self, cfg: Config, out_dir: Path, bus: can.BusABC, log: TextIO,
                 faults: ProcessFaults | None = None, out: TextIO | None = None) -> None:
        self.cfg = cfg
        self.bus = bus
        self.log = log
        self.faults = faults
        self.out = out
        self.virtual_t = 0.0  # lockstep run time (the fault clock there)
        self.announced = False  # run_started() done
        self.fault_bits = 0
        self.first_fault: dict[str, Any] | None = None  # period, bits, what: the run's reason
        self.stop_reason = ""
        self.stopped_outputs = False
        c0 = cfg.controller
        self.limits = Limits.from_stroke(c0.stroke_m, c0.position_window_m,
                                         c0.following_error_max_m, c0.sync_error_max_m)
        self._over = [0, 0, 0]  # periods in a row over each limit (following 1, 2, sync)
        period = cfg.timing.period_s
        self.hb_periods = periods_in(cfg.timing.heartbeat_s, period)
        self.stale_fault_periods = periods_in(STALE_FAULT_S, period)
        self.status_every = periods_in(STATUS_EVERY_S, period)
        self._hb_index = -self.hb_periods  # grid index of the last heartbeat while gated
        self._hb_k = 0  # period of the last heartbeat while running
        self._latched_bits = 0
        self.fault_detail: list[str] = []
        """What the fault lines of the log said (the rig's own state, ...)."""
        self._reset_asked: list[str] = []  # sources of reset requests since the last period
        self._resets_seen = 0  # the bus side's reset_requests already taken
        self.resets: list[dict[str, Any]] = []
        """Faults an operator reset during the run (period, source, what was cleared)."""
        self.faults_seen = 0  # the bits of every fault reset during the run
        self._stale_run = 0
        self._ref_stale_run = 0  # scenario bus: periods in a row without a fresh reference
        self._ref_out: float | None = None  # a reference value outside the stroke, m
        self._bad: deque[tuple[float, int]] = deque()
        self._bad_total = 0
        self._rejected_seen = 0
        self.codec = cfg.codec()
        if not self.codec.check_crc:
            self.log.write(f"controller: {CRC_OFF_WARNING}\n")
            self.log.flush()
        if not cfg.bus.counter_check:
            self.log.write(f"controller: {COUNTER_OFF_WARNING}\n")
            self.log.flush()
        self.io: ControllerIO | CanopenIO
        self.master: CanopenMaster | None = None
        """``[canopen] enabled``: the controller is the CANopen master (its bus side
        :class:`CanopenIO`; :meth:`cycle_start` sends the SYNC each period)."""
        if cfg.canopen.enabled:
            self.io = CanopenIO(MasterSettings.from_config(cfg), bus)
            self.io.check_window = cfg.controller.clock == "realtime"
            # a mutant's: device faults neither latch nor disable the valves
            self.io.react = faults is None or "device" not in faults.checks_off
            self.master = CanopenMaster(self.io, self._log_line)
        else:
            self.io = ControllerIO(cfg, self.codec, self.log)
        c = cfg.controller
        self.core: ControllerCore
        if c.identify_axis:
            self.core = IdentifyCore(c.identify_axis, self.io.command_volts, cfg.timing.period_s)
        else:
            self.core = ControllerCore.from_config(cfg, c.theta1, c.theta2)
        self.timing = Timing()
        self.out_dir = out_dir
        self.trace = CsvStream(out_dir / "trace.csv", TRACE_COLUMNS, cfg.timing.trace_flush_s)
        self._alive = 0
        self._pending_row: int | None = None
        self._sent_at: dict[int, float] = {}
        self.last_tick = -1
        self.completed = False
        self._sent_any = False

    def _log_line(self, line: str) -> None:
        self.log.write(line + "\n")
        self.log.flush()

    def cycle_start(self, lockstep: bool) -> None:
        """CANopen: the period's SYNC and the TPDOs it triggers (lockstep: however
        long they take, up to ``timing.lockstep_timeout_s``; realtime: until 1 ms
        before the synchronous window closes, the law and the RPDOs take the
        rest). The round trip is SYNC -> the last TPDO. Nothing on other bus sides."""
        io = self.io
        if not isinstance(io, CanopenIO):
            return
        if lockstep:
            timeout = self.cfg.timing.lockstep_timeout_s
            began = time.monotonic()

            def late() -> bool:
                """No answer for RESEND_AFTER_S: a SYNC nobody answered was lost on
                the way (the devices did not advance): sent again; one some devices
                answered came through, a TPDO was lost: the period goes on
                without it (counted), as a second SYNC would advance the rig twice."""
                missing = [f"{d.role} 0x{d.nid:02X}" for d in io.devices.values()
                           if any(io.tpdo_cycle[cob] != io.cycle for cob, _ in d.tpdos)]
                if time.monotonic() - began > timeout:
                    raise RuntimeFailure(f"lockstep: no TPDOs from {', '.join(missing)} "
                                         f"within {timeout:g} s of SYNC {io.cycle} "
                                         f"(emulator gone?)")
                if io.answered_any():
                    self.log.write(f"controller: canopen: SYNC {io.cycle}: no TPDO from "
                                   f"{', '.join(missing)}: the period runs without\n")
                    return False
                self.send(io.sync_message())
                self.timing.resent += 1
                return True

            io.cycle_start(self.bus, RESEND_AFTER_S, on_timeout=late)
        else:
            io.cycle_start(self.bus, max(0.0, io.settings.sync_window_us * 1e-6 - 1e-3))
        if io.answered():
            self.timing.round_trip.add(io.clock() - io.sync_at)

    def send(self, msg: can.Message | None) -> None:
        if msg is None:
            return
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            self.log.write(f"controller: send 0x{msg.arbitration_id:03X}: {exc}\n")
        self._first_send()

    def send_all(self, msgs: list[can.Message]) -> None:
        """The period's frames as one burst (:func:`bus.send.send_all`)."""
        try:
            send_all(self.bus, msgs)
        except can.CanError as exc:
            self.log.write(f"controller: send {len(msgs)} frames: {exc}\n")
        self._first_send()

    def _first_send(self) -> None:
        """The event log says when this node first sent (a duplicate node's fault
        starts there, not at its process's start)."""
        if not self._sent_any:
            self._sent_any = True
            if self.faults is not None:
                self.faults.event("first_send")

    def drain(self) -> None:
        """Everything received since the last period into the cache.

        Only what the cache keeps is decoded: per id the controller reads, the
        newest frame the codec accepts (a refused newer frame does not hide a
        valid older one: it is counted and the next older is tried), and, for
        the round trip, position frames in arrival order up to the first that
        reflects the newest command. Every frame is counted once: decoded
        (``frames_in``), refused (``rejected``), replaced by a newer valid frame
        of its id (``superseded``) or of an id not read here (``ignored``)."""
        bus, io = self.bus, self.io
        if isinstance(io, CanopenIO):  # every frame in order: EMCYs, heartbeats, TPDOs
            while (msg := bus.recv(timeout=0)) is not None:
                io.receive(msg)
            return
        batch: list[can.Message] = []
        while (msg := bus.recv(timeout=0)) is not None:
            batch.append(msg)
        if not batch:
            return
        handled: set[int] = set()
        if self._sent_at and io.has_echo:
            newest_tick = (self.last_tick & 0xFFFF) if self.last_tick >= 0 else NO_TICK
            for axis, frame_id in enumerate(io.position_ids, 1):
                for msg in batch:
                    if msg.arbitration_id != frame_id or msg.is_extended_id:
                        continue
                    io.handle(msg)
                    handled.add(id(msg))
                    r = io.position(axis)
                    if r is not None and r.echo == newest_tick:
                        break
        done: set[int] = set()  # ids whose newest valid frame is in
        for msg in reversed(batch):
            if id(msg) in handled:
                continue
            fid = msg.arbitration_id
            if msg.is_extended_id or fid not in io.wanted_ids:
                io.ignored += 1
                io.check_own(msg)
            elif fid in done:
                io.superseded += 1
            elif io.handle(msg):
                done.add(fid)

    def heartbeat(self, state: str) -> None:
        self.send(self.heartbeat_message(state))

    def heartbeat_message(self, state: str) -> can.Message | None:
        """The next heartbeat frame (``RUNNING`` reads ``FAULT`` while a fault is on)."""
        if self.fault_bits and state == "RUNNING":
            state = "FAULT"
        msg = self.io.heartbeat(state, self._alive, self.fault_bits)
        self._alive += 1
        return msg

    def run_started(self) -> None:
        """Period 0 is now: anchor the fault clock, tell the orchestrator."""
        self.announced = True
        if self.faults is not None and self.faults.clock.anchor(0.0):
            self.faults.event("run_start")
        if self.out is not None:
            self.out.write(f"RUN controller wall_s={time.time():.6f}\n")
            self.out.flush()

    def safety(self, k: int, p1: Reading | None, p2: Reading | None, stale: bool) -> int:
        """This period's fault bits (see the module docstring); reports changes."""
        now = time.monotonic()
        self._stale_run = self._stale_run + 1 if stale else 0
        off = self.faults.checks_off if self.faults is not None else frozenset()
        bits = self._latched_bits
        if self._stale_run >= self.stale_fault_periods:
            bits |= FAULT_STALE
            if "stale_latch" not in off:  # fresh samples later do not make it drive again
                self._latched_bits |= FAULT_STALE
        if self._ref_stale_run >= self.stale_fault_periods:  # the last value held until here
            if not self._latched_bits & FAULT_REFERENCE_STALE:
                self.log.write(f"controller: no fresh reference for {self._ref_stale_run} "
                               f"periods ({self._reference_roles()}): 0 V for the rest of "
                               f"the run\n")
            bits |= FAULT_REFERENCE_STALE
            self._latched_bits |= FAULT_REFERENCE_STALE
        if self._ref_out is not None:
            bits |= FAULT_REFERENCE_RANGE
            self._latched_bits |= FAULT_REFERENCE_RANGE
        if "own_ids" not in off and self.io.own_id_frames >= OWN_ID_FRAMES_FAULT:
            if not self._latched_bits & FAULT_OWN_IDS:
                self.log.write(f"controller: {self.io.own_id_frames} frames of my own ids from "
                               f"the bus: another node sends them: 0 V for the rest of the "
                               f"run\n")
            bits |= FAULT_OWN_IDS
            self._latched_bits |= FAULT_OWN_IDS
        new_bad = self.io.rejected - self._rejected_seen
        self._rejected_seen = self.io.rejected
        if new_bad:
            self._bad.append((now, new_bad))
            self._bad_total += new_bad
        while self._bad and self._bad[0][0] < now - 1.0:
            self._bad_total -= self._bad.popleft()[1]
        if self._bad_total > MAX_BAD_FRAMES_PER_S:
            bits |= FAULT_DECODE
            self._latched_bits |= FAULT_DECODE
        rig = self.io.rig_heartbeat
        if rig is not None:
            silent = now - self.io.emulator_seen
            mute = rig.timeout_s > 0.0 and self.cfg.controller.clock == "realtime" \
                and silent > rig.timeout_s
            if mute or not self.io.rig_ok:
                if not self._latched_bits & FAULT_RIG:
                    why = (f"{rig.message} silent for {silent:.3f} s" if mute
                           else self.io.rig_heartbeat_text())
                    self.fault_detail.append(f"rig heartbeat: {why}")
                    self.log.write(f"controller: the rig's heartbeat: {why}: 0 V for the "
                                   f"rest of the run\n")
                bits |= FAULT_RIG
                self._latched_bits |= FAULT_RIG
        if isinstance(self.io, CanopenIO) and "device" not in off:
            if self.cfg.controller.clock == "realtime":  # (lockstep: the run's time is virtual)
                self.io.check_heartbeats()
            device = self.io.bus_fault()
            if device is not None:
                if not self._latched_bits & FAULT_DEVICE:
                    self.fault_detail.append(device)
                    self.log.write(f"controller: canopen: {device}: setpoints 0, valves "
                                   f"disabled for the rest of the run\n")
                bits |= FAULT_DEVICE
                self._latched_bits |= FAULT_DEVICE
        for axis, r in ((1, p1), (2, p2)):
            if r is not None and not self.limits.in_window(r.value):
                if not self._latched_bits & FAULT_POSITION:
                    self.log.write(f"controller: axis {axis} position {r.value * 1e3:.1f} mm out "
                                   f"of range: 0 V for the rest of the run\n")
                bits |= FAULT_POSITION
                self._latched_bits |= FAULT_POSITION
        self._report(k, bits)
        return bits

    def _report(self, k: int, bits: int, after_step: bool = False) -> None:
        """A change of the fault bits: logged, an event, the heartbeat at once; a
        new fault pauses the profile (from this period, or from the next if this
        one's law step ran)."""
        if bits != self.fault_bits:
            raised = bits & ~self.fault_bits
            names = [FAULT_NAMES[b] for b in FAULT_NAMES if bits & b]
            if raised and not isinstance(self.core, IdentifyCore):
                self.core.pause(k + 1 if after_step else k)
            if raised:
                self.log.write(f"controller: FAULT at period {k}: {', '.join(names)}: 0 V\n")
                if self.first_fault is None:
                    self.first_fault = {"period": k, "bits": bits, "what": names}
                    if self.fault_detail:
                        self.first_fault["detail"] = list(self.fault_detail)
                if self.faults is not None:
                    self.faults.event("fault", bits=bits, period=k, what=names)
            else:
                self.log.write(f"controller: fault cleared at period {k}"
                               f"{': ' + ', '.join(names) if names else ''}\n")
                if self.faults is not None:
                    self.faults.event("fault_cleared", bits=bits, period=k)
            self.fault_bits = bits
            self.heartbeat("FAULT" if bits else "RUNNING")  # at once, not at the next 100 ms
            self.log.flush()

    def wait_ready(self, lockstep: bool, stop: Callable[[], bool]) -> None:
        """Until the emulator's heartbeat and first samples of both axes are in
        (CANopen: the master's start-up, :meth:`CanopenMaster.start`)."""
        if self.master is not None:
            inner = getattr(self.bus, "inner", self.bus)
            if isinstance(inner, ZenohBus):  # the devices' process is there to hear the reset
                deadline = time.monotonic() + self.cfg.timing.ready_timeout_s
                while not stop() and time.monotonic() < deadline:
                    if inner.wait_for_peers(1, timeout=0.05):
                        break
            self.master.start(stop)
            return
        deadline = time.monotonic() + self.cfg.timing.ready_timeout_s
        inner = getattr(self.bus, "inner", self.bus)  # under a fault injector
        if isinstance(inner, ZenohBus):  # in slices: a stop signal acts within 50 ms
            while not stop() and time.monotonic() < deadline:
                if inner.wait_for_peers(1, timeout=0.05):
                    break
        next_hb = 0.0
        while not stop():
            now = time.monotonic()
            if now >= next_hb:
                self.heartbeat("INIT")
                next_hb = now + self.cfg.timing.heartbeat_s
            msg = self.bus.recv(timeout=0.02)
            if msg is not None:
                self.io.receive(msg)
            io = self.io
            p1, p2 = io.position(1), io.position(2)
            hb_ok = io.emulator_state is not None or not self.cfg.signals.emulator_heartbeat
            ref_ok = not self.core_is_bus() or io.reference() is not None
            if hb_ok and ref_ok and p1 is not None and p2 is not None and (
                    not lockstep or io.answered(NO_TICK)):
                io.forget_echo(NO_TICK)
                return
            if now > deadline:
                what = "samples of both axes" if hb_ok else "heartbeat"
                if hb_ok and not ref_ok and p1 is not None and p2 is not None:
                    raise RuntimeFailure(
                        f"no reference frames on {self.cfg.controller.transport} within "
                        f"{self.cfg.timing.ready_timeout_s:g} s (scenario bus: [signals] "
                        f"{self._reference_roles()}): is the reference source sending?")
                raise RuntimeFailure(
                    f"no emulator {what} on {self.cfg.controller.transport} within "
                    f"{self.cfg.timing.ready_timeout_s:g} s: is the emulator running?")

    def core_is_bus(self) -> bool:
        return not isinstance(self.core, IdentifyCore) and self.core.bus

    def _reference_roles(self) -> str:
        sm = self.cfg.signals
        return (f"reference = {sm.reference!r}" if sm.reference else
                f"reference_ax1/2 = {sm.reference_ax1!r}, {sm.reference_ax2!r}")

    def _reference_window(self) -> tuple[float, float]:
        """Where a bus reference may lie: the stroke within the position window."""
        return (max(0.0, self.limits.position_min_m),
                min(self.cfg.controller.stroke_m, self.limits.position_max_m))

    def take_reference(self, k: int, now_wall: float) -> None:
        """Scenario ``bus``, period k: the latest reference frame's value becomes the
        core's, if fresh (realtime: younger than ``timing.max_sample_age_s``) and
        within the stroke; a stale one leaves the last value in place (counted
        towards ``FAULT_REFERENCE_STALE``), one out of range is never used. The
        first value is taken whatever its age (the ready wait saw it arrive; a
        source slower than the age limit still gets its fault)."""
        refs = self.io.reference()
        fresh = refs is not None
        if refs is not None and self.cfg.controller.clock == "realtime":
            age = now_wall - min(refs[0].arrival, refs[1].arrival)
            fresh = age <= self.cfg.timing.max_sample_age_s
        first = math.isnan(self.core.bus_r[0])  # the approach needs a target at period 0
        if not fresh:
            self._ref_stale_run += 1
            if refs is None or not first:
                return
        else:
            self._ref_stale_run = 0
        assert refs is not None
        v1, v2 = refs[0].value, refs[1].value
        lo, hi = self._reference_window()
        for v in (v1, v2):
            if not lo <= v <= hi:  # (NaN too)
                if self._ref_out is None:
                    self._ref_out = v
                    self.log.write(f"controller: reference {v * 1e3:.1f} mm at period {k} is "
                                   f"outside {lo * 1e3:g}..{hi * 1e3:g} mm: 0 V for the rest "
                                   f"of the run\n")
                return
        self.core.set_bus_reference(v1, v2)

    def supervisor_allows(self, grid_index: int, started: bool) -> bool:
        """``start = "supervisor"``: True while HB_SUPERVISOR says RUNNING and is
        fresh. Before the run, every period sends 0 V (the amplifier
        watchdog stays fed, the spools centred) and a READY heartbeat."""
        io = self.io
        fresh = time.monotonic() - io.supervisor_seen <= self.cfg.controller.supervisor_timeout_s
        if fresh and io.supervisor_state == SUPERVISOR_RUNNING:
            return True
        if started:
            why = "went silent" if not fresh else f"left RUNNING (state {io.supervisor_state})"
            self.log.write(f"controller: the supervisor {why}: stopping\n")
            self.log.flush()
            return False
        for f in io.command_messages(0.0, 0.0, HOLD_TICK):
            self.send(f)
        if grid_index - self._hb_index >= self.hb_periods:
            self._hb_index = grid_index
            self.heartbeat("READY")
        return False

    def pressures(self) -> tuple[float, ...]:
        p = self.io.pressure
        return (p("p1_ax1"), p("p2_ax1"), p("p1_ax2"), p("p2_ax2"))

    def period(self, k: int, started: float, lateness: float | None) -> None:
        """Run period k (law + send) from the cache; ``started`` = monotonic."""
        io, core, cfg = self.io, self.core, self.cfg
        p1, p2 = io.position(1), io.position(2)
        now_wall = time.time()
        age = None
        echo_age = math.inf  # since the samples last reflected a newer command
        if p1 is not None and p2 is not None:
            age = now_wall - min(p1.arrival, p2.arrival)
            echo_age = now_wall - min(p1.fresh, p2.fresh)
        realtime = cfg.controller.clock == "realtime"
        self.virtual_t = k * cfg.timing.period_s
        aged = self.faults is None or "sample_age" not in self.faults.checks_off
        stale = p1 is None or p2 is None or age is None or (
            realtime and aged and max(age, echo_age) > cfg.timing.max_sample_age_s)
        if self.core_is_bus():
            self.take_reference(k, now_wall)
        if k == 0 and not isinstance(core, IdentifyCore):
            self.begin(p1, p2)
        if io.reset_requests != self._resets_seen:
            self._resets_seen = io.reset_requests
            self._reset_asked.append(f"bus {cfg.signals.reset}")
        if self._reset_asked and not isinstance(core, IdentifyCore):
            self._try_reset(k, p1, p2, stale)
        bits = self.safety(k, p1, p2, stale) if not isinstance(core, IdentifyCore) else 0
        if stale or bits:
            v1, v2 = core.hold(k, self.pressures())
            if self.timing.stale == 0:
                why = "position samples stale" if stale else "fault"
                self.log.write(f"controller: {why} at period {k}: 0 V\n")
            self.timing.stale += 1
        else:
            assert p1 is not None and p2 is not None
            v1, v2 = core.step(k, p1.value, p2.value, self.pressures())
            if self.faults is not None and self.faults.commands:  # injected (law_nan)
                v1, v2 = self.faults.law_output(self.virtual_t, v1, v2)
            if self.faults is None or "finite" not in self.faults.checks_off:
                v1, v2, blown = checked_command(v1, v2)
                if blown and not isinstance(core, IdentifyCore):
                    self.log.write(f"controller: law output not finite at period {k}: 0 V "
                                   f"for the rest of the run\n")
                    self._latched_bits |= FAULT_LAW
                    v1, v2 = core.hold(k, self.pressures())
                    self._report(k, self.fault_bits | FAULT_LAW)
                elif not isinstance(core, IdentifyCore):
                    v1, v2 = self.check_limits(k, v1, v2)
        if self.faults is not None and self.faults.commands:  # injected (command_stuck)
            v1, v2 = self.faults.command_output(self.virtual_t, v1, v2)
            core.cols["v1_v"][k], core.cols["v2_v"][k] = v1, v2  # the trace: what was sent
        # "enable" follows the period, not the last heartbeat: period 0's command
        # already enables (its RUNNING heartbeat rides in the same burst, after it)
        io.driving = not (self.fault_bits or self._latched_bits)
        frames = [io.tick_message(k), *io.command_messages(v1, v2, k)]
        sent = time.time()
        if k % self.status_every == 0:  # the status rides along (one burst)
            frames.append(io.status(cfg.controller.sync, float(core.cols["sync_error_m"][k]), k))
        # by elapsed periods, not k % 20: missed periods skip k values, and a
        # heartbeat skipped with them is an e-stop at the supervisor
        if k - self._hb_k >= self.hb_periods or k == 0:  # in the same burst
            self._hb_k = k
            frames.append(self.heartbeat_message("RUNNING"))
            d = core.deadzone_values()
            if d is not None:
                frames += [io.deadzone(1, d[:4]), io.deadzone(2, d[4:])]
        self.send_all([f for f in frames if f is not None])
        if not isinstance(io, CanopenIO):  # (CANopen: the round trip is SYNC -> TPDOs)
            self._sent_at[k & 0xFFFF] = sent
        done = time.monotonic()
        compute = done - started
        t = self.timing
        t.ticks += 1
        t.compute.add(compute)
        if lateness is not None:
            t.lateness.add(lateness)
        if age is not None:
            t.sensor_age.add(age)
        cols = core.cols
        cols["compute_s"][k] = compute
        cols["lateness_s"][k] = math.nan if lateness is None else lateness
        cols["sensor_age_s"][k] = math.nan if age is None else age
        self.last_tick = k

    def request_reset(self, source: str) -> None:
        """An operator's reset (SIGUSR1; the bus's mapped ``reset`` signal comes
        through the bus side): tried at the next period (:meth:`_try_reset`)."""
        self._reset_asked.append(source)

    def _reset_blockers(self, p1: Reading | None, p2: Reading | None, stale: bool) -> list[str]:
        """Why the latched faults cannot be reset now (their causes still there)."""
        why = []
        if stale or p1 is None or p2 is None:
            return ["position samples stale"]
        for axis, r in ((1, p1), (2, p2)):
            if not self.limits.in_window(r.value):
                why.append(f"axis {axis} at {r.value * 1e3:.1f} mm, outside the position window")
        gap = abs(p1.value - p2.value)
        if gap > self.limits.sync_max_m:
            why.append(f"the rods are {gap * 1e3:.1f} mm apart (sync limit "
                       f"{self.limits.sync_max_m * 1e3:g} mm): bring them together first")
        if self._bad_total > MAX_BAD_FRAMES_PER_S:
            why.append(f"{self._bad_total} bad frames in the last second")
        if self.core_is_bus():  # (take_reference ran this period)
            refs = self.io.reference()
            lo, hi = self._reference_window()
            if refs is None or self._ref_stale_run:
                why.append(f"reference stale ({self._reference_roles()})")
            elif not all(lo <= r.value <= hi for r in refs):
                why.append(f"reference {refs[0].value * 1e3:.1f} / {refs[1].value * 1e3:.1f} "
                           f"mm, outside {lo * 1e3:g}..{hi * 1e3:g} mm")
        rig = self.io.rig_heartbeat
        if rig is not None and not self.io.rig_ok:
            why.append(f"rig heartbeat: {self.io.rig_heartbeat_text()}")
        elif rig is not None and rig.timeout_s > 0.0 and \
                time.monotonic() - self.io.emulator_seen > rig.timeout_s:
            why.append(f"rig heartbeat: {rig.message} silent")
        return why

    def _try_reset(self, k: int, p1: Reading | None, p2: Reading | None, stale: bool) -> None:
        """Reset the latched faults if their causes are gone: the law restarts
        (the dead-zone estimates kept), an approach from where the rods are to
        where the profile stopped, then the rest of the profile. Refused (said
        in the log, the fault stays) while a cause is still there."""
        sources = ", ".join(dict.fromkeys(self._reset_asked))
        self._reset_asked.clear()
        bits = self._latched_bits | self.fault_bits
        if not bits:
            self.log.write(f"controller: reset ({sources}) at period {k}: no fault to reset\n")
            return
        names = [FAULT_NAMES[b] for b in FAULT_NAMES if bits & b]
        why = self._reset_blockers(p1, p2, stale)
        if why:
            self.log.write(f"controller: reset ({sources}) refused at period {k}: "
                           f"{'; '.join(why)} (still latched: {', '.join(names)})\n")
            if self.faults is not None:
                self.faults.event("reset_refused", period=k, why=why)
            self.log.flush()
            return
        assert p1 is not None and p2 is not None
        c = self.cfg.controller
        a = self.core.resume(k, p1.value, p2.value, c.approach_speed_m_s,
                             c.approach_tolerance_m)
        t_resume = self.core.profile(k + a.periods)[0]
        self.resets.append({"period": k, "source": sources, "bits": bits, "what": names,
                            "approach_periods": a.periods, "profile_from_s": t_resume})
        self.faults_seen |= bits
        self._latched_bits = 0
        self._stale_run = 0
        self._ref_stale_run = 0
        self._ref_out = None
        self._over = [0, 0, 0]
        self._bad.clear()
        self._bad_total = 0
        self.io.own_id_frames = 0
        self.fault_detail = []
        self.log.write(f"controller: reset ({sources}) at period {k}: {', '.join(names)} "
                       f"cleared; approach from {p1.value * 1e3:.1f} / {p2.value * 1e3:.1f} mm "
                       f"({a.periods} periods), then {c.scenario} from t = {t_resume:.3f} s\n")
        if self.faults is not None:
            self.faults.event("reset", period=k, bits=bits, source=sources)
        self._report(k, 0)

    def begin(self, p1: Reading | None, p2: Reading | None) -> None:
        """Period 0: the approach from the measured positions (:meth:`ControllerCore.begin`)."""
        core = self.core
        c = self.cfg.controller
        r0, r0_2 = core.start_reference()
        y1, y2 = (p1.value, p2.value) if p1 is not None and p2 is not None else (r0, r0_2)
        a = core.begin(y1, y2, c.approach_speed_m_s, c.approach_tolerance_m)
        if a.periods:
            to = f"{r0 * 1e3:.1f}" if r0 == r0_2 else f"{r0 * 1e3:.1f} / {r0_2 * 1e3:.1f}"
            self.log.write(f"controller: approach from {y1 * 1e3:.1f} / {y2 * 1e3:.1f} mm to "
                           f"r(0) = {to} mm at {c.approach_speed_m_s * 1e3:g} mm/s: "
                           f"{a.periods} periods ({a.duration_s:.3f} s), then {c.scenario}\n")
            self.log.flush()

    def check_limits(self, k: int, v1: float, v2: float) -> tuple[float, float]:
        """The following- and sync-error limits on period k's row (:mod:`controller.limits`):
        exceeded in ``controller.limit_periods`` periods in a row, the fault
        latches and this period already commands 0 V."""
        cols = self.core.cols
        over = self.limits.exceeded(float(cols["track_error1_m"][k]),
                                    float(cols["track_error2_m"][k]),
                                    float(cols["sync_error_m"][k]))
        bits = 0
        need = self.cfg.controller.limit_periods
        for i, (bit, hit) in enumerate(zip((FAULT_FOLLOWING_AX1, FAULT_FOLLOWING_AX2,
                                            FAULT_SYNC), over, strict=True)):
            self._over[i] = self._over[i] + 1 if hit else 0
            if self._over[i] >= need:
                bits |= bit
        if not bits:
            return v1, v2
        lim = self.limits
        self.log.write(f"controller: at period {k} tracking errors "
                       f"{cols['track_error1_m'][k] * 1e3:.2f} / "
                       f"{cols['track_error2_m'][k] * 1e3:.2f} mm (limit "
                       f"{lim.following_max_m * 1e3:g}), sync error "
                       f"{cols['sync_error_m'][k] * 1e3:.2f} mm (limit {lim.sync_max_m * 1e3:g}): "
                       f"0 V for the rest of the run\n")
        self._latched_bits |= bits
        self._report(k, self.fault_bits | bits, after_step=True)
        cols["v1_v"][k], cols["v2_v"][k] = 0.0, 0.0  # the trace: what was sent
        self.core.last_v = (0.0, 0.0)
        return 0.0, 0.0

    def hold_period(self, k: int) -> None:
        """A period after the run (the stop hold): 0 V on both axes, the heartbeat
        every 100 ms; the bus is drained (answers to the last commands)."""
        self.drain()
        self.io.driving = False  # the stop hold's 0 V frames disable
        frames: list[can.Message | None] = list(self.io.command_messages(0.0, 0.0, HOLD_TICK))
        if k - self._hb_k >= self.hb_periods:
            self._hb_k = k
            frames.append(self.heartbeat_message(self.stop_state("STOPPING")))
        self.send_all([f for f in frames if f is not None])

    def stop_state(self, state: str) -> str:
        """The heartbeat's state at the stop: FAULT while a fault is latched."""
        return "FAULT" if self.fault_bits or self._latched_bits else state

    def collect_round_trips(self) -> None:
        for tick_lo, sent in list(self._sent_at.items()):
            got = self.io.answer_arrival(tick_lo)
            if got is not None:
                rtt = got - sent
                self.timing.round_trip.add(rtt)
                k = self._row_for(tick_lo)
                if k is not None:
                    self.core.cols["round_trip_s"][k] = rtt
                del self._sent_at[tick_lo]
                self.io.forget_echo(tick_lo)
        if len(self._sent_at) > 8:  # commands never answered
            for key in sorted(self._sent_at, key=self._sent_at.__getitem__)[:-8]:
                del self._sent_at[key]
                self.timing.unanswered += 1

    def _row_for(self, tick_lo: int) -> int | None:
        k = (self.last_tick & ~0xFFFF) | tick_lo
        if k > self.last_tick:
            k -= 0x10000
        return k if 0 <= k < self.core.n else None

    def write_row_up_to(self, k: int) -> None:
        """Stream rows (one period late, so the round trip is in)."""
        if self._pending_row is not None and self._pending_row < k:
            self.trace.write(self.core.row(self._pending_row))
            self._pending_row = None
        if self._pending_row is None:
            self._pending_row = k

    def stop_outputs(self) -> None:
        """Last command 0 V on both axes, heartbeat STOPPED (FAULT, with the bits,
        if a fault latched); once."""
        if self.stopped_outputs:
            return
        self.stopped_outputs = True
        if isinstance(self.io, CanopenIO):  # these follow no SYNC of their own
            self.io.check_window = False
        self.heartbeat(self.stop_state("STOPPING"))
        nxt = self.last_tick + 1
        for _ in range(2):  # twice: a single lost frame must not leave the valve open
            for f in self.io.command_messages(0.0, 0.0, nxt):
                self.send(f)
        self.heartbeat(self.stop_state("STOPPED"))

    def metrics(self) -> dict[str, Any]:
        """The core's metrics with where and how it ran, and the timing block."""
        c, t, core = self.cfg.controller, self.timing, self.core
        try:
            r = core.metrics(self.completed, t.stale, t.missed)
        except RuntimeFailure:
            if isinstance(core, IdentifyCore) or not (self.stop_reason or self.first_fault):
                raise
            # no period of the profile ran (stopped or faulted in the approach)
            r = {"scenario": c.scenario, "sync": c.sync, "completed": False,
                 "duration_s": 0.0}
        where = {"transport": transport_kind(c.transport), "clock": c.clock}
        if isinstance(core, IdentifyCore):
            return {"axis": r["axis"], "plant": c.plant_label or None,
                    "excitation": r["excitation"], "theta": r["theta"],
                    "period_s": r["period_s"],
                    "fit_percent": r["fit_percent"], **where, "completed": r["completed"],
                    "timing": self.timing_block()}
        a = core.approach
        sync = core.cols["sync_error_m"][:a.periods]
        sync = sync[~np.isnan(sync)]
        # the metrics above are the profile's; the approach before it, on its own
        r["approach"] = {"periods": a.periods, "duration_s": a.duration_s,
                         "start_m": a.start_m, "target_m": a.target_m,
                         "speed_m_s": a.speed_m_s,
                         "sync_error_max_m": float(np.max(np.abs(sync))) if sync.size else None}
        r["plant"] = c.plant_label or None
        r["seed"] = c.seed_label if c.seed_label >= 0 else None
        r.update(where)
        r["timing"] = self.timing_block()
        return r

    def timing_block(self) -> dict[str, Any]:
        c, timing, period_s = self.cfg.controller, self.timing, self.core.period_s
        block: dict[str, Any] = {
            "clock": c.clock,
            "period_s": period_s,
            "ticks": timing.ticks,
            "missed_periods": timing.missed,
            "stale_periods": timing.stale,
            "unanswered_commands": timing.unanswered,
            "lateness_s": timing.lateness.summary(),
            "compute_s": timing.compute.summary(),
            "round_trip_s": timing.round_trip.summary(),
            "sensor_age_s": timing.sensor_age.summary(),
            "wall_s": timing.wall_s,
            "x_realtime": (timing.ticks * period_s / timing.wall_s) if timing.wall_s else None,
            # CPU of this process (all its threads) in the run loop, and as a share of one core
            "cpu_s": timing.cpu_s,
            "cpu_share": timing.cpu_s / timing.wall_s if timing.wall_s else None,
            # of it, the loop's own thread (the rest: the bus's threads, e.g. Zenoh's)
            "loop_cpu_s": timing.loop_cpu_s,
            "gc": timing.gc,
        }
        if c.clock == "lockstep":
            block["resent_ticks"] = timing.resent
        else:
            block["scheduler"] = timing.scheduler
        return block

    def finish(self) -> dict[str, Any]:
        if self._pending_row is not None:
            self.trace.write(self.core.row(self._pending_row))
            self._pending_row = None
        self.trace.close()
        bits = self.fault_bits | self._latched_bits
        if bits:  # a latched fault: the run did not complete, whatever periods ran
            self.completed = False
            if self.first_fault is not None:
                self.stop_reason = (f"fault at period {self.first_fault['period']}: "
                                    f"{', '.join(self.first_fault['what'])}")
        m = self.metrics()
        m["completed"] = self.completed
        m["stop_reason"] = self.stop_reason or ("completed" if self.completed else "")
        if self.first_fault is not None:
            m["fault"] = {**self.first_fault, "names": [FAULT_NAMES[b] for b in FAULT_NAMES
                                                        if bits & b]}
        m["bus"] = {"frames_in": self.io.frames_in, "rejected": self.io.rejected}
        if self.io.supervisor_counter is not None:
            m["bus"]["refused_counter"] = self.io.supervisor_counter.refused
        m["fault_bits"] = self.fault_bits | self._latched_bits
        m["resets"] = self.resets
        m["faults_seen_bits"] = self.faults_seen | m["fault_bits"]
        if self.resets and not bits and self.completed:
            self.stop_reason = m["stop_reason"] = (
                f"completed after {len(self.resets)} reset fault(s): " + "; ".join(
                    f"{', '.join(r['what'])} (reset at period {r['period']})"
                    for r in self.resets))
        if isinstance(self.bus, FaultyBus):
            m["faults"] = counts_dict(self.bus.counts)
        if isinstance(self.io, CanopenIO):
            m["canopen"] = self.io.summary()
        if isinstance(self.core, IdentifyCore):
            write_json(self.out_dir / "identify.json", {f"axis{self.core.axis}": m})
        write_json(self.out_dir / "metrics.json", m)
        return m


