"""The paper's experiments in one process: the results the README states, over seeds."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from controller.paramsets import law_base
from emulator.daq import dac_code
from emulator.station import Station
from twinrig.closedloop import RunSpec, run
from twinrig.identification import identify_axis

INDEXES = ("max_abs_m", "mean_abs_m", "std_abs_m")


@cache
def _thetas(plant: str, seed: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    return identify_axis(1, plant, seed=seed).theta, identify_axis(2, plant, seed=seed).theta


def _run(
    scenario: str,
    sync: str,
    seed: int = 0,
    inverse: str = "adaptive",
    params: str = "tuned",
    plant: str = "physics",
) -> dict:
    th1, th2 = _thetas(plant, seed)
    spec = RunSpec(
        scenario,
        sync=sync,
        seed=seed,
        inverse=inverse,
        plant=plant,
        law=law_base(params, th1, th2),
        param_set=params,
    )
    return run(spec, th1, th2).metrics


@pytest.mark.parametrize("plant", ["physics", "arx"])
@pytest.mark.parametrize("axis", [1, 2])
def test_identification_on_the_rig_fits(plant: str, axis: int) -> None:
    res = identify_axis(axis, plant)
    assert res.fit_percent >= (98.9 if plant == "arx" else 98.0)
    assert 1.0 + sum(res.theta[:4]) == pytest.approx(0.0, abs=0.02)  # integrator kept


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
@pytest.mark.parametrize("scenario", ["step", "slope"])
def test_ladrc_beats_pid_beats_none(scenario: str, seed: int) -> None:
    m = {s: _run(scenario, s, seed=seed)["sync_error"] for s in ("none", "pid", "ladrc")}
    for k in INDEXES:
        assert m["ladrc"][k] < m["pid"][k] < m["none"][k], (k, m)
    # and by at least the paper's margins against PID-SC on the mean and the spread
    assert m["ladrc"]["mean_abs_m"] < (1 - 0.20) * m["pid"]["mean_abs_m"]
    assert m["ladrc"]["std_abs_m"] < (1 - 0.11) * m["pid"]["std_abs_m"]


@pytest.mark.slow
def test_sine_tracking_with_mradic() -> None:
    adaptive = _run("sine", "ladrc")
    late = adaptive["tracking_error_after_15s_max_abs_m"]
    assert late["axis1"] <= 1.0e-3 and late["axis2"] <= 1.0e-3  # paper: 2.5 mm; aim 1 mm
    fixed = _run("sine", "ladrc", inverse="fixed")
    none = _run("sine", "ladrc", inverse="none")
    for ax in ("axis1", "axis2"):
        a = adaptive["tracking_error"][ax]["mean_abs_m"]
        f = fixed["tracking_error"][ax]["mean_abs_m"]
        n = none["tracking_error"][ax]["mean_abs_m"]
        assert a < f < n, (ax, a, f, n)


@pytest.mark.slow
def test_paper_parameters_sine_is_within_the_papers_band_only_with_lag() -> None:
    """With the paper's values (no feedforward) the PI's ramp lag (~3 mm) remains: reported."""
    m = _run("sine", "ladrc", params="paper")
    late = m["tracking_error_after_15s_max_abs_m"]
    assert 2.0e-3 < late["axis1"] < 4.0e-3


def test_metrics_follow_the_design_contract() -> None:
    m = _run("step", "ladrc")
    for key in (
        "scenario",
        "sync",
        "plant",
        "transport",
        "clock",
        "seed",
        "duration_s",
        "sync_error",
        "tracking_error",
        "deadzone_estimate",
    ):
        assert key in m
    assert set(m["sync_error"]) == set(INDEXES)
    assert set(m["tracking_error"]) == {"axis1", "axis2"}
    assert len(m["deadzone_estimate"]["axis1"]) == 4
    assert m["duration_s"] == 12.0
    json.dumps(m)  # serialisable


def test_same_seed_same_result_other_seed_differs() -> None:
    a = _run("step", "pid", seed=3)
    b = _run("step", "pid", seed=3)
    c = _run("step", "pid", seed=4)
    assert a["sync_error"] == b["sync_error"]
    assert a["sync_error"] != c["sync_error"]


def test_fused_ticks_equal_single_ticks() -> None:
    stations = [Station(seed=7, pressurised=True, start_pos_m=(0.05, 0.06)) for _ in range(2)]
    for k in range(400):
        v = 6.0 * np.sin(k / 30.0)
        for st in stations:
            if k % 60 < 55:  # now and then no commands for 5 periods: the watchdog acts mid-period
                st.write_dac(1, dac_code(v))
                st.write_dac(2, dac_code(-v))
        stations[0].advance_ticks(5)
        for _ in range(5):
            stations[1].tick()
        assert stations[0].read_adc(1) == stations[1].read_adc(1)
        assert stations[0].read_adc(2) == stations[1].read_adc(2)
    np.testing.assert_array_equal(stations[0].rig.x, stations[1].rig.x)


def test_simulate_command_writes_outputs(tmp_path: Path) -> None:
    from twinrig.cli import main

    assert main(["simulate", "step", "--sync", "pid", "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["scenario"] == "step" and m["sync"] == "pid"
    header = (tmp_path / "trace.csv").read_text().splitlines()[0].split(",")
    assert {"t_s", "r_m", "y1_m", "y2_m", "sync_error_m"} <= set(header)
    assert len((tmp_path / "trace.csv").read_text().splitlines()) == 12 * 200 + 1
    assert (tmp_path / "run.png").stat().st_size > 20_000
    assert (tmp_path / "deadzone.png").exists()


@pytest.mark.slow
def test_paper_command_report(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from twinrig.cli import main

    # in-process: the bus suite (the default) is tests/integration/test_paper_bus.py
    assert main(["paper", "--params", "tuned", "--transport", "inprocess",
                 "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "Figure 15" in out and "LADRC vs PID" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    tab = summary["figure15"]["tuned"]
    for scen in ("step", "slope"):
        for k in INDEXES:
            assert tab[scen]["ladrc"][k] < tab[scen]["pid"][k] < tab[scen]["none"][k]
    report = (tmp_path / "report.md").read_text()
    for img in ("tuned/figure15.png", "tuned/sync_step.png", "tuned/sine_ladrc/deadzone.png"):
        assert img in report
        assert (tmp_path / img).stat().st_size > 10_000
    assert "<table" in (tmp_path / "report.html").read_text()
    assert (tmp_path / "tuned" / "slope_ladrc" / "metrics.json").exists()
    # the paper's absolute statements, each against the run's own number
    sine = json.loads((tmp_path / "tuned" / "sine_ladrc" / "metrics.json").read_text())
    late = max(sine["tracking_error_after_15s_max_abs_m"].values())
    assert "### Against the paper's absolute values" in report
    assert f"| sine: tracking error within +-2.5 mm after ~15 s | max {late * 1e3:.2f} mm" in report
    # the identification that holds, beside the step's, from its own run
    closed = summary["identified_closed"]["axis2"]["validation"]
    assert f"held-out free-run fit {closed['held_out_fit_percent']:.2f} %" in report
    assert closed["held_out_fit_percent"] >= 95.0


@pytest.mark.slow
def test_adaptive_breakpoints_move_towards_the_true_deadzone_on_the_sine() -> None:
    """Break-points b_r = delta2/delta1, b_l = delta4/delta3 do not depend on the model's gain."""
    from controller.mradic import DELTA10, DELTA20
    from emulator.params import RigParams

    m = _run("sine", "ladrc")
    rig = RigParams()
    improved = 0
    for a, d0 in ((1, DELTA10), (2, DELTA20)):
        d = m["deadzone_estimate"][f"axis{a}"]
        dz = rig.axis(a).deadzone
        for est, start, true in ((d[1] / d[0], d0[1] / d0[0], dz.b_r_v),
                                 (d[3] / d[2], d0[3] / d0[2], dz.b_l_v)):
            assert abs(est - true) <= abs(start - true) + 0.01
            improved += abs(est - true) < abs(start - true) - 0.2
    assert improved >= 3
