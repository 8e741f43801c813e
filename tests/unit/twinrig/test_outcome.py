"""How a run ended, from what it left (metrics, exit codes, the supervisor's events):
``twinrig.orchestration.results.judge``."""

from __future__ import annotations

from typing import Any

import pytest

from twinrig.orchestration.results import exit_text, judge

DONE = {"completed": True, "timing": {"ticks": 4000, "missed_periods": 0}}
SEQ = [{"state": s, "tripped": [], "alarms": []} for s in
       ("OFF", "PUMP_STARTING", "PRESSURISED", "READY", "RUNNING", "STOPPING", "OFF")]
TRIPPED = [*SEQ[:5], {"state": "FAULT", "tripped": ["AMP_FEEDBACK_AX1"],
                      "alarms": ["AMP_FEEDBACK_AX1"]}]


@pytest.mark.parametrize(("m", "codes", "failure", "events", "ok", "line", "child"), [
    (DONE, {"controller": 0, "emulator": 0}, "", None, True, "completed", ""),
    (DONE, {"controller": 0, "emulator": 0, "supervisor": 0}, "", SEQ, True, "completed", ""),
    ({"completed": False, "stop_reason": "the supervisor left RUNNING",
      "timing": {"ticks": 920, "missed_periods": 4}},
     {"controller": 0, "emulator": 0, "supervisor": 0}, "", TRIPPED, False,
     "incomplete at period 924 of 4000: supervisor FAULT AMP_FEEDBACK_AX1", "supervisor"),
    ({"completed": False, "timing": {"ticks": 4000, "missed_periods": 0},
      "fault": {"period": 1234, "names": ["decode errors"]}},
     {"controller": 1, "emulator": 0}, "controller exited with code 1", None, False,
     "incomplete at period 1234 of 4000: controller FAULT decode errors", "controller"),
    ({"completed": False, "cut_short": True, "periods_recorded": 2115},
     {"controller": -9, "emulator": 0}, "controller exited with code -9", None, False,
     "incomplete at period 2115 of 4000: controller killed by SIGKILL", "controller"),
    (DONE, {"controller": 0, "emulator": 3}, "", None, False,
     "completed, then emulator exit code 3", "emulator"),
    ({"completed": False, "duration_s": 0.0},
     {"controller": 130, "emulator": 0, "supervisor": 0},
     "the supervisor did not reach RUNNING within 20 s (state PRESSURISED, phase -)", SEQ[:3],
     False, "incomplete at period 0 of 4000: the supervisor did not reach RUNNING", ""),
    ({**DONE, "approach": {"periods": 100}}, {"controller": 0}, "", None, True, "completed", ""),
])
def test_judge(m: dict[str, Any], codes: dict[str, int | None], failure: str,
               events: list[dict[str, Any]] | None, ok: bool, line: str, child: str) -> None:
    v = judge(m, 4000, codes, failure, events)
    assert v["ok"] is ok
    assert v["line"].startswith(line), v["line"]
    assert v["child"] == child


def test_a_fault_the_supervisor_saw_is_the_controller_s() -> None:
    m = {"completed": False, "timing": {"ticks": 600, "missed_periods": 0},
         "fault": {"period": 580, "names": ["samples stale"]}}
    events = [*SEQ[:5], {"state": "FAULT", "tripped": ["CONTROLLER_FAULT"],
                         "alarms": ["CONTROLLER_FAULT"]}]
    v = judge(m, 4000, {"controller": 1, "supervisor": 0}, "", events)
    assert v["line"] == "incomplete at period 580 of 4000: controller FAULT samples stale"
    assert v["child"] == "controller"


def test_the_approach_counts_in_the_periods() -> None:
    m = {"completed": False, "approach": {"periods": 60},
         "timing": {"ticks": 30, "missed_periods": 0}, "stop_reason": "stopped (signal)"}
    assert judge(m, 400, {"controller": 0}, "")["line"] == \
        "incomplete at period 30 of 460: stopped (signal)"


@pytest.mark.parametrize(("code", "text"), [(3, "exit code 3"), (-9, "killed by SIGKILL"),
                                            (-15, "killed by SIGTERM")])
def test_exit_text(code: int, text: str) -> None:
    assert exit_text(code) == text
