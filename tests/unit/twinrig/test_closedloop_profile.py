"""A profile file in the closed loop (lockstep, the controller core against the emulated
rig, as `twinrig controller` runs it over the bus bit for bit): a staircase with a ramp,
common to both axes and one per axis, tracked within what the built-in step gets."""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from controller.paramsets import law_base
from runtime.plots import plot_run
from twinrig.closedloop import RunResult, RunSpec, run
from twinrig.identification import identify_axis

#: 20 mm, a 40 mm step at 1 s, a 20 mm/s ramp 4..6 s to 100 mm, a 20 mm step down at 8 s
STAIRS = ("t [ms], r [mm]\n0, 20\n1000, 20\n1001, 60\n4000, 60\n6000, 100\n8000, 100\n"
          "8001, 80\n11000, 80\n")
#: the same with axis 2 10 mm lower from the first step to the ramp's end
STAIRS_PER_AXIS = ("t [ms], r1 [mm], r2 [mm]\n0, 20, 20\n1000, 20, 20\n1001, 60, 50\n"
                   "4000, 60, 50\n6000, 100, 90\n8000, 100, 90\n8001, 80, 80\n11000, 80, 80\n")
INDEXES = ("max_abs_m", "mean_abs_m", "std_abs_m")
WITHIN = 1.5  # each index at most this times the built-in step's


@cache
def _thetas() -> tuple[tuple[float, ...], tuple[float, ...]]:
    return identify_axis(1, "physics").theta, identify_axis(2, "physics").theta


def _run(scenario: str, profile: str = "") -> RunResult:
    th1, th2 = _thetas()
    spec = RunSpec(scenario, sync="ladrc", law=law_base("tuned", th1, th2), profile=profile)
    return run(spec, th1, th2)


@cache
def _step() -> dict[str, Any]:
    return _run("step").metrics


def _held(res: RunResult, t_from: float, t_to: float, levels_m: tuple[float, float]) -> float:
    tr = res.trace
    w = (tr["t_s"] >= t_from) & (tr["t_s"] < t_to)
    return float(max(np.max(np.abs(tr["y1_true_m"][w] - levels_m[0])),
                     np.max(np.abs(tr["y2_true_m"][w] - levels_m[1]))))


@pytest.mark.parametrize(("text", "offset_m"), [(STAIRS, 0.0), (STAIRS_PER_AXIS, 0.010)])
def test_a_staircase_with_a_ramp_tracks_as_the_built_in_step(tmp_path: Path, text: str,
                                                             offset_m: float) -> None:
    path = tmp_path / "stairs.csv"
    path.write_text(text)
    res = _run("file", str(path))
    m, ref = res.metrics, _step()
    assert m["scenario"] == "file" and m["profile"] == str(path) and m["td"] is True
    assert m["duration_s"] == 11.0 and m["per_axis_reference"] is (offset_m > 0.0)
    for axis in ("axis1", "axis2"):
        for k in INDEXES:
            got, base = m["tracking_error"][axis][k], ref["tracking_error"][axis][k]
            assert got <= WITHIN * base, (axis, k, got, base)
    for k in INDEXES:  # per axis: the deviation from the commanded 10 mm
        assert m["sync_error"][k] <= WITHIN * ref["sync_error"][k], (k, m["sync_error"], ref)
    # the rods themselves (the emulator's truth) on each level
    assert _held(res, 3.5, 4.0, (0.060, 0.060 - offset_m)) < 3e-4
    assert _held(res, 7.5, 8.0, (0.100, 0.100 - offset_m)) < 3e-4
    assert _held(res, 10.5, 11.0, (0.080, 0.080)) < 3e-4
    tr = res.trace
    r2 = np.interp(tr["t_s"], [0, 1, 1.001, 4, 6, 8, 8.001, 11],
                   np.array([20, 20, 50, 50, 90, 90, 80, 80]) * 1e-3 + (
                       0.0 if offset_m else np.array([0, 0, 10, 10, 10, 10, 0, 0]) * 1e-3))
    np.testing.assert_allclose(tr["r2_m"], r2, atol=1e-9)  # the file's axis 2, interpolated
    png = plot_run(tr, "stairs", tmp_path / "run.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
