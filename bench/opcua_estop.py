# asyncua annotates NodeId arguments with NewTypes (ua.Int16, ...): plain ints fail mypy here.
# mypy: disable-error-code="arg-type"
"""EStop -> ESTOP over OPC UA with other sessions attached: `twinrig supervisor
--station --no-hmi` (the supervisor around an in-process station, its 10 ms scan in
real time), ``--sessions`` asyncua clients each subscribed to every variable at
100 ms (``bench.hmi_cost.OpcUaSessions``), then a logged-in client of its own calls
``EStop`` ``--calls`` times (``Reset`` between), each time reading
``Supervisor.State`` every 1 ms until ESTOP; the time from the call to that read.

    python -m bench.opcua_estop [--sessions 8] [--calls 10]

Run under ``flock /tmp/twinrig-rt.lock`` next to other realtime work.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from asyncua import ua
from asyncua.client.client import Client

from bench.hmi_cost import OpcUaSessions, _free_port

USER, PASSWORD = "bench", "bench-estop"


async def _calls(url: str, n: int) -> list[float]:
    c = Client(url, timeout=10)
    c.set_user(USER)
    c.set_password(PASSWORD)
    out: list[float] = []
    async with c:
        ns = await c.get_namespace_index("urn:twinrig:supervisor")
        sup = c.get_node(ua.NodeId("Supervisor", ns))
        state = c.get_node(ua.NodeId("Supervisor.StateName", ns))
        for _ in range(n):
            t0 = time.monotonic()
            await sup.call_method(ua.NodeId("Supervisor.EStop", ns))
            while await state.read_value() != "ESTOP":
                await asyncio.sleep(0.001)
            out.append(time.monotonic() - t0)
            await sup.call_method(ua.NodeId("Supervisor.Reset", ns))
            while await state.read_value() != "OFF":
                await asyncio.sleep(0.005)
            await asyncio.sleep(0.2)
    return out


def measure(sessions: int = 8, calls: int = 10) -> dict[str, Any]:
    port = _free_port()
    cfg = Path(tempfile.mkdtemp(prefix="opcua-estop-")) / "supervisor.toml"
    cfg.write_text(f'[supervisor]\n[supervisor.opcua]\nport = {port}\n'
                   f'[[supervisor.opcua.users]]\nname = "{USER}"\npassword = "{PASSWORD}"\n')
    p = subprocess.Popen([sys.executable, "-m", "twinrig.cli", "supervisor", "--station",
                          "--no-hmi", "--config", str(cfg)], stdout=subprocess.PIPE, text=True)
    url = f"opc.tcp://127.0.0.1:{port}"
    others = OpcUaSessions(url, sessions)
    try:
        assert p.stdout is not None
        for line in p.stdout:
            if line.startswith("READY supervisor"):
                break
        others.start()
        deadline = time.monotonic() + 60
        while others.connected < sessions and time.monotonic() < deadline and not others.errors:
            time.sleep(0.2)
        time.sleep(2.0)  # the sessions' monitored items created
        lat = asyncio.run(_calls(url, calls))
    finally:
        others.stop()
        p.send_signal(signal.SIGINT)
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
    return {"sessions": sessions, "connected": others.connected, "calls": calls,
            "estop_ms": {"median": round(statistics.median(lat) * 1e3, 1),
                         "max": round(max(lat) * 1e3, 1),
                         "all": [round(x * 1e3, 1) for x in lat]},
            "errors": others.errors[:3], "when": time.strftime("%Y-%m-%d %H:%M:%S")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--sessions", type=int, default=8)
    ap.add_argument("--calls", type=int, default=10)
    args = ap.parse_args(argv)
    print(json.dumps(measure(args.sessions, args.calls), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
