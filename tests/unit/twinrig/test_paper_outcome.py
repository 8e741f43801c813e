"""`twinrig paper` over the bus stops at the first run that did not complete and says
which run and why (exit 1), instead of a table of runs that did not happen. The
runs are stand-ins (what ``run_experiment`` returns); the suite's loop is real."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from paper.arx import TABLE1_G1
from runtime.common import RuntimeFailure
from twinrig import experiments

LINE = "incomplete at period 924 of 2400: supervisor FAULT AMP_FEEDBACK_AX1"


@dataclass
class Ident:
    theta: tuple[float, ...] = tuple(TABLE1_G1)

    def as_json(self) -> dict[str, Any]:
        return {"theta": list(self.theta)}


def fake_run(cfg: Any, folder: Path, **kw: Any) -> dict[str, Any]:
    bad = cfg.controller.scenario == "step" and cfg.controller.sync == "pid"
    return {"outcome": {"ok": not bad, "line": LINE if bad else "completed"},
            "duration_s": 1.0, "timing": {"x_realtime": 1.0}}


def test_the_first_run_that_did_not_complete_ends_the_suite(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(experiments, "identify_both", lambda plant, seed, **kw: {1: Ident(),
                                                                            2: Ident()})
    monkeypatch.setattr(experiments, "_closed_json", lambda *a: {})
    monkeypatch.setattr(experiments, "run_experiment", fake_run)  # the forked worker's too
    with pytest.raises(RuntimeFailure) as exc:
        experiments.run_paper_bus(tmp_path, param_sets=("tuned",), jobs=1, launcher="exec",
                                  progress=lambda msg: None)
    where = exc.value.args[0]
    assert where.startswith("tuned/step_pid") and LINE in where, where
