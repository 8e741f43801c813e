"""Lockstep over the bus is the in-process closed loop, period for period.

The same seed, the same identified models: `twinrig experiment` (emulator and
controller processes over Zenoh) and `twinrig.closedloop.run` (one process)
must give the same trace and metrics bit for bit. The virtual-bus case runs
both nodes as threads of this process (python-can ``virtual`` is in-process
only) and checks the protocol without process start-up costs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from controller.paramsets import law_base
from runtime.config import load_config
from runtime.output import read_csv
from tests.integration.runtime_helpers import serve_pair
from twinrig.closedloop import INPROCESS_COLUMNS, RunResult, RunSpec, run
from twinrig.identification import identify_both

ROOT = Path(__file__).resolve().parents[2]


@cache
def thetas(plant: str = "physics", seed: int = 0) -> tuple[tuple[float, ...], tuple[float, ...]]:
    ident = identify_both(plant, seed)
    return ident[1].theta, ident[2].theta


@cache
def inprocess(scenario: str, sync: str) -> RunResult:
    th1, th2 = thetas()
    spec = RunSpec(scenario, sync=sync, law=law_base("tuned", th1, th2), param_set="tuned")
    return run(spec, th1, th2)


def _need_native_vcan() -> None:
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from tests.uml.vcan import where

    kind, detail = where()
    if kind == "uml":
        pytest.skip(f"no vcan0 on this kernel ({detail}): the User-Mode Linux guest runs this "
                    "experiment (test_socketcan_guest.py::"
                    "test_lockstep_experiment_over_vcan_equals_simulate)")
    if kind == "skip":
        pytest.skip(detail)


def _experiment(transport: str, out: Path) -> None:
    if transport.startswith("socketcan"):
        _need_native_vcan()
    argv = [sys.executable, "-m", "twinrig.cli", "experiment", "step", "--transport", transport,
            "--clock", "lockstep", "--out", str(out)]
    proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=170)
    assert proc.returncode == 0, proc.stderr



@pytest.mark.timeout(300)
@pytest.mark.parametrize("transport", ["zenoh", "socketcan:vcan0"])
def test_lockstep_experiment_equals_inprocess(tmp_path: Path, transport: str) -> None:
    out = tmp_path / "exp"
    _experiment(transport, out)
    m = json.loads((out / "metrics.json").read_text())
    ref = inprocess("step", "ladrc")
    for key in ("sync_error", "tracking_error", "deadzone_estimate"):
        assert m[key] == ref.metrics[key], key  # bit-identical, not just close
    assert (m["scenario"], m["sync"], m["plant"], m["seed"], m["clock"], m["transport"]) == (
        "step", "ladrc", "physics", 0, "lockstep", transport)
    assert m["duration_s"] == ref.metrics["duration_s"] == 12.0
    trace = read_csv(out / "trace.csv")
    assert list(trace)[: len(INPROCESS_COLUMNS)] == list(INPROCESS_COLUMNS)
    for col in INPROCESS_COLUMNS:  # measurements, law internals and the emulator's truth
        np.testing.assert_array_equal(trace[col], ref.trace[col], err_msg=col)
    t = m["timing"]
    assert t["ticks"] == 2400 and t["missed_periods"] == 0 and t["unanswered_commands"] == 0
    assert t["round_trip_s"]["p50"] > 0.0 and t["x_realtime"] > 0.0
    # CPU over the run loop: some, and no more than the process's threads could use
    assert t["cpu_s"] > 0.0 and 0.0 < t["cpu_share"] < 4.0
    assert 0 < m["emulator"]["cpu_ms"] < 4 * m["emulator"]["wall_ms"]
    # of it, the loop's own thread: part of the process's, not all (Zenoh's threads work too)
    assert 0.0 < t["loop_cpu_s"] <= t["cpu_s"]
    assert 0 < m["emulator"]["loop_cpu_ms"] <= m["emulator"]["cpu_ms"] + 1  # each rounded
    if transport == "zenoh":
        assert t["loop_cpu_s"] < t["cpu_s"]
        assert m["emulator"]["loop_cpu_ms"] < m["emulator"]["cpu_ms"]
    for name in ("run.png", "deadzone.png", "emulator.log", "controller.log", "identify.json"):
        assert (out / name).exists(), name
    print(f"\nlockstep over {transport}: {t['x_realtime']:.1f}x real time, round trip p50 "
          f"{t['round_trip_s']['p50'] * 1e3:.2f} ms")


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sync", ["pid", "none"])
def test_lockstep_on_virtual_bus_in_threads_matches_inprocess(tmp_path: Path, sync: str) -> None:
    th1, th2 = thetas()
    url = f"virtual:lockstep-{sync}-{id(tmp_path)}"
    cfg = load_config(None, {
        "emulator.transport": url, "emulator.clock": "lockstep", "emulator.start_mm": 0.0,
        "emulator.trace": str(tmp_path / "truth.csv"),
        "controller.transport": url, "controller.clock": "lockstep",
        "controller.scenario": "step", "controller.sync": sync, "controller.duration_s": 1.5,
        "controller.out": str(tmp_path / "ctl"), "controller.theta1": list(th1),
        "controller.theta2": list(th2)})
    m = serve_pair(cfg, tmp_path / "emu.out")
    assert m["completed"] and m["timing"]["ticks"] == 300
    trace = read_csv(tmp_path / "ctl" / "trace.csv")
    ref = inprocess("step", sync)
    for col in ("y1_m", "y2_m", "v1_v", "v2_v", "u_e_v", "sync_error_m", "d1_mr", "d2_mlbl"):
        np.testing.assert_array_equal(trace[col], ref.trace[col][:300], err_msg=col)
    truth = read_csv(tmp_path / "truth.csv")
    np.testing.assert_array_equal(truth["y1_true_m"], ref.trace["y1_true_m"][:300])


@pytest.mark.timeout(120)
def test_a_profile_file_over_the_bus_is_the_inprocess_run(tmp_path: Path) -> None:
    # a staircase with a ramp, one level per axis: the controller process reads the
    # file, the emulator starts at its r(0) = 20 mm, as the in-process run's station does
    prof = tmp_path / "stairs.csv"
    prof.write_text("t [ms], r1 [mm], r2 [mm]\n0, 20, 20\n1000, 20, 20\n1001, 60, 50\n"
                    "4000, 60, 50\n6000, 100, 90\n8000, 100, 90\n8001, 80, 80\n11000, 80, 80\n")
    th1, th2 = thetas()
    url = f"virtual:lockstep-file-{id(tmp_path)}"
    cfg = load_config(None, {
        "emulator.transport": url, "emulator.clock": "lockstep", "emulator.start_mm": 20.0,
        "controller.transport": url, "controller.clock": "lockstep",
        "controller.scenario": "file", "controller.profile": str(prof),
        "controller.out": str(tmp_path / "ctl"), "controller.theta1": list(th1),
        "controller.theta2": list(th2), "controller.plots": False})
    m = serve_pair(cfg, tmp_path / "emu.out")
    assert m["completed"] and m["timing"]["ticks"] == 2200 and m["approach"]["periods"] == 0
    spec = RunSpec("file", sync="ladrc", law=law_base("tuned", th1, th2), param_set="tuned",
                   profile=str(prof))
    ref = run(spec, th1, th2)
    for key in ("sync_error", "tracking_error", "deadzone_estimate", "duration_s"):
        assert m[key] == ref.metrics[key], key  # bit-identical
    assert m["scenario"] == "file" and m["per_axis_reference"] is True
    trace = read_csv(tmp_path / "ctl" / "trace.csv")
    for col in ("r_m", "r2_m", "r_ref_m", "r2_ref_m", "y1_m", "y2_m", "v1_v", "v2_v",
                "sync_error_m", "track_error2_m"):
        np.testing.assert_array_equal(trace[col], ref.trace[col], err_msg=col)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("axis", [1, 2])
def test_identification_over_the_bus_is_the_inprocess_one(tmp_path: Path, axis: int) -> None:
    """`twinrig controller --identify-axis N` against a fresh emulator (threads, virtual bus).

    Both axes are bit-identical to `twinrig.identification`: the Station draws
    each axis' ADC noise from its own stream, so the emulator publishing both
    axes while the in-process identification reads one changes nothing.
    """
    url = f"virtual:ident-{axis}-{id(tmp_path)}"
    cfg = load_config(None, {
        "emulator.transport": url, "emulator.start_mm": 10.0,
        "controller.transport": url, "controller.identify_axis": axis,
        "controller.out": str(tmp_path / "ctl")})
    m = serve_pair(cfg, tmp_path / "out.txt")
    from twinrig.identification import identify_axis

    ref = identify_axis(axis, "physics", "step", seed=0)
    saved = json.loads((tmp_path / "ctl" / "identify.json").read_text())[f"axis{axis}"]
    assert saved["theta"] == m["theta"] and m["timing"]["ticks"] == 300
    assert tuple(m["theta"]) == ref.theta and m["fit_percent"] == ref.fit_percent


def test_orchestrator_identification_commands_parse(tmp_path: Path) -> None:
    from twinrig.cli import build_parser
    from twinrig.orchestration.children import child_argv

    cfg = load_config(None)
    for which in ("emulator", "controller"):
        argv = child_argv(cfg, which, "zenoh:x?listen=tcp/127.0.0.1:9", tmp_path, None, 2)
        args = build_parser().parse_args(argv[3:])
        assert args.command == which
        if which == "emulator":
            assert args.start_mm == 10.0 and args.trace is None
        else:
            assert args.identify_axis == 2 and args.ident is None
