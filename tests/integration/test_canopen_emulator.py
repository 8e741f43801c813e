"""`twinrig emulator --profile canopen` as a process on Zenoh (loopback, explicit
endpoints), against an independent master: canopen's Network and RemoteNodes from the
shipped EDS files on twinrig's Zenoh transport. The master joins after the emulator,
so it asks for the boot-ups as a real master does (NMT reset communication), checks
each node's identity, starts the nodes and drives a lockstep step by SYNC."""

from __future__ import annotations

import queue
import signal
import time

import can
import canopen
import pytest

from bus.canopen import dictionary as cd
from bus.transport import open_bus
from tests.integration.runtime_helpers import free_port, read_until, reaped, twinrig

pytestmark = pytest.mark.timeout(60)

NODES = {0x11: "valve", 0x12: "valve", 0x21: "encoder", 0x22: "encoder", 0x30: "io"}


class Frames(can.Listener):
    def __init__(self) -> None:
        self.q: queue.Queue[can.Message] = queue.Queue()

    def on_message_received(self, msg: can.Message) -> None:
        self.q.put(msg)

    def until(self, want: set[int], data: bytes | None = None,
              timeout: float = 5.0) -> dict[int, can.Message]:
        """The next frame of each id in ``want`` (with ``data``, if given)."""
        got: dict[int, can.Message] = {}
        end = time.monotonic() + timeout
        while not want <= set(got):
            msg = self.q.get(timeout=max(0.01, end - time.monotonic()))
            if msg.arbitration_id in want and (data is None or bytes(msg.data) == data):
                got.setdefault(msg.arbitration_id, msg)
        return got


def test_the_emulator_process_is_a_canopen_rig() -> None:
    port = free_port()
    emu = twinrig("emulator", "--profile", "canopen", "--clock", "lockstep",
                  "--transport", f"zenoh:co?listen=tcp/127.0.0.1:{port}")
    with reaped(emu):
        ready = read_until(emu, "READY emulator", 30)
        assert "profile=canopen" in ready
        net = canopen.Network(open_bus(f"zenoh:co?connect=tcp/127.0.0.1:{port}"))
        net.NOTIFIER_CYCLE = 0.05
        net.connect()
        frames = Frames()
        assert net.notifier is not None
        net.notifier.add_listener(frames)
        try:
            nodes = {i: net.add_node(i, str(cd.eds_path(k))) for i, k in NODES.items()}
            time.sleep(0.3)  # the Zenoh link up
            net.nmt.send_command(0x82)  # reset communication, all nodes: their boot-ups
            frames.until({0x700 + i for i in NODES}, b"\x00")  # every node's boot-up
            after = frames.until({0x700 + i for i in NODES})  # then its heartbeat
            assert all(bytes(m.data) == b"\x7f" for m in after.values())  # PRE-OPERATIONAL
            for i, kind in NODES.items():
                assert nodes[i].sdo[0x1018][1].raw == cd.VENDOR_ID
                assert nodes[i].sdo[0x1018][2].raw == cd.PRODUCT_CODES[kind]
                assert nodes[i].sdo[0x1018][4].raw == i
            net.nmt.send_command(0x01)  # start all
            time.sleep(0.1)
            valve = nodes[0x11]
            valve.rpdo.read()
            positions = []
            for k in range(30):
                rpdo = valve.rpdo[1]
                rpdo["Control word"].raw = 0x7
                rpdo["Spool position setpoint.Setpoint"].raw = 9000 if k >= 2 else 0
                rpdo.transmit()
                net.sync.transmit()
                tpdos = frames.until({0x180 + i for i in NODES} | {0x280 + 0x30})
                positions.append(int.from_bytes(tpdos[0x1A1].data[0:4], "little", signed=True))
            assert positions[-1] - positions[0] > 3000  # um
            assert nodes[0x21].nmt.wait_for_heartbeat(2) == "OPERATIONAL"
        finally:
            net.disconnect()
        emu.send_signal(signal.SIGTERM)
        stopped = read_until(emu, "STOPPED emulator", 15)
        assert "periods=30" in stopped and "canopen_syncs=30" in stopped
        assert emu.wait(10) == 0
