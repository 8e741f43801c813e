"""The shipped fault matrix: every scenario of twinrig/faults/scenarios runs across the
processes and meets its expectations (lockstep where timing does not matter, realtime
where it does). One test per scenario, so a failure names it and shows its row."""

from __future__ import annotations

from pathlib import Path

import pytest

from twinrig.faults.matrix import rows
from twinrig.faults.runner import run_scenario
from twinrig.faults.spec import ScenarioSet, load_scenario

SHIPPED = ScenarioSet()


def test_the_matrix_has_at_least_twenty_scenarios_of_every_kind() -> None:
    scenarios = [load_scenario(p) for p in SHIPPED.paths()]
    assert len(scenarios) >= 20
    kinds = {s.category for s in scenarios}
    assert kinds == {"bus", "plant", "process"}
    assert {s.run.clock for s in scenarios} == {"lockstep", "realtime"}


#: Longer runs (the tick wrap's 340 s) are left to `make bench` (fault_matrix).
SUITE = [n for n in SHIPPED.names() if load_scenario(SHIPPED.find(n)).run.duration_s <= 60.0]


@pytest.mark.timeout(180)
@pytest.mark.parametrize("name", SUITE)
def test_scenario_meets_its_expectations(name: str, tmp_path: Path) -> None:
    sc = load_scenario(SHIPPED.find(name))
    with (tmp_path / "faults.log").open("w") as log:
        res = run_scenario(sc, tmp_path / name, log=log)
    table = "\n".join("  ".join(r) for r in rows(res))
    assert res.passed, f"{name}:\n{table}\n(log: {(tmp_path / 'faults.log').read_text()[-2000:]})"
    # the report on disk says the same
    import json

    report = json.loads((tmp_path / name / "fault_report.json").read_text())
    assert report["passed"] is True
    assert len(report["expectations"]) == len(sc.expect)


LOCKSTEP_MUTANTS = [n for n in SUITE
                    if (s := load_scenario(SHIPPED.find(n))).mutant is not None
                    and s.run.clock == "lockstep"]


def test_one_scenario_runs_past_the_tick_wrap() -> None:
    """65536 periods of 5 ms: the 16-bit TICK_LO of the commands wraps."""
    long = [load_scenario(p) for p in SHIPPED.paths()]
    assert any(s.run.duration_s > 65536 * 0.005 for s in long)


def test_most_scenarios_declare_a_mutant() -> None:
    scenarios = [load_scenario(p) for p in SHIPPED.paths()]
    assert sum(s.mutant is not None for s in scenarios) >= 20
    assert len(LOCKSTEP_MUTANTS) >= 6


@pytest.mark.timeout(180)
@pytest.mark.parametrize("name", LOCKSTEP_MUTANTS)
def test_the_lockstep_mutant_fails(name: str, tmp_path: Path) -> None:
    """The scenario with its protecting link off must fail its expectations (the
    realtime mutants: `twinrig faults --matrix --mutants`, in `make bench`)."""
    from twinrig.faults.runner import ScenarioResult, run_mutant

    sc = load_scenario(SHIPPED.find(name))
    with (tmp_path / "faults.log").open("w") as log:
        res = run_mutant(ScenarioResult(sc, tmp_path / name), log=log)
    assert res.mutant is not None
    table = "\n".join("  ".join(r) for r in rows(res.mutant))
    assert res.mutant_verdict == "caught", f"{name}: the mutant passes:\n{table}"
