"""`twinrig experiment` stops everything when a child dies or on Ctrl-C; no orphans.

Each case runs with both launchers: children exec'd as fresh interpreters, and
forked from the warm fork server (what `twinrig paper` uses)."""

from __future__ import annotations

import json
import re
import signal
import time
from pathlib import Path

import pytest

from paper.arx import TABLE1_G1, TABLE1_G2
from tests.integration.runtime_helpers import alive, read_until, reaped, twinrig

LAUNCHERS = pytest.mark.parametrize("launcher", ["exec", "fork"])


def _start(tmp_path: Path, launcher: str) -> tuple:
    ident = tmp_path / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    p = twinrig("experiment", "sine", "--clock", "realtime", "--duration", "60",
                "--ident", str(ident), "--out", str(tmp_path / "out"), "--launcher", launcher,
                "--no-opcua")
    pids = {}
    for _ in range(2):
        line = read_until(p, "[experiment]", 60, "stderr")
        while "ready (pid" not in line:
            line = read_until(p, "[experiment]", 60, "stderr")
        name, pid = re.match(r"\[experiment\] (\w+) ready \(pid (\d+)\)", line).groups()
        pids[name] = int(pid)
    return p, pids


def _gone(pids: dict[str, int], within_s: float = 5.0) -> bool:
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        if not any(alive(pid) for pid in pids.values()):
            return True
        time.sleep(0.05)
    return False


def _descendants(pid: int) -> set[int]:
    """Every process below ``pid`` now (children of children included)."""
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(") ", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    found: set[int] = set()
    frontier = {pid}
    while frontier:
        frontier = {c for c, pp in parent.items() if pp in frontier} - found
        found |= frontier
    return found


@pytest.mark.timeout(90)
@LAUNCHERS
@pytest.mark.parametrize("victim", ["emulator", "controller"])
def test_a_crashed_child_stops_the_other_and_fails_clearly(tmp_path: Path, victim: str,
                                                           launcher: str) -> None:
    p, pids = _start(tmp_path, launcher)
    with reaped(p):
        time.sleep(0.5)
        import os

        os.kill(pids[victim], signal.SIGKILL)
        _, err = p.communicate(timeout=30)
        assert p.returncode == 1
        last = err.strip().splitlines()[-1]
        assert last.startswith("twinrig experiment: error: ")
        assert f"{victim} killed by SIGKILL" in last, last
        assert "Traceback" not in err
        assert _gone(pids), "no orphans"
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())  # written whatever died
    assert m["cut_short"] is True and m["cut_short_child"] == victim
    assert m["exit_codes"][victim] == -signal.SIGKILL


@pytest.mark.timeout(90)
@LAUNCHERS
def test_ctrl_c_stops_both_children_and_keeps_partial_results(tmp_path: Path,
                                                              launcher: str) -> None:
    p, pids = _start(tmp_path, launcher)
    with reaped(p):
        # realtime runs are sequenced by the supervisor: wait for the first periods
        trace = tmp_path / "out" / "trace.csv"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (
                not trace.exists() or len(trace.read_text().splitlines()) < 3):
            time.sleep(0.1)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
        assert p.returncode == 130, err
        assert "interrupted" in err.strip().splitlines()[-1]
        assert _gone(pids)
        m = json.loads((tmp_path / "out" / "metrics.json").read_text())
        assert m["completed"] is False and m["timing"]["ticks"] > 0


@pytest.mark.timeout(30)
def test_virtual_transport_is_refused_for_processes(tmp_path: Path) -> None:
    p = twinrig("experiment", "step", "--transport", "virtual", "--out", str(tmp_path))
    with reaped(p):
        _, err = p.communicate(timeout=25)
    assert p.returncode == 2
    assert err.count("\n") == 1 and "virtual" in err and "cannot connect separate processes" in err


@pytest.mark.timeout(90)
@LAUNCHERS
def test_killed_orchestrator_takes_its_children_along(tmp_path: Path, launcher: str) -> None:
    p, pids = _start(tmp_path, launcher)
    with reaped(p):
        below = _descendants(p.pid)  # the fork server (fork) and its children too
        assert set(pids.values()) <= below
        # no handler runs: PR_SET_PDEATHSIG (exec) or the pidfd watch (fork) does the work
        p.send_signal(signal.SIGKILL)
        p.wait(10)
        assert _gone(pids, within_s=15.0), "children outlived the orchestrator"
        assert _gone({str(pid): pid for pid in below}, within_s=15.0), "a helper outlived it"
