"""`twinrig experiment` says how a run ended: exit 1 and one line (which and why) when
it ended in FAULT or ESTOP, incomplete, or with a child killed; metrics.json in every
case (``outcome``, ``cut_short``, its reason and child); a supervisor that trips in
its start sequence ends the run at once; a taken OPC UA port is one line before
anything starts. Faults made by the config (tight limits), kills by the test."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import time
from pathlib import Path

import pytest

from paper.arx import TABLE1_G1, TABLE1_G2
from tests.integration.runtime_helpers import reaped, twinrig

LINE = re.compile(r"^twinrig experiment: error: (.+) \(wrote .+/\)$")


def _ident(tmp_path: Path) -> Path:
    path = tmp_path / "ident.json"
    path.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    return path


def _run(tmp_path: Path, *args: str, toml: str = "", timeout_s: float = 100.0
         ) -> tuple[int, str, dict]:
    argv = ["experiment", *args, "--ident", str(_ident(tmp_path)), "--out",
            str(tmp_path / "out")]
    if toml:
        (tmp_path / "rig.toml").write_text(toml)
        argv += ["--config", str(tmp_path / "rig.toml")]
    p = twinrig(*argv)
    with reaped(p):
        _, err = p.communicate(timeout=timeout_s)
    return p.returncode, err, json.loads((tmp_path / "out" / "metrics.json").read_text())


def _verdict(err: str) -> str:
    last = err.strip().splitlines()[-1]
    m = LINE.match(last)
    assert m, err
    return m.group(1)


@pytest.mark.timeout(120)
def test_a_controller_fault_in_lockstep_is_exit_1_with_its_line(tmp_path: Path) -> None:
    code, err, m = _run(tmp_path, "step", "--duration", "2",
                        toml="[controller]\nsync_error_max_m = 0.0002\n")
    assert code == 1
    line = _verdict(err)
    period = m["fault"]["period"]
    assert line == f"incomplete at period {period} of 400: controller FAULT sync error over " \
                   f"its limit", line
    assert 0 < period < 400
    assert m["outcome"] == {"ok": False, "line": line, "child": "controller",
                            "periods_done": period, "periods": 400}
    assert m["cut_short"] is True and m["cut_short_child"] == "controller"
    assert m["completed"] is False and m["exit_codes"]["controller"] == 1


@pytest.mark.timeout(120)
def test_kill_9_of_the_controller_still_writes_metrics(tmp_path: Path) -> None:
    out = tmp_path / "out"
    p = twinrig("experiment", "sine", "--ident", str(_ident(tmp_path)), "--out", str(out))
    with reaped(p):
        pid = None
        deadline = time.monotonic() + 60
        assert p.stderr is not None
        for raw in p.stderr:
            found = re.search(r"controller ready \(pid (\d+)\)", raw)
            if found:
                pid = int(found.group(1))
                break
            assert time.monotonic() < deadline
        assert pid is not None
        trace = out / "trace.csv"
        while not (trace.exists() and trace.read_text().count("\n") > 200):  # running
            assert time.monotonic() < deadline
            time.sleep(0.05)
        os.kill(pid, signal.SIGKILL)
        _, rest = p.communicate(timeout=60)
    assert p.returncode == 1
    line = _verdict(rest)
    m = json.loads((out / "metrics.json").read_text())
    n = m["periods_recorded"]
    assert 200 <= n < 4000  # as far as its trace got (flushed every 100 ms)
    assert line == f"incomplete at period {n} of 4000: controller killed by SIGKILL"
    assert m["cut_short"] is True and m["cut_short_child"] == "controller"
    assert m["exit_codes"]["controller"] == -signal.SIGKILL
    assert m["sync_error"]["max_abs_m"] >= 0.0  # what it recorded, summarised


@pytest.mark.timeout(150)
def test_a_supervisor_fault_mid_run_is_exit_1_with_its_alarm(tmp_path: Path) -> None:
    # the step's rise passes 8 mm about 1.5 s in: the stroke interlock trips in RUNNING
    code, err, m = _run(tmp_path, "step", "--clock", "realtime", "--duration", "2",
                        "--no-opcua", toml="[supervisor.interlocks]\nstroke_limit_m = 0.008\n",
                        timeout_s=140)
    assert code == 1, err
    line = _verdict(err)
    assert re.fullmatch(r"incomplete at period (\d+) of 400: supervisor FAULT "
                        r"STROKE_AX[12]( STROKE_AX[12])?", line), line
    done = int(line.split()[3])
    assert 200 < done < 400
    assert m["supervisor"]["states"][-2:] == ["RUNNING", "FAULT"]
    assert m["outcome"]["child"] == "supervisor" and m["completed"] is False


@pytest.mark.timeout(120)
def test_a_supervisor_that_trips_in_its_start_sequence_ends_the_run_at_once(
        tmp_path: Path) -> None:
    t0 = time.monotonic()
    code, err, m = _run(tmp_path, "step", "--clock", "realtime", "--duration", "2",
                        "--no-opcua", toml="[supervisor]\npressurise_timeout_s = 0.05\n",
                        timeout_s=110)
    wall_s = time.monotonic() - t0
    assert code == 1, err
    assert _verdict(err) == "incomplete at period 0 of 400: supervisor FAULT PRESSURISE_TIMEOUT"
    assert m["supervisor"]["states"] == ["OFF", "PUMP_STARTING", "FAULT"]
    assert m["completed"] is False and m["cut_short"] is True
    # identification is skipped (--ident); start-up, the trip, the stop: seconds, not the
    # ten minutes a controller waiting for RUNNING would hang
    ready = err.index("supervisor ready")
    assert "FAULT" in err[ready:] and wall_s < 60, (wall_s, err)


@pytest.mark.timeout(60)
def test_a_taken_opcua_port_is_one_line_before_anything_starts(tmp_path: Path) -> None:
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        p = twinrig("experiment", "step", "--clock", "realtime", "--duration", "2",
                    "--ident", str(_ident(tmp_path)), "--out", str(tmp_path / "out"),
                    "--opcua-port", str(port))
        with reaped(p):
            _, err = p.communicate(timeout=50)
    assert p.returncode == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"twinrig: error: OPC UA: cannot listen on "
                               f"opc.tcp://127.0.0.1:{port}: "), lines
    assert not (tmp_path / "out").exists()
