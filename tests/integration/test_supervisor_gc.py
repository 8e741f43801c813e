"""The supervisor serving OPC UA: its GC watch covers the scanning, started once the
OPC UA server (a child process: its address space, sessions and collections are not
the scanning process's) listens, stopped with the last scan; the tags are written at
most every 100 ms, a change of the sequence at once (an independent asyncua client
reads them); the server's process ends with the scanning."""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import os
import socket

import pytest
from asyncua import Client, ua

from emulator.station import Station
from runtime.clock import GcWatch
from supervisor.opcua_config import OpcUaConfig
from supervisor.process.config import SupervisorProcessConfig
from supervisor.process.driver import OPCUA_PUBLISH_S, _serve_scans
from supervisor.state_machine import Command, SupervisorStateMachine
from tests.integration.runtime_helpers import alive
from twinrig.station_link import StationLink

pytestmark = pytest.mark.timeout(60)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def test_the_watch_starts_after_the_servers_and_stops_with_the_last_scan() -> None:
    cfg = dataclasses.replace(SupervisorProcessConfig(), opcua=OpcUaConfig(port=free_port()))
    link = StationLink(Station(pressurised=False), SupervisorStateMachine(cfg.sequence))
    watch = GcWatch()
    stop = asyncio.Event()
    seen: dict[str, object] = {}

    def ready(target: object, loop: object, server: object) -> None:
        seen["on"] = watch._on
        seen["listening"] = bool(server.listening())  # type: ignore[attr-defined]
        seen["pid"] = server.pid  # type: ignore[attr-defined]
        seen["loop"], seen["server"] = loop, server

    async def client() -> None:
        while "server" not in seen:
            await asyncio.sleep(0.01)
        server, loop = seen["server"], seen["loop"]
        async with Client(server.endpoint, timeout=5) as c:  # type: ignore[attr-defined]
            count = c.get_node(ua.NodeId("Supervisor.ScanCount",
                                         server.namespace_index))  # type: ignore[attr-defined]
            state = c.get_node(ua.NodeId("Supervisor.StateName",
                                         server.namespace_index))  # type: ignore[attr-defined]
            reads = []
            t0 = asyncio.get_running_loop().time()
            while asyncio.get_running_loop().time() - t0 < 0.6:  # 60 scans
                reads.append(await count.read_value())
                await asyncio.sleep(0.01)
            seen["distinct"] = len(set(reads))
            await loop.submit(Command.estop())  # type: ignore[attr-defined]
            t1 = asyncio.get_running_loop().time()
            while await state.read_value() != "ESTOP":
                await asyncio.sleep(0.002)
            seen["estop_s"] = asyncio.get_running_loop().time() - t1
        stop.set()

    try:
        task = asyncio.create_task(client())
        await asyncio.wait_for(_serve_scans(cfg, link, stop, ready, gc_watch=watch), 30)
        await task
        assert not watch._on  # stopped with the last scan, before the servers' shutdown
    finally:
        watch.stop()
        gc.unfreeze()
    assert seen["on"] and seen["listening"]
    pid = int(seen["pid"])  # type: ignore[call-overload]
    assert pid != os.getpid() and not alive(pid)  # its own process, gone with the scanning
    # 0.6 s of scans: the scan count written about every 100 ms, not every 10 ms scan
    assert 4 <= int(seen["distinct"]) <= 0.6 / OPCUA_PUBLISH_S + 2  # type: ignore[call-overload]
    assert float(seen["estop_s"]) < 0.05  # type: ignore[arg-type]  # at once, not at 100 ms
