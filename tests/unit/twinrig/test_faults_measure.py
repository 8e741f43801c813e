"""twinrig.faults.measure: missing data is missing, times before the fault fail, NaN
windows are not measured, an unmet precondition makes a scenario INVALID.

Fast and pure: hand-built :class:`RunRecord` objects, no process started.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from twinrig.commands import faults as faults_command
from twinrig.faults import runner
from twinrig.faults.expectation import Expectation, ScenarioError
from twinrig.faults.matrix import rows, write_matrix
from twinrig.faults.measure import EARLY_SLACK_MS, NAN_LIMIT, RunRecord, evaluate
from twinrig.faults.runner import ScenarioResult
from twinrig.faults.spec import ScenarioSet, load_scenario, parse_scenario

# --------------------------------------------------------------------------- absent vs empty

# (measure, record with the source absent, record with it present but empty, value then)
ABSENT_EMPTY: list[tuple[str, RunRecord, RunRecord, Any]] = [
    ("controller_fault", RunRecord(events={"emulator": []}),
     RunRecord(events={"controller": []}), False),
    ("controller_fault_bits", RunRecord(events={"emulator": []}),
     RunRecord(events={"controller": []}), 0),
    ("supervisor_alarms", RunRecord(events={"controller": [], "emulator": []}),
     RunRecord(events={"supervisor": []}), 0),
    ("commands_resumed", RunRecord(events={"controller": []}),
     RunRecord(events={"emulator": []}), 0),
    ("plant_faults_applied", RunRecord(events={"controller": []}),
     RunRecord(events={"emulator": []}), 0),
    ("bus_faults", RunRecord(), RunRecord(metrics={"completed": True}), 0),
    ("bus_faults", RunRecord(), RunRecord(emulator={"periods": 800}), 0),
    ("emulator_rejected", RunRecord(emulator={"periods": 800}),
     RunRecord(emulator={"rejected": 0}), 0),
    ("watchdog_trips", RunRecord(emulator={"periods": 800}),
     RunRecord(emulator={"watchdog_trips": 0}), 0),
]


@pytest.mark.parametrize(("measure", "absent", "empty", "value"), ABSENT_EMPTY,
                         ids=[f"{m}-{i}" for i, (m, *_) in enumerate(ABSENT_EMPTY)])
def test_absent_source_is_missing_empty_source_is_nothing(
    measure: str, absent: RunRecord, empty: RunRecord, value: Any
) -> None:
    missing = evaluate(absent, Expectation(measure, equals=value))
    assert missing.measured is None and not missing.passed
    assert missing.measured_text() == "not seen"
    seen = evaluate(empty, Expectation(measure, equals=value))
    assert seen.measured == value and type(seen.measured) is type(value)
    assert seen.passed


def test_events_are_counted_when_the_log_is_there() -> None:
    r = RunRecord(events={
        "controller": [{"event": "start"}, {"event": "fault", "bits": 1, "wall_s": 1.0},
                       {"event": "fault", "bits": 2, "wall_s": 2.0}],
        "emulator": [{"event": "plant_fault_on", "fault": "x"},
                     {"event": "commands_resumed", "axis": 1},
                     {"event": "commands_resumed", "axis": 2}],
        "supervisor": [{"tripped": ["SYNC_ERROR", "END_LIMIT_AX1"]}, {"state": "FAULT"}],
    })
    assert evaluate(r, Expectation("controller_fault", equals=True)).passed
    assert evaluate(r, Expectation("controller_fault_bits", equals=3)).passed
    assert evaluate(r, Expectation("plant_faults_applied", equals=1)).passed
    assert evaluate(r, Expectation("commands_resumed", equals=2)).passed
    assert evaluate(r, Expectation("supervisor_alarms", equals=2)).passed


def test_runner_reads_only_the_logs_that_exist(tmp_path: Path) -> None:
    (tmp_path / "events_controller.jsonl").write_text("")
    (tmp_path / "events_emulator.jsonl").write_text('{"event": "start", "wall_s": 1.0}\n')
    assert runner.read_logs(tmp_path) == {"emulator": [{"event": "start", "wall_s": 1.0}],
                                          "controller": []}


# --------------------------------------------------------------------------- before the fault

T0 = 1_000.0  # wall time of the first fault (a kill: the runner's action)


def _record(**events: list[dict[str, Any]]) -> RunRecord:
    return RunRecord(events=dict(events), run0_wall_s=T0 - 2.0, first_fault_s=2.0,
                     actions=[{"action": "kill", "process": "controller", "wall_s": T0}])


def _sup(dt_s: float) -> RunRecord:
    return _record(supervisor=[{"wall_s": T0 + dt_s, "tripped": ["HEARTBEAT_CONTROLLER"]}])


def _ctrl(dt_s: float) -> RunRecord:
    return _record(controller=[{"event": "fault", "bits": 1, "wall_s": T0 + dt_s}])


def _valves(dt_s: float) -> RunRecord:
    return _record(emulator=[{"event": "command_timeout", "axis": a, "wall_s": T0 + dt_s}
                             for a in (1, 2)])


@pytest.mark.parametrize(("measure", "make", "alarm"), [
    ("alarm_ms", _sup, "HEARTBEAT_CONTROLLER"),
    ("controller_fault_ms", _ctrl, None),
    ("valves_centred_ms", _valves, None),
])
def test_a_time_before_the_fault_is_measured_and_fails(measure: str, make: Any,
                                                       alarm: str | None) -> None:
    early = evaluate(make(-0.200), Expectation(measure, max=500.0, alarm=alarm))
    assert early.measured == pytest.approx(-200.0)
    assert not early.passed
    # a scenario's own min does not open the floor
    assert not evaluate(make(-0.200), Expectation(measure, min=-1e6, max=500.0,
                                                  alarm=alarm)).passed
    slack = evaluate(make(-0.003), Expectation(measure, max=500.0, alarm=alarm))
    assert slack.measured == pytest.approx(-3.0) and slack.passed
    edge = evaluate(make(-(EARLY_SLACK_MS + 0.5) / 1e3), Expectation(measure, max=500.0,
                                                                      alarm=alarm))
    assert not edge.passed
    late = evaluate(make(0.120), Expectation(measure, max=500.0, alarm=alarm))
    assert late.measured == pytest.approx(120.0) and late.passed


def test_the_floor_is_only_for_times() -> None:
    r = RunRecord(metrics={"timing": {"missed_periods": -10}})
    assert evaluate(r, Expectation("missed_periods", max=0)).passed


# --------------------------------------------------------------------------- NaN windows


def _truth(n: int, nan_at: list[int]) -> RunRecord:
    y1 = np.zeros(n)
    y2 = np.full(n, 0.001)  # 1 mm apart
    y2[n - 1] = 0.002  # 2 mm at the end
    y1[nan_at] = math.nan
    return RunRecord(period_s=0.01, truth={"tick": np.arange(n, dtype=float),
                                           "y1_true_m": y1, "y2_true_m": y2})


def _trace(n: int, nan_at: list[int]) -> RunRecord:
    err = np.full(n, 0.001)
    err[n - 1] = -0.002
    err[nan_at] = math.nan
    return RunRecord(period_s=0.01, trace={"t_s": np.arange(n) * 0.01, "sync_error_m": err})


@pytest.mark.parametrize(("measure", "make"), [
    ("sync_error_max_mm", _truth), ("sync_error_mean_mm", _truth),
    ("measured_sync_error_max_mm", _trace)])
def test_a_window_over_one_percent_nan_is_missing(measure: str, make: Any) -> None:
    n = 200
    limit = int(NAN_LIMIT * n)  # 2 of 200: at the limit, still measured over the rest
    at = evaluate(make(n, list(range(10, 10 + limit))), Expectation(measure, max=1e9))
    assert at.measured is not None and at.passed
    if measure.endswith("max_mm"):
        assert at.measured == pytest.approx(2.0)
    over = evaluate(make(n, list(range(10, 11 + limit))), Expectation(measure, max=1e9))
    assert over.measured is None and not over.passed
    # the NaN outside the window do not count
    inside = evaluate(make(n, list(range(10, 11 + limit))),
                      Expectation(measure, max=1e9, window_s=(1.0, 2.0)))
    assert inside.measured is not None and inside.passed


# --------------------------------------------------------------------------- preconditions


def _scenario(tmp_path: Path | None = None) -> Any:
    raw = {"run": {"clock": "lockstep", "duration_s": 4.0},
           "fault": [{"kind": "sensor_bias", "axis": 1, "start_s": 1.0, "bias_m": 0.002}],
           "expect": [{"measure": "plant_faults_applied", "equals": 1, "precondition": True},
                      {"measure": "completed", "equals": True}]}
    return parse_scenario(raw, "sc.toml", default_name="sc")


def _result(applied: int, completed: bool) -> ScenarioResult:
    sc = _scenario()
    r = RunRecord(metrics={"completed": completed},
                  events={"emulator": [{"event": "plant_fault_on"}] * applied})
    return ScenarioResult(sc, Path("."), [evaluate(r, e) for e in sc.expect])


def test_precondition_parsed_and_checked() -> None:
    sc = _scenario()
    assert [e.precondition for e in sc.expect] == [True, False]
    with pytest.raises(ScenarioError, match="precondition must be true or false"):
        parse_scenario({"run": {}, "expect": [{"measure": "completed", "equals": True,
                                               "precondition": 1}]}, "sc.toml")


@pytest.mark.parametrize(("applied", "completed", "verdict"), [
    (1, True, "pass"), (1, False, "FAIL"), (0, True, "INVALID"), (0, False, "INVALID")])
def test_an_unmet_precondition_is_invalid_not_a_pass(applied: int, completed: bool,
                                                     verdict: str, tmp_path: Path) -> None:
    res = _result(applied, completed)
    assert res.verdict == verdict
    assert res.passed is (verdict == "pass")
    assert res.invalid is (verdict == "INVALID")
    table = rows(res)
    assert table[0][5] == verdict and table[0][2].startswith("[pre] ")
    assert table[0][4] == ("ok" if applied else "UNMET")
    write_matrix(tmp_path, [res])
    md = (tmp_path / "matrix.md").read_text()
    assert "| verdict |" in md and f"| {verdict} |" in md
    data = json.loads((tmp_path / "matrix.json").read_text())
    assert data["invalid"] == (verdict == "INVALID")
    assert data["passed"] == (verdict == "pass")
    assert data["scenarios"][0]["verdict"] == verdict
    assert data["scenarios"][0]["expectations"][0]["precondition"] is True


@pytest.mark.parametrize(("applied", "code"), [(1, 0), (0, 1)])
def test_cli_exit_code_non_zero_for_an_invalid_scenario(
        applied: int, code: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "sc.toml"
    path.write_text('[run]\nclock = "lockstep"\n[[fault]]\nkind = "sensor_bias"\naxis = 1\n'
                    'start_s = 1.0\nbias_m = 0.002\n[[expect]]\nmeasure = "plant_faults_applied"'
                    '\nequals = 1\nprecondition = true\n[[expect]]\nmeasure = "completed"\n'
                    'equals = true\n')

    def fake_run(sc: Any, out_dir: Path, **kw: Any) -> ScenarioResult:
        r = RunRecord(metrics={"completed": True},
                      events={"emulator": [{"event": "plant_fault_on"}] * applied})
        return ScenarioResult(sc, out_dir, [evaluate(r, e) for e in sc.expect])

    monkeypatch.setattr(runner, "run_scenario", fake_run)
    args = argparse.Namespace(scenario=[str(path)], matrix=False, category=None, list=False,
                              transport="zenoh", channel=None, listen=None, config=None,
                              ident=None,
                              out=str(tmp_path / "out"), mutants=False)
    assert faults_command.run(args) == code
    out = capsys.readouterr().out
    assert ("INVALID" in out) is (code == 1)


@pytest.mark.parametrize("path", ScenarioSet().paths(), ids=ScenarioSet().names())
def test_shipped_fault_applied_checks_are_preconditions(path: Path) -> None:
    for e in load_scenario(path).expect:
        if e.measure in ("plant_faults_applied", "bus_faults", "cut_short"):
            assert e.precondition, f"{path.stem}: {e.text()} is a precondition"


def test_supervisor_measures_need_the_supervisor() -> None:
    for measure, extra in (("supervisor_alarms", {"min": 1}),
                           ("supervisor_state", {"equals": "FAULT"}),
                           ("alarm_ms", {"alarm": "HEARTBEAT_CONTROLLER", "max": 500.0})):
        with pytest.raises(ScenarioError, match="supervisor = true"):
            parse_scenario({"run": {}, "expect": [{"measure": measure, **extra}]}, "sc.toml")


# --------------------------------------------------------------------------- the plant log


def _plant(n: int = 200, **cols: np.ndarray) -> dict[str, np.ndarray]:
    t = np.arange(n) * 0.001
    base = {"t_s": t + 5.0, "t_run_s": t - 0.05, "y1_m": np.full(n, 0.10),
            "y2_m": np.full(n, 0.10), "valve1_v": np.full(n, 3.0), "valve2_v": np.full(n, 3.0),
            "spool1": np.full(n, 0.2), "spool2": np.full(n, 0.2)}
    return {**base, **cols}


def test_stroke_margin_and_plant_sync_error_come_from_the_plant_log() -> None:
    y2 = np.linspace(0.10, 0.192, 200)  # axis 2 runs to 8 mm before the max stop
    r = RunRecord(plant=_plant(y2_m=y2))
    assert evaluate(r, Expectation("stroke_margin_mm", min=7.9)).measured == pytest.approx(8.0)
    assert not evaluate(r, Expectation("stroke_margin_mm", min=40.0)).passed
    assert evaluate(r, Expectation("stroke_margin_mm", axis=1, min=40.0)).passed
    assert evaluate(r, Expectation("plant_sync_error_max_mm", max=100.0)).measured == \
        pytest.approx(92.0)
    assert evaluate(RunRecord(), Expectation("stroke_margin_mm", min=0.0)).measured is None


def test_spools_centred_from_the_plant_not_the_watchdog_log() -> None:
    n = 200
    rest = np.arange(n) >= 120  # at rest from run time 0.07 s on, to the end
    valve = np.where(rest, 0.0, 3.0)
    spool = np.where(rest, 0.005, 0.2)
    r = RunRecord(plant=_plant(valve1_v=valve, valve2_v=valve, spool1=spool, spool2=spool),
                  run0_wall_s=100.0, first_fault_s=0.04)
    assert evaluate(r, Expectation("spools_centred_ms", max=31.0)).measured == \
        pytest.approx(30.0)
    # moving again at the end: not centred for good
    valve2 = valve.copy()
    valve2[-1] = 2.0
    r2 = RunRecord(plant=_plant(valve1_v=valve, valve2_v=valve2, spool1=spool, spool2=spool),
                   run0_wall_s=100.0, first_fault_s=0.04)
    assert evaluate(r2, Expectation("spools_centred_ms", max=1e9)).measured is None
    assert evaluate(r2, Expectation("spools_centred_ms", axis=1, max=31.0)).passed


def _tripped(*at: tuple[float, list[str]]) -> dict[str, list[dict[str, Any]]]:
    """A supervisor log: a scan without trips, then (run time, tripped) scans; run 0 at 100 s."""
    return {"supervisor": [{"wall_s": 100.0, "tripped": []}]
            + [{"wall_s": 100.0 + t, "tripped": names} for t, names in at]}


def test_sync_error_at_trip_is_the_truth_at_the_first_alarm() -> None:
    n = 200
    y1 = 0.10 + 1e-4 * np.arange(n)  # 0.1 mm more per 1 ms row; row k at run time k ms - 50 ms
    plant = _plant(y1_m=y1)
    events = _tripped((0.1003, ["SYNC_ERROR", "SYNC_POSITION"]), (0.1205, ["LIMIT_MAX_AX1"]))
    r = RunRecord(plant=plant, events=events, run0_wall_s=100.0, first_fault_s=0.04)
    first = evaluate(r, Expectation("plant_sync_error_at_trip_mm", min=9.5, max=16.0))
    assert first.measured == pytest.approx(15.0) and first.passed  # row 150: 0.100 s
    named = evaluate(r, Expectation("plant_sync_error_at_trip_mm", alarm="LIMIT_MAX_AX1",
                                    max=16.0))
    assert named.measured == pytest.approx(17.0) and not named.passed
    # missing: no plant log, no supervisor log, no such alarm, an alarm before the log
    for rec, alarm in [(RunRecord(events=events, run0_wall_s=100.0), None),
                       (RunRecord(plant=plant, run0_wall_s=100.0), None),
                       (r, "STROKE_AX1"),
                       (RunRecord(plant=plant, events=_tripped((-0.2, ["SYNC_POSITION"])),
                                  run0_wall_s=100.0), None)]:
        assert evaluate(rec, Expectation("plant_sync_error_at_trip_mm", alarm=alarm,
                                         max=1e9)).measured is None


def test_supply_vented_from_the_plant_log() -> None:
    n = 200
    k = np.arange(n)
    ps1 = np.where(k >= 120, 0.5e5, 50e5)  # below 10 bar from run time 0.07 s
    ps2 = np.where(k >= 140, 0.5e5, 50e5)  # from 0.09 s
    r = RunRecord(plant=_plant(ps1_pa=ps1, ps2_pa=ps2), run0_wall_s=100.0, first_fault_s=0.04)
    both = evaluate(r, Expectation("supply_vented_ms", max=60.0))
    assert both.measured == pytest.approx(50.0) and both.passed
    assert evaluate(r, Expectation("supply_vented_ms", axis=1, max=60.0)).measured == \
        pytest.approx(30.0)
    # a lower threshold is not reached: not vented
    assert evaluate(r, Expectation("supply_vented_ms", bar=0.4, max=1e9)).measured is None
    # pressure back at the end: not vented for good; no plant log: missing
    ps2_again = ps2.copy()
    ps2_again[-1] = 20e5
    again = RunRecord(plant=_plant(ps1_pa=ps1, ps2_pa=ps2_again), run0_wall_s=100.0,
                      first_fault_s=0.04)
    assert evaluate(again, Expectation("supply_vented_ms", max=1e9)).measured is None
    assert evaluate(RunRecord(run0_wall_s=100.0),
                    Expectation("supply_vented_ms", max=1e9)).measured is None
    # vented before the fault (the fault at 0.1 s): negative, and a fail
    early = RunRecord(plant=_plant(ps1_pa=ps1, ps2_pa=ps2), run0_wall_s=100.0,
                      first_fault_s=0.10)
    assert not evaluate(early, Expectation("supply_vented_ms", max=1e9)).passed


def test_bar_is_a_key_of_supply_vented_only() -> None:
    base = {"run": {"clock": "lockstep", "duration_s": 4.0},
            "fault": [{"kind": "pump_trip", "axis": 1, "start_s": 1.0}]}
    ok = parse_scenario({**base, "expect": [{"measure": "supply_vented_ms", "bar": 5,
                                             "max": 300}]})
    assert ok.expect[0].bar == 5.0
    assert "5 bar" in ok.expect[0].text()
    with pytest.raises(ScenarioError, match="bar is a key of supply_vented_ms only"):
        parse_scenario({**base, "expect": [{"measure": "stroke_margin_mm", "bar": 5,
                                            "min": 1}]})
    with pytest.raises(ScenarioError, match="bar must be > 0"):
        parse_scenario({**base, "expect": [{"measure": "supply_vented_ms", "bar": 0,
                                            "max": 300}]})


def _plant_log(t_run: list[float], v1: list[float], v2: list[float]) -> dict[str, np.ndarray]:
    return {"t_s": np.arange(1, len(t_run) + 1) * 1e-3, "t_run_s": np.array(t_run),
            "valve1_v": np.array(v1), "valve2_v": np.array(v2)}


def test_restarted_emulator_measures_read_its_own_plant_log() -> None:
    """What a restarted emulator's plant got, and for how long it ran beside the
    controller: missing without its log; a drive on either axis shows."""
    rec = RunRecord(trace={"t_s": np.arange(0, 1000) * 0.005})  # the run to 4.995 s
    e = Expectation(measure="restarted_valve_max_v", max=0.0)
    p = Expectation(measure="restarted_plant_s", min=0.5)
    assert evaluate(rec, e).measured is None and not evaluate(rec, e).passed
    assert evaluate(rec, p).measured is None
    rec.restarted_plant = _plant_log([math.nan, 2.2, 2.201], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert evaluate(rec, e).passed and evaluate(rec, e).measured == 0.0
    assert evaluate(rec, p).measured == pytest.approx(5.0 - 2.2)
    rec.restarted_plant = _plant_log([2.2, 2.201, 2.202], [0.0, 0.0, 0.0], [0.0, -3.5, 0.0])
    out = evaluate(rec, e)
    assert out.measured == 3.5 and not out.passed
    axis1 = Expectation(measure="restarted_valve_max_v", max=0.0, axis=1)
    assert evaluate(rec, axis1).passed
    rec.restarted_plant = _plant_log([5.5, 5.6], [0.0, 0.0], [0.0, 0.0])  # up after the run
    assert evaluate(rec, p).measured == 0.0 and not evaluate(rec, p).passed


# --------------------------------------------------------------------------- I/O watchdog, CRC


def test_supply_vented_and_io_timeout_from_the_plant_log_and_events() -> None:
    n = 200
    ps = np.where(np.arange(n) >= 150, 0.02e6, 5.5e6)  # below 1 MPa from run time 0.10 s
    events = {"emulator": [{"event": "io_timeout", "wall_s": 100.11}]}
    r = RunRecord(plant=_plant(ps1_pa=ps, ps2_pa=ps), run0_wall_s=100.0, first_fault_s=0.04,
                  events=events)
    assert evaluate(r, Expectation("supply_vented_ms", max=61.0)).measured == \
        pytest.approx(60.0)
    assert evaluate(r, Expectation("io_timeout_ms", max=100.0)).measured == pytest.approx(70.0)
    still = RunRecord(plant=_plant(ps1_pa=ps, ps2_pa=np.full(n, 5.5e6)), run0_wall_s=100.0,
                      first_fault_s=0.04, events={"emulator": []})
    assert evaluate(still, Expectation("supply_vented_ms", max=1e9)).measured is None
    assert evaluate(still, Expectation("supply_vented_ms", axis=1, max=61.0)).passed
    assert evaluate(still, Expectation("io_timeout_ms", max=1e9)).measured is None


def test_do_switched_counts_changes_after_the_fault_or_in_the_window() -> None:
    ev = [{"event": "do_applied"}, {"event": "do_applied", "t_run_s": 0.2},
          {"event": "do_applied", "t_run_s": 1.5}, {"event": "do_applied", "t_run_s": 3.8}]
    r = RunRecord(events={"emulator": ev}, first_fault_s=0.5)
    assert evaluate(r, Expectation("do_switched", equals=0)).measured == 2
    assert evaluate(r, Expectation("do_switched", equals=1, window_s=(0.5, 3.5))).passed
    assert evaluate(RunRecord(events={"controller": []}),
                    Expectation("do_switched", equals=0)).measured is None


def test_corruptions_set_against_the_crc_rejects_of_each_receiver() -> None:
    def stop(rejected: int, corrupted: int) -> dict[str, Any]:
        return {"event": "stop", "codec": {"decoded": 9, "bad_checksum": rejected} if rejected
                else {"decoded": 9}, "faults_rx": {"corrupted": corrupted} if corrupted else {}}

    ok = RunRecord(events={"emulator": [stop(31, 31)], "supervisor": [stop(40, 40)],
                           "controller": [stop(0, 0)]})
    assert evaluate(ok, Expectation("crc_rejected", min=60)).measured == 71
    assert evaluate(ok, Expectation("corruptions_unrejected", equals=0)).passed
    # the CRC check off: nothing rejected, every corruption acted on
    off = RunRecord(events={"emulator": [stop(0, 31)], "supervisor": [stop(0, 40)]})
    assert evaluate(off, Expectation("corruptions_unrejected", equals=0)).measured == 71
    # a process without its stop event (killed): its counts are unknown
    killed = RunRecord(events={"emulator": [stop(31, 31)], "supervisor": []})
    assert evaluate(killed, Expectation("crc_rejected", min=0)).measured is None
    assert evaluate(killed, Expectation("corruptions_unrejected", equals=0)).measured is None


def test_forged_frames_set_against_what_each_receiver_rejected() -> None:
    def stop(forged: int, rejected: int, refused: int) -> dict[str, Any]:
        return {"event": "stop", "codec": {"decoded": 9}, "rejected": rejected,
                "refused_counter": refused, "faults_rx": {"forged": forged} if forged else {}}

    ok = RunRecord(events={"emulator": [stop(6, 6, 1)], "supervisor": [stop(15, 13, 1)],
                           "controller": [stop(7, 7, 0)]})
    assert evaluate(ok, Expectation("forged_unrejected", max=2)).measured == 2
    assert evaluate(ok, Expectation("counter_refused", min=2)).measured == 2
    # the counter check off: the CRC-right frames are taken
    off = RunRecord(events={"emulator": [stop(6, 5, 0)], "supervisor": [stop(15, 12, 0)]})
    assert evaluate(off, Expectation("forged_unrejected", max=2)).measured == 4
    assert not evaluate(off, Expectation("counter_refused", min=2)).passed
    killed = RunRecord(events={"emulator": [stop(6, 6, 1)], "supervisor": []})
    assert evaluate(killed, Expectation("forged_unrejected", max=2)).measured is None
