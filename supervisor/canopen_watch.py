"""The supervisor's view of a CANopen network (``[canopen] enabled``): a passive
listener, it sends nothing (no NMT, no SDO: the controller is the master).

Per configured node (``[canopen]`` ids): the NMT state from its heartbeat
(0x700 + id; the toggle bit masked, 0 = boot-up), the time of the last one,
the boot-ups counted, its EMCYs (0x080 + id: code, error register) with the
errors still active (an EMCY with code 0x0000 is the device's error reset,
CiA 301). The frames are decoded by the ``canopen`` library
(:class:`canopen.RemoteNode` on a network that is never connected: its
heartbeat and EMCY consumers, fed frame by frame from the scan's drain).

What the interlocks read (:mod:`supervisor.interlocks`): ``CANOPEN_EMCY``, a
node with an active EMCY (latched as every alarm; a reset is refused while the
device still reports it), and ``CANOPEN_HEARTBEAT``, a node silent for longer
than ``heartbeat_timeout_s``. SYNCs (0x080) are counted.
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field

import canopen
from canopen.emcy import EmcyError

NMT_NAMES = {0x00: "BOOT-UP", 0x04: "STOPPED", 0x05: "OPERATIONAL", 0x7F: "PRE-OPERATIONAL"}


@dataclass
class NodeView:
    """What the supervisor knows of one node."""

    role: str
    node_id: int
    nmt_state: str = "UNKNOWN"
    heartbeat_t_s: float = -math.inf
    boot_ups: int = 0
    emcy_count: int = 0
    last_emcy: int = 0  # its code, 0: none yet
    active: list[int] = field(default_factory=list)  # codes not reset by the device


class CanopenWatch:
    def __init__(self, nodes: Mapping[str, int], heartbeat_timeout_s: float) -> None:
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.network = canopen.Network()  # never connected: fed by frame()
        self.nodes: dict[str, NodeView] = {}
        self.syncs = 0
        self._t_s = 0.0
        for role, nid in nodes.items():
            view = self.nodes[role] = NodeView(role, nid)
            node = canopen.RemoteNode(nid, canopen.ObjectDictionary())  # type: ignore[no-untyped-call]
            self.network.add_node(node)
            node.nmt.add_heartbeat_callback(functools.partial(self._heartbeat, view))
            node.emcy.add_callback(functools.partial(self._emcy, view))
        self.ids = {0x080} | {0x700 + n for n in nodes.values()} | {
            0x080 + n for n in nodes.values()}

    def frame(self, can_id: int, data: bytes, t_s: float) -> bool:
        """One frame of the bus; True if it was the network's (consumed here)."""
        if can_id not in self.ids:
            return False
        if can_id == 0x080:
            self.syncs += 1
            return True
        self._t_s = t_s
        try:
            self.network.notify(can_id, bytearray(data), t_s)
        except struct.error:  # a short frame
            return True
        return True

    def _heartbeat(self, view: NodeView, state: int) -> None:
        view.heartbeat_t_s = self._t_s
        view.nmt_state = NMT_NAMES.get(state, f"0x{state:02X}")
        if state == 0x00:
            view.boot_ups += 1

    def _emcy(self, view: NodeView, e: EmcyError) -> None:
        view.emcy_count += 1
        view.last_emcy = e.code
        if e.code & 0xFF00 == 0:
            view.active.clear()
        elif e.code not in view.active:
            view.active.append(e.code)

    def active_emcy(self) -> str | None:
        """The first node with an active EMCY, as text; None if none."""
        for v in self.nodes.values():
            if v.active:
                return f"node 0x{v.node_id:02X} ({v.role}) EMCY 0x{v.active[0]:04X}"
        return None

    def silent(self, t_s: float) -> str | None:
        """The first node whose heartbeat is older than the timeout; None if none."""
        for v in self.nodes.values():
            age = t_s - v.heartbeat_t_s
            if not age <= self.heartbeat_timeout_s:
                seen = "never" if math.isinf(age) else f"{age * 1e3:.0f} ms ago"
                return f"node 0x{v.node_id:02X} ({v.role}) heartbeat {seen}"
        return None
