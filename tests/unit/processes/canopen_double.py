"""A CANopen rig written for the master's tests: canopen's LocalNode (SDO server,
NMT slave, heartbeat producer, EMCY producer) and python-can only, on a
``virtual`` bus of its own. What LocalNode leaves out is done here, as small
as the tests need: boot-up on reset communication, the TPDOs sent on SYNC from
the dictionary's values, the RPDOs acted on, a CiA 408 device state machine
and a spool that moves the rod (1 V -> 10 mm/s) in DEVICE_MODE_ACTIVE and
OPERATIONAL only. It shares no code with the master."""

from __future__ import annotations

import struct
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import canopen
from canopen.objectdictionary import ODVariable

EDS = Path(__file__).resolve().parents[3] / "bus" / "canopen" / "eds"
IDS = {"valve_ax1": 0x11, "valve_ax2": 0x12, "encoder_ax1": 0x21, "encoder_ax2": 0x22,
       "io": 0x30}
#: CiA 408 device state numbers in status word bits 8..11, as the EDS's 0x6041 says.
DISABLED, HOLD, ACTIVE, FAULT_HOLD = 2, 3, 4, 5
_BITS = {DISABLED: 0x0, HOLD: 0x3, ACTIVE: 0x7, FAULT_HOLD: 0x3}


def eds(kind: str) -> str:
    return str(EDS / f"twinrig-{kind}.eds")


@dataclass
class _Axis:
    pos_m: float = 0.05
    control: int = 0
    setpoint: int = 0
    state: int = DISABLED
    fault: bool = False


@dataclass
class RigDouble:
    """The five devices on ``channel`` (a python-can virtual bus)."""

    channel: str
    absent: tuple[str, ...] = ()
    product_override: dict[str, int] = field(default_factory=dict)
    rpdos: list[tuple[int, int, int]] = field(default_factory=list)  # (node, control, setpoint)
    syncs: int = 0
    lose_sync: int = -1  # this SYNC (counted from 0) is lost on its way: never seen

    def __post_init__(self) -> None:
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self.network = canopen.Network(self.bus)
        self.nodes: dict[str, canopen.LocalNode] = {}
        self.axes = {1: _Axis(), 2: _Axis(0.06)}
        self.lock = threading.Lock()
        self.frames: list[can.Message] = []
        for role, nid in IDS.items():
            if role in self.absent:
                continue
            kind = role.split("_")[0]
            node = canopen.LocalNode(nid, eds(kind))
            if role in self.product_override:
                node.object_dictionary[0x1018][2].default = self.product_override[role]
            self.network.add_node(node)
            self.nodes[role] = node
            if kind == "valve":
                axis = int(role[-1])
                node.add_write_callback(lambda axis=axis, **kw: self._on_write(axis, **kw))
                node.add_read_callback(lambda axis=axis, **kw: self._on_read(axis, **kw))
                self.network.subscribe(0x200 + nid, self._on_rpdo)
        self.network.subscribe(0x000, self._on_nmt)
        self.network.subscribe(0x080, self._on_sync)
        self.network.listeners.append(self.frames.append)
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect()

    def close(self) -> None:
        for node in self.nodes.values():
            node.nmt.stop_heartbeat()
        self.network.disconnect()

    # NMT: LocalNode's slave neither boots up on a reset nor leaves INITIALISING
    def _on_nmt(self, can_id: int, data: bytearray, ts: float) -> None:
        cmd, target = data[0], data[1]
        for node in self.nodes.values():
            if target not in (0, node.id):
                continue
            if cmd in (0x81, 0x82):
                node.nmt.send_command(0x82)  # boot-up frame
                node.nmt.send_command(0x80)  # PRE-OPERATIONAL: heartbeats from 0x1017

    def nmt_state(self, role: str) -> str:
        return str(self.nodes[role].nmt.state)

    # CiA 408, per axis
    def _axis(self, nid: int) -> int:
        return 1 if nid == IDS["valve_ax1"] else 2

    def _control(self, axis: int, control: int) -> None:
        a = self.axes[axis]
        a.control = control
        if a.fault:
            return
        a.state = {0x7: ACTIVE, 0x3: HOLD}.get(control & 0x7, DISABLED)

    def status(self, axis: int) -> int:
        """Bits 0..2 D/H/M, 3 ready, 4 fault, 8..11 the state's number."""
        a = self.axes[axis]
        return _BITS[a.state] | (0x10 if a.fault else 0x8) | a.state << 8

    def _on_write(self, axis: int, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == 0x6040:
            self._control(axis, struct.unpack("<H", data)[0])

    def _on_read(self, axis: int, index: int, subindex: int, od: Any) -> int | None:
        return self.status(axis) if index == 0x6041 else None

    def _on_rpdo(self, can_id: int, data: bytearray, ts: float) -> None:
        nid = can_id - 0x200
        node = next(n for n in self.nodes.values() if n.id == nid)
        if node.nmt.state != "OPERATIONAL":
            return
        control, setpoint = struct.unpack("<Hh", bytes(data))
        with self.lock:
            self.rpdos.append((nid, control, setpoint))
            axis = self._axis(nid)
            self._control(axis, control)
            self.axes[axis].setpoint = setpoint

    def _on_sync(self, can_id: int, data: bytearray, ts: float) -> None:
        """Lockstep as the contract has it: RPDOs act, the rods move 5 ms, TPDOs."""
        with self.lock:
            if self.lose_sync >= 0 and self.syncs == self.lose_sync:
                self.lose_sync = -1
                return
            self.syncs += 1
            for a in self.axes.values():
                if a.state == ACTIVE and not a.fault:
                    volts = a.setpoint / 16384 * 10.0
                    a.pos_m += volts * 0.01 * 0.005
            for role, node in self.nodes.items():
                if node.nmt.state == "OPERATIONAL":
                    self._send_tpdo(role, node)

    def _send_tpdo(self, role: str, node: canopen.LocalNode) -> None:
        """TPDO1 as the master mapped it (0x1A00 read back from the node's own store)."""
        values: dict[tuple[int, int], int] = {}
        if role.startswith("valve"):
            axis = self._axis(node.id)
            a = self.axes[axis]
            values = {(0x6041, 0): self.status(axis),
                      (0x6301, 1): a.setpoint if a.state == ACTIVE else 0}
        elif role.startswith("encoder"):
            values = {(0x6004, 0): round(self.axes[int(role[-1])].pos_m / 1e-6)}
        else:
            values = {(0x6401, i): 1000 * i for i in range(1, 7)}
        sdo = node.sdo
        for n in range(4):  # every TPDO the master enabled, synchronous
            if 0x1800 + n not in node.object_dictionary:
                break
            cob = sdo[0x1800 + n][1].raw
            if cob & (1 << 31) or sdo[0x1800 + n][2].raw != 1:
                continue
            payload = b""
            for i in range(1, sdo[0x1A00 + n][0].raw + 1):
                entry = sdo[0x1A00 + n][i].raw
                key = (entry >> 16, (entry >> 8) & 0xFF)
                var = node.object_dictionary[key[0]]
                if not isinstance(var, ODVariable):
                    var = var[key[1]]
                payload += var.encode_raw(values.get(key, 0))
            self.bus.send(can.Message(arbitration_id=cob & 0x7FF, data=payload,
                                      is_extended_id=False))

    # faults
    def emcy(self, role: str, code: int) -> None:
        self.nodes[role].emcy.send(code, 0x01)

    def silence(self, role: str) -> None:
        self.nodes[role].nmt.stop_heartbeat()
