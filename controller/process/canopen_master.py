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

import functools
import math
import struct
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import can
import canopen
from canopen.objectdictionary import ObjectDictionary, ODRecord
from canopen.pdo.base import PdoMap

from bus.canopen import dictionary
from bus.counter import RollingCounter
from controller.process.bus_side import Reading
from runtime.common import RuntimeFailure
from runtime.config import Config

# ---------------------------------------------------------------- CiA 301 / 408 constants

NMT_OPERATIONAL, NMT_PRE_OPERATIONAL, NMT_STOPPED, NMT_BOOT = 0x05, 0x7F, 0x04, 0x00
NMT_CMD_START, NMT_CMD_STOP, NMT_CMD_PRE_OP, NMT_CMD_RESET_COMM = 0x01, 0x02, 0x80, 0x82
SYNC_COB_ID = 0x080

#: The valve's control words (``bus.canopen.dictionary``: D enable, H hold, M active).
CW_DISABLED = 0
CW_HOLD = dictionary.CW_ENABLE | dictionary.CW_HOLD
CW_ACTIVE = CW_HOLD | dictionary.CW_ACTIVE
ValveState = dictionary.ValveState
FAULT_STATES = (ValveState.FAULT_HOLD, ValveState.FAULT)
SPOOL_FULL_SCALE = dictionary.SPOOL_FULL_SCALE
COMMAND_FULL_SCALE_V = dictionary.SPOOL_FULL_SCALE_V

ROLES: tuple[tuple[str, str], ...] = (
    ("valve_ax1", "valve"), ("valve_ax2", "valve"), ("encoder_ax1", "encoder"),
    ("encoder_ax2", "encoder"), ("io", "io"))
#: The I/O node's analog inputs (0x6401.n) that are the chamber pressures the law's
#: trace records, by the dictionary's names.
PRESSURE_ROLES = ("p1_ax1", "p2_ax1", "p1_ax2", "p2_ax2")
#: The I/O node's digital outputs (0x6200.1) while the controller drives: motors on,
#: unloading valves closed, amplifiers enabled; a fault takes the amplifiers' away.
DO_RUN = tuple(dictionary.DO_BITS)
DO_SAFE = tuple(b for b in DO_RUN if not b.startswith("amp_enable"))


def device_state(status: int) -> ValveState | None:
    """A CiA 408 status word's device state (bits 8..11), None if not one."""
    try:
        return ValveState((status >> dictionary.SW_STATE_SHIFT) & 0xF)
    except ValueError:
        return None


def state_name(status: int) -> str:
    st = device_state(status)
    return st.name if st is not None else f"status 0x{status:04X}"


def setpoint_code(volts: float) -> int:
    """A valve command in volts as the spool setpoint (+-16384 = +-10 V), nearest,
    clamped; NaN is 0 (spool centred)."""
    if volts != volts:
        return 0
    code = round(volts / COMMAND_FULL_SCALE_V * SPOOL_FULL_SCALE)
    return max(-SPOOL_FULL_SCALE, min(SPOOL_FULL_SCALE, code))


def _bits(names: tuple[str, ...]) -> int:
    return sum(1 << dictionary.DO_BITS.index(n) for n in names)


# ---------------------------------------------------------------- settings


