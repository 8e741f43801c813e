"""What the web HMI costs the realtime loops: one supervised realtime experiment
with no browser on the page, then the same with headless Chromium on it
(streaming the trends, 20 samples/s), one after the other, same length; in
both, ``--opcua-sessions`` OPC UA clients (asyncua, each its own session with
a subscription to every variable of the server at 100 ms) attached from the
start.

Reported per run: the controller's tick lateness and round trip (its
metrics.json), the supervisor's scan lateness over its last 2000 scans, its
missed scans, the longest GC pause of each realtime process (controller,
emulator, supervisor), the OPC UA sessions that stayed connected and the data
changes they got, and the ratio with/without of the controller's p99 lateness.

    python -m bench.hmi_cost [--seconds 30] [--opcua-sessions 8] [--out DIR] [--browser-first]

Run under ``flock /tmp/twinrig-rt.lock`` next to other realtime work.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from asyncua import ua
from asyncua.client.client import Client

from paper.arx import TABLE1_G1, TABLE1_G2


def _browser(url: str, profile: str) -> Any:
    # selenium (the dev extra) is needed by this bench only
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for arg in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}",
                "--window-size=1500,1250"):
        opts.add_argument(arg)
    d = webdriver.Chrome(service=Service(shutil.which("chromedriver") or "chromedriver"),
                         options=opts)
    d.get(url)
    return d


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class OpcUaSessions:
    """``n`` asyncua clients in a thread of their own, each with a subscription
    to every variable under the server's Objects (100 ms), until ``stop``."""

    def __init__(self, url: str, n: int) -> None:
        self.url, self.n = url, n
        self.changes = 0
        self.connected = 0
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)

    def start(self) -> None:
        if self.n:
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(30)

    def datachange_notification(self, node: Any, val: Any, data: Any) -> None:
        self.changes += 1

    async def _variables(self, node: Any, out: list[Any], depth: int = 0) -> None:
        for child in await node.get_children():
            cls = await child.read_node_class()
            if cls == ua.NodeClass.Variable:
                out.append(child)
            elif cls == ua.NodeClass.Object and depth < 4:
                await self._variables(child, out, depth + 1)

    async def _session(self) -> None:
        deadline = time.monotonic() + 30.0
        while True:  # the server comes up with the supervisor
            client = Client(self.url, timeout=5)
            try:
                await client.connect()
                break
            except (TimeoutError, OSError):
                if time.monotonic() > deadline or self._stop.is_set():
                    self.errors.append(f"no OPC UA server on {self.url}")
                    return
                await asyncio.sleep(0.2)
        try:
            nodes: list[Any] = []
            await self._variables(client.nodes.objects, nodes)
            sub = await client.create_subscription(100, self)
            await sub.subscribe_data_change(nodes)
            self.connected += 1
            while not self._stop.is_set():
                await asyncio.sleep(0.2)
        except Exception as exc:  # the supervisor may end first: its session goes
            if not self._stop.is_set():
                self.errors.append(f"{type(exc).__name__}: {exc}")
        finally:
            with contextlib.suppress(Exception):  # the server is gone at the run's end
                await client.disconnect()

    async def _main(self) -> None:
        await asyncio.gather(*(self._session() for _ in range(self.n)))


def one(out: Path, seconds: float, with_browser: bool, ident: Path,
        opcua_sessions: int = 0) -> dict[str, Any]:
    port = _free_port()
    p = subprocess.Popen([sys.executable, "-m", "twinrig.cli", "experiment", "sine",
                          "--clock", "realtime", "--supervisor", "--duration", f"{seconds:g}",
                          "--ident", str(ident), "--out", str(out), "--opcua-port", str(port)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    driver = None
    sessions = OpcUaSessions(f"opc.tcp://127.0.0.1:{port}", opcua_sessions)
    assert p.stderr is not None
    try:
        sessions.start()
        for line in p.stderr:
            if "operator station:" in line:
                if with_browser:
                    driver = _browser(line.split("operator station:")[1].strip(),
                                      tempfile.mkdtemp(prefix="hmi-bench-"))
                break
        p.communicate(timeout=seconds + 120)
    finally:
        sessions.stop()
        if driver is not None:
            driver.quit()
        if p.poll() is None:
            p.kill()
    m = json.loads((out / "metrics.json").read_text())
    sup = m["supervisor"]
    t = m["timing"]
    return {"browser": with_browser, "ticks": t["ticks"], "missed_periods": t["missed_periods"],
            "lateness_ms": {k: round(v * 1e3, 3) for k, v in t["lateness_s"].items()},
            "round_trip_ms": {k: round(v * 1e3, 3) for k, v in t["round_trip_s"].items()},
            "controller_gc_max_ms": round(t.get("gc", {}).get("max_pause_s", 0.0) * 1e3, 3),
            "supervisor_scan_lateness_ms": {k: sup.get(f"scan_{k}_us", -1) / 1e3
                                            for k in ("p50", "p99", "max")},
            "supervisor_missed_scans": sup.get("missed_scans"),
            "supervisor_gc_max_ms": sup.get("gc_max_pause_us", -1) / 1e3,
            "emulator_gc_max_ms": (m.get("emulator") or {}).get("gc_max_pause_us", -1) / 1e3,
            "opcua_sessions": opcua_sessions, "opcua_connected": sessions.connected,
            "opcua_data_changes": sessions.changes, "opcua_errors": sessions.errors[:3]}


def measure(seconds: float = 30.0, opcua_sessions: int = 8, out: Path | None = None,
            browser_first: bool = False) -> dict[str, Any]:
    """Both runs (without, with the browser) and the verdicts: the longest GC pause
    of any realtime process against 2 ms, the p99 lateness ratio."""
    out = out or Path(tempfile.mkdtemp(prefix="hmi-cost-"))
    out.mkdir(parents=True, exist_ok=True)
    ident = out / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    order = [("without", False), ("with", True)]
    runs = [one(out / name, seconds, browser, ident, opcua_sessions)
            for name, browser in (order[::-1] if browser_first else order)]
    runs.sort(key=lambda r: bool(r["browser"]))  # without, with
    gc_max = max(r[k] for r in runs for k in ("controller_gc_max_ms", "emulator_gc_max_ms",
                                              "supervisor_gc_max_ms"))
    res = {"seconds": seconds, "opcua_sessions": opcua_sessions, "browser_first": browser_first,
           "runs": runs,
           "lateness_p99_ratio": round(runs[1]["lateness_ms"]["p99"]
                                       / runs[0]["lateness_ms"]["p99"], 2),
           "gc_max_pause_ms": gc_max, "gc_under_2ms": gc_max <= 2.0,
           "when": time.strftime("%Y-%m-%d %H:%M:%S")}
    (out / "hmi_cost.json").write_text(json.dumps(res, indent=2) + "\n")
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--opcua-sessions", type=int, default=8)
    ap.add_argument("--out", default=None)
    ap.add_argument("--browser-first", action="store_true",
                    help="the run with the browser first (to see the order's effect)")
    args = ap.parse_args(argv)
    res = measure(args.seconds, args.opcua_sessions, Path(args.out) if args.out else None,
                  args.browser_first)
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
