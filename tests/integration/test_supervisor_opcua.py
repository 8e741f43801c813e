"""The supervisor's OPC UA server against asyncua clients, in the test's event loop.

One server per module (asyncua builds its standard address space in a few
seconds); each test gets a fresh state machine and in-process Station behind
it, scanned by a ScanLoop at 10x station speed on a timerfd.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass

import pytest
import pytest_asyncio
from asyncua import Client, ua

from bus.messages import SupervisorState as S
from emulator.station import Station
from supervisor.opcua_server import OpcUaConfig, OpcUser, SupervisorOpcServer
from supervisor.process.scan_loop import ScanLoop
from supervisor.state_machine import Command, CommandResult, SupervisorOutputs
from twinrig.station_link import StationLink

pytestmark = [pytest.mark.timeout(60), pytest.mark.asyncio(loop_scope="module")]

USER, PASSWORD = "operator", "hydraulics-2x"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Backend:
    """What the server's method calls reach: swapped for each test."""

    submit: Callable[[Command], object] | None = None

    async def __call__(self, cmd: Command) -> CommandResult:
        assert self.submit is not None, "no scan loop attached"
        return await self.submit(cmd)  # type: ignore[misc, no-any-return]


@dataclass
class Rig:
    server: SupervisorOpcServer
    link: StationLink
    loop: ScanLoop

    @property
    def url(self) -> str:
        return self.server.endpoint

    def client(self, user: str | None = None, password: str | None = None) -> Client:
        c = Client(self.url, timeout=5)
        if user is not None:
            c.set_user(user)
            c.set_password(password or "")
        return c

    def nid(self, path: str) -> ua.NodeId:
        return self.server.node_id(path)


@pytest_asyncio.fixture(loop_scope="module", scope="module")
async def served() -> AsyncIterator[tuple[SupervisorOpcServer, Backend]]:
    backend = Backend()
    config = OpcUaConfig(port=free_port(), users=(OpcUser.with_password(USER, PASSWORD),))
    server = SupervisorOpcServer(config, backend, profiles=("sine", "step", "slope"),
                                 sync_error_limit_m=0.01)
    await server.start()
    try:
        yield server, backend
    finally:
        await server.stop()


@pytest_asyncio.fixture(loop_scope="module")
async def rig(served: tuple[SupervisorOpcServer, Backend]) -> AsyncIterator[Rig]:
    server, backend = served
    link = StationLink(Station(pressurised=False, start_pos_m=(0.02, 0.02)))

    async def publish(out: SupervisorOutputs) -> None:
        await server.publish(out, link.inputs, link.telemetry(loop.timing()))

    loop = ScanLoop(link.scan, link.machine.params.scan_s, speed=10.0, on_scan=publish)
    backend.submit = loop.submit
    stop = asyncio.Event()
    task = asyncio.create_task(loop.run(stop))
    while loop.scans < 2:
        await asyncio.sleep(0.005)
    try:
        yield Rig(server, link, loop)
    finally:
        stop.set()
        await task
        backend.submit = None


async def wait_state(client: Client, rig: Rig, state: S, timeout_s: float = 5.0) -> None:
    node = client.get_node(rig.nid("Supervisor.State"))
    async with asyncio.timeout(timeout_s):
        while await node.read_value() != int(state):
            await asyncio.sleep(0.01)


async def call(client: Client, rig: Rig, method: str, *args: object) -> object:
    sup = client.get_node(rig.nid("Supervisor"))
    return await sup.call_method(rig.nid(f"Supervisor.{method}"), *args)


async def test_listens_on_loopback_only_by_default(rig: Rig) -> None:
    assert OpcUaConfig().endpoint == "opc.tcp://127.0.0.1:4840"
    port = rig.server.config.port
    assert rig.server.listening() == [("127.0.0.1", port)]
    # a wildcard bind would accept on any 127/8 address; 127.0.0.1 only refuses 127.0.0.2
    with pytest.raises(OSError), socket.create_connection(("127.0.0.2", port), timeout=1):
        pass
    with socket.create_connection(("127.0.0.1", port), timeout=1):
        pass


async def test_anonymous_client_reads_tags(rig: Rig) -> None:
    async with rig.client() as c:
        idx = await c.get_namespace_index("urn:twinrig:supervisor")
        assert idx == rig.server.namespace_index
        state = await c.nodes.objects.get_child(
            [f"{idx}:Twinrig", f"{idx}:Supervisor", f"{idx}:State"])
        assert await state.read_value() == int(S.OFF)
        assert await c.get_node(rig.nid("Supervisor.StateName")).read_value() == "OFF"
        assert await c.get_node(rig.nid("Supervisor.Profiles")).read_value() == [
            "sine", "step", "slope"]
        assert await c.get_node(rig.nid("Alarms.Active")).read_value() == []
        latched = c.get_node(rig.nid("Alarms.HEARTBEAT_CONTROLLER.Latched"))
        assert await latched.read_value() is False
        assert math.isnan(await c.get_node(rig.nid("Alarms.SYNC_ERROR.TripTime_s")).read_value())
        pos = await c.get_node(rig.nid("Axis1.Position_m")).read_value()
        assert pos == pytest.approx(0.02, abs=5e-4)
        assert await c.get_node(rig.nid("Axis2.SupplyPressure_Pa")).read_value() < 1e5
        assert len(await c.get_node(rig.nid("Axis1.DeadZone")).read_value()) == 4
        assert await c.get_node(rig.nid("Timing.ScanPeriod_s")).read_value() == 0.01
        assert await c.get_node(rig.nid("Sync.ErrorLimit_m")).read_value() == 0.01
        assert await c.get_node(rig.nid("Supervisor.ScanCount")).read_value() >= 1


