"""The supervisor's OPC UA server in a process of its own (`twinrig supervisor --station`):
an independent asyncua client of the test's own reads the tags and calls the methods
through it (answered with the scan's result), the scanning process has no asyncua
loaded, the server's process dies with the supervisor (kill -9 included), and a taken
port is one line before anything starts."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import time
from pathlib import Path

import pytest
from asyncua import Client, ua

from tests.integration.runtime_helpers import alive, free_port, read_until, reaped, twinrig

pytestmark = pytest.mark.timeout(90)

USER, PASSWORD = "operator", "hydraulics-2x"
NS = "urn:twinrig:supervisor"


def servers(pid: int) -> list[int]:
    """The OPC UA server processes ``pid`` started (Linux: /proc/<pid>/task/*/children;
    other children, such as a short-lived helper of a library, left out)."""
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        for c in (task / "children").read_text().split():
            with contextlib.suppress(OSError):
                if b"supervisor.opcua_child" in Path(f"/proc/{c}/cmdline").read_bytes():
                    out.append(int(c))
    return out


def maps(pid: int) -> str:
    return Path(f"/proc/{pid}/maps").read_text()


def _config(tmp_path: Path) -> Path:
    cfg = tmp_path / "supervisor.toml"
    cfg.write_text(f'[supervisor]\n[supervisor.opcua]\nport = {free_port()}\n'
                   f'[[supervisor.opcua.users]]\nname = "{USER}"\npassword = "{PASSWORD}"\n')
    return cfg


def _start(cfg: Path) -> tuple[object, str]:
    p = twinrig("supervisor", "--station", "--no-hmi", "--config", str(cfg))
    line = read_until(p, "READY supervisor", 45.0)
    endpoint = line.split("OPC UA on ", 1)[1].split()[0]
    return p, endpoint


async def _operate(endpoint: str) -> dict[str, object]:
    got: dict[str, object] = {}
    c = Client(endpoint, timeout=5)
    c.set_user(USER)
    c.set_password(PASSWORD)
    async with c:
        ns = await c.get_namespace_index(NS)
        sup = c.get_node(ua.NodeId("Supervisor", ns))
        state = c.get_node(ua.NodeId("Supervisor.StateName", ns))

        async def wait(name: str) -> float:
            t0 = time.monotonic()
            async with asyncio.timeout(5):
                while await state.read_value() != name:
                    await asyncio.sleep(0.002)
            return time.monotonic() - t0

        got["off"] = await wait("OFF")
        with pytest.raises(ua.uaerrors.BadInvalidState):  # the scan's refusal, forwarded
            await sup.call_method(ua.NodeId("Supervisor.SelectProfile", ns), "nope")
        got["last"] = await c.get_node(ua.NodeId("Supervisor.LastResult", ns)).read_value()
        got["select"] = await sup.call_method(ua.NodeId("Supervisor.SelectProfile", ns), "step")
        got["start"] = await sup.call_method(ua.NodeId("Supervisor.Start", ns))
        got["profile"] = await c.get_node(ua.NodeId("Supervisor.Profile", ns)).read_value()
        got["estop"] = await sup.call_method(ua.NodeId("Supervisor.EStop", ns))
        got["estop_s"] = await wait("ESTOP")
        got["alarms"] = await c.get_node(ua.NodeId("Alarms.Active", ns)).read_value()
        got["reset"] = await sup.call_method(ua.NodeId("Supervisor.Reset", ns))
        await wait("OFF")
        count = c.get_node(ua.NodeId("Supervisor.ScanCount", ns))
        first = await count.read_value()
        await asyncio.sleep(0.3)
        got["scans"] = await count.read_value() - first
    anonymous = Client(endpoint, timeout=5)
    async with anonymous:
        ns = await anonymous.get_namespace_index(NS)
        with pytest.raises(ua.uaerrors.BadUserAccessDenied):
            await anonymous.get_node(ua.NodeId("Supervisor", ns)).call_method(
                ua.NodeId("Supervisor.EStop", ns))
    return got


def test_methods_are_answered_by_the_scan_and_asyncua_is_not_in_the_scanning_process(
        tmp_path: Path) -> None:
    p, endpoint = _start(_config(tmp_path))
    with reaped(p):  # type: ignore[arg-type]
        pid = p.pid  # type: ignore[attr-defined]
        (server,) = servers(pid)
        # asyncua's crypto (cryptography's Rust extension) is loaded where the server runs
        assert "cryptography" in maps(server) and "cryptography" not in maps(pid)
        got = asyncio.run(_operate(endpoint))
        p.send_signal(signal.SIGINT)  # type: ignore[attr-defined]
        stopped = read_until(p, "STOPPED supervisor", 20.0)  # type: ignore[arg-type]
        assert p.wait(10) == 0  # type: ignore[attr-defined]
    assert str(got["last"]).startswith("refused: unknown profile 'nope'")
    assert got["select"] == "profile step" and got["start"] == "starting pumps"
    assert got["profile"] == "step"
    assert got["estop"] == "e-stop"
    assert float(got["estop_s"]) < 0.15  # type: ignore[arg-type]
    assert got["alarms"] == ["ESTOP_COMMAND"] and got["reset"] == "reset"
    # the tags follow the scans (100 ms publishing): about 30 scans in 0.3 s
    assert 10 <= int(got["scans"]) <= 60  # type: ignore[call-overload]
    assert "state=OFF" in stopped
    assert not alive(server)


def test_the_server_dies_with_the_supervisor_even_by_kill_9(tmp_path: Path) -> None:
    p, endpoint = _start(_config(tmp_path))
    with reaped(p):  # type: ignore[arg-type]
        (server,) = servers(p.pid)  # type: ignore[attr-defined]
        host, port = endpoint.removeprefix("opc.tcp://").rsplit(":", 1)
        with socket.create_connection((host, int(port)), timeout=2):
            pass
        os.kill(p.pid, signal.SIGKILL)  # type: ignore[attr-defined]
        p.wait(5)  # type: ignore[attr-defined]
        deadline = time.monotonic() + 10.0
        while alive(server) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not alive(server), "the OPC UA server outlived the supervisor"
    # and nothing listens on its port any more (within the same bound: on a loaded
    # machine the listening socket has been seen to outlast the process it was
    # found in by a moment)
    while time.monotonic() < deadline:
        try:
            socket.create_connection((host, int(port)), timeout=1).close()
        except OSError:
            break
        time.sleep(0.05)
    with pytest.raises(OSError), socket.create_connection((host, int(port)), timeout=1):
        pass


def test_a_taken_port_is_one_line_before_the_first_scan(tmp_path: Path) -> None:
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        p = twinrig("supervisor", "--station", "--no-hmi", "--opcua-port", str(port))
        with reaped(p):
            out, err = p.communicate(timeout=60)
    assert p.returncode == 2, (out, err)
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert lines == [f"twinrig: error: cannot serve OPC UA on opc.tcp://127.0.0.1:{port}: "
                     "Address already in use"], err
    assert "READY" not in out
