"""`twinrig paper` over the bus (the default: zenoh, lockstep) is the in-process suite.

A reduced suite (``--params tuned --duration 1``: every run of the list,
variants included, cut to its first second): the Figure 15 table, every
run's metrics and the report equal `--transport inprocess` bit for bit
(only the transport labels and the report's wall-clock line differ).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from twinrig.experiments import paper_runs

ROOT = Path(__file__).resolve().parents[2]
LABELS = ("transport", "clock")  # what differs by construction


def _paper(out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, "-m", "twinrig.cli", "paper", "--params", "tuned", "--duration",
            "1.0", "--out", str(out), *extra]
    return subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=280)


@pytest.mark.timeout(300)
def test_reduced_bus_paper_equals_inprocess(tmp_path: Path) -> None:
    bus = _paper(tmp_path / "bus")
    assert bus.returncode == 0, bus.stderr
    inproc = _paper(tmp_path / "inprocess", "--transport", "inprocess")
    assert inproc.returncode == 0, inproc.stderr
    b = json.loads((tmp_path / "bus" / "summary.json").read_text())
    i = json.loads((tmp_path / "inprocess" / "summary.json").read_text())
    assert b["transport"] == "zenoh (lockstep)" and i["transport"] == "inprocess"
    assert b["figure15"] == i["figure15"]  # bit for bit
    names = [r.name for r in paper_runs(("tuned",))]
    assert list(b["runs"]["tuned"]) == list(i["runs"]["tuned"]) == names
    for name in names:  # the variants too (paper-gain PID-SC, continuous, fixed/no inverse)
        mb, mi = b["runs"]["tuned"][name], i["runs"]["tuned"][name]
        for key, value in mi.items():
            if key not in LABELS:
                assert mb[key] == value, (name, key)
        assert mb["timing"]["ticks"] == 200 and mb["completed"]
    # the printed table and the report: the same lines but the wall-clock one
    assert bus.stdout.split("\nreport:")[0] == inproc.stdout.split("\nreport:")[0]
    rb = (tmp_path / "bus" / "report.md").read_text().splitlines()
    ri = (tmp_path / "inprocess" / "report.md").read_text().splitlines()
    differ = [k for k, (x, y) in enumerate(zip(rb, ri, strict=True)) if x != y]
    assert len(differ) == 1 and "simulated in" in rb[differ[0]]
    # one progress line per finished run, with its time
    done = [ln for ln in bus.stderr.splitlines() if " done: tuned " in ln]
    assert len(done) == len(names) and all(" s in " in ln for ln in done)


def test_paper_options_are_one_line_errors() -> None:
    for argv in (["--transport", "zenoh?listen=tcp/127.0.0.1:1", "--jobs", "2"],
                 ["--listen", "tcp/127.0.0.1:1", "--jobs", "2"], ["--duration", "0"],
                 ["--jobs", "0"], ["--transport", "virtual"]):
        p = subprocess.run([sys.executable, "-m", "twinrig.cli", "paper", *argv, "--out",
                            "/tmp/unused-twinrig-paper"], cwd=ROOT, capture_output=True,
                           text=True, timeout=60)
        assert p.returncode == 2, (argv, p.stderr)
        assert p.stderr.count("\n") == 1, (argv, p.stderr)