@dataclass(frozen=True)
class MasterSettings:
    """What the master needs (config ``[canopen]``, ``[timing]``)."""

    nodes: Mapping[str, int]  # role (ROLES) -> node id
    eds: Mapping[str, str | ObjectDictionary] = field(default_factory=lambda: {
        k: str(dictionary.eds_path(k)) for k in dictionary.KINDS})
    """Kind -> its EDS (the shipped files by default) or a dictionary."""
    period_s: float = 0.005
    master_id: int = 0x01
    heartbeat_ms: int = dictionary.HEARTBEAT_MS
    heartbeat_timeout_ms: int = 150
    sync_window_us: int = dictionary.SYNC_WINDOW_US
    boot_timeout_s: float = 3.0
    sdo_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        missing = [r for r, _ in ROLES if r not in self.nodes]
        if missing:
            raise ValueError(f"canopen: no node id for {', '.join(missing)}")
        if not 0 < self.sync_window_us < self.period_s * 1e6:
            raise ValueError(f"canopen: sync_window_us = {self.sync_window_us}: within the "
                             f"period ({self.period_s * 1e6:g} us)")
        if self.heartbeat_timeout_ms <= self.heartbeat_ms:
            raise ValueError(f"canopen: heartbeat_timeout_ms = {self.heartbeat_timeout_ms} must "
                             f"exceed heartbeat_ms = {self.heartbeat_ms}")

    @classmethod
    def from_config(cls, cfg: Config) -> MasterSettings:
        co = cfg.canopen
        return cls(nodes=co.node_ids(), period_s=cfg.timing.period_s, master_id=co.master_id,
                   heartbeat_ms=co.heartbeat_ms, heartbeat_timeout_ms=co.heartbeat_timeout_ms,
                   sync_window_us=co.sync_window_us, boot_timeout_s=co.boot_timeout_s)


def node_label(role: str, node_id: int) -> str:
    return f"node 0x{node_id:02X} ({role})"


# ---------------------------------------------------------------- the bus side


