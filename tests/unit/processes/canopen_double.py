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
from typing import Any

import can
import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable, ObjectDictionary
from canopen.objectdictionary import datatypes as dt

VENDOR = 0x00000A3F
PRODUCT = {"valve": 0x408, "encoder": 0x406, "io": 0x401}
IDS = {"valve_ax1": 0x11, "valve_ax2": 0x12, "encoder_ax1": 0x21, "encoder_ax2": 0x22,
       "io": 0x30}


def _var(name: str, index: int, sub: int, dtype: int, default: Any, access: str = "rw",
         pdo: bool = False) -> ODVariable:
    v = ODVariable(name, index, sub)
    v.data_type, v.access_type, v.default, v.pdo_mappable = dtype, access, default, pdo
    return v


def _record(od: ObjectDictionary, name: str, index: int,
            subs: list[tuple[str, int, Any, str, bool]]) -> None:
    rec = ODRecord(name, index)
    rec.add_member(_var("Highest sub-index supported", index, 0, dt.UNSIGNED8, len(subs), "ro"))
    for i, (sname, dtype, default, access, pdo) in enumerate(subs, 1):
        rec.add_member(_var(sname, index, i, dtype, default, access, pdo))
    od.add_object(rec)


def _array(od: ObjectDictionary, name: str, index: int, n: int, dtype: int, default: Any,
           access: str = "rw", pdo: bool = True, count: str = "ro") -> None:
    arr = ODArray(name, index)
    arr.add_member(_var("Highest sub-index supported", index, 0, dt.UNSIGNED8, n, count))
    for i in range(1, n + 1):
        arr.add_member(_var(f"{name} {i}", index, i, dtype, default, access, pdo))
    od.add_object(arr)


def dictionary(kind: str, node_id: int) -> ObjectDictionary:
    """The contract's objects of one node kind (its EDS as the master reads it)."""
    od = ObjectDictionary()
    od.node_id = node_id
    od.add_object(_var("Device type", 0x1000, 0, dt.UNSIGNED32, PRODUCT[kind], "ro"))
    od.add_object(_var("Error register", 0x1001, 0, dt.UNSIGNED8, 0, "ro"))
    od.add_object(_var("Communication cycle period", 0x1006, 0, dt.UNSIGNED32, 0))
    od.add_object(_var("Synchronous window length", 0x1007, 0, dt.UNSIGNED32, 0))
    od.add_object(_var("Producer heartbeat time", 0x1017, 0, dt.UNSIGNED16, 0))
    _record(od, "Identity object", 0x1018, [
        ("Vendor-ID", dt.UNSIGNED32, VENDOR, "ro", False),
        ("Product code", dt.UNSIGNED32, PRODUCT[kind], "ro", False),
        ("Revision number", dt.UNSIGNED32, 1, "ro", False),
        ("Serial number", dt.UNSIGNED32, node_id, "ro", False)])
    for base, cob in ((0x1400, 0x200), (0x1800, 0x180)):
        _record(od, f"PDO communication parameter 0x{base:X}", base, [
            ("COB-ID", dt.UNSIGNED32, cob + node_id, "rw", False),
            ("Transmission type", dt.UNSIGNED8, 0xFF, "rw", False)])
        # a RECORD, as device EDS files declare it (canopen's PdoMap.save walks an
        # ARRAY by its sub 0, which it has just set to 0); sub 0: the objects mapped
        _record(od, f"PDO mapping 0x{base + 0x200:X}", base + 0x200,
                [(f"Mapping entry {i}", dt.UNSIGNED32, 0, "rw", False) for i in range(1, 9)])
        od[base + 0x200][0].access_type = "rw"
    if kind == "valve":
        od.add_object(_var("Control word", 0x6040, 0, dt.UNSIGNED16, 0, pdo=True))
        od.add_object(_var("Status word", 0x6041, 0, dt.UNSIGNED16, 0, "ro", pdo=True))
        _array(od, "Spool position setpoint", 0x6300, 1, dt.INTEGER16, 0)
        _array(od, "Spool position actual", 0x6301, 1, dt.INTEGER16, 0, "ro")
    elif kind == "encoder":
        od.add_object(_var("Position value", 0x6004, 0, dt.INTEGER32, 0, "ro", pdo=True))
        _array(od, "Linear measuring step", 0x6005, 1, dt.UNSIGNED32, 1000, pdo=False)
        _array(od, "Speed value", 0x6030, 1, dt.INTEGER16, 0, "ro")
    else:
        _array(od, "Digital inputs", 0x6000, 1, dt.UNSIGNED8, 0, "ro")
        _array(od, "Digital outputs", 0x6200, 1, dt.UNSIGNED8, 0)
        _array(od, "Analog inputs", 0x6401, 4, dt.INTEGER16, 0, "ro")
    return od


@dataclass
class _Axis:
    pos_m: float = 0.05
    control: int = 0
    setpoint: int = 0
    state: int = 0x1  # the CiA 408 state bits D H M (DISABLED)
    fault: bool = False


@dataclass
class RigDouble:
    """The five devices on ``channel`` (a python-can virtual bus)."""

    channel: str
    absent: tuple[str, ...] = ()
    product_override: dict[str, int] = field(default_factory=dict)
    rpdos: list[tuple[int, int, int]] = field(default_factory=list)  # (node, control, setpoint)
    syncs: int = 0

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
            od = dictionary(kind, nid)
            if role in self.product_override:
                od[0x1018][2].default = self.product_override[role]
            node = canopen.LocalNode(nid, od)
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
        want = control & 0x7
        if want in (0x1, 0x3, 0x7):
            a.state = want

    def status(self, axis: int) -> int:
        a = self.axes[axis]
        return a.state | (0 if a.fault else 0x8)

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
        with self.lock:
            self.syncs += 1
            for a in self.axes.values():
                if a.state == 0x7 and not a.fault:
                    volts = a.setpoint / 16384 * 10.0
                    a.pos_m += volts * 0.01 * 0.005
            for role, node in self.nodes.items():
                if node.nmt.state == "OPERATIONAL":
                    self._send_tpdo(role, node)

    def _send_tpdo(self, role: str, node: canopen.LocalNode) -> None:
        """TPDO1 as the master mapped it (0x1A00 read back from the node's own store)."""
        sdo = node.sdo
        if sdo[0x1800][2].raw != 1:
            return
        values: dict[tuple[int, int], int] = {}
        if role.startswith("valve"):
            axis = self._axis(node.id)
            values = {(0x6041, 0): self.status(axis),
                      (0x6301, 1): self.axes[axis].setpoint if self.axes[axis].state == 7 else 0}
        elif role.startswith("encoder"):
            axis = int(role[-1])
            values = {(0x6004, 0): round(self.axes[axis].pos_m / 1e-6), (0x6030, 1): 0}
        else:
            values = {(0x6401, i): 1000 * i for i in range(1, 5)}
        payload = b""
        for i in range(1, sdo[0x1A00][0].raw + 1):
            entry = sdo[0x1A00][i].raw
            key = (entry >> 16, (entry >> 8) & 0xFF)
            var = node.object_dictionary[key[0]]
            if not isinstance(var, ODVariable):
                var = var[key[1]]
            payload += var.encode_raw(values[key])
        self.bus.send(can.Message(arbitration_id=sdo[0x1800][1].raw & 0x7FF, data=payload,
                                  is_extended_id=False))

    # faults
    def emcy(self, role: str, code: int) -> None:
        self.nodes[role].emcy.send(code, 0x01)

    def silence(self, role: str) -> None:
        self.nodes[role].nmt.stop_heartbeat()
