"""twinrig.faults: scenario files, the processes' part of them, the measures, the CLI's errors.

Fast and pure: no emulator, controller or supervisor process is started (the
CLI cases only reach the argument and scenario checks). Times come from
injected clocks, runs are hand-built :class:`RunRecord` arrays.
"""

from __future__ import annotations

import functools
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import bus.codec
from bus.codec import Codec
from bus.faults import (
    BurstLoss,
    Corrupt,
    Delay,
    Duplicate,
    FaultConfig,
    Freeze,
    Garbage,
    Reorder,
    Silence,
)
from controller.process.core import TRACE_COLUMNS
from emulator.fault_schedule import PlantFaultSchedule
from runtime.config import load_config
from runtime.faults import (
    PROCESS_SEED,
    EventLog,
    ProcessFaults,
    RunClock,
    Stall,
    load_for,
    read_events,
    rule_for,
)
from runtime.output import UserError, read_csv, write_csv
from twinrig.faults.expectation import Expectation, ScenarioError
from twinrig.faults.measure import RunRecord, check_expectation, evaluate
from twinrig.faults.runner import cut_short_metrics
from twinrig.faults.spec import (
    BUS_KINDS,
    CATEGORIES,
    Scenario,
    ScenarioSet,
    load_scenario,
    parse_scenario,
)

REPO = Path(__file__).resolve().parents[3]
SHIPPED = ScenarioSet().paths()
EXPECT_OK: list[dict[str, Any]] = [{"measure": "completed", "equals": True}]


@functools.cache
def _codec(dbc_path: str | Path = bus.codec.DEFAULT_DBC_PATH) -> Codec:
    return Codec(dbc_path)


@pytest.fixture(autouse=True)
def one_codec(monkeypatch: pytest.MonkeyPatch) -> None:
    """spec and inject build a Codec (a cantools load of the real DBC) per fault with ids;
    the same real DBC, loaded once, keeps this file fast."""
    monkeypatch.setattr(bus.codec, "Codec", _codec)


def scenario(
    run: dict[str, Any] | None = None,
    fault: list[dict[str, Any]] | None = None,
    expect: list[dict[str, Any]] | None = None,
    **top: Any,
) -> dict[str, Any]:
    """A raw scenario table (as tomllib returns it) that parses unless told otherwise."""
    raw: dict[str, Any] = {"run": dict(run or {}), **top}
    if fault is not None:
        raw["fault"] = fault
    raw["expect"] = EXPECT_OK if expect is None else expect
    return raw


def parse_error(raw: dict[str, Any], src: str = "sc.toml") -> str:
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(raw, src)
    msg = str(exc.value)
    assert "\n" not in msg, f"not one line: {msg!r}"
    assert msg.startswith(f"{src}: "), f"does not name the file first: {msg!r}"
    return msg


# --------------------------------------------------------------------------- shipped set


@pytest.fixture(scope="module")
def shipped() -> list[Scenario]:
    return [load_scenario(p) for p in SHIPPED]


def test_shipped_set_size_categories_and_names(shipped: list[Scenario]) -> None:
    assert len(shipped) >= 20
    assert {s.category for s in shipped} == set(CATEGORIES)
    names = [s.name for s in shipped]
    assert len(names) == len(set(names))
    assert names == ScenarioSet().names()  # no file overrides its name with another's


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scenario_parses_and_describes_itself(path: Path) -> None:
    sc = load_scenario(path)
    assert sc.source == str(path)
    assert sc.category == path.stem.split("_")[0]  # bus_*, plant_*, process_*
    assert sc.description
    assert sc.expect, "a scenario without expectations checks nothing"
    assert sc.bus or sc.plant or sc.process, "a fault scenario without a fault"
    text = sc.fault_text()
    kinds = [b.kind for b in sc.bus] + [p["kind"] for p in sc.plant] + [q.kind for q in sc.process]
    for kind in kinds:
        assert kind in text
    for e in sc.expect:
        et = e.text()
        assert et.startswith(e.measure)
        bounds = [
            f"<= {e.max:g}" if e.max is not None else "",
            f">= {e.min:g}" if e.min is not None else "",
        ]
        for b in filter(None, bounds):
            assert b in et
        if e.equals is not None:
            assert "==" in et
        if e.alarm:
            assert e.alarm in et
    # Every shipped bus fault becomes a bus.faults rule of its kind.
    for b in sc.to_process_spec()["bus"]:
        rule_for(b)


def test_first_fault_s_is_the_earliest_event() -> None:
    sc = parse_scenario(
        scenario(
            run={"clock": "realtime"},
            fault=[
                {"kind": "drop", "process": "emulator", "start_s": 2.5},
                {"kind": "sensor_bias", "axis": 1, "start_s": 1.25, "bias_m": 0.001},
                {"kind": "kill", "process": "controller", "at_s": 3.0},
            ],
        )
    )
    assert sc.first_fault_s == 1.25
    assert sc.category == "process"  # default category: process beats plant beats bus


# --------------------------------------------------------------------------- parse errors

