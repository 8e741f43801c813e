"""The report's table against the paper's absolute statements: numbers from the runs."""

from __future__ import annotations

from typing import Any

from twinrig.report import absolute_markdown


def _m(sync_max: float, track_max: float) -> dict[str, Any]:
    return {"sync_error": {"max_abs_m": sync_max},
            "tracking_error": {"axis1": {"max_abs_m": track_max},
                               "axis2": {"max_abs_m": track_max / 2}}}


def test_each_statement_is_judged_by_the_run() -> None:
    runs = {"sine_ladrc": {"tracking_error_after_15s_max_abs_m": {"axis1": 1e-3, "axis2": 3e-3}},
            "slope_none": _m(4e-3, 2e-3), "slope_pid": _m(2.9e-3, 2e-3),
            "slope_ladrc": _m(1e-3, 2.6e-3)}
    row = {"max_abs_m": 1.0, "mean_abs_m": 1.0, "std_abs_m": 1.0}
    tab = {"slope": {"none": {k: 2.0 for k in row}, "pid": {k: 1.25 for k in row},
                     "ladrc": row}}
    text = absolute_markdown(tab, runs)
    assert "after ~15 s | max 3.00 mm (both axes, MRADIC) | no |" in text
    assert "slope: tracking error within +-2.5 mm | max 2.60 mm (LADRC-SC run) | no |" in text
    assert "(W-SC) | max 4.00 mm | no |" in text
    assert "(PID-SC) | max 2.90 mm | yes |" in text
    assert "(LADRC-SC) | max 1.00 mm | yes |" in text
    assert "slope sync accuracy improved by 35.7 %" in text
    assert "against W-SC: M_e 50.0 %, mean of the three 50.0 %; against PID-SC: mean 20.0 %" in text
    assert "step" not in text  # no step runs, no step row
