"""`twinrig experiment --clock realtime` runs through the supervisor's sequence, as an operator."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from paper.arx import TABLE1_G1, TABLE1_G2
from runtime.faults import read_events
from runtime.output import read_csv
from tests.integration.runtime_helpers import reaped, twinrig
from twinrig.orchestration.runconfig import dumps

SEQUENCE = ["OFF", "PUMP_STARTING", "PRESSURISED", "READY", "RUNNING", "STOPPING", "OFF"]


@pytest.mark.timeout(180)
def test_realtime_experiment_is_sequenced_by_the_supervisor(tmp_path: Path) -> None:
    ident = tmp_path / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    out = tmp_path / "out"
    p = twinrig("experiment", "step", "--clock", "realtime", "--duration", "2",
                "--ident", str(ident), "--out", str(out))
    with reaped(p):
        _, err = p.communicate(timeout=170)
    assert p.returncode == 0, err
    m = json.loads((out / "metrics.json").read_text())
    assert m["supervisor"]["states"] == SEQUENCE
    assert 0 < m["supervisor"]["cpu_ms"] < 4 * m["supervisor"]["wall_ms"]
    assert 0 < m["supervisor"]["loop_cpu_ms"] <= m["supervisor"]["cpu_ms"] + 1  # each rounded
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
