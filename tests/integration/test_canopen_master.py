"""The controller as the CANopen master against the emulator's CANopen rig.

Lockstep (SYNC = tick): both nodes as threads of this process on a python-can
virtual bus; realtime: `twinrig experiment` over Zenoh, emulator and controller
processes. The encoders replace the 12-bit ADC on the position path, so the
run is not the DBC run bit for bit: what the bus side must keep is the
readings, each the plant's position at its SYNC within the encoder's step."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.process import driver as controller_driver
from emulator.process import driver as emulator_driver
from runtime.config import load_config
from runtime.output import read_csv
from tests.integration.runtime_helpers import serve_pair

ROOT = Path(__file__).resolve().parents[2]
THETA1 = (-1.118, 0.1751, -0.1332, 0.0761, 4.437e-5, 1.81e-5, 1.099e-6, -6.873e-7)



def _cfg(tmp_path: Path, **over: Any) -> Any:
    from paper.arx import TABLE1_G1, TABLE1_G2

    url = f"virtual:co-{id(tmp_path)}"
    return load_config(None, {
        "canopen.enabled": True, "canopen.encoder_noise_um": 0.0,
        "emulator.transport": url, "emulator.clock": "lockstep", "emulator.start_mm": 0.0,
        "emulator.trace": str(tmp_path / "truth.csv"),
        "controller.transport": url, "controller.clock": "lockstep",
        "controller.scenario": "step", "controller.duration_s": 2.0,
        "controller.out": str(tmp_path / "ctl"), "controller.plots": False,
        "controller.theta1": list(TABLE1_G1), "controller.theta2": list(TABLE1_G2), **over})


@pytest.mark.timeout(120)
def test_lockstep_over_canopen_reads_the_plant_within_the_encoder_step(tmp_path: Path) -> None:
    m = serve_pair(_cfg(tmp_path), tmp_path / "pair.log")
    assert m["completed"], (tmp_path / "pair.log").read_text()
    n = m["timing"]["ticks"]
    assert n == 400
    co = m["canopen"]
    assert co["syncs"] == n and co["late_rpdos"] == 0 and co["missing_tpdos"] == 0
    assert co["fault"] is None and co["emcy"] == []
    assert {v["nmt_state"] for v in co["nodes"].values()} == {5}  # OPERATIONAL to the end
    trace = read_csv(tmp_path / "ctl" / "trace.csv")
    truth = read_csv(tmp_path / "truth.csv")
    # SYNC k: the emulator applies the commands of period k-1, advances one period and
    # sends its TPDOs: period k's reading is the plant at (k + 1) T
    rows = min(n, truth["t_s"].size - 1)
    assert rows >= n - 1
    for axis in (1, 2):
        y = trace[f"y{axis}_m"][:rows]
        true = truth[f"y{axis}_true_m"][1:rows + 1]
        assert np.max(np.abs(y - true)) <= 0.5e-6 + 1e-12, axis  # half the 1 um step
    assert np.ptp(trace["y1_m"]) > 0.02 and np.ptp(trace["y2_m"]) > 0.02  # the step moved them
    assert m["sync_error"]["max_abs_m"] < 1e-3


@pytest.mark.timeout(120)
def test_a_valve_silent_at_boot_is_named_and_nothing_moves(tmp_path: Path) -> None:
    cfg = _cfg(tmp_path, **{"canopen.valve_ax2": 0x13, "canopen.boot_timeout_s": 1.0})
    emu_cfg = _cfg(tmp_path)  # the rig's valve is at 0x12: no node at 0x13
    stop, ready = threading.Event(), threading.Event()
    with open(tmp_path / "pair.log", "w") as sink:
        emu = threading.Thread(target=emulator_driver.serve, args=(emu_cfg, stop),
                               kwargs={"ready": ready, "out": sink, "log": sink}, daemon=True)
        emu.start()
        try:
            assert ready.wait(30)
            from runtime.common import RuntimeFailure

            with pytest.raises(RuntimeFailure, match=r"^canopen: no boot-up from node 0x13 "
                                                     r"\(valve_ax2\) within 1 s"):
                controller_driver.serve(cfg, out=sink, log=sink)
        finally:
            stop.set()
            emu.join(10)
    truth = read_csv(tmp_path / "truth.csv")
    assert truth["y1_true_m"].size == 0 or np.ptp(truth["y1_true_m"]) == 0.0


def _experiment(tmp_path: Path, *extra: str, toml: str = "") -> tuple[int, str, Path]:
    from paper.arx import TABLE1_G1, TABLE1_G2

    cfg = tmp_path / "canopen.toml"
    cfg.write_text("[canopen]\nenabled = true\n" + toml)
    ident = tmp_path / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    out = tmp_path / "exp"
    argv = [sys.executable, "-m", "twinrig.cli", "experiment", "step", "--config", str(cfg),
            "--ident", str(ident), "--out", str(out), *extra]
    proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=100)
    return proc.returncode, proc.stderr, out


@pytest.mark.timeout(120)
def test_realtime_over_zenoh_syncs_from_the_timerfd_within_the_window(tmp_path: Path) -> None:
    code, err, out = _experiment(tmp_path, "--clock", "realtime", "--no-supervisor",
                                 "--duration", "2")
    assert code == 0, err
    m = json.loads((out / "metrics.json").read_text())
    t, co = m["timing"], m["canopen"]
    assert m["completed"] and t["ticks"] == 400 and t["stale_periods"] == 0
    assert co["fault"] is None and co["syncs"] >= 400
    assert co["late_rpdos"] <= 4  # a few periods of a loaded host: counted, not hidden
    assert t["round_trip_s"]["p50"] < co["sync_window_s"]  # SYNC -> the last TPDO
    assert m["sync_error"]["max_abs_m"] < 1e-3
    print(f"\nrealtime over CANopen: sync error max {m['sync_error']['max_abs_m'] * 1e3:.3f} mm, "
          f"SYNC -> TPDOs p50 {t['round_trip_s']['p50'] * 1e3:.2f} ms, p99 "
          f"{t['round_trip_s']['p99'] * 1e3:.2f} ms, late RPDOs {co['late_rpdos']}, lateness "
          f"p99 {t['lateness_s']['p99'] * 1e3:.3f} ms")
