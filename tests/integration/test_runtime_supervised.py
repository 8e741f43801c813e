"""`twinrig experiment --clock realtime` runs through the supervisor's sequence, as an operator."""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from asyncua import Client, ua

from paper.arx import TABLE1_G1, TABLE1_G2
from runtime.faults import read_events
from runtime.output import read_csv
from tests.integration.runtime_helpers import free_port, reaped, twinrig
from twinrig.orchestration.runconfig import dumps

SEQUENCE = ["OFF", "PUMP_STARTING", "PRESSURISED", "READY", "RUNNING", "STOPPING", "OFF"]


class Operator(threading.Thread):
    """An OPC UA client of the test's own (asyncua): connects anonymously once the
    run's supervisor serves, reads the sequence state and axis 1's position every
    50 ms, tries a method (refused: anonymous), until the server goes away."""

    def __init__(self, url: str) -> None:
        super().__init__(daemon=True)
        self.url = url
        self.states: list[str] = []
        self.positions: list[float] = []
        self.call_refused: bool | None = None
        self.stop = threading.Event()

    def run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        deadline = time.monotonic() + 150.0
        while not self.stop.is_set() and time.monotonic() < deadline:
            try:
                async with Client(self.url, timeout=2) as c:
                    ns = await c.get_namespace_index("urn:twinrig:supervisor")
                    state = c.get_node(f"ns={ns};s=Supervisor.StateName")
                    pos = c.get_node(f"ns={ns};s=Axis1.Position_m")
                    sup = c.get_node(f"ns={ns};s=Supervisor")
                    try:
                        await sup.call_method(ua.NodeId("Supervisor.EStop", ns))
                        self.call_refused = False
                    except ua.uaerrors.BadUserAccessDenied:
                        self.call_refused = True
                    while not self.stop.is_set():
                        self.states.append(await state.read_value())
                        self.positions.append(await pos.read_value())
                        await asyncio.sleep(0.05)
            except (OSError, TimeoutError, ua.UaError, asyncio.CancelledError):
                if self.states:  # it served, and went away with the run
                    return
                await asyncio.sleep(0.2)


@pytest.mark.timeout(180)
def test_realtime_experiment_is_sequenced_by_the_supervisor(tmp_path: Path) -> None:
    ident = tmp_path / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    out = tmp_path / "out"
    port = free_port()
    operator = Operator(f"opc.tcp://127.0.0.1:{port}")
    operator.start()
    p = twinrig("experiment", "step", "--clock", "realtime", "--duration", "2",
                "--ident", str(ident), "--out", str(out), "--opcua-port", str(port))
    try:
        with reaped(p):
            _, err = p.communicate(timeout=170)
    finally:
        operator.stop.set()
        operator.join(10)
    assert p.returncode == 0, err
    assert f"OPC UA on opc.tcp://127.0.0.1:{port}" in err  # the URL, said at start
    # the run served OPC UA as the config says (on by default): an operator saw it run
    assert "RUNNING" in operator.states, operator.states
    finite = [v for v in operator.positions if math.isfinite(v)]
    assert len(set(finite)) > 3  # live values, not a snapshot
    assert operator.call_refused is True  # and anonymous clients only read
    m = json.loads((out / "metrics.json").read_text())
    assert m["supervisor"]["states"] == SEQUENCE
    assert 0 < m["supervisor"]["cpu_ms"] < 4 * m["supervisor"]["wall_ms"]
    assert 0 < m["supervisor"]["loop_cpu_ms"] <= m["supervisor"]["cpu_ms"] + 1  # each rounded
    # counter refusals are rejections (a stall of the scan over 8 frames costs one frame)
    assert 0 <= m["supervisor"]["refused_counter"] <= m["supervisor"]["rejected"]
    assert m["completed"] is True
    t = m["timing"]
    assert t["ticks"] + t["missed_periods"] == 400
    # every child read the run's own config: depressurised emulator, gated controller
    run = (out / "run.toml").read_text()
    assert "pressurised = false" in run and 'start = "supervisor"' in run
    events = read_events(out / "events_supervisor.jsonl")
    states = [e["state"] for e in events]
    assert states[0] == "OFF" and "ESTOP" not in states and "FAULT" not in states
    # the run before RUNNING (0 V holds) left no truth rows; the pressurised rig moved
    truth = read_csv(out / "emulator_trace.csv")
    assert truth["tick"][0] == 0 and np.all(np.diff(truth["tick"]) >= 1)
    assert truth["y1_true_m"][-1] - truth["y1_true_m"][0] > 0.01
    running = next(e["wall_s"] for e in events if e["state"] == "RUNNING")
    pressurised = next(e["wall_s"] for e in events if e["state"] == "PRESSURISED")
    pumps = next(e["wall_s"] for e in events if e["state"] == "PUMP_STARTING")
    assert 0.3 < pressurised - pumps < 5.0  # the accumulators charge: physics, not a flag
    assert running > pressurised
    assert not math.isnan(m["sync_error"]["max_abs_m"])


@pytest.mark.timeout(60)
def test_supervisor_needs_realtime(tmp_path: Path) -> None:
    p = twinrig("experiment", "step", "--clock", "lockstep", "--supervisor", "--out",
                str(tmp_path))
    with reaped(p):
        _, err = p.communicate(timeout=50)
    assert p.returncode == 2
    assert err.count("\n") == 1 and "--supervisor needs --clock realtime" in err


def test_run_config_writer_round_trips() -> None:
    import tomllib

    doc = {"a": {"x": 1, "y": [1.5, 2.0], "s": 'q"uote', "b": True, "n": {"deep": "z"}},
           "t": {"rows": [{"k": 1}, {"k": 2}]}}
    assert tomllib.loads(dumps(doc)) == doc


@pytest.mark.timeout(180)
def test_a_run_starting_where_the_last_left_the_rods_approaches_first(tmp_path: Path) -> None:
    """The slope starts at 20 mm; the rods are at 41.4 mm (where an e-stopped run left
    them). The supervised run moves them to 20 mm first (the controller's approach,
    planned at its period 0 = the supervisor's RUNNING), then runs the profile whole."""
    ident = tmp_path / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    out = tmp_path / "out"
    p = twinrig("experiment", "slope", "--clock", "realtime", "--duration", "2",
                "--start-mm", "41.4", "--ident", str(ident), "--out", str(out), "--no-opcua")
    with reaped(p):
        _, err = p.communicate(timeout=170)
    assert p.returncode == 0, err
    m = json.loads((out / "metrics.json").read_text())
    a = m["approach"]
    assert a["start_m"] == pytest.approx(0.0414, abs=0.0002) and a["target_m"] == 0.02
    assert a["periods"] == math.ceil((a["start_m"] - 0.02) / 0.02 / 0.005 - 1e-9)
    assert m["outcome"]["ok"] and m["outcome"]["periods"] == 400 + a["periods"]
    trace = read_csv(out / "trace.csv")
    moving = trace["t_s"] < 0.0
    assert int(np.sum(moving)) == a["periods"]
    # a ramp the law tracks, not a 21 mm step: the valves stay well inside +-10 V
    for v in ("v1_v", "v2_v"):
        assert np.nanmax(np.abs(trace[v][moving])) < 8.0, v
    assert abs(trace["y1_m"][~moving][0] - 0.02) < 0.002  # the profile starts at r(0)
