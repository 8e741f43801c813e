"""The controller's CANopen bus side: the controller as the CANopen master (CiA 301)
of CiA 408 valves, CiA 406 encoders and a CiA 401 I/O node.

Built on the ``canopen`` library: one :class:`canopen.Network` on the
controller's python-can bus, a :class:`canopen.RemoteNode` per device from its
EDS. The start-up (:meth:`CanopenMaster.start`) uses the library as it is made
to be used (its notifier thread answers the SDO client): reset communication,
the boot-ups of every configured node within ``boot_timeout_s`` (a missing one
is a one-line :class:`~runtime.common.RuntimeFailure` naming it), identity
0x1018 against the EDS, PDO mapping and transmission type 1 and the devices'
heartbeat producer 0x1017, the communication cycle 0x1006 and the window
0x1007 by SDO, the CiA 408 enable sequence (DISABLED -> HOLD ->
DEVICE_MODE_ACTIVE, each step checked in 0x6041), NMT start.

From then on the notifier is stopped and every frame goes through
:meth:`CanopenIO.receive` on the period loop's own thread (it hands it to
:meth:`canopen.Network.notify`, so the library decodes PDOs, heartbeats and
EMCYs): canopen's :class:`~canopen.sync.SyncProducer` runs SYNC in a thread
that sleeps its period, and it has no heartbeat consumer, so neither could
keep the controller's timerfd period. Each period the driver calls
:meth:`CanopenIO.cycle_start`: SYNC (0x080), then the TPDOs it triggers
(positions from the encoders, pressures from the I/O node) are waited for;
the law runs; the RPDOs (control word + spool setpoint) go out in the same
period. An RPDO sent later than the synchronous window 0x1007 after its SYNC
is counted (``late_rpdos``): a device discards it and keeps its last one.

Heartbeat consumer (0x1016 on the master's side): each device's heartbeat is
expected within ``heartbeat_timeout_ms`` (realtime: the lockstep emulator's
heartbeat runs on the wall clock while the run's time is virtual), and its NMT
state must stay OPERATIONAL; an EMCY (0x080 + id) with a non-zero code, a
valve's status word in a fault state: each is a latched fault with the node
and the code (:attr:`CanopenIO.fault`), which the session turns into
``FAULT_DEVICE``: setpoints 0 and the control word to DISABLED from that
period on. At the stop (:meth:`CanopenMaster.stop`): setpoints 0, the valves
disabled, NMT pre-operational.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import canopen
from canopen.objectdictionary import ObjectDictionary
from canopen.pdo.base import PdoMap, PdoVariable

from controller.process.bus_side import Reading
from runtime.common import RuntimeFailure

# ---------------------------------------------------------------- CiA 301 / 408 constants

NMT_OPERATIONAL, NMT_PRE_OPERATIONAL, NMT_STOPPED, NMT_BOOT = 0x05, 0x7F, 0x04, 0x00
NMT_CMD_START, NMT_CMD_STOP, NMT_CMD_PRE_OP, NMT_CMD_RESET_COMM = 0x01, 0x02, 0x80, 0x82
SYNC_COB_ID = 0x080

#: CiA 408 control word 0x6040, bits D (disabled), H (hold), M (device mode active),
#: R (reset fault); the device state follows the lowest three.
CW_D, CW_H, CW_M, CW_R = 0x1, 0x2, 0x4, 0x8
CW_DISABLED = CW_D
CW_HOLD = CW_D | CW_H
CW_ACTIVE = CW_D | CW_H | CW_M
#: CiA 408 status word 0x6041: the same three bits say the device state, bit 3
#: (R, "ready") is clear in the fault states.
SW_STATE_MASK = 0x7
SW_READY = 0x8
STATE_DISABLED, STATE_HOLD, STATE_ACTIVE = CW_DISABLED, CW_HOLD, CW_ACTIVE

#: Spool setpoint 0x6300 / actual 0x6301: +-16384 = +-100 % = +-10 V.
SPOOL_FULL_SCALE = 16384
COMMAND_FULL_SCALE_V = 10.0

ROLES: tuple[tuple[str, str], ...] = (
    ("valve_ax1", "valve"), ("valve_ax2", "valve"), ("encoder_ax1", "encoder"),
    ("encoder_ax2", "encoder"), ("io", "io"))

#: (index, subindex) of what each kind sends in TPDO1 and receives in RPDO1.
TPDO_MAP: dict[str, tuple[tuple[int, int], ...]] = {
    "valve": ((0x6041, 0), (0x6301, 1)),
    "encoder": ((0x6004, 0), (0x6030, 1)),
    "io": ((0x6401, 1), (0x6401, 2), (0x6401, 3), (0x6401, 4)),  # 64 bits: a PDO's all
}
RPDO_MAP: dict[str, tuple[tuple[int, int], ...]] = {
    "valve": ((0x6040, 0), (0x6300, 1)),
}
#: The I/O node's first four analog inputs in order: the chamber pressure transducers
#: (its digital inputs are the PLC's, not the control loop's: not mapped here).
PRESSURE_ROLES = ("p1_ax1", "p2_ax1", "p1_ax2", "p2_ax2")
ANALOG_FULL_SCALE = 0x7FFF


def state_name(status: int) -> str:
    """A CiA 408 status word as its device state's name."""
    if not status & SW_READY:
        return {STATE_DISABLED: "FAULT_DISABLED", STATE_HOLD: "FAULT_HOLD"}.get(
            status & SW_STATE_MASK, "FAULT" if status & SW_STATE_MASK else "NOT_READY")
    return {STATE_DISABLED: "DISABLED", STATE_HOLD: "HOLD", STATE_ACTIVE: "DEVICE_MODE_ACTIVE"
            }.get(status & SW_STATE_MASK, f"status 0x{status:04X}")


