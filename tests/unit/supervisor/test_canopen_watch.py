"""The supervisor listens to a CANopen network: NMT states and heartbeats of
every node, EMCY as a latched interlock, OPC UA tags; it sends nothing there.
The devices are canopen LocalNodes of the test's own (the shipped EDS files),
producing their heartbeats and EMCYs on a python-can virtual bus; the tags are
read by an asyncua client of the test's own."""

from __future__ import annotations

import socket
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import canopen
import pytest
from asyncua import Client

from bus.codec import Codec
from bus.messages import SupervisorState as S
from supervisor.interlocks import InterlockParams, trips
from supervisor.opcua_server import OpcUaConfig, SupervisorOpcServer
from supervisor.process.bus_side import BusSupervisor
from supervisor.process.config import SupervisorProcessConfig, load_process_config
from supervisor.state_machine import Command, CommandResult

pytestmark = pytest.mark.timeout(60)

EDS = Path(__file__).resolve().parents[3] / "bus" / "canopen" / "eds"
NODES = (("valve_ax1", 0x11), ("valve_ax2", 0x12), ("encoder_ax1", 0x21),
         ("encoder_ax2", 0x22), ("io", 0x30))


class Devices:
    """The five nodes, booted to PRE-OPERATIONAL (heartbeats at the EDS's 50 ms)."""

    def __init__(self, channel: str) -> None:
        self.network = canopen.Network(can.Bus(interface="virtual", channel=channel))
        self.nodes = {}
        for role, nid in NODES:
            node = canopen.LocalNode(nid, str(EDS / f"twinrig-{role.split('_')[0]}.eds"))
            self.network.add_node(node)
            self.nodes[role] = node
        self.network.connect()
        for node in self.nodes.values():
            node.nmt.send_command(0x82)  # boot-up
            node.nmt.send_command(0x80)  # pre-operational: the heartbeat producer starts

    def close(self) -> None:
        for node in self.nodes.values():
            node.nmt.stop_heartbeat()
        self.network.disconnect()


@pytest.fixture
def channel() -> str:
    return f"sup-co-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def supervisor(channel: str) -> Iterator[tuple[BusSupervisor, list[can.Message]]]:
    bus = can.Bus(interface="virtual", channel=channel)
    sent: list[can.Message] = []
    cfg = SupervisorProcessConfig(opcua_enabled=False, canopen_nodes=NODES,
                                  canopen_heartbeat_timeout_s=0.15)
    node = BusSupervisor(cfg, Codec(), lambda: bus.recv(timeout=0), sent.append)
    yield node, sent
    bus.shutdown()


def _scans(node: BusSupervisor, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        node.scan()
        time.sleep(0.01)


def test_heartbeats_nmt_states_and_a_latched_emcy(
        supervisor: tuple[BusSupervisor, list[can.Message]], channel: str) -> None:
    node, sent = supervisor
    before = node.latch_inputs(time.monotonic())
    assert before.canopen_silent == "node 0x11 (valve_ax1) heartbeat never"
    devices = Devices(channel)
    try:
        _scans(node, 0.3)
        co = node.canopen
        assert co is not None
        inputs = node.latch_inputs(time.monotonic())
        assert inputs.canopen_silent is None and inputs.canopen_emcy is None
        assert {v.nmt_state for v in co.nodes.values()} == {"PRE-OPERATIONAL"}
        assert {v.boot_ups for v in co.nodes.values()} == {1}
        devices.nodes["valve_ax2"].emcy.send(0x8250, 0x11)
        _scans(node, 0.05)
        inputs = node.latch_inputs(time.monotonic())
        assert inputs.canopen_emcy == "node 0x12 (valve_ax2) EMCY 0x8250"
        tripped = [il.name for il in trips(S.RUNNING, inputs, None, InterlockParams())]
        assert "CANOPEN_EMCY" in tripped and "CANOPEN_HEARTBEAT" not in tripped
        devices.nodes["valve_ax2"].emcy.reset()  # the device's error reset: cause gone
        _scans(node, 0.05)
        assert node.latch_inputs(time.monotonic()).canopen_emcy is None
        assert co.nodes["valve_ax2"].emcy_count == 2
        assert co.nodes["valve_ax2"].last_emcy == 0x0000
        devices.nodes["io"].nmt.stop_heartbeat()
        _scans(node, 0.25)
        inputs = node.latch_inputs(time.monotonic())
        assert inputs.canopen_silent is not None
        assert inputs.canopen_silent.startswith("node 0x30 (io) heartbeat ")
        assert "CANOPEN_HEARTBEAT" in [il.name for il in trips(
            S.RUNNING, inputs, None, InterlockParams())]
    finally:
        devices.close()
    # passive: nothing it sent is NMT, SYNC, SDO or a heartbeat of a CANopen node
    assert sent and not [m for m in sent if m.arbitration_id == 0x000
                         or m.arbitration_id == 0x080 or 0x600 <= m.arbitration_id < 0x680
                         or 0x700 <= m.arbitration_id < 0x780]


def test_the_nodes_come_from_the_deployment_file(tmp_path: Path) -> None:
    path = tmp_path / "rig.toml"
    path.write_text("[canopen]\nenabled = true\nio = 0x31\nheartbeat_timeout_ms = 200\n")
    cfg = load_process_config(path)
    assert dict(cfg.canopen_nodes)["io"] == 0x31 and cfg.canopen_heartbeat_timeout_s == 0.2
    path.write_text("[canopen]\nenabled = false\n")
    assert load_process_config(path).canopen_nodes == ()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.asyncio
async def test_opc_ua_tags_of_every_node(
        supervisor: tuple[BusSupervisor, list[can.Message]], channel: str) -> None:
    node, _ = supervisor
    devices = Devices(channel)
    try:
        _scans(node, 0.2)
        devices.nodes["encoder_ax1"].emcy.send(0xFF01, 0x80)
        _scans(node, 0.05)
        out = node.scan()
        telemetry = node.telemetry()  # the ages as of now (the server takes seconds to start)
    finally:
        devices.close()

    async def refuse(cmd: Command) -> CommandResult:
        return CommandResult(cmd, False, "not here", S.OFF)

    server = SupervisorOpcServer(OpcUaConfig(port=_free_port()), refuse, canopen_nodes=NODES)
    await server.start()
    try:
        await server.publish(out, node.inputs, telemetry)
        async with Client(server.endpoint, timeout=5) as client:
            async def read(path: str) -> object:
                return await client.get_node(server.node_id(path)).read_value()

            assert await read("CANopen.encoder_ax1.NodeId") == 0x21
            assert await read("CANopen.encoder_ax1.NmtState") == "PRE-OPERATIONAL"
            assert await read("CANopen.encoder_ax1.LastEmcy") == 0xFF01
            assert await read("CANopen.encoder_ax1.EmcyCount") == 1
            assert await read("CANopen.io.BootUps") == 1
            age = await read("CANopen.valve_ax1.HeartbeatAge_s")
            assert isinstance(age, float) and 0.0 <= age < 0.2
            assert await read("Alarms.CANOPEN_EMCY.Text") == "a CANopen device sent an EMCY"
    finally:
        await server.stop()