# (id, raw scenario, words the one-line message must contain besides the file)
PARSE_ERRORS: list[tuple[str, dict[str, Any], tuple[str, ...]]] = [
    ("unknown top-level key", scenario(faults=[]), ("the file", "faults")),
    ("unknown run key", scenario(run={"duration": 3.0}), ("[run]", "duration")),
    ("bad scenario", scenario(run={"scenario": "square"}), ("[run]", "scenario", "'square'")),
    ("bad sync", scenario(run={"sync": "mpc"}), ("[run]", "sync", "'mpc'")),
    ("bad clock", scenario(run={"clock": "warp"}), ("[run]", "clock", "'warp'")),
    ("bad category", scenario(category="network"), ("category", "'network'")),
    ("negative seed", scenario(run={"seed": -1}), ("[run]", "seed")),
    (
        "bus fault without process",
        scenario(fault=[{"kind": "drop", "p": 0.5}]),
        ("fault 1", "process"),
    ),
    (
        "unknown bus key",
        scenario(fault=[{"kind": "drop", "process": "emulator", "delay_ms": 1}]),
        ("fault 1", "drop", "delay_ms"),
    ),
    (
        "ids not in the DBC",
        scenario(
            fault=[
                {"kind": "duplicate", "process": "emulator"},
                {"kind": "drop", "process": "emulator", "ids": ["ADC_AX1", "ADC_AX9"]},
            ]
        ),
        ("fault 2", "ids", "'ADC_AX9'", "DBC"),
    ),
    (
        "ids empty",
        scenario(fault=[{"kind": "drop", "process": "emulator", "ids": []}]),
        ("fault 1", "ids"),
    ),
    (
        "end_s equal to start_s",
        scenario(fault=[{"kind": "drop", "process": "emulator", "start_s": 2.0, "end_s": 2.0}]),
        ("fault 1", "end_s", "start_s"),
    ),
    (
        "end_s before start_s",
        scenario(fault=[{"kind": "drop", "process": "emulator", "start_s": 2.0, "end_s": 1.0}]),
        ("fault 1", "end_s", "start_s"),
    ),
    (
        "p out of range",
        scenario(fault=[{"kind": "drop", "process": "emulator", "p": 1.5}]),
        ("fault 1", "p", "1.5"),
    ),
    (
        "delay without delay_ms or jitter_ms",
        scenario(run={"clock": "realtime"}, fault=[{"kind": "delay", "process": "controller"}]),
        ("fault 1", "delay_ms", "jitter_ms"),
    ),
    (
        "supervisor with lockstep",
        scenario(run={"supervisor": True, "clock": "lockstep"}),
        ("[run]", "supervisor", "realtime"),
    ),
    (
        "stall on the emulator",
        scenario(
            run={"clock": "realtime"},
            fault=[{"kind": "stall", "process": "emulator", "at_s": 1.0, "ms": 40.0}],
        ),
        ("fault 1", "stall", "controller"),
    ),
    (
        "stall without ms",
        scenario(run={"clock": "realtime"}, fault=[{"kind": "stall", "at_s": 1.0}]),
        ("fault 1", "stall", "ms"),
    ),
    (
        "kill without at_s",
        scenario(run={"clock": "realtime"}, fault=[{"kind": "kill", "process": "controller"}]),
        ("fault 1", "at_s"),
    ),
    (
        "at_s after the run's end",
        scenario(
            run={"clock": "realtime", "duration_s": 4.0},
            fault=[{"kind": "kill", "process": "controller", "at_s": 4.5}],
        ),
        ("fault 1", "at_s", "4.5", "end"),
    ),
    ("no expect", {"run": {}}, ("[[expect]]",)),
    ("empty expect", scenario(expect=[]), ("[[expect]]",)),
    ("expect without measure", scenario(expect=[{"max": 1.0}]), ("expect 1", "measure")),
    (
        "unknown measure",
        scenario(expect=[EXPECT_OK[0], {"measure": "sync_err", "max": 1.0}]),
        ("expect 2", "measure", "'sync_err'", "sync_error_max_mm"),
    ),
    (
        "unknown expect key",
        scenario(expect=[{"measure": "completed", "equal": True}]),
        ("expect 1", "equal"),
    ),
    (
        "alarm_ms without alarm",
        scenario(expect=[{"measure": "alarm_ms", "max": 500.0}]),
        ("expect 1", "alarm_ms", "alarm"),
    ),
    (
        "unknown alarm",
        scenario(expect=[{"measure": "alarm_ms", "alarm": "HEARTBEAT_PLC", "max": 500.0}]),
        ("expect 1", "alarm", "'HEARTBEAT_PLC'", "HEARTBEAT_CONTROLLER"),
    ),
    (
        "unknown alarm among several",
        scenario(expect=[{"measure": "alarm_ms", "alarm": ["SYNC_ERROR", "SYNC_POS"],
                          "max": 500.0}]),
        ("expect 1", "alarm", "'SYNC_POS'"),
    ),
    (
        "alarm a number",
        scenario(expect=[{"measure": "alarm_ms", "alarm": 7, "max": 500.0}]),
        ("expect 1", "alarm", "list"),
    ),
    (
        "window_s one number",
        scenario(expect=[{"measure": "sync_error_max_mm", "window_s": [1.0], "max": 1.0}]),
        ("expect 1", "window_s"),
    ),
    (
        "window_s reversed",
        scenario(expect=[{"measure": "sync_error_max_mm", "window_s": [3.0, 1.0], "max": 1.0}]),
        ("expect 1", "window_s"),
    ),
    (
        "window_s not numbers",
        scenario(expect=[{"measure": "sync_error_max_mm", "window_s": ["1", "3"], "max": 1.0}]),
        ("expect 1", "window_s"),
    ),
    (
        "window_s a number",
        scenario(expect=[{"measure": "sync_error_max_mm", "window_s": 2.0, "max": 1.0}]),
        ("expect 1", "window_s"),
    ),
    (
        "no max, min or equals",
        scenario(expect=[{"measure": "sync_error_max_mm"}]),
        ("expect 1", "max", "min", "equals"),
    ),
    (
        "max not a number",
        scenario(expect=[{"measure": "sync_error_max_mm", "max": "5"}]),
        ("expect 1", "max"),
    ),
    (
        "max a boolean",
        scenario(expect=[{"measure": "sync_error_max_mm", "max": True}]),
        ("expect 1", "max"),
    ),
    (
        "axis 3",
        scenario(expect=[{"measure": "tracking_error_max_mm", "axis": 3, "max": 1.0}]),
        ("expect 1", "axis"),
    ),
    (
        "command_stuck without axis",
        scenario(fault=[{"kind": "command_stuck", "process": "controller", "at_s": 1.0}]),
        ("fault 1", "command_stuck", "axis"),
    ),
    (
        "law_nan axis 3",
        scenario(fault=[{"kind": "law_nan", "axis": 3, "at_s": 1.0}]),
        ("fault 1", "law_nan", "axis", "3"),
    ),
    (
        "law_nan of the emulator",
        scenario(fault=[{"kind": "law_nan", "process": "emulator", "axis": 1, "at_s": 1.0}]),
        ("fault 1", "process", "law_nan", "'emulator'"),
    ),
    (
        "command_stuck with an unknown key",
        scenario(fault=[{"kind": "command_stuck", "axis": 1, "at_s": 1.0, "ms": 5.0}]),
        ("fault 1", "command_stuck", "ms"),
    ),
    (
        "restart of the supervisor",
        scenario(run={"clock": "realtime", "supervisor": True},
                 fault=[{"kind": "restart", "process": "supervisor", "at_s": 1.0}]),
        ("fault 1", "restart", "controller", "emulator"),
    ),
    (
        "duplicate_node of the emulator",
        scenario(run={"clock": "realtime"},
                 fault=[{"kind": "duplicate_node", "process": "emulator", "at_s": 1.0}]),
        ("fault 1", "duplicate_node", "'emulator'"),
    ),
    (
        "checks_off unknown",
        scenario(run={"checks_off": ["finite", "watchdog"]}),
        ("[run]", "checks_off", "'watchdog'", "stale_latch"),
    ),
    (
        "checks_off not a list",
        scenario(run={"checks_off": "finite"}),
        ("[run]", "checks_off"),
    ),
    (
        "checks_off unknown in a mutant",
        scenario(mutant={"link": "x", "checks_off": ["own_id"]}),
        ("checks_off", "'own_id'", "own_ids"),
    ),
]


@pytest.mark.parametrize(
    ("raw", "words"), [c[1:] for c in PARSE_ERRORS], ids=[c[0] for c in PARSE_ERRORS]
)
def test_parse_error_is_one_line_naming_file_entry_and_key(
    raw: dict[str, Any], words: tuple[str, ...]
) -> None:
    msg = parse_error(raw)
    for w in words:
        assert w in msg, f"{w!r} missing from {msg!r}"


def test_scenario_error_is_a_user_error() -> None:
    assert issubclass(ScenarioError, UserError)  # the CLI turns it into one line, exit 2


