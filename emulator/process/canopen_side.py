"""The emulator's CANopen bus side: the rig as CANopen devices (CiA 301) instead of
twinrig's DBC (``[canopen] enabled = true``, ``twinrig emulator --profile canopen``).

Per axis a CiA 408 valve node and a CiA 406 encoder node, one CiA 401 I/O node
for the pressure transducers and the PLC's DI/DO; their object dictionaries,
PDOs, device states and EMCY codes are :mod:`bus.canopen.dictionary`'s (the
EDS files are generated from the same). Node ids from ``[canopen]``.

Each node is a ``canopen.LocalNode`` (its SDO server: expedited and
segmented transfers, on its object dictionary and data store) with what
LocalNode leaves out filled in by :class:`Device`:

- NMT: canopen's ``NmtSlave`` keeps the state and the heartbeat producer
  (0x1017, writable by SDO), but on a command from the master only changes
  its state number; here reset node (the whole dictionary to its defaults)
  and reset communication (0x1000..0x1FFF) re-initialise, send the boot-up
  (0x700 + id, state 0) and enter PRE-OPERATIONAL, as at start.
- PDOs linked to the dictionary: LocalNode's TPDOs carry no values of its
  dictionary and never start on OPERATIONAL. Here, on each SYNC, a node in
  OPERATIONAL samples its inputs into the dictionary and sends each valid
  TPDO of transmission type n (1..240: every n-th SYNC), packed from the
  dictionary by its mapping (0x1Axx); received RPDOs are written into the
  dictionary by their mapping (0x16xx) at the next SYNC (types 0..240) or at
  once (254, 255), only in OPERATIONAL. The PDO parameters (0x14xx..0x1Bxx)
  are written by SDO only in PRE-OPERATIONAL (abort 0x08000022 otherwise),
  a mapping only to existing PDO-mappable objects of whole bytes, at most 64
  bits (aborts 0x06040041, 0x06040042). The valve's RPDO1 event timer
  (0x1400.5) is its command deadline (below).
- Heartbeat consumer (0x1016): LocalNode cannot consume heartbeats. Here a
  node with an entry (producer id, time) set watches that producer; a
  heartbeat older than the time is EMCY 0x8130 and the error behaviour of
  0x1029.1 (0: OPERATIONAL -> PRE-OPERATIONAL).
- EMCY with the error register (0x1001) and the pre-defined error field
  (0x1003, newest first), through canopen's ``EmcyProducer``; in STOPPED
  neither EMCY nor SDO (CiA 301: only NMT and heartbeats), which canopen's
  SDO server would still answer.

The devices (:class:`ValveDevice`, :class:`EncoderDevice`, :class:`IoDevice`):

- valve: the CiA 408 device state machine on the control word (states and
  bits in :mod:`bus.canopen.dictionary`); the setpoint (0x6300.1, +-16384 =
  +-10 V) reaches the amplifier only in DEVICE_MODE_ACTIVE with the NMT state
  OPERATIONAL, clamped to 0x6320, else 0 V (spool centred). In HOLD or
  ACTIVE and OPERATIONAL, no RPDO1 for the event timer (0x1400.5, 15 ms) is
  a command timeout: spool centred, FAULT_HOLD, EMCY 0x8250, status bit 6;
  the supply pressure below 0x2300 is EMCY 0x3100 (a warning, status bit 5,
  cleared when it recovers). A fault reset (control word bit 3) clears the
  fault, sends EMCY 0x0000 and goes to DISABLED. 0x6301.1 is the actual
  spool position.
- encoder: the rod position from the plant (the position sensor's faults of
  a fault scenario applied) plus Gaussian noise (``[canopen]
  encoder_noise_um``, seeded), quantised to the measuring step 0x6005.1 (1
  um): this replaces the 12-bit ADC on the position path. Speed 0x6030.1 in
  mm/s. Outside the measuring range (0x2600): alarm 0x6503 bit 0 and EMCY
  0xFF01.
- io: the supply and chamber pressures of both axes (0x6401.1..6, 16 bit, 0x7FFF
  = the transducers' 10 MPa: 305 Pa a step, no noise; the supply
  transducer's faults of a scenario applied), the PLC inputs (0x6000.1..2),
  the PLC outputs from its RPDO (0x6200.1) to the rig.

Clocks. Lockstep: the SYNC (0x080) is the tick: on each SYNC the valves'
commands of the previous cycle are applied (0 V on the first), the plant
advances one control period, then every OPERATIONAL node sends its TPDOs.
Realtime: the plant runs on the 1 ms clock; at each SYNC the commands go to
the amplifiers at the next tick and the TPDOs carry the newest sample.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, TextIO

import can
import canopen
import numpy as np
from canopen.objectdictionary import ODRecord, ODVariable
from canopen.sdo.exceptions import SdoAbortedError

from bus.canopen import dictionary as cd
from bus.messages import Axis, DacCommand, Frame, PlcOutputs, Tick
from emulator.daq import dac_code
from emulator.station import Station
from runtime.config import Config

SYNC_COB_ID = 0x080
NMT_COB_ID = 0x000
HEARTBEAT_BASE = 0x700

# SDO abort codes (CiA 301)
ABORT_DEVICE_STATE = 0x08000022
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_VALUE_RANGE = 0x06090030


class NmtState(IntEnum):
    """CiA 301 NMT states (the heartbeat's byte)."""

    INITIALISING = 0
    STOPPED = 4
    OPERATIONAL = 5
    PRE_OPERATIONAL = 127


NMT_START, NMT_STOP, NMT_PRE_OP, NMT_RESET_NODE, NMT_RESET_COMM = 0x01, 0x02, 0x80, 0x81, 0x82


@dataclass
class _Pdo:
    """One PDO as its parameters in the dictionary say."""

    number: int
    cob_id: int
    trans_type: int
    entries: tuple[tuple[int, int, int], ...]  # (index, subindex, bytes)
    event_timer_ms: int = 0
    syncs: int = 0  # TPDO: SYNCs since its last transmission


@dataclass
class CanopenCounters:
    syncs: int = 0
    tpdos: int = 0
    rpdos: int = 0
    rpdos_not_operational: int = 0  # received outside OPERATIONAL: not processed
    rpdos_short: int = 0  # shorter than their mapping: EMCY 0x8210, not processed
    rpdos_outside_window: int = 0  # realtime: after the synchronous window, discarded
    nmt_commands: int = 0
    emcys: int = 0
    command_timeouts: int = 0
    heartbeat_timeouts: int = 0


def _variable(od: canopen.ObjectDictionary, index: int, sub: int) -> ODVariable:
    obj = od[index]
    if isinstance(obj, ODVariable):
        return obj
    var = obj[sub]
    assert isinstance(var, ODVariable)
    return var


class Device:
    """One CANopen node: canopen's LocalNode plus the services it leaves to us (see the
    module docstring). Subclasses add the profile: :meth:`sample` (inputs into the
    dictionary, at SYNC), :meth:`on_written` (an object written by SDO or RPDO),
    :meth:`check` (per SYNC, after the RPDOs), :meth:`reset_application`."""

    kind = ""

    def __init__(self, node_id: int, network: canopen.Network, cfg: Config,
                 counters: CanopenCounters, log: TextIO, clock: Callable[[], float]) -> None:
        co = cfg.canopen
        self.id = node_id
        self.name = f"{self.kind} {node_id:#04x}"
        self.cfg = cfg
        self.log = log
        self.counts = counters
        self.clock = clock  # device time, s (the plant's)
        self.od = cd.build(self.kind, node_id, heartbeat_ms=co.heartbeat_ms,
                           sync_window_us=co.sync_window_us,
                           command_timeout_ms=round(cfg.emulator.command_timeout_s * 1e3))
        self.node = canopen.LocalNode(node_id, self.od)
        self.network = network
        network.add_node(self.node)  # canopen subscribes its SDO server and NmtSlave
        # NMT commands are ours (NmtSlave only changes its state number on a reset)
        network.unsubscribe(NMT_COB_ID, self.node.nmt.on_command)
        network.subscribe(NMT_COB_ID, self._on_nmt)
        # SDO is not served in STOPPED (CiA 301); canopen's server would answer
        network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        network.subscribe(self.node.sdo.rx_cobid, self._on_sdo)
        self.node.add_write_callback(self._on_sdo_write)  # type: ignore[no-untyped-call]
        self.tpdos: list[_Pdo] = []
        self.rpdos: list[_Pdo] = []
        self._subscribed: list[int] = []
        self._pending: dict[int, bytes] = {}  # RPDO number -> data, actuated at SYNC
        self.rpdo_rx_t: dict[int, float] = {}  # RPDO number -> device time of its newest
        self.errors: list[int] = []  # active EMCY codes
        self._hb_seen: dict[int, float] = {}  # producer id -> monotonic time
        self._hb_lost: set[int] = set()
        self._sync_wall = 0.0
        self._lockstep = cfg.emulator.clock == "lockstep"
        self._internal_write = False
        self._pdos_stale = False
        self._consumed: dict[int, float] | None = None
        self._values: dict[tuple[int, int], Any] = {}

    # ------------------------------------------------------------------ dictionary

    def value(self, index: int, sub: int = 0) -> Any:
        """An object's value (decoded once per write: the per-SYNC reads are cached)."""
        key = (index, sub)
        try:
            return self._values[key]
        except KeyError:
            var = _variable(self.od, index, sub)
            v = self._values[key] = var.decode_raw(self.node.get_data(index, sub))
            return v

    def put(self, index: int, sub: int, value: Any) -> None:
        """A value the device itself sets (an input, its status): straight into the store."""
        var = _variable(self.od, index, sub)
        self.node.data_store.setdefault(index, {})[sub] = var.encode_raw(value)
        self._values[(index, sub)] = value

    # ------------------------------------------------------------------ NMT

    @property
    def nmt(self) -> NmtState:
        """NmtSlave keeps the state (its heartbeat sends it)."""
        return NmtState[self.node.nmt.state.replace("-", "_")]

    def boot(self) -> None:
        """Power on: the dictionary's defaults, boot-up, PRE-OPERATIONAL."""
        self._reset(communication_only=False)

    def _reset(self, *, communication_only: bool) -> None:
        store = self.node.data_store
        self._values.clear()
        for index in list(store):
            if not communication_only or 0x1000 <= index < 0x2000:
                del store[index]
        self.errors.clear()
        self._pending.clear()
        self.rpdo_rx_t.clear()
        self._hb_seen.clear()
        self._hb_lost.clear()
        self._consumed = None
        if not communication_only:
            self.reset_application()
        self._read_pdos()
        self.node.nmt.send_command(NMT_RESET_NODE)  # state 0: NmtSlave sends the boot-up
        self.node.nmt.send_command(NMT_PRE_OP)  # and starts its heartbeat (0x1017)
        self.sample()
        self._nmt_changed()

    def _on_sdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self.nmt != NmtState.STOPPED:
            self.node.sdo.on_request(can_id, data, timestamp)  # type: ignore[no-untyped-call]

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 2:
            return
        cmd, target = data[0], data[1]
        if target not in (0, self.id):
            return
        self.counts.nmt_commands += 1
        if cmd in (NMT_RESET_NODE, NMT_RESET_COMM):
            self._reset(communication_only=cmd == NMT_RESET_COMM)
            return
        if cmd not in (NMT_START, NMT_STOP, NMT_PRE_OP):
            return
        before = self.nmt
        self.node.nmt.send_command(cmd)
        if self.nmt != before:
            self._nmt_changed()

    def _nmt_changed(self) -> None:
        if self._pdos_stale and self.nmt != NmtState.PRE_OPERATIONAL:
            self._read_pdos()
        self.log.write(f"emulator: CANopen {self.name}: NMT {self.nmt.name}\n")
        self.log.flush()
        if self.nmt != NmtState.OPERATIONAL:
            self._pending.clear()
            self.rpdo_rx_t.clear()
        self.on_nmt()

    def on_nmt(self) -> None:
        """The NMT state changed (subclasses: what the profile does then)."""

    # ------------------------------------------------------------------ PDO parameters

    def _read_pdos(self) -> None:
        self._pdos_stale = False
        for cob in self._subscribed:
            self.network.unsubscribe(cob, self._on_rpdo)
        self._subscribed = []
        self.tpdos = self._pdos(0x1800)
        self.rpdos = self._pdos(0x1400)
        for p in self.rpdos:
            self.network.subscribe(p.cob_id, self._on_rpdo)
            self._subscribed.append(p.cob_id)

    def _pdos(self, com_base: int) -> list[_Pdo]:
        out = []
        for com in range(com_base, com_base + 0x200):
            if com not in self.od:
                continue
            cob = int(self.value(com, 1))
            if cob & cd.PDO_NOT_VALID:
                continue
            n = int(self.value(com + 0x200, 0))
            entries = []
            for s in range(1, n + 1):
                e = int(self.value(com + 0x200, s))
                entries.append((e >> 16, (e >> 8) & 0xFF, (e & 0xFF) // 8))
            com_obj = self.od[com]
            timer = int(self.value(com, 5)) if isinstance(com_obj, ODRecord) and 5 in com_obj \
                else 0
            out.append(_Pdo(com - com_base + 1, cob & 0x7FF, int(self.value(com, 2)),
                            tuple(entries), timer))
        return out

    def _on_sdo_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        """canopen's write callback (SDO downloads and our RPDO actuation): the PDO
        parameters' rules, then the profile's reaction."""
        self._values.pop((index, subindex), None)  # (stored after this callback)
        if self._internal_write:
            value = od.decode_raw(data)
            self._values[(index, subindex)] = value
            self.on_written(index, subindex, value)
            return
        if 0x1400 <= index < 0x1C00:
            if self.nmt != NmtState.PRE_OPERATIONAL:
                raise SdoAbortedError(ABORT_DEVICE_STATE)
            self._check_pdo_write(index, subindex, int(od.decode_raw(data)))
            self._pdos_stale = True  # (stored after this callback: read on leaving PRE-OP)
        if index == 0x1003:  # CiA 301: writing 0 to sub 0 clears the history, nothing else
            if subindex != 0 or int(od.decode_raw(data)) != 0:
                raise SdoAbortedError(ABORT_VALUE_RANGE)
            for s in range(1, 5):
                self.put(0x1003, s, 0)
        if index == 0x1016:
            self._hb_seen.clear()
            self._hb_lost.clear()
            self._consumed = None  # (stored after this callback)
        value = od.decode_raw(data)
        self._values[(index, subindex)] = value  # what LocalNode stores next
        self.on_written(index, subindex, value)

    def _check_pdo_write(self, index: int, sub: int, value: int) -> None:
        mapping = 0x1600 <= index < 0x1800 or 0x1A00 <= index < 0x1C00
        if not mapping:
            if sub == 2 and not (value <= 240 or (index < 0x1800 and value >= 254)):
                raise SdoAbortedError(ABORT_VALUE_RANGE)  # TPDOs: synchronous only
            return
        receive = index < 0x1800
        if sub == 0:
            if value > cd.MAX_MAPPED:
                raise SdoAbortedError(ABORT_PDO_LENGTH)
            bits = 0
            for s in range(1, value + 1):
                e = int(self.value(index, s))
                self._check_entry(e, receive)
                bits += e & 0xFF
            if bits > 64:
                raise SdoAbortedError(ABORT_PDO_LENGTH)
        elif value:
            self._check_entry(value, receive)

    def _check_entry(self, entry: int, receive: bool) -> None:
        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        try:
            var = _variable(self.od, index, sub)
        except KeyError:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE) from None
        ok = var.pdo_mappable and bits == len(var) and bits % 8 == 0 and (
            var.writable if receive else var.readable)
        if not ok:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)

    # ------------------------------------------------------------------ PDO traffic

    def _on_rpdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        pdo = next((p for p in self.rpdos if p.cob_id == can_id), None)
        if pdo is None:
            return
        if self.nmt != NmtState.OPERATIONAL:
            self.counts.rpdos_not_operational += 1
            return
        if len(data) < sum(b for _, _, b in pdo.entries):
            self.counts.rpdos_short += 1
            self.emcy(0x8210, cd.ERR_COMMUNICATION)  # PDO not processed: length error
            return
        if pdo.trans_type <= 240 and not self._lockstep and self._sync_wall and \
                time.monotonic() - self._sync_wall > self.cfg.canopen.sync_window_us * 1e-6:
            self.counts.rpdos_outside_window += 1
            return
        self.counts.rpdos += 1
        self.rpdo_rx_t[pdo.number] = self.clock()
        if pdo.trans_type >= 254:
            self._actuate(pdo, bytes(data))
        else:
            self._pending[pdo.number] = bytes(data)

    def _actuate(self, pdo: _Pdo, data: bytes) -> None:
        off = 0
        self._internal_write = True
        try:
            for index, sub, n in pdo.entries:
                self.node.set_data(index, sub, data[off:off + n])
                off += n
        finally:
            self._internal_write = False

    def on_sync(self) -> None:
        """A SYNC: the synchronous RPDOs received since the last one take effect, then the
        profile's checks (deadlines, limits)."""
        self._sync_wall = time.monotonic()
        pending, self._pending = self._pending, {}
        for pdo in self.rpdos:
            data = pending.get(pdo.number)
            if data is not None:
                self._actuate(pdo, data)
        self.check()

    def tpdo_messages(self) -> list[can.Message]:
        """The TPDOs this SYNC asks for (OPERATIONAL only), packed from the dictionary."""
        if self.nmt != NmtState.OPERATIONAL:
            return []
        out = []
        for pdo in self.tpdos:
            pdo.syncs += 1
            if not 1 <= pdo.trans_type <= 240 or pdo.syncs < pdo.trans_type:
                continue
            pdo.syncs = 0
            data = b"".join(self.node.get_data(i, s) for i, s, _ in pdo.entries)
            out.append(can.Message(arbitration_id=pdo.cob_id, data=data,
                                   is_extended_id=False))
        return out

    # ------------------------------------------------------------------ heartbeat consumer

    def consumed(self) -> dict[int, float]:
        """0x1016: producer id -> timeout, s (entries with a time); read from the
        dictionary again after a write of 0x1016 or a reset."""
        if self._consumed is None:
            out: dict[int, float] = {}
            for s in range(1, int(self.value(0x1016, 0)) + 1):
                e = int(self.value(0x1016, s))
                if e & 0xFFFF and (e >> 16) & 0x7F:
                    out[(e >> 16) & 0x7F] = (e & 0xFFFF) * 1e-3
            self._consumed = out
        return self._consumed

    def on_heartbeat(self, producer: int, now: float) -> None:
        self._hb_seen[producer] = now
        if producer in self._hb_lost:
            self._hb_lost.discard(producer)
            self.clear_error(cd.EMCY_HEARTBEAT)

    def poll(self, now: float) -> None:
        """Wall-clock services: the heartbeat consumer."""
        for producer, timeout in self.consumed().items():
            seen = self._hb_seen.get(producer)
            if seen is None:  # monitoring starts with the first heartbeat
                continue
            if now - seen > timeout and producer not in self._hb_lost:
                self._hb_lost.add(producer)
                self.counts.heartbeat_timeouts += 1
                self.log.write(f"emulator: CANopen {self.name}: heartbeat of node "
                               f"{producer:#04x} lost ({timeout * 1e3:.0f} ms)\n")
                self.emcy(cd.EMCY_HEARTBEAT, cd.ERR_COMMUNICATION)
                self.communication_error()

    def communication_error(self) -> None:
        """0x1029.1: 0 -> PRE-OPERATIONAL (from OPERATIONAL), 2 -> STOPPED, 1: no change."""
        behaviour = int(self.value(0x1029, 1))
        if behaviour == 0 and self.nmt == NmtState.OPERATIONAL:
            self.node.nmt.send_command(NMT_PRE_OP)
            self._nmt_changed()
        elif behaviour == 2 and self.nmt != NmtState.STOPPED:
            self.node.nmt.send_command(NMT_STOP)
            self._nmt_changed()

    # ------------------------------------------------------------------ EMCY

    def emcy(self, code: int, register_bit: int) -> None:
        """An error occurs: EMCY, error register, 0x1003 (newest first)."""
        if code in self.errors:
            return
        self.errors.append(code)
        self._error_register |= register_bit
        history = [int(self.value(0x1003, s)) for s in range(1, 5)]
        history = [code, *history[:3]]
        for s, v in enumerate(history, start=1):
            self.put(0x1003, s, v)
        self.put(0x1003, 0, min(4, int(self.value(0x1003, 0)) + 1))
        self.put(0x1001, 0, self._error_register)
        self.log.write(f"emulator: CANopen {self.name}: EMCY {code:#06x}\n")
        self.log.flush()
        if self.nmt != NmtState.STOPPED:  # (no EMCY service in STOPPED)
            self.counts.emcys += 1
            self.node.emcy.send(code, self._error_register)

    def clear_error(self, code: int | None = None) -> None:
        """An error (or all of them) is gone; EMCY 0x0000 when none is left."""
        before = bool(self.errors)
        self.errors = [] if code is None else [c for c in self.errors if c != code]
        if before and not self.errors:
            self._error_register = 0
            self.put(0x1001, 0, 0)
            if self.nmt != NmtState.STOPPED:
                self.counts.emcys += 1
                self.node.emcy.send(cd.EMCY_NO_ERROR, 0)

    @property
    def _error_register(self) -> int:
        return int(self.value(0x1001, 0))

    @_error_register.setter
    def _error_register(self, value: int) -> None:
        self.put(0x1001, 0, value)

    # ------------------------------------------------------------------ profile hooks

    def reset_application(self) -> None:
        """Reset node: the profile's own state to power-on."""

    def sample(self) -> None:
        """The inputs into the dictionary (the SYNC's sampling instant)."""

    def on_written(self, index: int, sub: int, value: Any) -> None:
        """An object was written (SDO or RPDO)."""

    def check(self) -> None:
        """Per SYNC, after the RPDOs: the profile's monitoring."""

    def stop(self) -> None:
        self.node.nmt.stop_heartbeat()  # type: ignore[no-untyped-call]


# --------------------------------------------------------------------------- the profiles


class ValveDevice(Device):
    """CiA 408 proportional valve electronics of one axis."""

    kind = "valve"

    def __init__(self, axis: int, station: Station, *args: Any, **kwargs: Any) -> None:
        self.axis = axis
        self.station = station
        self.state = cd.ValveState.NOT_READY
        self._cw = 0
        super().__init__(*args, **kwargs)

    def reset_application(self) -> None:
        self.state = cd.ValveState.INIT
        self._cw = 0
        self._set_state(cd.ValveState.DISABLED)

    def _set_state(self, state: cd.ValveState) -> None:
        if state != self.state:
            self.log.write(f"emulator: CANopen {self.name}: {self.state.name} -> {state.name}\n")
            self.log.flush()
        self.state = state
        self._status()

    def _status(self) -> None:
        s = self.state
        S = cd.ValveState
        word = (int(s) << cd.SW_STATE_SHIFT)
        if s in (S.HOLD, S.DEVICE_MODE_ACTIVE):
            word |= cd.SW_ENABLED | cd.SW_HOLD
        if s == S.DEVICE_MODE_ACTIVE:
            word |= cd.SW_ACTIVE
        if s not in (S.FAULT_HOLD, S.FAULT, S.NOT_READY, S.INIT):
            word |= cd.SW_READY
        if s in (S.FAULT_HOLD, S.FAULT):
            word |= cd.SW_FAULT
        if cd.EMCY_SUPPLY_LOW in self.errors:
            word |= cd.SW_SUPPLY_LOW
        if cd.EMCY_RPDO_TIMEOUT in self.errors:
            word |= cd.SW_COMMAND_TIMEOUT
        self.put(0x6041, 0, word)

    def on_written(self, index: int, sub: int, value: Any) -> None:
        if index == 0x6040:
            self._control(int(value))

    def _control(self, cw: int) -> None:
        S = cd.ValveState
        rising = cw & ~self._cw
        self._cw = cw
        if self.state in (S.FAULT_HOLD, S.FAULT):
            if rising & cd.CW_FAULT_RESET:
                self.clear_error()
                self._set_state(S.DISABLED)
            return
        if not cw & cd.CW_ENABLE:
            self._set_state(S.DISABLED)
        elif cw & cd.CW_HOLD and cw & cd.CW_ACTIVE:
            self._set_state(S.DEVICE_MODE_ACTIVE)  # (through HOLD when set at once)
        elif cw & cd.CW_HOLD:
            self._set_state(S.HOLD)
        else:
            self._set_state(S.DISABLED)

    def command_v(self) -> float:
        """The amplifier's input now: the setpoint in DEVICE_MODE_ACTIVE and OPERATIONAL,
        within 0x6320's limits; otherwise 0 V (spool centred)."""
        if self.state != cd.ValveState.DEVICE_MODE_ACTIVE or self.nmt != NmtState.OPERATIONAL:
            return 0.0
        sp = int(self.value(0x6300, 1))
        hi, lo = int(self.value(0x6320, 1)), int(self.value(0x6320, 2))
        sp = max(lo, min(hi, sp))
        return sp * cd.SPOOL_FULL_SCALE_V / cd.SPOOL_FULL_SCALE

    def check(self) -> None:
        S = cd.ValveState
        enabled = self.state in (S.HOLD, S.DEVICE_MODE_ACTIVE) and \
            self.nmt == NmtState.OPERATIONAL
        if not enabled:  # the deadline is watched from the first RPDO once enabled
            self.rpdo_rx_t.pop(1, None)
        rpdo1 = next((p for p in self.rpdos if p.number == 1), None)
        rx = self.rpdo_rx_t.get(1)
        if enabled and rpdo1 is not None and rpdo1.event_timer_ms and rx is not None and \
                self.clock() - rx >= rpdo1.event_timer_ms * 1e-3 - 1e-9:
            self.counts.command_timeouts += 1
            self.log.write(f"emulator: CANopen {self.name}: no RPDO1 for "
                           f"{rpdo1.event_timer_ms} ms: spool centred, FAULT_HOLD\n")
            self.emcy(cd.EMCY_RPDO_TIMEOUT, cd.ERR_COMMUNICATION)
            self._set_state(S.FAULT_HOLD)
        ps_pa = self.station.truth(self.axis).ps_pa
        low = ps_pa < int(self.value(0x2300, 0)) * 1e3
        if enabled and low and cd.EMCY_SUPPLY_LOW not in self.errors:
            self.emcy(cd.EMCY_SUPPLY_LOW, cd.ERR_VOLTAGE)
        elif not low and cd.EMCY_SUPPLY_LOW in self.errors:
            self.clear_error(cd.EMCY_SUPPLY_LOW)
        self._status()

    def on_nmt(self) -> None:
        self._status()

    def sample(self) -> None:
        spool = self.station.truth(self.axis).spool
        self.put(0x6301, 1, max(-32768, min(32767, round(spool * cd.SPOOL_FULL_SCALE))))
        self._status()


class EncoderDevice(Device):
    """CiA 406 linear position transducer of one axis."""

    kind = "encoder"

    def __init__(self, axis: int, station: Station, *args: Any, **kwargs: Any) -> None:
        self.axis = axis
        self.station = station
        super().__init__(*args, **kwargs)
        self.rng = np.random.default_rng([self.cfg.emulator.seed, 406, axis])
        self.noise_m = self.cfg.canopen.encoder_noise_um * 1e-6

    def position_m(self) -> float:
        """What the transducer measures now: the rod, its scenario fault, its noise."""
        st = self.station
        pos = st.rig.sensed(self.axis)[0]
        fault = st.daq[self.axis - 1].pos_fault
        if fault is not None:
            pos = fault(st.t_s, pos)
        if self.noise_m > 0.0:
            pos += float(self.rng.normal(0.0, self.noise_m))
        return pos

    def sample(self) -> None:
        step_nm = int(self.value(0x6005, 1))
        pos_nm = self.position_m() * 1e9
        lo, hi = int(self.value(0x2600, 1)), int(self.value(0x2600, 2))
        out = not (lo <= pos_nm <= hi) or math.isnan(pos_nm)
        if out and cd.EMCY_POSITION_RANGE not in self.errors:
            self.emcy(cd.EMCY_POSITION_RANGE, cd.ERR_MANUFACTURER)
        elif not out and cd.EMCY_POSITION_RANGE in self.errors:
            self.clear_error(cd.EMCY_POSITION_RANGE)
        self.put(0x6503, 0, int(out))
        steps = 0 if math.isnan(pos_nm) else round(max(lo, min(hi, pos_nm)) / step_nm)
        self.put(0x6004, 0, steps)
        vel_mm_s = self.station.truth(self.axis).vel_m_s * 1e3
        self.put(0x6030, 1, max(-32768, min(32767, round(vel_mm_s))))


class IoDevice(Device):
    """CiA 401 I/O: the pressure transducers and the PLC's digital I/O."""

    kind = "io"

    def __init__(self, station: Station, *args: Any, **kwargs: Any) -> None:
        self.station = station
        self.outputs: int | None = None  # 0x6200.1 written, not yet handed to the rig
        super().__init__(*args, **kwargs)

    def reset_application(self) -> None:
        self.outputs = None

    def on_written(self, index: int, sub: int, value: Any) -> None:
        if index == 0x6200 and sub == 1:
            self.outputs = int(value)

    def communication_error(self) -> None:
        # CiA 401: the outputs whose error mode (0x6206) is on take their error value (0x6207)
        mode, err = int(self.value(0x6206, 1)), int(self.value(0x6207, 1))
        now = int(self.value(0x6200, 1))
        self.put(0x6200, 1, (now & ~mode) | (err & mode))
        self.outputs = int(self.value(0x6200, 1))
        super().communication_error()

    def sample(self) -> None:
        st = self.station
        fs = [int(self.value(0x2401, n)) for n in range(1, 7)]
        values: list[float] = []
        for axis in (1, 2):
            _, p1, p2, ps = st.rig.sensed(axis)
            fault = st.daq[axis - 1].ps_fault
            if fault is not None:
                ps = fault(st.t_s, ps)
            values += [ps, p1, p2]
        for n, (v, f) in enumerate(zip(values, fs, strict=True), start=1):
            raw = 0 if math.isnan(v) else round(v / f * cd.ANALOG_MAX)
            self.put(0x6401, n, max(-0x8000, min(cd.ANALOG_MAX, raw)))
        inputs = st.read_inputs()
        for sub, names in ((1, cd.DI1_BITS), (2, cd.DI2_BITS)):
            self.put(0x6000, sub, sum(1 << b for b, n in enumerate(names)
                                      if getattr(inputs, n)))

    def take_outputs(self) -> PlcOutputs | None:
        """The PLC outputs written since the last call, as the rig's DO frame."""
        if self.outputs is None:
            return None
        bits, self.outputs = self.outputs, None
        on = {name: bool(bits >> b & 1) for b, name in enumerate(cd.DO_BITS)}
        return PlcOutputs(motor_contactor_ax1=on["motor_1"], motor_contactor_ax2=on["motor_2"],
                          unload_valve_ax1=on["unload_closed_1"],
                          unload_valve_ax2=on["unload_closed_2"],
                          amp_enable_ax1=on["amp_enable_1"], amp_enable_ax2=on["amp_enable_2"])


# --------------------------------------------------------------------------- the side


@dataclass
class CanopenSide:
    """The rig's CANopen devices on ``bus`` (see the module docstring). The driver hands
    every received frame to :meth:`decode_all` (the typed frames for the core: on a
    SYNC, the valves' commands, the PLC outputs, and in lockstep the tick) and sends
    what :meth:`encode` makes of the core's period answer (the TPDOs); SDO, NMT, EMCY,
    boot-up and heartbeats go out from the devices themselves."""

    cfg: Config
    bus: can.BusABC
    station: Station
    log: TextIO = sys.stderr
    counts: CanopenCounters = field(default_factory=CanopenCounters)

    def __post_init__(self) -> None:
        self.lockstep = self.cfg.emulator.clock == "lockstep"
        self.network = canopen.Network(self.bus)  # no notifier: decode_all feeds it
        co = self.cfg.canopen
        args = (self.network, self.cfg, self.counts, self.log, self._clock)
        self.valves = (ValveDevice(1, self.station, co.valve_ax1, *args),
                       ValveDevice(2, self.station, co.valve_ax2, *args))
        self.encoders = (EncoderDevice(1, self.station, co.encoder_ax1, *args),
                         EncoderDevice(2, self.station, co.encoder_ax2, *args))
        self.io = IoDevice(self.station, co.io, *args)
        self.devices: tuple[Device, ...] = (*self.valves, *self.encoders, self.io)
        self._sync_k = 0
        self._answer_due = False
        self._hb_ids = {HEARTBEAT_BASE + n for n in range(1, 128)}

    def _clock(self) -> float:
        return self.station.t_s

    def start(self) -> None:
        """Power on: every node sends its boot-up and starts its heartbeat."""
        for d in self.devices:
            d.boot()

    def close(self) -> None:
        for d in self.devices:
            d.stop()

    # ------------------------------------------------------------------ in

    def decode_all(self, msg: can.Message) -> list[Frame]:
        if msg.is_extended_id or msg.is_error_frame:
            return []
        cid = msg.arbitration_id
        self.network.notify(cid, msg.data, msg.timestamp)
        if cid in self._hb_ids and msg.data:
            now = time.monotonic()
            for d in self.devices:
                if cid - HEARTBEAT_BASE in d.consumed():
                    d.on_heartbeat(cid - HEARTBEAT_BASE, now)
        if cid == SYNC_COB_ID and len(msg.data) <= 1 and not msg.is_remote_frame:
            return self._sync()
        return []

    def _sync(self) -> list[Frame]:
        self.counts.syncs += 1
        k = self._sync_k
        self._sync_k += 1
        for d in self.devices:
            d.on_sync()
        frames: list[Frame] = []
        outputs = self.io.take_outputs()
        if outputs is not None:
            frames.append(outputs)
        axes: tuple[Axis, Axis] = (1, 2)
        for axis in axes:
            code = dac_code(self.valves[axis - 1].command_v())
            frames.append(DacCommand(axis, code, k & 0xFF, k & 0xFFFF))
        if self.lockstep:
            frames.append(Tick(k, 0))
            self._answer_due = True
        else:
            msgs = self._tpdos()
            for m in msgs:
                self.bus.send(m)
        return frames

    def _tpdos(self) -> list[can.Message]:
        """Every device samples its inputs (the SYNC's instant), the OPERATIONAL ones
        send their TPDOs."""
        for d in self.devices:
            d.sample()
        out = [m for d in self.devices for m in d.tpdo_messages()]
        self.counts.tpdos += len(out)
        return out

    def poll(self, now: float) -> list[Frame]:
        """The devices' wall-clock services (the heartbeat consumers); the PLC outputs
        a communication error set (0x6206 / 0x6207), for the core."""
        for d in self.devices:
            d.poll(now)
        outputs = self.io.take_outputs()
        return [] if outputs is None else [outputs]

    # ------------------------------------------------------------------ out

    def encode(self, frames: Sequence[Frame]) -> list[can.Message]:
        """Lockstep: the core's answer to a SYNC's period (its sample frames) is the
        TPDOs; nothing else the core sends has a place on a CANopen bus."""
        if not self._answer_due or not any(f.message_name.startswith("ADC_") for f in frames):
            return []
        self._answer_due = False
        return self._tpdos()

    def counters(self) -> dict[str, int]:
        return {f"canopen_{k}": v for k, v in vars(self.counts).items()}