async def test_anonymous_write_and_method_call_are_refused(rig: Rig) -> None:
    async with rig.client() as c:
        state = c.get_node(rig.nid("Supervisor.State"))
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await state.write_value(ua.Variant(int(S.RUNNING), ua.VariantType.Int32))
        for method in ("Start", "EStop"):
            with pytest.raises(ua.uaerrors.BadUserAccessDenied):
                await call(c, rig, method)
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await call(c, rig, "SelectProfile", "sine")
        assert await state.read_value() == int(S.OFF)
    assert rig.link.machine.state is S.OFF and rig.link.machine.profile is None


async def test_wrong_password_is_refused_at_connect(rig: Rig) -> None:
    for user, pw in ((USER, "wrong"), ("intruder", PASSWORD)):
        c = rig.client(user, pw)
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await c.connect()
        with contextlib.suppress(Exception):
            await c.disconnect()


async def test_authenticated_start_and_stop_drive_the_state_machine(rig: Rig) -> None:
    async with rig.client(USER, PASSWORD) as c:
        assert await call(c, rig, "Start") == "starting pumps"  # the scan's own result
        assert rig.link.machine.state in (S.PUMP_STARTING, S.PRESSURISED)
        assert await call(c, rig, "Stop") == "stopping"
        assert rig.link.machine.state in (S.STOPPING, S.OFF)
        await wait_state(c, rig, S.OFF)
        assert rig.link.machine.state is S.OFF
        # a refused command: a status for the caller, the reason in a tag
        with pytest.raises(ua.uaerrors.BadInvalidState):
            await call(c, rig, "SelectProfile", "nope")
        last = await c.get_node(rig.nid("Supervisor.LastResult")).read_value()
        assert last.startswith("refused: unknown profile 'nope'")
        # users call methods; tags are still not writable
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await c.get_node(rig.nid("Supervisor.Profile")).write_value("sine")


async def test_whole_run_from_an_operator_client(rig: Rig) -> None:
    async with rig.client(USER, PASSWORD) as c:
        assert await call(c, rig, "SelectProfile", "step") == "profile step"
        await call(c, rig, "Start")
        await wait_state(c, rig, S.PRESSURISED)
        supply = await c.get_node(rig.nid("Axis1.SupplyPressure_Pa")).read_value()
        assert supply > 4.0e6  # the pressure switch's threshold
        assert await c.get_node(rig.nid("Axis2.UnloadValveClosed")).read_value() is True
        assert await call(c, rig, "Start") == "enabling amplifiers"
        await wait_state(c, rig, S.READY)
        assert await c.get_node(rig.nid("Axis1.AmpEnabled")).read_value() is True
        assert await call(c, rig, "Start") == "running step"
        await wait_state(c, rig, S.RUNNING)
        t_prof = c.get_node(rig.nid("Supervisor.ProfileTime_s"))
        t0 = await t_prof.read_value()
        await asyncio.sleep(0.05)
        assert await t_prof.read_value() > t0
        assert await c.get_node(rig.nid("Supervisor.Profile")).read_value() == "step"
        await call(c, rig, "Stop")
        await wait_state(c, rig, S.OFF)
        assert await c.get_node(rig.nid("Axis1.MotorContactor")).read_value() is False
        # e-stop from the client, and the reset that clears it
        await call(c, rig, "EStop")
        await wait_state(c, rig, S.ESTOP)
        assert await c.get_node(rig.nid("Alarms.ESTOP_COMMAND.Latched")).read_value() is True
        assert await c.get_node(rig.nid("Alarms.Active")).read_value() == ["ESTOP_COMMAND"]
        with pytest.raises(ua.uaerrors.BadInvalidState):
            await call(c, rig, "Start")
        assert await call(c, rig, "Reset") == "reset"
        await wait_state(c, rig, S.OFF)
        assert await c.get_node(rig.nid("Alarms.Active")).read_value() == []
        assert await c.get_node(rig.nid("Timing.MissedScans")).read_value() >= 0
        p99 = await c.get_node(rig.nid("Timing.ScanLatenessP99_s")).read_value()
        assert 0.0 <= p99 < 0.5


async def test_a_monitored_item_queues_one_value_whatever_a_client_asks(rig: Rig) -> None:
    """A client that reads slower than the scan writes cannot grow the server's queues:
    each monitored item holds one value between two publishes (OPC UA's default), the
    revised queue size says so, whatever size the client asked for."""
    async with rig.client() as c:
        sub = await c.create_subscription(100, None)
        asked = (0, 1, 100, 10_000)
        items = [ua.MonitoredItemCreateRequest(
            ItemToMonitor=ua.ReadValueId(NodeId=rig.nid("Supervisor.ScanCount"),
                                         AttributeId=ua.AttributeIds.Value),
            MonitoringMode=ua.MonitoringMode.Reporting,
            RequestedParameters=ua.MonitoringParameters(
                ClientHandle=200 + i, SamplingInterval=0.0, QueueSize=q, DiscardOldest=True))
            for i, q in enumerate(asked)]
        params = ua.CreateMonitoredItemsParameters(
            SubscriptionId=sub.subscription_id, TimestampsToReturn=ua.TimestampsToReturn.Both,
            ItemsToCreate=items)
        results = await c.uaclient.create_monitored_items(params)
        assert [r.StatusCode.is_good() for r in results] == [True] * len(asked)
        assert [r.RevisedQueueSize for r in results] == [1] * len(asked)
        await sub.delete()
