"""The supervisor's GC watch covers the scanning, with the OPC UA server's start-up heap
frozen: asyncua builds its address space as the server starts, and a watch started
before it saw that growing heap's full collections (10-86 ms, none in a scan)."""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import socket

import pytest

from emulator.station import Station
from runtime.clock import GcWatch
from supervisor.opcua_server import OpcUaConfig
from supervisor.process.config import SupervisorProcessConfig
from supervisor.process.driver import _serve_scans
from supervisor.state_machine import SupervisorStateMachine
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
        seen["frozen"] = gc.get_freeze_count()
        seen["tracked"] = len(gc.get_objects())
        asyncio.get_running_loop().call_later(0.3, stop.set)

    try:
        await asyncio.wait_for(_serve_scans(cfg, link, stop, ready, gc_watch=watch), 30)
        assert not watch._on  # stopped with the last scan, before the servers' shutdown
    finally:
        watch.stop()
        gc.unfreeze()
    assert seen["on"] and seen["listening"]
    # the server's address space is among what the watch froze: what is left to
    # scan is a small fraction of it
    assert int(seen["frozen"]) > 20 * int(seen["tracked"])  # type: ignore[call-overload]