@dataclass
class _Device:
    role: str
    kind: str
    nid: int
    node: canopen.RemoteNode
    tpdos: list[tuple[int, PdoMap]] = field(default_factory=list)  # (COB-ID, map)
    rpdo: tuple[int, PdoMap] | None = None
    heartbeat_at: float = math.nan  # the master's clock
    nmt_state: int | None = None
    operational: bool = False  # a heartbeat said OPERATIONAL since the NMT start
    status: int | None = None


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
            nid = settings.nodes[role]
            node = canopen.RemoteNode(nid, settings.eds[kind])
            node.sdo.RESPONSE_TIMEOUT = settings.sdo_timeout_s
            self.network.add_node(node)
            d = self.devices[role] = _Device(role, kind, nid, node)
            node.emcy.add_callback(functools.partial(self._on_emcy, d))
            node.nmt.add_heartbeat_callback(functools.partial(self._on_heartbeat, d))
        self.by_id = {d.nid: d for d in self.devices.values()}
        self.readings: dict[str, Reading] = {}
        self.resolution_m = dictionary.ENCODER_STEP_NM * 1e-9
        self.full_scale_pa = {name: float(dictionary.ANALOG_FULL_SCALE_PA)
                              for name in dictionary.ANALOG_INPUTS}
        self.cycle = -1  # SYNCs sent so far - 1
        self.sync_at = math.nan  # the master's clock, of the last SYNC
        self.late_rpdos = 0
        self.check_window = True
        """Realtime. In lockstep the SYNC is the clock: the RPDOs are in before the
        next one by construction, whatever the wall clock says."""
        self.late_cycles: list[int] = []  # the SYNCs of the first late RPDOs
        self.react = True
        """A device fault disables the valves (off only in a fault scenario's mutant)."""
        self.supervisor_counter: RollingCounter | None = None
        """The supervisor's heartbeat counter: none here (a CANopen rig's supervisor
        listens to the network and sends no heartbeat to the master)."""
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
        self.monitor_heartbeats = False  # on from the NMT start
        self.start_pending = False  # CanopenMaster.start done: NMT start with the first SYNC
        self.stopping = False  # CanopenMaster.stop: the valves to DISABLED
        self.wanted_ids = {0x700 + nid for nid in self.by_id} | {0x080 + nid
                                                                for nid in self.by_id}
        self.own_ids = {SYNC_COB_ID, 0x700 + settings.master_id}
        self.position_ids: list[int] = []
        self._tpdo_of: dict[int, tuple[_Device, PdoMap]] = {}
        self.tpdo_cycle: dict[int, int] = {}  # COB-ID -> the SYNC it last answered

    # ------------------------------------------------------------ set-up

    def map_pdos(self) -> None:
        """Each device's PDOs as the dictionary's defaults (``DEFAULT_PDOS``),
        transmission type 1 (every SYNC), written by SDO (canopen's PdoMap.save);
        the unused ones disabled."""
        for d in self.devices.values():
            nid = d.nid
            rpdos, tpdos = dictionary.DEFAULT_PDOS[d.kind]
            d.node.tpdo.read(from_od=True)  # type: ignore[no-untyped-call]
            d.node.rpdo.read(from_od=True)  # type: ignore[no-untyped-call]
            for plan, maps in ((tpdos, d.node.tpdo), (rpdos, d.node.rpdo)):
                for p in plan:
                    m = maps[p.number]
                    m.clear()
                    for index, sub, _bits in p.entries:
                        m.add_variable(index, sub)
                    cob = p.cob_base + nid
                    m.cob_id, m.trans_type = cob, dictionary.TRANSMISSION_SYNC
                    m.enabled = p.enabled and bool(p.entries)
                    m.save()
                    if not m.enabled:
                        continue
                    if maps is d.node.tpdo:
                        d.tpdos.append((cob, m))
                        self._tpdo_of[cob] = (d, m)
                        self.tpdo_cycle[cob] = -1
                        self.wanted_ids.add(cob)
                        if d.kind == "encoder":
                            self.position_ids.append(cob)
                    else:
                        d.rpdo = (cob, m)
                        self.own_ids.add(cob)

    # ------------------------------------------------------------ in

    def receive(self, msg: can.Message) -> bool:
        """A frame off the bus, on the period loop's thread: the library decodes it
        (PDO maps, heartbeats, EMCYs through its callbacks). True if it was one of
        the network's the master reads."""
        fid = msg.arbitration_id
        if msg.is_extended_id or msg.is_remote_frame:
            self.ignored += 1
            return False
        if fid in self.own_ids:
            self.own_id_frames += 1  # another master sends SYNC or my RPDOs
            return False
        if fid not in self.wanted_ids:
            self.ignored += 1
            return False
        try:  # the library's callbacks unpack the frame (a short one: struct.error)
            self.network.notify(fid, bytearray(msg.data), msg.timestamp)
            got = self._tpdo_of.get(fid)
            if got is not None:
                self._tpdo(got[0], got[1], msg.timestamp)
                self.tpdo_cycle[fid] = self.cycle
        except struct.error:
            self.rejected += 1
            return False
        self.frames_in += 1
        return True

    handle = receive

    def check_own(self, msg: can.Message) -> bool:
        return False

    def _tpdo(self, d: _Device, m: PdoMap, arrival: float) -> None:
        if d.kind == "valve":
            d.status = int(m[0x6041].raw)
            st = device_state(d.status)
            if d.status & dictionary.SW_FAULT or st in FAULT_STATES:
                self._latch(d, f"status word 0x{d.status:04X} ({state_name(d.status)})",
                            d.status)
        elif d.kind == "encoder":
            self.readings[f"position_ax{d.role[-1]}"] = Reading(
                int(m[0x6004].raw) * self.resolution_m, self.cycle, arrival, arrival)
        else:
            for var in m:
                if var.index == 0x6401:
                    name = dictionary.ANALOG_INPUTS[var.subindex - 1]
                    self.readings[name] = Reading(
                        int(var.raw) / dictionary.ANALOG_MAX * self.full_scale_pa[name],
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

    def _on_emcy(self, d: _Device, e: canopen.emcy.EmcyError) -> None:
        self.emcy_log.append({"node": d.nid, "role": d.role, "code": e.code,
                              "register": e.register, "t": self.clock()})
        if e.code & 0xFF00:
            self._latch(d, f"EMCY 0x{e.code:04X} (error register 0x{e.register:02X})", e.code)

    def _latch(self, d: _Device, what: str, code: int) -> None:
        if self.fault is None:
            self.fault = f"{node_label(d.role, d.nid)}: {what}"
            self.fault_node, self.fault_code = d.nid, code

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

    def answered_any(self) -> bool:
        """Some device answered the last SYNC (so the SYNC itself came through)."""
        return any(c == self.cycle for c in self.tpdo_cycle.values())

    def answered(self, tick_lo: int = 0) -> bool:
        """Every device's TPDOs answering the last SYNC are in."""
        return all(c == self.cycle for c in self.tpdo_cycle.values())

    def cycle_start(self, bus: can.BusABC, wait_s: float,
                    on_timeout: Callable[[], bool] | None = None) -> None:
        """SYNC, then the TPDOs it triggers, received for up to ``wait_s`` (then
        ``on_timeout``, if given, says whether to wait another ``wait_s``; else,
        or when it says no, the period runs on what came, counted in
        ``missing_tpdos``); frames that came before are taken first (a
        heartbeat, an EMCY)."""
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
        deadline = time.monotonic() + wait_s
        while not self.answered():
            left = deadline - time.monotonic()
            if left <= 0:
                if on_timeout is None or not on_timeout():
                    self.missing_tpdos += 1
                    return
                deadline = time.monotonic() + wait_s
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
        """The voltage the setpoint sent for ``volts`` stands for."""
        return setpoint_code(volts) / SPOOL_FULL_SCALE * COMMAND_FULL_SCALE_V

    def command_messages(self, v1: float, v2: float, tick: int) -> list[can.Message]:
        """The valves' RPDOs (control word DEVICE_MODE_ACTIVE and the setpoint while
        driving; else HOLD and 0, and DISABLED once a device fault latched) and
        the I/O node's digital outputs; the SYNC -> RPDO time checked against the
        window."""
        out: list[can.Message] = []
        if self.devices["valve_ax1"].rpdo is None or self.devices["valve_ax2"].rpdo is None:
            return out  # not configured (the start-up failed): nothing was ever commanded
        fault = self.fault is not None and self.react
        driving = self.driving and not fault and not self.stopping
        safe = not fault and not self.stopping
        control = CW_ACTIVE if driving else (CW_HOLD if safe else CW_DISABLED)
        for axis, volts in ((1, v1), (2, v2)):
            d = self.devices[f"valve_ax{axis}"]
            assert d.rpdo is not None
            cob, m = d.rpdo
            m[0x6040].raw = control
            m[0x6300].raw = setpoint_code(volts) if driving else 0
            out.append(can.Message(arbitration_id=cob, data=bytes(m.data), is_extended_id=False))
        io = self.devices["io"].rpdo
        if io is not None:
            cob, m = io
            m[0x6200].raw = _bits(DO_RUN if safe else DO_SAFE)
            out.append(can.Message(arbitration_id=cob, data=bytes(m.data), is_extended_id=False))
        if self.check_window and not math.isnan(self.sync_at):
            delay = self.clock() - self.sync_at
            self.rpdo_delay = max(self.rpdo_delay, delay)
            if delay > self.settings.sync_window_us * 1e-6:
                self.late_rpdos += 1
                if len(self.late_cycles) < 16:
                    self.late_cycles.append(self.cycle)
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
            "nodes": {d.role: {"id": d.nid, "nmt_state": d.nmt_state,
                               "status_word": d.status,
                               "device_state": None if d.status is None
                               else state_name(d.status)}
                      for d in self.devices.values()},
            "syncs": self.cycle + 1,
            "sync_window_s": self.settings.sync_window_us * 1e-6,
            "late_rpdos": self.late_rpdos,
            "late_rpdo_syncs": self.late_cycles,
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
        """Boot-ups, identity, SDO configuration, enable sequence; NMT start comes
        with the first SYNC (:meth:`CanopenIO.cycle_start`). A device that does
        not answer as its EDS says is a one-line RuntimeFailure."""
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
            if stop():
                return
            if missing:
                raise RuntimeFailure(f"canopen: no boot-up from {', '.join(missing)} within "
                                     f"{s.boot_timeout_s:g} s: is it powered and on the bus?")
            for nid in io.by_id:
                network.unsubscribe(0x700 + nid, boot)
            for d in io.devices.values():
                self._identity(d)
            steps = {int(d.node.sdo[0x6005][1].raw) for d in io.devices.values()
                     if d.kind == "encoder"}
            if len(steps) != 1:
                raise RuntimeFailure(f"canopen: the encoders' measuring steps differ: "
                                     f"{sorted(steps)} nm")
            io.resolution_m = steps.pop() * 1e-9
            sdo_io = io.devices["io"].node.sdo
            for n, name in enumerate(dictionary.ANALOG_INPUTS, start=1):
                io.full_scale_pa[name] = float(sdo_io[0x2401][n].raw)
            io.map_pdos()
            for d in io.devices.values():
                sdo = d.node.sdo
                sdo[0x1017].raw = s.heartbeat_ms
                sdo[0x1006].raw = round(s.period_s * 1e6)
                sdo[0x1007].raw = s.sync_window_us
            for role in ("valve_ax1", "valve_ax2"):
                self._enable(io.devices[role])
            io.start_pending = True
            self.log(f"controller: canopen: {len(io.by_id)} nodes booted and configured, the "
                     f"valves enabled; NMT start with the first SYNC (every "
                     f"{s.period_s * 1e3:g} ms, window {s.sync_window_us} us, heartbeats "
                     f"{s.heartbeat_ms} ms, timeout {s.heartbeat_timeout_ms} ms)")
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
        assert isinstance(od, ODRecord)
        sdo = d.node.sdo[0x1018]
        for sub, what in ((1, "vendor id"), (2, "product code"), (3, "revision"),
                          (4, "serial number")):
            want = od[sub].default
            got = sdo[sub].raw
            if got != want:
                raise RuntimeFailure(f"canopen: {node_label(d.role, d.nid)}: identity "
                                     f"{what} 0x{got:X}, its EDS says 0x{want:X}: another "
                                     f"device at this id?")

    def _enable(self, d: _Device) -> None:
        """CiA 408: DISABLED -> HOLD -> DEVICE_MODE_ACTIVE by the control word,
        each state checked in the status word."""
        sdo = d.node.sdo
        for control, want in ((CW_DISABLED, ValveState.DISABLED), (CW_HOLD, ValveState.HOLD),
                              (CW_ACTIVE, ValveState.DEVICE_MODE_ACTIVE)):
            sdo[0x6040].raw = control
            status = int(sdo[0x6041].raw)
            if device_state(status) != want:
                raise RuntimeFailure(
                    f"canopen: {node_label(d.role, d.nid)}: control word 0x{control:04X} "
                    f"gave status word 0x{status:04X} ({state_name(status)}), not {want.name}")
            d.status = status

    def stop(self) -> None:
        """Setpoints 0, the valves DISABLED (RPDOs acted on at a SYNC), NMT
        pre-operational for every node. Best effort: the bus may be gone."""
        io = self.io
        io.driving = False
        io.stopping = True  # the RPDOs now say DISABLED
        io.check_window = False  # (no SYNC of their own: not late RPDOs)
        try:
            for _ in range(2):
                for m in io.command_messages(0.0, 0.0, 0):
                    io.bus.send(m)
                io.bus.send(io.sync_message())
            io.bus.send(can.Message(arbitration_id=0x000, data=bytes([NMT_CMD_PRE_OP, 0]),
                                    is_extended_id=False))
        except can.CanError:
            pass
