"""Worst-case bus load of the CANopen schedule at 1 Mbit/s (as :mod:`bus.load` for the DBC).

Per control period: the SYNC (0 bytes), every device's default TPDOs (transmission
type 1: each SYNC), the master's RPDOs to the valves and to the I/O node, each
once. Per heartbeat time: one heartbeat (1 byte) of every device and of the master.
The frame lengths come from the default PDO mappings of
:mod:`bus.canopen.dictionary`, the bits from :func:`bus.load.frame_bits_worst_case`
(worst-case stuffing). SDO, NMT and EMCY are sporadic (start-up, faults) and left
out. ``python -m bus.canopen.load`` prints the table.
"""

from __future__ import annotations

from bus.canopen import dictionary as cd
from bus.load import DEFAULT_BITRATE, BusLoad, MessageLoad, frame_bits_worst_case

#: The default node ids (``[canopen]``): name -> (kind, id).
DEFAULT_NODES: dict[str, tuple[str, int]] = {
    "valve_ax1": ("valve", 0x11), "valve_ax2": ("valve", 0x12),
    "encoder_ax1": ("encoder", 0x21), "encoder_ax2": ("encoder", 0x22), "io": ("io", 0x30)}


def _message(name: str, frame_id: int, dlc: int, cycle_s: float) -> MessageLoad:
    return MessageLoad(name=name, frame_id=frame_id, dlc=dlc, cycle_s=cycle_s,
                       frame_bits=frame_bits_worst_case(dlc))


def canopen_bus_load(period_s: float = 0.005, heartbeat_ms: int = cd.HEARTBEAT_MS,
                     nodes: dict[str, tuple[str, int]] | None = None, master_id: int = 0x01,
                     bitrate: int = DEFAULT_BITRATE) -> BusLoad:
    """The CANopen schedule's worst-case load (see the module docstring)."""
    nodes = DEFAULT_NODES if nodes is None else nodes
    hb_s = heartbeat_ms * 1e-3
    msgs = [_message("SYNC", 0x080, 0, period_s)]
    for name, (kind, node_id) in nodes.items():
        rpdos, tpdos = cd.DEFAULT_PDOS[kind]
        for direction, pdos in (("TPDO", tpdos), ("RPDO", rpdos)):
            for p in pdos:
                if p.enabled:
                    dlc = sum(bits for _, _, bits in p.entries) // 8
                    msgs.append(_message(f"{name} {direction}{p.number}", p.cob_base + node_id,
                                         dlc, period_s))
    for name, (_, node_id) in nodes.items():
        msgs.append(_message(f"{name} heartbeat", 0x700 + node_id, 1, hb_s))
    msgs.append(_message("master heartbeat", 0x700 + master_id, 1, hb_s))
    return BusLoad(bitrate=bitrate, messages=tuple(sorted(msgs, key=lambda m: m.frame_id)))


def frames_per_period(load: BusLoad, period_s: float = 0.005) -> float:
    """Frames on the bus per control period, on average."""
    return sum(period_s / m.cycle_s for m in load.messages)


def main() -> int:
    load = canopen_bus_load()
    print(load.table())
    print(f"{frames_per_period(load):.1f} frames per 5 ms period")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
