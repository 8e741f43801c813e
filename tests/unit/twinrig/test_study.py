"""The disturbance study: the disturbance acts only from its start, and the
response is the disturbed run less the clean one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from controller.paramsets import law_variant
from twinrig.closedloop import RunSpec, run
from twinrig.identification import identify_both
from twinrig.study import DISTURBANCES, SCENARIO, T0_S, markdown, response, study


def test_before_its_start_the_disturbed_run_is_the_clean_run() -> None:
    ident = identify_both("physics", 0)
    th1, th2 = ident[1].theta, ident[2].theta
    spec = RunSpec(SCENARIO, sync="ladrc", law=law_variant("tuned", th1, th2))
    clean = run(spec, th1, th2)
    hit = run(spec, th1, th2, plant_faults=DISTURBANCES["load_step"])
    t = clean.trace["t_s"]
    before = t < T0_S - 1e-9
    for col in ("sync_error_m", "y1_m", "y2_m", "v1_v", "v2_v"):  # bit for bit
        np.testing.assert_array_equal(hit.trace[col][before], clean.trace[col][before])
    r = response(clean, hit)
    assert r.max_abs_m > 1e-4  # the load step moved the sync error by more than 0.1 mm
    assert 0.0 < r.recovery_s < t[-1] - T0_S
    assert r.mean_abs_m <= r.max_abs_m


def test_study_table_has_every_controller_and_disturbance() -> None:
    res = study(seeds=[0], disturbances=["load_step"], controllers=["W-SC", "LADRC-SC"])
    assert set(res["table"]) == {"load_step"}
    assert set(res["table"]["load_step"]) == {"W-SC", "LADRC-SC"}
    text = markdown(res)
    assert text.count("| load_step |") == 2


def test_matched_price_compares_at_the_same_reversals() -> None:
    from twinrig.study import matched_price

    def row(rev: float, e: float) -> dict[str, float]:
        return {"reversals_per_s": rev, "max_abs_m": e, "mean_abs_m": e, "std_abs_m": e}

    # LADRC 20 % lower than PID at every price in the overlap (4..8 reversals/s)
    lad = [row(4.0, 0.8), row(8.0, 0.4), row(12.0, 0.3)]
    pid = [row(2.0, 1.5), row(4.0, 1.0), row(8.0, 0.5)]
    m = matched_price({"LADRC-SC": lad, "PID-SC": pid})
    assert m["mean_abs_m"] == pytest.approx(-20.0, abs=1e-9)
    assert matched_price({"LADRC-SC": [row(9.0, 1.0), row(10.0, 1.0)],
                          "PID-SC": [row(1.0, 1.0), row(2.0, 1.0)]})["max_abs_m"] is None


def test_sweep_fronts_run_along_the_knob() -> None:
    from twinrig.study import sweep

    res = sweep(l_es=(6.0, 16.0), seeds=[0], scenarios=("step",))
    for label in ("LADRC-SC", "PID-SC"):
        rows = res["fronts"]["step"][label]
        assert [r["l_e"] for r in rows] == [6.0, 16.0]
        # a higher bandwidth costs more valve reversals and buys a lower mean error
        assert rows[1]["reversals_per_s"] > rows[0]["reversals_per_s"]
        assert rows[1]["mean_abs_m"] < rows[0]["mean_abs_m"]


def test_matched_pid_l_e_is_where_pid_reverses_as_often_as_the_tuned_ladrc() -> None:
    from twinrig.study import matched_pid_l_e

    def row(l_e: float, rev: float) -> dict[str, float]:
        return {"l_e": l_e, "reversals_per_s": rev}

    fronts = {"LADRC-SC": [row(8.0, 3.0), row(10.0, 5.0)],
              "PID-SC": [row(10.0, 2.0), row(20.0, 6.0)]}
    assert matched_pid_l_e(fronts) == pytest.approx(17.5)  # 2 + (17.5 - 10) * 0.4 = 5
    fronts["PID-SC"] = [row(10.0, 6.0), row(20.0, 9.0)]
    assert matched_pid_l_e(fronts) is None  # PID-SC's front does not reach that price
    with pytest.raises(ValueError, match="not on LADRC-SC's front"):
        matched_pid_l_e(fronts, l_e=13.0)


def test_matched_price_on_the_sync_command_rms() -> None:
    from twinrig.study import matched_price

    def row(rms: float, e: float) -> dict[str, float]:
        return {"u_e_rms_v": rms, "reversals_per_s": 0.0, "max_abs_m": e, "mean_abs_m": e,
                "std_abs_m": e}

    m = matched_price({"LADRC-SC": [row(1.0, 0.9), row(3.0, 0.3)],
                       "PID-SC": [row(1.0, 1.0), row(3.0, 1.0)]}, price="u_e_rms_v")
    assert m["std_abs_m"] is not None and m["std_abs_m"] < 0.0


def test_the_matched_pid_runs_its_own_gains_and_friction_wear_acts() -> None:
    from twinrig.study import MATCHED

    res = study(seeds=[0], disturbances=["friction_wear"], controllers=["PID-SC"],
                matched_l_e=16.0)
    table = res["table"]["friction_wear"]
    assert set(table) == {"PID-SC", MATCHED} and res["matched_l_e"] == 16.0
    # a higher-bandwidth PID-SC is another controller: another response
    assert table[MATCHED]["max_abs_m"] != table["PID-SC"]["max_abs_m"]
    assert table["PID-SC"]["max_abs_m"] > 4.9e-5  # friction x5 on axis 1 moved the sync error
    assert "l_e = 16.00" in markdown(res)


def test_run_study_writes_its_report_from_its_runs(tmp_path: Path) -> None:
    from twinrig.study import MATCHED, run_study, with_prefix

    res = run_study(tmp_path, seeds=[0], l_es=(8.0, 10.0, 20.0), disturbances=["load_step"],
                    jobs=2)
    for name in ("sweep.md", "sweep.json", "disturbances.md", "disturbances.json",
                 "report.md", "report.html"):
        assert (tmp_path / name).stat().st_size > 200, name
    for png in ("fronts.png", "fronts_u_e_rms.png"):
        assert (tmp_path / png).stat().st_size > 10_000
    report = (tmp_path / "report.md").read_text()
    fronts = json.loads((tmp_path / "sweep.json").read_text())
    row = fronts["fronts"]["slope"]["LADRC-SC"][1]  # l_e = 10, the tuned LADRC-SC
    assert f"| slope | LADRC-SC | 10 | {row['max_abs_m'] * 1e3:.3f} |" in report
    dist = json.loads((tmp_path / "disturbances.json").read_text())
    if dist["matched_l_e"] is not None:  # PID-SC's front reached LADRC-SC's price
        got = dist["table"]["load_step"][MATCHED]["max_abs_m"]
        assert f"| load_step | {MATCHED} | {got * 1e3:.3f} |" in report
    assert "![fronts](study/fronts.png)" in with_prefix(res["sections"], "study/")