@pytest.mark.parametrize("kind", ["delay", "kill", "stall", "restart", "duplicate_node"])
@pytest.mark.parametrize("clock", [None, "lockstep"])  # lockstep is the default
def test_realtime_only_kinds_refused_in_a_lockstep_run(kind: str, clock: str | None) -> None:
    f: dict[str, Any] = {"kind": kind, "process": "controller"}
    f.update(
        {
            "delay": {"delay_ms": 2.0},
            "kill": {"at_s": 1.0},
            "stall": {"at_s": 1.0, "ms": 40},
            "restart": {"at_s": 1.0},
            "duplicate_node": {"at_s": 1.0},
        }[kind]
    )
    run = {} if clock is None else {"clock": clock}
    msg = parse_error(scenario(run=run, fault=[{"kind": "duplicate", "process": "emulator"}, f]))
    assert "fault 2" in msg and repr(kind) in msg and "realtime" in msg
    # ... and the same fault is fine on the wall clock.
    parse_scenario(scenario(run={"clock": "realtime"}, fault=[f]))


def test_unknown_plant_kind_lists_the_valid_kinds() -> None:
    msg = parse_error(scenario(fault=[{"kind": "sensr_bias", "axis": 1, "bias_m": 0.001}]))
    assert "'sensr_bias'" in msg
    for valid in (
        "sensor_bias",
        "valve_stuck",
        "pump_trip",
        *BUS_KINDS,
        "kill",
        "stall",
        "restart",
    ):
        assert valid in msg


def test_unknown_plant_kind_names_the_entry_as_fault_n() -> None:
    msg = parse_error(
        scenario(
            fault=[
                {"kind": "duplicate", "process": "emulator"},
                {"kind": "sensr_bias", "axis": 1, "bias_m": 0.001},
            ]
        )
    )
    assert "fault 2" in msg


SUPERVISOR_FAULTS = [
    {"kind": "drop", "process": "supervisor", "start_s": 1.0},
    {"kind": "kill", "process": "supervisor", "at_s": 1.0},
]


@pytest.mark.parametrize("fault", SUPERVISOR_FAULTS, ids=["bus", "process"])
def test_supervisor_fault_without_supervisor_names_the_entry(fault: dict[str, Any]) -> None:
    msg = parse_error(
        scenario(
            run={"clock": "realtime"}, fault=[{"kind": "duplicate", "process": "emulator"}, fault]
        )
    )
    assert "fault 2" in msg


@pytest.mark.parametrize("fault", SUPERVISOR_FAULTS, ids=["bus", "process"])
def test_supervisor_fault_needs_the_supervisor(fault: dict[str, Any]) -> None:
    msg = parse_error(scenario(run={"clock": "realtime"}, fault=[fault]))
    assert "supervisor = true" in msg
    parse_scenario(scenario(run={"clock": "realtime", "supervisor": True}, fault=[fault]))


def test_window_s_of_booleans_refused() -> None:
    parse_error(
        scenario(expect=[{"measure": "sync_error_max_mm", "window_s": [False, True], "max": 1.0}])
    )


def test_check_expectation_directly() -> None:
    with pytest.raises(ScenarioError, match=r"^here: unknown measure 'nope'"):
        check_expectation("here", Expectation("nope", max=1.0))
    check_expectation("here", Expectation("alarm_ms", max=1.0, alarm="SYNC_ERROR"))


def test_load_scenario_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    assert str(path) in msg and "not found" in msg and "\n" not in msg