def setpoint_code(volts: float) -> int:
    """A valve command in volts as the spool setpoint (+-16384 = +-10 V), nearest,
    clamped; NaN is 0 (spool centred)."""
    if volts != volts:
        return 0
    code = round(volts / COMMAND_FULL_SCALE_V * SPOOL_FULL_SCALE)
    return max(-SPOOL_FULL_SCALE, min(SPOOL_FULL_SCALE, code))


# ---------------------------------------------------------------- settings


@dataclass(frozen=True)
class MasterSettings:
    """What the master needs (config ``[canopen]``, ``[timing]``)."""

    nodes: Mapping[str, int]  # role (ROLES) -> node id
    eds: Mapping[str, str | ObjectDictionary]  # kind -> EDS path or dictionary
    period_s: float = 0.005
    master_id: int = 0x01
    heartbeat_ms: int = 50
    heartbeat_timeout_ms: int = 150
    sync_window_us: int = 4000
    boot_timeout_s: float = 3.0
    sdo_timeout_s: float = 0.5
    tpdo_wait_s: float = 0.0
    """Realtime: how long after its SYNC the TPDOs are waited for (0: until the
    window minus a millisecond for the law and the RPDOs)."""
    pressure_full_scale_pa: float = 25e6
    resolution_nm: int = 0
    """The encoders' measuring step (0: read 0x6005 sub 1 at start)."""

    def __post_init__(self) -> None:
        missing = [r for r, _ in ROLES if r not in self.nodes]
        if missing:
            raise ValueError(f"canopen: no node id for {', '.join(missing)}")
        ids = list(self.nodes.values()) + [self.master_id]
        for role, nid in [*self.nodes.items(), ("master", self.master_id)]:
            if not 1 <= nid <= 127:
                raise ValueError(f"canopen: {role} = {nid}: a node id is 1..127")
        if len(set(ids)) != len(ids):
            raise ValueError("canopen: node ids must differ (the master's too)")
        if self.sync_window_us <= 0 or self.sync_window_us > self.period_s * 1e6:
            raise ValueError(f"canopen: sync_window_us = {self.sync_window_us}: within "
                             f"0..{self.period_s * 1e6:g} (the period)")
        if self.heartbeat_timeout_ms <= self.heartbeat_ms:
            raise ValueError(f"canopen: heartbeat_timeout_ms = {self.heartbeat_timeout_ms} must "
                             f"exceed heartbeat_ms = {self.heartbeat_ms}")

    def kind(self, role: str) -> str:
        return dict(ROLES)[role]


