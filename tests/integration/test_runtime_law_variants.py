"""The law's comparison variants over the bus are the in-process runs of the same variants.

`twinrig experiment --pid-gains/--mradic-update/--inverse/--hold-band` (emulator
and controller processes, lockstep over Zenoh) against `twinrig.closedloop.run`
with `paramsets.law_variant`: the first second of the trace, bit for bit.
"""

from __future__ import annotations

import json
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from controller.paramsets import law_variant
from runtime.output import read_csv
from twinrig.closedloop import RunResult, RunSpec, run
from twinrig.identification import identify_both

ROOT = Path(__file__).resolve().parents[2]
DURATION_S = 1.0
ROWS = round(DURATION_S / 0.005)
COMPARED = ("y1_m", "y2_m", "y1_true_m", "y2_true_m", "v1_v", "v2_v", "u_e_v", "u_c1_v",
            "u_c2_v", "sync_error_m", "d1_mr", "d1_mrbr", "d2_ml", "d2_mlbl")

# (scenario, sync, inverse, pid_gains, mradic_update, hold_band_v)
VARIANTS = [
    ("step", "pid", "adaptive", "paper", "set", -1.0),
    ("sine", "ladrc", "adaptive", "set", "continuous", -1.0),
    ("sine", "ladrc", "fixed", "set", "set", 0.0),
    ("slope", "ladrc", "none", "set", "stepped", 0.05),
]


@cache
def thetas() -> tuple[tuple[float, ...], tuple[float, ...]]:
    ident = identify_both("physics", 0)  # what `twinrig experiment` identifies
    return ident[1].theta, ident[2].theta


@cache
def inprocess(scenario: str, sync: str, inverse: str, pid_gains: str, mradic_update: str,
              hold_band_v: float) -> RunResult:
    th1, th2 = thetas()
    law = law_variant("tuned", th1, th2, pid_gains=pid_gains, mradic_update=mradic_update,
                      hold_band_v=hold_band_v)
    return run(RunSpec(scenario, sync=sync, inverse=inverse, law=law), th1, th2)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: "-".join(map(str, v)))
def test_lockstep_variant_equals_inprocess(tmp_path: Path,
                                           variant: tuple[str, str, str, str, str, float]
                                           ) -> None:
    scenario, sync, inverse, pid_gains, mradic_update, band = variant
    out = tmp_path / "exp"
    argv = [sys.executable, "-m", "twinrig.cli", "experiment", scenario, "--sync", sync,
            "--inverse", inverse, "--pid-gains", pid_gains, "--mradic-update", mradic_update,
            "--transport", "zenoh", "--clock", "lockstep", "--duration", str(DURATION_S),
            "--out", str(out)]
    if band >= 0.0:
        argv += ["--hold-band", str(band)]
    proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=100)
    assert proc.returncode == 0, proc.stderr
    ref = inprocess(*variant)
    trace = read_csv(out / "trace.csv")
    assert len(trace["t_s"]) == ROWS
    for col in COMPARED:
        np.testing.assert_array_equal(trace[col], ref.trace[col][:ROWS], err_msg=col)
    default = inprocess(scenario, sync, "adaptive", "set", "set", -1.0)
    assert not np.array_equal(default.trace["v1_v"][:ROWS], trace["v1_v"]), \
        "the variant must differ from the default law within the compared rows"
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] and m["inverse"] == inverse and m["sync"] == sync
    assert m["timing"]["ticks"] == ROWS


def test_variants_change_the_law() -> None:
    """Each option reaches the law (a variant equal to the default would prove nothing)."""
    th1, th2 = thetas()
    base = law_variant("tuned", th1, th2)
    assert law_variant("tuned", th1, th2, pid_gains="paper").pid != base.pid
    assert base.mradic.update_mode == "stepped"
    assert law_variant("tuned", th1, th2, mradic_update="continuous").mradic.update_mode \
        == "continuous"
    assert base.hold_band_v == 0.1
    assert law_variant("tuned", th1, th2, hold_band_v=0.0).hold_band_v == 0.0
    assert law_variant("paper", th1, th2, mradic_update="stepped").mradic.update_mode \
        == "stepped"