def test_load_scenario_invalid_toml(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text('[run]\nclock = "realtime\n')
    with pytest.raises(ScenarioError) as exc:
        load_scenario(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: ") and "TOML" in msg and "\n" not in msg


def test_load_scenario_name_defaults_to_the_stem(tmp_path: Path) -> None:
    path = tmp_path / "my_case.toml"
    path.write_text('[run]\n[[expect]]\nmeasure = "completed"\nequals = true\n')
    assert load_scenario(path).name == "my_case"
    path.write_text('name = "other"\n[run]\n[[expect]]\nmeasure = "completed"\nequals = true\n')
    assert load_scenario(path).name == "other"


# --------------------------------------------------------------------------- spec -> rules

CODEC = Codec()
ADC = ["ADC_AX1", "ADC_AX2"]
ADC_IDS = frozenset(CODEC.frame_id(n) for n in ADC)

# (fault table, rule type, expected rule attributes)
RULES: list[tuple[dict[str, Any], type, dict[str, Any]]] = [
    ({"kind": "drop", "p": 0.2}, BurstLoss, {"loss_good": 0.2, "p_good_to_bad": 0.0}),
    (
        {"kind": "burst", "p_good_to_bad": 0.02, "p_bad_to_good": 0.2},
        BurstLoss,
        {"p_good_to_bad": 0.02, "p_bad_to_good": 0.2, "loss_good": 0.0, "loss_bad": 1.0},
    ),
    (
        {
            "kind": "burst",
            "p_good_to_bad": 0.1,
            "p_bad_to_good": 0.5,
            "loss_good": 0.05,
            "loss_bad": 0.7,
        },
        BurstLoss,
        {"p_good_to_bad": 0.1, "p_bad_to_good": 0.5, "loss_good": 0.05, "loss_bad": 0.7},
    ),
    (
        {"kind": "delay", "delay_ms": 2.0, "jitter_ms": 1.0},
        Delay,
        {"delay_s": 0.002, "jitter_s": 0.001},
    ),
    ({"kind": "delay", "jitter_ms": 3.0}, Delay, {"delay_s": 0.0, "jitter_s": 0.003}),
    ({"kind": "duplicate", "p": 0.5}, Duplicate, {"p": 0.5}),
    ({"kind": "reorder", "p": 0.3}, Reorder, {"p": 0.3}),
    ({"kind": "corrupt", "p": 0.05}, Corrupt, {"p": 0.05}),
    ({"kind": "corrupt"}, Corrupt, {"p": 1.0}),
    ({"kind": "garbage", "p": 0.25}, Garbage, {"p": 0.25}),
    ({"kind": "freeze"}, Freeze, {}),
    ({"kind": "silence"}, Silence, {}),
]


@pytest.mark.parametrize(
    ("fault", "rule_type", "attrs"), RULES, ids=[f"{r[0]['kind']}-{i}" for i, r in enumerate(RULES)]
)
@pytest.mark.parametrize("window", [(1.0, 3.0), (0.5, None)], ids=["window", "open-end"])
def test_process_spec_round_trip_into_rule_for(
    fault: dict[str, Any],
    rule_type: type,
    attrs: dict[str, Any],
    window: tuple[float, float | None],
) -> None:
    start, end = window
    table = {
        **fault,
        "process": "controller",
        "direction": "send",
        "ids": ADC,
        "start_s": start,
        **({} if end is None else {"end_s": end}),
    }
    sc = parse_scenario(scenario(run={"clock": "realtime", "seed": 7}, fault=[table]))
    spec = json.loads(json.dumps(sc.to_process_spec()))  # what the processes read: JSON
    assert spec["seed"] == 7
    (b,) = spec["bus"]
    assert b["end_s"] == end  # JSON has no inf: None means to the end
    rule = rule_for(b)
    assert type(rule) is rule_type
    assert rule.direction == "send"
    assert rule.ids == ADC_IDS
    assert rule.t0_s == start
    assert rule.t1_s == (math.inf if end is None else end)
    for name, value in attrs.items():
        assert getattr(rule, name) == pytest.approx(value), name


def test_rule_for_ids_by_number_and_all_ids() -> None:
    sc = parse_scenario(
        scenario(
            fault=[
                {
                    "kind": "duplicate",
                    "process": "emulator",
                    "direction": "both",
                    "ids": [0x123, "ADC_AX1"],
                },
                {"kind": "duplicate", "process": "emulator"},
            ]
        )
    )
    with_ids, all_ids = (rule_for(b) for b in sc.to_process_spec()["bus"])
    assert with_ids.ids == frozenset({0x123, CODEC.frame_id("ADC_AX1")})
    assert with_ids.direction == "both"
    assert all_ids.ids is None
    assert all_ids.direction == "recv"  # the default direction
    assert all_ids.t0_s == 0.0 and all_ids.t1_s == math.inf


def test_process_spec_plant_and_stalls() -> None:
    sc = parse_scenario(
        scenario(
            run={"clock": "realtime"},
            fault=[
                {"kind": "sensor_bias", "axis": 1, "start_s": 1.0, "bias_m": 0.002},
                {"kind": "stall", "at_s": 2.0, "ms": 40.0},
                {"kind": "kill", "process": "emulator", "at_s": 3.0},
            ],
        )
    )
    spec = sc.to_process_spec()
    assert spec["plant"] == [{"kind": "sensor_bias", "axis": 1, "start_s": 1.0, "bias_m": 0.002}]
    assert spec["stall"] == [{"at_s": 2.0, "ms": 40.0}]  # kills are the runner's, not a process's
    assert spec["bus"] == []


# --------------------------------------------------------------------------- RunClock


class FakeTime:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def test_run_clock_minus_inf_until_anchored_then_run_seconds() -> None:
    src = FakeTime(100.0)
    clock = RunClock(src)
    assert not clock.anchored
    assert clock() == -math.inf
    src.t = 105.0
    assert clock() == -math.inf
    assert clock.anchor(0.25) is True
    assert clock.anchored
    assert clock() == pytest.approx(0.25)
    src.t = 106.5
    assert clock() == pytest.approx(1.75)


def test_run_clock_anchors_once_only() -> None:
    src = FakeTime(10.0)
    clock = RunClock(src)
    assert clock.anchor(0.0) is True
    src.t = 12.0
    assert clock.anchor(0.0) is False  # a second anchor changes nothing
    assert clock() == pytest.approx(2.0)
    src.t = 13.0
    assert clock() == pytest.approx(3.0)


# --------------------------------------------------------------------------- EventLog


def test_event_log_lines_readable_before_close(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "events_controller.jsonl"
    log = EventLog(path, "controller")
    try:
        log.write("start", pid=42)
        log.write("fault", code=1)
        # Another open of the file, the log still open: both lines are there.
        with path.open() as fh:
            lines = fh.read().splitlines()
        assert len(lines) == 2
        events = read_events(path)
        assert [e["event"] for e in events] == ["start", "fault"]
        assert events[0]["process"] == "controller" and events[0]["pid"] == 42
        assert events[1]["code"] == 1 and isinstance(events[1]["wall_s"], float)
    finally:
        log.close()
    log.write("after close")  # ignored, no error
    assert len(read_events(path)) == 2


def test_read_events_skips_a_torn_last_line(tmp_path: Path) -> None:
    path = tmp_path / "events_emulator.jsonl"
    log = EventLog(path, "emulator")
    log.write("start")
    log.write("command_timeout", axis=1)
    log.close()
    with path.open("a") as fh:
        fh.write('{"wall_s": 1.5, "process": "emulator", "event": "comm')  # killed mid-write
    events = read_events(path)
    assert [e["event"] for e in events] == ["start", "command_timeout"]
    assert read_events(tmp_path / "absent.jsonl") == []


def test_event_log_t_run_s_only_once_anchored(tmp_path: Path) -> None:
    src = FakeTime(50.0)
    clock = RunClock(src)
    path = tmp_path / "events_emulator.jsonl"
    log = EventLog(path, "emulator", clock)
    log.write("before")
    clock.anchor(0.0)
    src.t = 51.234567
    log.write("after")
    log.close()
    before, after = read_events(path)
    assert "t_run_s" not in before
    assert after["t_run_s"] == pytest.approx(1.234567, abs=1e-6)


# --------------------------------------------------------------------------- load_for


def write_faults_config(tmp_path: Path, spec: dict[str, Any]) -> Path:
    (tmp_path / "spec").mkdir()
    (tmp_path / "spec" / "faults.json").write_text(json.dumps(spec))
    cfg = tmp_path / "run.toml"
    cfg.write_text(
        '[bus]\ntransport = "zenoh"\n\n[faults]\nspec = "spec/faults.json"\nevents_dir = "events"\n'
    )
    return cfg


@pytest.fixture
def mixed_spec() -> dict[str, Any]:
    sc = parse_scenario(
        scenario(
            run={"clock": "realtime", "seed": 3, "supervisor": True},
            fault=[
                {
                    "kind": "delay",
                    "process": "controller",
                    "direction": "send",
                    "ids": ["DAC_CMD_AX1"],
                    "start_s": 1.0,
                    "end_s": 2.0,
                    "delay_ms": 2.0,
                },
                {"kind": "corrupt", "process": "controller", "p": 0.1},
                {
                    "kind": "silence",
                    "process": "emulator",
                    "direction": "both",
                    "start_s": 1.5,
                    "end_s": 1.8,
                },
                {"kind": "drop", "process": "supervisor", "p": 1.0},
                {"kind": "sensor_bias", "axis": 2, "start_s": 1.0, "bias_m": 0.002},
                {"kind": "stall", "at_s": 2.5, "ms": 40.0},
                {"kind": "stall", "at_s": 3.0, "ms": 10.0},
            ],
        )
    )
    return sc.to_process_spec()


def test_load_for_gives_each_process_its_own_part(
    tmp_path: Path, mixed_spec: dict[str, Any]
) -> None:
    cfg = write_faults_config(tmp_path, mixed_spec)
    # the emulator passes the plant-fault factory (as its process does); the others do not
    parts = {p: load_for(p, str(cfg), clock_source=FakeTime(),
                         plant=PlantFaultSchedule.from_mapping if p == "emulator" else None)
             for p in PROCESS_SEED}
    try:
        ctl, emu, sup = parts["controller"], parts["emulator"], parts["supervisor"]
        assert ctl is not None and emu is not None and sup is not None

        assert isinstance(ctl.bus_config, FaultConfig)
        assert [type(r) for r in ctl.bus_config.rules] == [Delay, Corrupt]
        assert ctl.bus_config.rules[0].ids == frozenset({CODEC.frame_id("DAC_CMD_AX1")})
        assert ctl.bus_config.rules[0].delay_s == pytest.approx(0.002)
        assert ctl.plant is None
        assert [(s.at_s, s.ms, s.done) for s in ctl.stalls] == [
            (2.5, 40.0, False),
            (3.0, 10.0, False),
        ]

        assert emu.bus_config is not None
        assert [type(r) for r in emu.bus_config.rules] == [Silence]
        assert isinstance(emu.plant, PlantFaultSchedule)
        assert [f.kind for f in emu.plant.faults] == ["sensor_bias"]
        assert emu.stalls == []

        assert sup.bus_config is not None
        assert [type(r) for r in sup.bus_config.rules] == [BurstLoss]
        assert sup.plant is None and sup.stalls == []

        # Seeds differ per process and follow the scenario's seed.
        seeds = {p: f.bus_config.seed for p, f in parts.items() if f and f.bus_config}
        assert seeds == {p: 3 * 10 + PROCESS_SEED[p] for p in PROCESS_SEED}
        assert emu.plant.seed == seeds["emulator"]

        for p, f in parts.items():  # events_dir relative to the config
            assert f is not None and f.events is not None
            assert f.events.path == tmp_path / "events" / f"events_{p}.jsonl"
    finally:
        for f in parts.values():
            if f is not None:
                f.close()
    (start,) = read_events(tmp_path / "events" / "events_controller.jsonl")
    assert start["event"] == "start" and start["rules"] == 2


def test_load_for_without_bus_rules_or_plant(tmp_path: Path) -> None:
    sc = parse_scenario(
        scenario(
            run={"clock": "realtime"},
            fault=[{"kind": "kill", "process": "controller", "at_s": 1.0}],
        )
    )
    cfg = write_faults_config(tmp_path, sc.to_process_spec())
    emu = load_for("emulator", str(cfg), plant=PlantFaultSchedule.from_mapping)
    assert emu is not None
    try:
        assert emu.bus_config is None  # no wrapper for a process without rules
        assert emu.plant is None
    finally:
        emu.close()


def test_load_for_without_faults_table_is_none(tmp_path: Path) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text('[bus]\ntransport = "zenoh"\n')
    assert load_for("controller", str(cfg)) is None
    assert load_for("controller", "defaults") is None
    assert load_for("controller", str(tmp_path / "absent.toml")) is None
    assert not list(tmp_path.glob("events_*.jsonl"))


def test_due_stall_fires_once_at_its_time() -> None:
    src = FakeTime(0.0)
    pf = ProcessFaults("controller", RunClock(src), stalls=[Stall(2.0, 40.0), Stall(3.0, 10.0)])
    assert pf.due_stall() is None  # not anchored: run time -inf
    pf.clock.anchor(0.0)
    src.t = 1.999
    assert pf.due_stall() is None
    src.t = 2.0
    first = pf.due_stall()
    assert first is not None and (first.at_s, first.ms, first.done) == (2.0, 40.0, True)
    assert pf.due_stall() is None  # once only
    src.t = 3.5
    second = pf.due_stall()
    assert second is not None and second.at_s == 3.0
    assert pf.due_stall() is None


def test_due_stall_from_load_for(tmp_path: Path, mixed_spec: dict[str, Any]) -> None:
    cfg = write_faults_config(tmp_path, mixed_spec)
    src = FakeTime(0.0)
    ctl = load_for("controller", str(cfg), clock_source=src)
    assert ctl is not None
    try:
        ctl.clock.anchor(0.0)
        src.t = 2.6
        stall = ctl.due_stall()
        assert stall is not None and stall.ms == 40.0
        assert ctl.due_stall() is None
    finally:
        ctl.close()


# --------------------------------------------------------------------------- measures


def truth(ticks: list[int], y1: list[float], y2: list[float]) -> dict[str, np.ndarray]:
    return {
        "tick": np.array(ticks, dtype=float),
        "y1_true_m": np.array(y1),
        "y2_true_m": np.array(y2),
    }


@pytest.fixture
def sync_record() -> RunRecord:
    # t = tick * 0.1 s: 0.0 .. 0.7; |y1 - y2| in mm: 1, 2, 3, 4, nan-row, 6, 0.5, 9
    nan = math.nan
    return RunRecord(
        period_s=0.1,
        truth=truth(
            list(range(8)),
            [0.0, 0.0, 0.0, 0.0, nan, 0.0, 0.0, 0.0],
            [0.001, -0.002, 0.003, 0.004, 0.5, -0.006, 0.0005, 0.009],
        ),
    )


@pytest.mark.parametrize(
    ("measure", "window", "value"),
    [
        ("sync_error_max_mm", (0.5, 0.8), 9.0),  # t in [0.5, 0.8): ticks 5, 6, 7
        ("sync_error_mean_mm", (0.5, 0.8), (6 + 0.5 + 9) / 3),
        ("sync_error_max_mm", (0.0, 0.4), 4.0),
        ("sync_error_mean_mm", (0.0, 0.4), (1 + 2 + 3 + 4) / 4),
        ("sync_error_max_mm", (0.0, 0.2), 2.0),  # the window's end is excluded
    ],
)
def test_sync_error(
    sync_record: RunRecord, measure: str, window: tuple[float, float] | None, value: float
) -> None:
    out = evaluate(sync_record, Expectation(measure, max=value + 1e-9, window_s=window))
    assert out.measured == pytest.approx(value)
    assert out.passed
    assert not evaluate(sync_record, Expectation(measure, max=value * 0.99, window_s=window)).passed


@pytest.mark.parametrize("measure", ["sync_error_max_mm", "sync_error_mean_mm"])
@pytest.mark.parametrize("window", [None, (0.2, 0.6)])
def test_sync_error_window_with_the_nan_row_is_missing(
    sync_record: RunRecord, measure: str, window: tuple[float, float] | None
) -> None:
    # tick 4 (NaN) is 1 of 8 or of 4 samples: over 1 %, not measured (not dropped)
    out = evaluate(sync_record, Expectation(measure, max=1e9, window_s=window))
    assert out.measured is None and not out.passed


def test_sync_error_empty_window_or_no_truth_fails(sync_record: RunRecord) -> None:
    assert (
        evaluate(
            sync_record, Expectation("sync_error_max_mm", max=1e9, window_s=(5.0, 6.0))
        ).measured
        is None
    )
    out = evaluate(RunRecord(), Expectation("sync_error_max_mm", max=1e9))
    assert out.measured is None and not out.passed


T0 = 1_000_000.0  # wall time of the kill


def kill_record(emulator: list[dict[str, Any]], **kw: Any) -> RunRecord:
    return RunRecord(
        events={"emulator": emulator, **kw.pop("events", {})},
        actions=[{"action": "kill", "process": "controller", "wall_s": T0, "t_run_s": 2.0}],
        run0_wall_s=T0 - 2.0,
        first_fault_s=2.0,
        **kw,
    )


def timeout(axis: int, wall_s: float) -> dict[str, Any]:
    return {"event": "command_timeout", "process": "emulator", "axis": axis, "wall_s": wall_s}


def test_valves_centred_ms_both_axes() -> None:
    r = kill_record(
        [
            {"event": "commands_resumed", "wall_s": T0 - 0.4},
            timeout(1, T0 + 0.012),
            timeout(2, T0 + 0.016),
            timeout(1, T0 + 0.300),
            timeout(2, T0 + 0.400),
        ]
    )  # later trips: ignored
    out = evaluate(r, Expectation("valves_centred_ms", max=30.0))
    assert out.measured == pytest.approx(16.0)
    assert out.passed
    assert not evaluate(r, Expectation("valves_centred_ms", max=15.0)).passed
    assert evaluate(
        r, Expectation("valves_centred_ms", axis=1, max=30.0)
    ).measured == pytest.approx(12.0)


def test_valves_centred_ms_one_axis_missing_fails() -> None:
    r = kill_record([timeout(1, T0 + 0.012)])
    out = evaluate(r, Expectation("valves_centred_ms", max=1e9))
    assert out.measured is None
    assert not out.passed
    assert out.measured_text() == "not seen"


def test_valves_centred_ms_before_the_fault_is_measured_and_fails() -> None:
    # axis 2 centred half a second before the kill: not the fault's doing
    r = kill_record([timeout(2, T0 - 0.5), timeout(1, T0 + 0.012), timeout(2, T0 + 0.014)])
    out = evaluate(r, Expectation("valves_centred_ms", max=1e9))
    assert out.measured == pytest.approx(-500.0)
    assert not out.passed
    # within the wall-clock estimate's slack (a bus fault's time): the later axis counts
    r = kill_record([timeout(2, T0 - 0.003), timeout(1, T0 + 0.012)])
    out = evaluate(r, Expectation("valves_centred_ms", max=30.0))
    assert out.measured == pytest.approx(12.0) and out.passed


def test_valves_centred_ms_origin_without_actions() -> None:
    # A stall: no runner action, the origin is period 0's wall time + the fault's run time.
    r = RunRecord(
        events={"emulator": [timeout(1, 500.0 + 2.010), timeout(2, 500.0 + 2.020)]},
        run0_wall_s=500.0,
        first_fault_s=2.0,
    )
    assert evaluate(r, Expectation("valves_centred_ms", max=30.0)).measured == pytest.approx(20.0)
    assert (
        evaluate(RunRecord(events=r.events), Expectation("valves_centred_ms", max=30.0)).measured
        is None
    )


def test_alarm_ms() -> None:
    sup = [
        {"event": "state", "state": "RUNNING", "wall_s": T0 - 1.0, "tripped": []},
        {"event": "alarm", "wall_s": T0 + 0.1, "tripped": ["SYNC_ERROR"]},
        {
            "event": "alarm",
            "wall_s": T0 + 0.25,
            "tripped": ["HEARTBEAT_CONTROLLER", "CONTROLLER_FAULT"],
        },
        {"event": "alarm", "wall_s": T0 + 0.9, "tripped": ["HEARTBEAT_CONTROLLER"]},
    ]
    r = kill_record([], events={"supervisor": sup})
    out = evaluate(r, Expectation("alarm_ms", alarm="HEARTBEAT_CONTROLLER", max=500.0))
    assert out.measured == pytest.approx(250.0) and out.passed
    assert not evaluate(r, Expectation("alarm_ms", alarm="HEARTBEAT_CONTROLLER", max=200.0)).passed
    missing = evaluate(r, Expectation("alarm_ms", alarm="HEARTBEAT_EMULATOR", max=1e9))
    assert missing.measured is None and not missing.passed
    # alarms that race: the first of them that latched
    either = Expectation("alarm_ms", alarm="CONTROLLER_FAULT or SYNC_ERROR", max=500.0)
    assert evaluate(r, either).measured == pytest.approx(100.0)
    assert either.text().startswith("alarm_ms(CONTROLLER_FAULT or SYNC_ERROR)")


def test_trace_kept_ms() -> None:
    t = np.round(np.arange(0.0, 1.95 + 1e-9, 0.005), 6)
    r = RunRecord(
        period_s=0.005,
        trace={"t_s": np.append(t, math.nan)},
        actions=[{"action": "kill", "process": "controller", "wall_s": T0 + 2.0}],
        run0_wall_s=T0,
    )
    out = evaluate(r, Expectation("trace_kept_ms", max=100.0))
    assert out.measured == pytest.approx(45.0, abs=1e-6)
    assert out.passed
    assert not evaluate(r, Expectation("trace_kept_ms", max=40.0)).passed
    # An emulator kill is not a controller kill: nothing to measure.
    r.actions = [{"action": "kill", "process": "emulator", "wall_s": T0 + 2.0}]
    assert evaluate(r, Expectation("trace_kept_ms", max=100.0)).measured is None


def test_supervisor_state_is_the_last_state() -> None:
    sup = [
        {"event": "state", "state": "READY", "wall_s": 1.0},
        {"event": "alarm", "tripped": ["HEARTBEAT_CONTROLLER"], "wall_s": 2.0},
        {"event": "state", "state": "RUNNING", "wall_s": 3.0},
        {"event": "state", "state": "ESTOP", "wall_s": 4.0},
        {"event": "stop", "wall_s": 5.0},
    ]
    r = RunRecord(events={"supervisor": sup})
    assert evaluate(r, Expectation("supervisor_state", equals="ESTOP")).passed
    out = evaluate(r, Expectation("supervisor_state", equals="RUNNING"))
    assert out.measured == "ESTOP" and not out.passed
    assert evaluate(r, Expectation("supervisor_alarms", min=1)).measured == 1
    assert not evaluate(RunRecord(), Expectation("supervisor_state", equals="ESTOP")).passed


def test_bus_faults_sums_every_injector() -> None:
    r = RunRecord(
        metrics={"faults": {"dropped": 3, "delayed": 4}},
        restarted_metrics={"faults": {"corrupted": 2}},
        emulator={"fault_duplicated": 5, "fault_silenced": 1, "rejected": 100, "watchdog_trips": 7},
    )
    out = evaluate(r, Expectation("bus_faults", min=15))
    assert out.measured == 15 and out.passed
    assert not evaluate(r, Expectation("bus_faults", min=16)).passed
    # metrics without injector counts: nothing injected; no metrics and no counters: missing
    bare = RunRecord(metrics={"completed": True})
    assert evaluate(bare, Expectation("bus_faults", equals=0)).passed
    assert evaluate(RunRecord(), Expectation("bus_faults", equals=0)).measured is None


M = {"completed": True, "timing": {"missed_periods": 5, "stale_periods": math.nan}}

# (measure, record, expectation bounds, passed)
EVALUATIONS: list[tuple[str, RunRecord, dict[str, Any], bool]] = [
    ("missed_periods", RunRecord(metrics=M), {"max": 5}, True),
    ("missed_periods", RunRecord(metrics=M), {"max": 4.9}, False),
    ("missed_periods", RunRecord(metrics=M), {"min": 5}, True),
    ("missed_periods", RunRecord(metrics=M), {"min": 5.1}, False),
    ("missed_periods", RunRecord(metrics=M), {"min": 1, "max": 10}, True),
    ("missed_periods", RunRecord(metrics=M), {"min": 6, "max": 10}, False),
    ("missed_periods", RunRecord(metrics=M), {"equals": 5}, True),
    ("missed_periods", RunRecord(metrics=M), {"equals": 4}, False),
    ("missed_periods", RunRecord(metrics=M), {"equals": 5, "max": 4}, False),
    ("stale_periods", RunRecord(metrics=M), {"max": 1e9}, False),  # nan is no number
    ("completed", RunRecord(metrics=M), {"equals": True}, True),
    ("completed", RunRecord(metrics=M), {"equals": False}, False),
    ("completed", RunRecord(metrics=M), {"max": 10}, False),  # a boolean is no number
    ("completed", RunRecord(metrics=M), {"min": 0}, False),
    ("cut_short", RunRecord(cut_short=True), {"min": 1}, False),
    ("cut_short", RunRecord(cut_short=False), {"equals": False}, True),
    ("completed", RunRecord(), {"equals": True}, False),  # None: not measured
    ("completed", RunRecord(), {"max": 1e9}, False),
    ("completed", RunRecord(), {}, False),
    ("missed_periods", RunRecord(metrics={"timing": {}}), {"min": 0}, False),
    ("watchdog_trips", RunRecord(emulator={"watchdog_trips": 2}), {"min": 2, "max": 2}, True),
    ("watchdog_trips", RunRecord(), {"equals": 0}, False),  # no counters: not measured
]


@pytest.mark.parametrize(
    ("measure", "record", "bounds", "passed"),
    EVALUATIONS,
    ids=[f"{m}-{b}-{p}" for m, _, b, p in EVALUATIONS],
)
def test_evaluate_bounds(
    measure: str, record: RunRecord, bounds: dict[str, Any], passed: bool
) -> None:
    assert evaluate(record, Expectation(measure, **bounds)).passed is passed


@pytest.mark.parametrize(
    ("measure", "record", "equals"),
    [
        (
            "commands_resumed",
            RunRecord(events={"emulator": [{"event": "commands_resumed", "wall_s": 1.0}]}),
            True,
        ),
        ("completed", RunRecord(metrics={"completed": True}), 1),
    ],
    ids=["count-equals-true", "bool-equals-1"],
)
def test_evaluate_equals_keeps_booleans_and_numbers_apart(
    measure: str, record: RunRecord, equals: Any
) -> None:
    assert not evaluate(record, Expectation(measure, equals=equals)).passed


# --------------------------------------------------------------------------- cut short


def test_cut_short_metrics_from_a_partial_trace(tmp_path: Path) -> None:
    n = 8
    cols = {name: np.zeros(n) for name in TRACE_COLUMNS}
    cols["t_s"] = np.arange(n) * 0.005
    cols["tick"] = np.arange(n, dtype=float)
    cols["stale"] = np.array([0, 0, 1, 1, 0, 0, 0, 0], dtype=float)
    # held rows (stale) carry large errors that must not count; one nan row neither
    cols["sync_error_m"] = np.array([0.001, -0.002, 0.05, -0.05, 0.0005, math.nan, -0.0015, 0.001])
    write_csv(tmp_path / "trace.csv", cols)
    cfg = load_config(None, {"controller.scenario": "sine"})
    killed = [{"action": "kill", "process": "controller", "t_run_s": 0.04, "wall_s": 1.0}]
    m = cut_short_metrics(cfg, tmp_path, {"watchdog_trips": 2}, killed, {"controller": -9})

    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk == json.loads(json.dumps(m))
    assert on_disk["completed"] is False
    assert on_disk["cut_short"] is True
    reason = on_disk["cut_short_reason"]
    assert "controller" in reason and "kill" in reason and "0.040" in reason
    assert on_disk["scenario"] == "sine"
    assert on_disk["emulator"] == {"watchdog_trips": 2}
    assert on_disk["periods_recorded"] == n
    assert on_disk["duration_s"] == pytest.approx(8 * 0.005)
    kept = np.array([0.001, -0.002, 0.0005, -0.0015, 0.001])
    se = on_disk["sync_error"]
    assert se["max_abs_m"] == pytest.approx(0.002)
    assert se["mean_abs_m"] == pytest.approx(np.abs(kept).mean())
    assert se["std_abs_m"] == pytest.approx(np.abs(kept).std())
    # The trace is rewritten with the truth columns joined (none here: nan).
    joined = read_csv(tmp_path / "trace.csv")
    assert len(joined["t_s"]) == n and np.isnan(joined["y1_true_m"]).all()


def test_cut_short_metrics_without_kill_or_trace(tmp_path: Path) -> None:
    cfg = load_config(None, {})
    m = cut_short_metrics(cfg, tmp_path, {}, [], {"controller": 3})
    assert m["cut_short"] is True and m["completed"] is False
    assert "code 3" in m["cut_short_reason"]
    assert "sync_error" not in m and "periods_recorded" not in m
    assert (
        json.loads((tmp_path / "metrics.json").read_text())["cut_short_reason"]
        == m["cut_short_reason"]
    )


# --------------------------------------------------------------------------- CLI


CLI_CASES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # case: (arguments after `twinrig faults`, words of the one error line)
    "no-arguments": ((), ("--list", "--matrix")),
    "missing-scenario": (("no_such_scenario",), ("'no_such_scenario'", "bus_drop_samples")),
    "category-without-matrix": (
        ("--category", "bus", "bus_drop_samples"),
        ("--category", "--matrix"),
    ),
    "category-alone": (("--category", "plant"), ("--matrix",)),
    "malformed-file": (("BAD",), ("bad.toml", "clock", "'warp'")),
    "list": (("--list",), ()),
}


@pytest.fixture(scope="module")
def cli_runs(
    tmp_path_factory: pytest.TempPathFactory,
) -> dict[str, tuple[Path, subprocess.CompletedProcess[str]]]:
    """Every CLI case at once (each is a fresh interpreter: imports dominate)."""
    base = tmp_path_factory.mktemp("cli")
    bad = base / "bad.toml"
    bad.write_text('[run]\nclock = "warp"\n[[expect]]\nmeasure = "completed"\nequals = true\n')
    started = {}
    for case, (args, _) in CLI_CASES.items():
        out = base / case / "out"
        argv = [
            sys.executable,
            "-m",
            "twinrig.cli",
            "faults",
            *(str(bad) if a == "BAD" else a for a in args),
            "--out",
            str(out),
        ]
        started[case] = (
            out,
            subprocess.Popen(
                argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            ),
        )
    done = {}
    for case, (out, proc) in started.items():
        try:
            stdout, stderr = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
            stderr += "\n(timed out after 60 s)"
        done[case] = (out, subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr))
    return done


@pytest.mark.parametrize("case", [c for c in CLI_CASES if c != "list"])
def test_cli_user_errors_one_line_exit_2(
    cli_runs: dict[str, tuple[Path, subprocess.CompletedProcess[str]]], case: str
) -> None:
    out, proc = cli_runs[case]
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("twinrig: error: ")
    for w in CLI_CASES[case][1]:
        assert w in lines[0]
    assert proc.stdout == ""
    assert not out.exists()  # refused before anything ran


def test_cli_list_names_every_shipped_scenario(
    cli_runs: dict[str, tuple[Path, subprocess.CompletedProcess[str]]],
) -> None:
    _, proc = cli_runs["list"]
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert [line.split()[0] for line in lines] == ScenarioSet().names()
    for line, path in zip(lines, SHIPPED, strict=True):
        sc = load_scenario(path)
        assert sc.category in line.split() and sc.run.clock in line.split()


SUPERVISED = {"clock": "realtime", "supervisor": True}


@pytest.mark.parametrize(("run", "mutant", "words"), [
    ({}, {"sync": "none"}, ("[mutant]", "link")),
    ({}, {"link": "x", "sync": "ladrc"}, ("[mutant]", "changes nothing")),
    ({}, {"link": "x", "clock": "realtime"}, ("[mutant]", "clock cannot change")),
    ({}, {"link": "x", "sync": "fast"}, ("[run]", "sync")),
    ({}, {"link": "x", "bypass": ["SENSOR_AX1"]}, ("bypass needs [run] supervisor = true",)),
    (SUPERVISED, {"link": "x", "bypass": ["NO_SUCH"]}, ("unknown interlocks", "NO_SUCH")),
    (SUPERVISED, {"link": "x", "bypass": "SENSOR_AX1"}, ("bypass must be a list",)),
    ({}, {"link": "x", "speed": 1}, ("unknown key", "speed")),
])
def test_mutant_errors_are_one_line(run: dict[str, Any], mutant: dict[str, Any],
                                    words: tuple[str, ...]) -> None:
    expect = [{"measure": "completed", "equals": True}]
    msg = parse_error(scenario(run=run, expect=expect, mutant=mutant))
    for w in words:
        assert w in msg, f"{w!r} missing from {msg!r}"


def test_a_mutant_is_the_same_run_with_one_link_less() -> None:
    expect = [{"measure": "alarm_ms", "alarm": "SENSOR_AX2", "max": 400.0}]
    sc = parse_scenario(scenario(run={**SUPERVISED, "scenario": "sine"}, expect=expect,
                                 mutant={"link": "the plausibility check",
                                         "bypass": ["SENSOR_AX2"], "command_timeout_s": 5.0}))
    assert sc.mutant is not None and sc.bypass == ()
    m = sc.mutated()
    assert m.bypass == ("SENSOR_AX2",) and m.mutant is None and m.name.endswith("(mutant)")
    assert m.run.command_timeout_s == 5.0 and m.run.scenario == "sine" and m.expect == sc.expect
    with pytest.raises(ValueError, match="no \\[mutant\\]"):
        m.mutated()


def test_mutant_verdicts_and_the_matrix_exit_rule(tmp_path: Path) -> None:
    from twinrig.faults.matrix import mutants_ok, write_matrix
    from twinrig.faults.measure import Outcome
    from twinrig.faults.runner import ScenarioResult

    expect = [{"measure": "completed", "equals": True}]
    sc = parse_scenario(scenario(expect=expect, mutant={"link": "LADRC-SC", "sync": "none"}))
    e = sc.expect[0]

    def result(passed: bool) -> ScenarioResult:
        return ScenarioResult(sc, tmp_path, outcomes=[Outcome(e, passed, passed)])

    res = result(True)
    assert res.mutant_verdict == "-" and mutants_ok([res])
    res.mutant = result(False)
    assert res.mutant_verdict == "caught" and mutants_ok([res])
    res.mutant = result(True)  # passes without its protection: the scenario is weak
    assert res.mutant_verdict == "WEAK" and not mutants_ok([res])
    res.mutant = ScenarioResult(sc, tmp_path, error="the emulator did not start")
    assert res.mutant_verdict == "INVALID" and not mutants_ok([res])
    write_matrix(tmp_path, [res])
    assert "LADRC-SC off: INVALID" in (tmp_path / "matrix.md").read_text()


def test_supervisor_bypass_from_the_config(tmp_path: Path) -> None:
    from supervisor.process.config import SupervisorConfigError, load_process_config

    good = tmp_path / "good.toml"
    good.write_text('[supervisor]\nbypass = ["SENSOR_AX1"]\n')
    assert load_process_config(good).sequence.bypass == ("SENSOR_AX1",)
    for text, words in (('bypass = "SENSOR_AX1"', "list of interlock names"),
                        ('bypass = ["NOPE"]', "unknown interlocks")):
        bad = tmp_path / "bad.toml"
        bad.write_text(f"[supervisor]\n{text}\n")
        with pytest.raises(SupervisorConfigError, match=words):
            load_process_config(bad)


def test_controller_faults_and_checks_off_reach_the_process_spec(tmp_path: Path) -> None:
    """command_stuck / law_nan go to the controller's part of faults.json with their
    axis; a mutant's checks_off too; the controller's load_for reads both back."""
    sc = parse_scenario(scenario(
        fault=[{"kind": "command_stuck", "axis": 1, "at_s": 0.5},
               {"kind": "law_nan", "process": "controller", "axis": 2, "at_s": 1.0}],
        mutant={"link": "the finite check", "checks_off": ["finite"]}))
    assert [(q.kind, q.axis, q.at_s) for q in sc.process] == [("command_stuck", 1, 0.5),
                                                               ("law_nan", 2, 1.0)]
    assert sc.to_process_spec()["checks_off"] == []
    assert "command_stuck controller ax1 0.5 s" in sc.fault_text()
    spec = sc.mutated().to_process_spec()
    assert spec["command"] == [{"kind": "command_stuck", "axis": 1, "at_s": 0.5},
                               {"kind": "law_nan", "axis": 2, "at_s": 1.0}]
    assert spec["checks_off"] == ["finite"]
    (tmp_path / "faults.json").write_text(json.dumps(spec))
    (tmp_path / "run.toml").write_text('[faults]\nspec = "faults.json"\n')
    pf = load_for("controller", str(tmp_path / "run.toml"))
    assert pf is not None
    assert [(c.kind, c.axis, c.at_s) for c in pf.commands] == [("command_stuck", 1, 0.5),
                                                                ("law_nan", 2, 1.0)]
    assert pf.checks_off == frozenset({"finite"})
    pf.close()


def test_crc_switch_reaches_every_process_config(tmp_path: Path) -> None:
    """``[run] crc_check = false`` (a mutant's) -> the run's config file -> the
    emulator's and controller's codec (``Config.codec``) and the supervisor's
    ``[bus] crc_check``; the default stays on."""
    from supervisor.process.config import SupervisorConfigError, load_process_config
    from twinrig.faults.runner import base_config, default_thetas
    from twinrig.orchestration.runconfig import write_run_config

    expect = [{"measure": "completed", "equals": True}]
    sc = parse_scenario(scenario(expect=expect, mutant={"link": "the CRC8 check",
                                                        "crc_check": False}))
    assert sc.run.crc_check is True
    m = sc.mutated()
    assert m.run.crc_check is False and m.run.sync == sc.run.sync
    for run, on in ((sc, True), (m, False)):
        cfg = base_config(run, "zenoh", None, default_thetas())
        written = write_run_config(cfg, tmp_path / f"run_{on}.toml", {})
        assert written.codec().check_crc is on
        assert load_process_config(written.source).crc_check is on
    with pytest.raises(ScenarioError, match="crc_check must be true or false"):
        parse_scenario(scenario(run={"crc_check": 0}, expect=expect))
    bad = tmp_path / "bad.toml"
    bad.write_text('[bus]\ncrc_check = "no"\n')
    with pytest.raises(SupervisorConfigError, match="crc_check"):
        load_process_config(bad)
