"""The control period other than the paper's 5 ms, end to end: the closed loop at 2 and
10 ms tracks as well as at 5 ms; lockstep over a bus at those periods is that loop bit
for bit; a realtime 2 ms run reports its missed periods and lateness; periods and
models the rig cannot run are one-line errors of the CLI."""

from __future__ import annotations

import json
import subprocess
import sys
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.paramsets import law_base
from controller.process import driver as controller_driver
from paper.arx import TABLE1_G1, TABLE1_G2, resample_arx
from runtime.config import load_config
from runtime.output import read_csv
from tests.integration.runtime_helpers import reaped, serve_pair, twinrig
from twinrig.closedloop import RunResult, RunSpec, run
from twinrig.identification import identify_both

ROOT = Path(__file__).resolve().parents[2]


@cache
def models(period_s: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The 7 V step identification of both axes at the period (as `twinrig experiment`)."""
    ident = identify_both("physics", 0, period_s)
    assert ident[1].period_s == ident[2].period_s == period_s
    return ident[1].theta, ident[2].theta


@cache
def step_run(period_s: float) -> RunResult:
    """The in-process step (LADRC-SC, the tuned set) at the period."""
    th1, th2 = models(period_s)
    spec = RunSpec("step", sync="ladrc", law=law_base("tuned", th1, th2, period_s),
                   param_set="tuned")
    return run(spec, th1, th2, period_s=period_s)


def _summary(m: dict[str, Any]) -> tuple[float, float, float]:
    track = max(m["tracking_error"][a]["max_abs_m"] for a in ("axis1", "axis2"))
    mean = max(m["tracking_error"][a]["mean_abs_m"] for a in ("axis1", "axis2"))
    return m["sync_error"]["max_abs_m"], track, mean


@pytest.mark.timeout(120)
@pytest.mark.parametrize("period_s", [0.002, 0.010])
def test_the_step_at_another_period_tracks_as_well_as_at_5_ms(period_s: float) -> None:
    """Models identified at the period, the tuned set at the period: the whole step
    profile (0 -> 0.1 m at 1 s, 0.1 -> 0.12 m at 6 s, 12 s)."""
    ref = _summary(step_run(0.005).metrics)
    got = _summary(step_run(period_s).metrics)
    print(f"\nstep at {period_s * 1e3:g} ms: sync max {got[0] * 1e3:.3f} mm, tracking max "
          f"{got[1] * 1e3:.3f} mm, mean {got[2] * 1e3:.3f} mm (5 ms: {ref[0] * 1e3:.3f}, "
          f"{ref[1] * 1e3:.3f}, {ref[2] * 1e3:.3f} mm)")
    assert step_run(period_s).trace["t_s"][1] == pytest.approx(period_s)
    assert len(step_run(period_s).trace["t_s"]) == round(12.0 / period_s)
    for g, r in zip(got, ref, strict=True):
        assert g <= 1.2 * r, (got, ref)  # as well as at 5 ms (within a fifth)
    assert got[1] < 1e-3  # the paper's band: about a millimetre at most



@pytest.mark.timeout(120)
@pytest.mark.parametrize("period_s", [0.002, 0.010])
def test_lockstep_over_a_bus_at_another_period_is_the_inprocess_loop(
        tmp_path: Path, period_s: float) -> None:
    """The controller's TICKs say the period; the emulator, configured for 5 ms, follows
    them: 1.6 s of the step, period for period the in-process run."""
    th1, th2 = models(period_s)
    url = f"virtual:period-{period_s}-{id(tmp_path)}"
    common = {"timing.period_s": period_s, "controller.theta1": list(th1),
              "controller.theta2": list(th2), "controller.theta_period_s": period_s}
    cfg = load_config(None, {
        **common, "emulator.transport": url, "emulator.clock": "lockstep",
        "emulator.start_mm": 0.0, "controller.transport": url, "controller.clock": "lockstep",
        "controller.scenario": "step", "controller.sync": "ladrc",
        "controller.duration_s": 1.6, "controller.out": str(tmp_path / "ctl")})
    m = serve_pair(cfg, tmp_path / "pair.out")
    n = round(1.6 / period_s)
    assert m["completed"] and m["timing"]["ticks"] == n and m["timing"]["period_s"] == period_s
    assert m["models"] == {"period_s": period_s, "identified_period_s": period_s,
                           "resampled": False}
    trace = read_csv(tmp_path / "ctl" / "trace.csv")
    ref = step_run(period_s)
    for col in ("t_s", "y1_m", "y2_m", "v1_v", "v2_v", "u_e_v", "sync_error_m", "d1_mr"):
        np.testing.assert_array_equal(trace[col], ref.trace[col][:n], err_msg=col)


@pytest.mark.timeout(120)
def test_a_realtime_2_ms_run_reports_its_missed_periods_and_lateness(tmp_path: Path) -> None:
    """3 s of the step at 2 ms across the emulator and controller processes over Zenoh
    (wall clock; run under flock /tmp/twinrig-rt.lock with the other realtime runs)."""
    conf = tmp_path / "period.toml"
    conf.write_text("[timing]\nperiod_s = 0.002\n")
    out = tmp_path / "rt"
    p = twinrig("experiment", "step", "--clock", "realtime", "--duration", "3",
                "--config", str(conf), "--out", str(out))
    with reaped(p):
        _, err = p.communicate(timeout=100)
    assert p.returncode == 0, err
    m = json.loads((out / "metrics.json").read_text())
    t = m["timing"]
    assert m["completed"] and t["clock"] == "realtime" and t["period_s"] == 0.002
    assert m["models"]["period_s"] == m["models"]["identified_period_s"] == 0.002
    # every deadline of the 3 s is run or counted missed (none caught up in a burst)
    assert t["ticks"] + t["missed_periods"] == 1500, t
    assert t["ticks"] >= 750
    for key in ("lateness_s", "compute_s", "round_trip_s", "sensor_age_s"):
        assert 0.0 <= t[key]["p50"] <= t[key]["p99"] <= t[key]["max"] < 1.0, (key, t[key])
    assert t["stale_periods"] < 0.1 * t["ticks"], t
    assert m["sync_error"]["max_abs_m"] < 5e-3
    print(f"\nrealtime 2 ms, 3 s: {t['ticks']} periods, {t['missed_periods']} missed, "
          f"{t['stale_periods']} stale; lateness p50 {t['lateness_s']['p50'] * 1e3:.3f} ms, "
          f"p99 {t['lateness_s']['p99'] * 1e3:.3f} ms, max {t['lateness_s']['max'] * 1e3:.3f} "
          f"ms; compute p99 {t['compute_s']['p99'] * 1e3:.3f} ms; round trip p50 "
          f"{t['round_trip_s']['p50'] * 1e3:.3f} ms; sync max "
          f"{m['sync_error']['max_abs_m'] * 1e3:.2f} mm")


@pytest.mark.timeout(60)
@pytest.mark.parametrize(("toml", "want"), [
    ("[timing]\nperiod_s = 0.0005\n",
     "[timing] period_s must be within 0.001..0.02 s (1..20 ms), got 0.0005"),
    ("[timing]\nperiod_s = 0.025\n",
     "[timing] period_s must be within 0.001..0.02 s (1..20 ms), got 0.025"),
    ("[timing]\nperiod_s = 0.002\n[controller]\n"
     f"theta1 = {list(TABLE1_G1)}\ntheta2 = {list(TABLE1_G2)}\n",
     "[controller] theta1/theta2 were identified at 5 ms (theta_period_s) but the control "
     "period is 2 ms ([timing] period_s): identify the rig at 2 ms, or set [controller] "
     "resample_models = true (zero-order-hold resampling)"),
])
def test_the_controller_refuses_in_one_line(tmp_path: Path, toml: str, want: str) -> None:
    conf = tmp_path / "bad.toml"
    conf.write_text(toml)
    proc = subprocess.run([sys.executable, "-m", "twinrig.cli", "controller", "--config",
                           str(conf)], cwd=ROOT, capture_output=True, text=True, timeout=50)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and want in lines[0] and "Traceback" not in proc.stderr, lines


@pytest.mark.timeout(60)
def test_an_ident_file_of_another_period_is_refused_and_says_its_period(tmp_path: Path) -> None:
    ident = tmp_path / "identify.json"
    ident.write_text(json.dumps({"axis1": {"theta": list(TABLE1_G1), "period_s": 0.01},
                                 "axis2": {"theta": list(TABLE1_G2), "period_s": 0.01}}))
    proc = subprocess.run([sys.executable, "-m", "twinrig.cli", "controller", "--ident",
                           str(ident)], cwd=ROOT, capture_output=True, text=True, timeout=50)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "twinrig: error: defaults: [controller] theta1/theta2 were identified at 10 ms "
        "(theta_period_s) but the control period is 5 ms ([timing] period_s): identify the "
        "rig at 5 ms, or set [controller] resample_models = true (zero-order-hold resampling)"]


@pytest.mark.timeout(120)
def test_models_of_5_ms_resampled_for_a_10_ms_run_say_so(tmp_path: Path) -> None:
    """Table 1 (5 ms) for a 10 ms controller with resample_models: the run resamples,
    says it on stderr and records both in metrics.json."""
    url = f"virtual:resample-{id(tmp_path)}"
    cfg = load_config(None, {
        "timing.period_s": 0.010, "controller.resample_models": True,
        "controller.theta1": list(TABLE1_G1), "controller.theta2": list(TABLE1_G2),
        "emulator.transport": url, "emulator.clock": "lockstep", "emulator.start_mm": 0.0,
        "controller.transport": url, "controller.clock": "lockstep",
        "controller.scenario": "step", "controller.duration_s": 1.0,
        "controller.out": str(tmp_path / "ctl")})
    m = serve_pair(cfg, tmp_path / "pair.out")
    assert m["completed"] and m["timing"]["ticks"] == 100
    mo = m["models"]
    assert mo["resampled"] and (mo["period_s"], mo["identified_period_s"]) == (0.010, 0.005)
    assert mo["identified"] == {"axis1": list(TABLE1_G1), "axis2": list(TABLE1_G2)}
    assert tuple(m["thetas"]["axis2"]) == resample_arx(TABLE1_G2, 0.005, 0.010)
    log = (tmp_path / "pair.out").read_text()
    assert ("controller: the models were identified at 5 ms: resampled to the 10 ms control "
            "period (zero-order hold)") in log


@pytest.mark.timeout(120)
def test_identification_over_the_bus_at_2_ms_is_the_inprocess_one(tmp_path: Path) -> None:
    """`twinrig controller --identify-axis 1` at 2 ms (threads, virtual bus): the 1.5 s
    step in 750 periods, the in-process model bit for bit, with its period."""
    url = f"virtual:ident-2ms-{id(tmp_path)}"
    cfg = load_config(None, {
        "timing.period_s": 0.002, "emulator.transport": url, "emulator.start_mm": 10.0,
        "controller.transport": url, "controller.identify_axis": 1,
        "controller.out": str(tmp_path / "ctl")})
    m = serve_pair(cfg, tmp_path / "out.txt")
    ref = identify_both("physics", 0, 0.002)[1]
    saved = json.loads((tmp_path / "ctl" / "identify.json").read_text())["axis1"]
    assert m["timing"]["ticks"] == 750 and saved["period_s"] == m["period_s"] == 0.002
    assert tuple(m["theta"]) == ref.theta and m["fit_percent"] == ref.fit_percent
    assert controller_driver.load_model_period(str(tmp_path / "ctl" / "identify.json")) == 0.002