def node_label(role: str, node_id: int) -> str:
    return f"node 0x{node_id:02X} ({role})"


# ---------------------------------------------------------------- the bus side


@dataclass
class _Device:
    role: str
    kind: str
    node: canopen.RemoteNode
    tpdo: PdoMap | None = None
    rpdo: PdoMap | None = None
    tpdo_vars: list[PdoVariable] = field(default_factory=list)
    rpdo_vars: list[PdoVariable] = field(default_factory=list)
    heartbeat_at: float = math.nan  # monotonic
    nmt_state: int | None = None
    operational: bool = False  # a heartbeat said OPERATIONAL since the NMT start
    tpdo_cycle: int = -1  # the SYNC its last TPDO answered
    status: int | None = None
    emcy: list[tuple[int, int]] = field(default_factory=list)  # (code, register)


class CanopenIO:
    """The master's view of the network: the interface of
    :class:`controller.process.bus_side.ControllerIO` that the session uses, over
    CANopen (SYNC for the tick, TPDOs for the samples, RPDOs for the commands,
    the master's heartbeat for the controller's)."""

    has_echo = False  # the TPDOs answer the SYNC; cycle_start waits for them
    has_pressures = True
    rig_heartbeat = None
    rig_ok = True
    reset_requests = 0
    supervisor_state: int | None = None
    supervisor_seen = 0.0
    emulator_state: int | None = None
    emulator_seen = 0.0

    def __init__(self, settings: MasterSettings, bus: can.BusABC,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.settings = settings
        self.bus = bus
        self.clock = clock
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.05  # its thread stops within this once set-up is done
        self.devices: dict[str, _Device] = {}
        for role, kind in ROLES:
            od = settings.eds[kind]
            node = canopen.RemoteNode(settings.nodes[role], od)
            node.sdo.RESPONSE_TIMEOUT = settings.sdo_timeout_s
            self.network.add_node(node)
            self.devices[role] = _Device(role, kind, node)
        self.by_id = {d.node.id: d for d in self.devices.values()}
        self.heartbeat_ids = {0x700 + nid: d for nid, d in self.by_id.items()}
        self.emcy_ids = {0x080 + nid: d for nid, d in self.by_id.items()}
        self.readings: dict[str, Reading] = {}
        self.resolution_m = settings.resolution_nm * 1e-9
        self.cycle = -1  # SYNCs sent so far - 1
        self.sync_at = math.nan  # monotonic, of the last SYNC
        self.late_rpdos = 0
        self.rpdo_delay = 0.0  # the largest SYNC -> RPDO time so far, s
        self.missing_tpdos = 0  # periods whose TPDOs were not all in when the law ran
        self.fault: str | None = None
        """The first device fault, latched: node, what, code."""
        self.fault_node: int | None = None
        self.fault_code: int | None = None
        self.emcy_log: list[dict[str, Any]] = []
        self.driving = False
        self.frames_in = 0
        self.rejected = 0
        self.ignored = 0
        self.superseded = 0
        self.own_id_frames = 0
        self.monitor_heartbeats = False  # on from NMT start
        self.start_pending = False  # CanopenMaster.start done: NMT start with the first SYNC
        self.own_ids = {SYNC_COB_ID, 0x700 + settings.master_id, 0x000} | {
            0x200 + d.node.id for d in self.devices.values() if d.kind == "valve"}
        self.wanted_ids = set(self.heartbeat_ids) | set(self.emcy_ids)
        self.position_ids: list[int] = []
        self.tpdo_ids: dict[int, _Device] = {}
        for d in self.devices.values():
            d.node.emcy.add_callback(lambda e, d=d: self._on_emcy(d, e.code, e.register))
            d.node.nmt.add_heartbeat_callback(lambda s, d=d: self._on_heartbeat(d, s))

    # ------------------------------------------------------------ set-up

    def map_pdos(self) -> None:
        """Configure each device's TPDO1 / RPDO1 as the contract's mapping,
        transmission type 1 (every SYNC), by SDO (the library's PdoMap.save)."""
        for d in self.devices.values():
            nid = d.node.id
            d.node.tpdo.read(from_od=True)
            d.node.rpdo.read(from_od=True)
            tp = d.node.tpdo[1]
            tp.clear()
            for index, sub in TPDO_MAP[d.kind]:
                tp.add_variable(index, sub)
            tp.cob_id, tp.trans_type, tp.enabled = 0x180 + nid, 1, True
            tp.save()
            d.tpdo, d.tpdo_vars = tp, list(tp.map)
            self.wanted_ids.add(tp.cob_id)
            self.tpdo_ids[tp.cob_id] = d
            if d.kind == "encoder":
                self.position_ids.append(tp.cob_id)
            if d.kind in RPDO_MAP:
                rp = d.node.rpdo[1]
                rp.clear()
                for index, sub in RPDO_MAP[d.kind]:
                    rp.add_variable(index, sub)
                rp.cob_id, rp.trans_type, rp.enabled = 0x200 + nid, 1, True
                rp.save()
                d.rpdo, d.rpdo_vars = rp, list(rp.map)

    # ------------------------------------------------------------ in

    def receive(self, msg: can.Message) -> bool:
        """A frame off the bus, on the period loop's thread: the library decodes it
        (PDO maps, heartbeats, EMCYs through its callbacks). True if it was one of
        the network's the master reads."""
        fid = msg.arbitration_id
        if msg.is_extended_id or msg.is_remote_frame:
            self.ignored += 1
            return False
        if fid in self.own_ids and fid not in self.heartbeat_ids:
            if fid != 0x000:
                self.own_id_frames += 1  # another master sends SYNC or my RPDOs
            return False
        if fid not in self.wanted_ids:
            self.ignored += 1
            return False
        try:  # the library's callbacks unpack the frame (a short one: struct.error)
            self.network.notify(fid, bytearray(msg.data), msg.timestamp)
            d = self.tpdo_ids.get(fid)
            if d is not None:
                self._tpdo(d, msg.timestamp)
        except struct.error:
            self.rejected += 1
            return False
        self.frames_in += 1
        return True

    handle = receive

    def check_own(self, msg: can.Message) -> bool:
        return False

    def _tpdo(self, d: _Device, arrival: float) -> None:
        d.tpdo_cycle = self.cycle
        v = d.tpdo_vars
        if d.kind == "valve":
            d.status = int(v[0].raw)
            axis = d.role[-1]
            self.readings[f"spool_ax{axis}"] = Reading(int(v[1].raw) / SPOOL_FULL_SCALE *
                                                       COMMAND_FULL_SCALE_V, self.cycle, arrival)
            if not d.status & SW_READY:
                self._latch(d, f"status word 0x{d.status:04X} ({state_name(d.status)})",
                            d.status)
        elif d.kind == "encoder":
            axis = d.role[-1]
            self.readings[f"position_ax{axis}"] = Reading(
                int(v[0].raw) * self.resolution_m, self.cycle, arrival, arrival)
        else:
            fs = self.settings.pressure_full_scale_pa
            for role, var in zip(PRESSURE_ROLES, v[:4], strict=True):
                self.readings[role] = Reading(int(var.raw) / ANALOG_FULL_SCALE * fs,
                                              self.cycle, arrival, arrival)

    def _on_heartbeat(self, d: _Device, state: int) -> None:
        d.heartbeat_at = self.clock()
        d.nmt_state = state
        if state == NMT_OPERATIONAL:
            d.operational = True
        # a heartbeat sent before the NMT start reached the node still says
        # PRE-OPERATIONAL: a fault is leaving OPERATIONAL, or booting again
        if self.monitor_heartbeats and (state == NMT_BOOT or (
                d.operational and state != NMT_OPERATIONAL)):
            what = "boot-up (it restarted)" if state == NMT_BOOT else \
                f"NMT state {canopen.nmt.NMT_STATES.get(state, hex(state))}"
            self._latch(d, f"{what} during the run", state)

    def _on_emcy(self, d: _Device, code: int, register: int) -> None:
        d.emcy.append((code, register))
        self.emcy_log.append({"node": d.node.id, "role": d.role, "code": code,
                              "register": register, "t": self.clock()})
        if code & 0xFF00:
            self._latch(d, f"EMCY 0x{code:04X} (error register 0x{register:02X})", code)

    def _latch(self, d: _Device, what: str, code: int) -> None:
        if self.fault is None:
            self.fault = f"{node_label(d.role, d.node.id)}: {what}"
            self.fault_node, self.fault_code = d.node.id, code

    def check_heartbeats(self) -> None:
        """The heartbeat consumer: a device silent for longer than its timeout."""
        if not self.monitor_heartbeats:
            return
        now = self.clock()
        limit = self.settings.heartbeat_timeout_ms / 1e3
        for d in self.devices.values():
            silent = now - d.heartbeat_at
            if not silent <= limit:
                self._latch(d, f"heartbeat lost ({silent * 1e3:.0f} ms silent, timeout "
                               f"{self.settings.heartbeat_timeout_ms} ms)", 0)

    # ------------------------------------------------------------ the period

    def sync_message(self) -> can.Message:
        return can.Message(arbitration_id=SYNC_COB_ID, data=b"", is_extended_id=False)

    def answered(self, tick_lo: int = 0) -> bool:
        """Every device's TPDO answering the last SYNC is in."""
        return all(d.tpdo_cycle == self.cycle for d in self.devices.values())

    def cycle_start(self, bus: can.BusABC, wait_s: float,
                    on_timeout: Callable[[], None] | None = None) -> None:
        """SYNC, then the TPDOs it triggers, received for up to ``wait_s``; frames
        that came before are taken first (a heartbeat, an EMCY)."""
        while (msg := bus.recv(timeout=0)) is not None:
            self.receive(msg)
        if self.start_pending:  # NMT start right before the first SYNC: the valves'
            self.start_pending = False  # command timeout runs from here, RPDOs follow
            bus.send(can.Message(arbitration_id=0x000, data=bytes([NMT_CMD_START, 0]),
                                 is_extended_id=False))
            now = self.clock()
            for d in self.devices.values():
                d.heartbeat_at = now
            self.monitor_heartbeats = True
        self.cycle += 1
        bus.send(self.sync_message())
        self.sync_at = self.clock()
        deadline = self.sync_at + wait_s
        while not self.answered():
            left = deadline - self.clock()
            if left <= 0:
                if on_timeout is not None:
                    on_timeout()
                else:
                    self.missing_tpdos += 1
                    return
                deadline = self.clock() + wait_s
                continue
            msg = bus.recv(timeout=left)
            if msg is not None:
                self.receive(msg)

    def position(self, axis: int) -> Reading | None:
        return self.readings.get(f"position_ax{axis}")

    def pressure(self, name: str) -> float:
        r = self.readings.get(name)
        return math.nan if r is None else r.value

    def reference(self) -> None:
        return None

    def answer_arrival(self, tick_lo: int) -> float | None:
        return None

    def forget_echo(self, tick_lo: int) -> None:
        return None

    def command_volts(self, volts: float, axis: int = 1) -> float:
        return setpoint_code(volts) / SPOOL_FULL_SCALE * COMMAND_FULL_SCALE_V

    def command_messages(self, v1: float, v2: float, tick: int) -> list[can.Message]:
        """The valves' RPDOs: control word (DEVICE_MODE_ACTIVE while driving, else
        DISABLED) and spool setpoint (0 while not driving); the SYNC -> RPDO time
        checked against the window."""
        out = []
        control = CW_ACTIVE if self.driving and self.fault is None else CW_DISABLED
        for axis, volts in ((1, v1), (2, v2)):
            d = self.devices[f"valve_ax{axis}"]
            assert d.rpdo is not None
            d.rpdo_vars[0].raw = control
            d.rpdo_vars[1].raw = setpoint_code(volts) if control == CW_ACTIVE else 0
            out.append(can.Message(arbitration_id=d.rpdo.cob_id, data=bytes(d.rpdo.data),
                                   is_extended_id=False))
        if not math.isnan(self.sync_at):
            delay = self.clock() - self.sync_at
            self.rpdo_delay = max(self.rpdo_delay, delay)
            if delay > self.settings.sync_window_us * 1e-6:
                self.late_rpdos += 1
        return out

    def tick_message(self, k: int) -> None:
        return None  # the SYNC is the tick, sent by cycle_start

    def heartbeat(self, state: str, alive: int, fault: int = 0) -> can.Message:
        """The master's own heartbeat (0x700 + master id): OPERATIONAL while it runs."""
        self.driving = state == "RUNNING"
        nmt = NMT_OPERATIONAL if state in ("RUNNING", "FAULT") else NMT_PRE_OPERATIONAL
        return can.Message(arbitration_id=0x700 + self.settings.master_id, data=bytes([nmt]),
                           is_extended_id=False)

    def status(self, sync: str, sync_err_m: float, tick: int) -> None:
        return None

    def deadzone(self, axis: int, delta: tuple[float, ...]) -> None:
        return None

    def rig_heartbeat_text(self) -> str:
        return self.fault or "no device fault"

    def bus_fault(self) -> str | None:
        return self.fault

    def summary(self) -> dict[str, Any]:
        """metrics.json's ``canopen`` block."""
        return {
            "nodes": {d.role: {"id": d.node.id, "nmt_state": d.nmt_state,
                               "status_word": d.status,
                               "device_state": None if d.status is None
                               else state_name(d.status)}
                      for d in self.devices.values()},
            "syncs": self.cycle + 1,
            "sync_window_s": self.settings.sync_window_us * 1e-6,
            "late_rpdos": self.late_rpdos,
            "rpdo_delay_max_s": self.rpdo_delay,
            "missing_tpdos": self.missing_tpdos,
            "emcy": self.emcy_log,
            "fault": None if self.fault is None else {
                "what": self.fault, "node": self.fault_node, "code": self.fault_code},
        }


# ---------------------------------------------------------------- start and stop


class CanopenMaster:
    """The NMT master's start-up and stop around a :class:`CanopenIO`."""

    def __init__(self, io: CanopenIO, log: Callable[[str], None] = lambda s: None) -> None:
        self.io = io
        self.log = log

    def start(self, stop: Callable[[], bool] = lambda: False) -> None:
        """Boot-ups, identity, SDO configuration, enable sequence, NMT start. A
        device that does not answer as its EDS says is a one-line RuntimeFailure."""
        io, s = self.io, self.io.settings
        network = io.network
        booted: dict[int, float] = {}

        def boot(can_id: int, data: bytearray, timestamp: float) -> None:
            if data and data[0] == NMT_BOOT:
                booted.setdefault(can_id - 0x700, timestamp)

        for nid in io.by_id:
            network.subscribe(0x700 + nid, boot)
        network.connect()
        try:
            network.nmt.send_command(NMT_CMD_RESET_COMM)  # every node boots up again
            deadline = time.monotonic() + s.boot_timeout_s
            while len(booted) < len(io.by_id) and time.monotonic() < deadline and not stop():
                time.sleep(0.005)
            missing = [node_label(d.role, nid) for nid, d in io.by_id.items()
                       if nid not in booted]
            if missing and not stop():
                raise RuntimeFailure(f"canopen: no boot-up from {', '.join(missing)} within "
                                     f"{s.boot_timeout_s:g} s: is it powered and on the bus?")
            for nid in io.by_id:
                network.unsubscribe(0x700 + nid, boot)
            if stop():
                return
            for d in io.devices.values():
                self._identity(d)
            if not s.resolution_nm:
                nm = {int(d.node.sdo[0x6005][1].raw) for d in io.devices.values()
                      if d.kind == "encoder"}
                if len(nm) != 1:
                    raise RuntimeFailure(f"canopen: the encoders' measuring steps differ: "
                                         f"{sorted(nm)} nm")
                io.resolution_m = nm.pop() * 1e-9
            io.map_pdos()
            for d in io.devices.values():
                sdo = d.node.sdo
                sdo[0x1017].raw = s.heartbeat_ms
                if 0x1006 in d.node.object_dictionary:
                    sdo[0x1006].raw = round(s.period_s * 1e6)
                if 0x1007 in d.node.object_dictionary:
                    sdo[0x1007].raw = s.sync_window_us
            for role in ("valve_ax1", "valve_ax2"):
                self._enable(io.devices[role])
            io.start_pending = True
            self.log(f"controller: canopen: {len(io.by_id)} nodes booted and configured, the "
                     f"valves enabled; NMT start with the first SYNC (every {s.period_s * 1e3:g} ms, window "
                     f"{s.sync_window_us} us, heartbeats {s.heartbeat_ms} ms, timeout "
                     f"{s.heartbeat_timeout_ms} ms)")
        except canopen.SdoCommunicationError as exc:
            raise RuntimeFailure(f"canopen: SDO: {exc}") from None
        except canopen.SdoAbortedError as exc:
            raise RuntimeFailure(f"canopen: SDO refused: {exc}") from None
        finally:
            self._release()

    def _release(self) -> None:
        """The notifier thread stops: from here the period loop reads the bus."""
        notifier = self.io.network.notifier
        if notifier is not None:
            notifier.stop(1.0)
            self.io.network.notifier = None

    def _identity(self, d: _Device) -> None:
        od = d.node.object_dictionary[0x1018]
        sdo = d.node.sdo[0x1018]
        for sub, what in ((1, "vendor id"), (2, "product code"), (3, "revision")):
            want = od[sub].default
            got = sdo[sub].raw
            if got != want:
                raise RuntimeFailure(f"canopen: {node_label(d.role, d.node.id)}: identity "
                                     f"{what} 0x{got:X}, its EDS says 0x{want:X}: another "
                                     f"device at this id?")

    def _enable(self, d: _Device) -> None:
        """CiA 408: DISABLED -> HOLD -> DEVICE_MODE_ACTIVE by the control word,
        each state checked in the status word."""
        sdo = d.node.sdo
        for control, want in ((CW_DISABLED, STATE_DISABLED), (CW_HOLD, STATE_HOLD),
                              (CW_ACTIVE, STATE_ACTIVE)):
            sdo[0x6040].raw = control
            status = int(sdo[0x6041].raw)
            if not status & SW_READY or status & SW_STATE_MASK != want:
                raise RuntimeFailure(
                    f"canopen: {node_label(d.role, d.node.id)}: control word 0x{control:04X} "
                    f"gave status word 0x{status:04X} ({state_name(status)}), not "
                    f"{state_name(want | SW_READY)}")
            d.status = status

    def stop(self) -> None:
        """Setpoints 0, the valves DISABLED (an RPDO acted on at a SYNC), NMT
        pre-operational for every node. Best effort: the bus may be gone."""
        io = self.io
        io.driving = False
        try:
            for _ in range(2):
                for m in io.command_messages(0.0, 0.0, 0):
                    io.bus.send(m)
                io.bus.send(io.sync_message())
            io.bus.send(can.Message(arbitration_id=0x000, data=bytes([NMT_CMD_PRE_OP, 0]),
                                    is_extended_id=False))
        except can.CanError:
            pass


def default_eds() -> dict[str, str]:
    """The EDS files shipped with the package, by node kind."""
    here = Path(__file__).resolve().parents[2] / "bus" / "canopen" / "eds"
    return {kind: str(here / f"twinrig-{kind}.eds") for kind in ("valve", "encoder", "io")}
