"""The disturbance study: the disturbance acts only from its start, and the
response is the disturbed run less the clean one."""

from __future__ import annotations

import numpy as np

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
