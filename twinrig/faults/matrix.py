"""The fault matrix: fault, expected outcome, measured outcome, pass or fail.

Printed row by row as the scenarios run, and written as ``matrix.json`` and
``matrix.md`` (one row per expectation) into the output folder. A
precondition's row (``[pre]``: the fault was applied, the run was cut short)
says ``ok`` or ``UNMET``; the scenario's verdict, on its first row, is
``pass``, ``FAIL`` or ``INVALID`` (a precondition unmet: the scenario did not
run as intended, so its other rows prove nothing either way). Only ``pass``
is a pass. With ``--mutants`` each scenario that declares a ``[mutant]`` (its
protecting link switched off) runs again so; the mutant must FAIL
(``caught``); a mutant that passes marks the scenario ``WEAK``.
"""

from __future__ import annotations

from pathlib import Path

from runtime.output import write_json
from twinrig.faults.measure import Outcome
from twinrig.faults.runner import ScenarioResult

WIDTHS = (26, 40, 44, 12, 5, 7)
#: With mutants: the scenario's row says what its mutant switched off and its verdict.
MUTANT_WIDTH = 9


def _cut(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 1] + "~"


def table_header() -> str:
    names = ("scenario", "fault", "expected", "measured", "", "verdict")
    line = "  ".join(f"{n:{w}s}" for n, w in zip(names, WIDTHS, strict=True))
    return line.rstrip() + "\n" + "-" * (sum(WIDTHS) + 2 * (len(WIDTHS) - 1))


def _result(o: Outcome) -> str:
    if o.expectation.precondition:
        return "ok" if o.passed else "UNMET"
    return "pass" if o.passed else "FAIL"


def rows(res: ScenarioResult) -> list[tuple[str, str, str, str, str, str]]:
    sc = res.scenario
    if res.error:
        return [(sc.name, sc.fault_text(), "the run completes", res.error, "FAIL", "FAIL")]
    out = []
    for i, o in enumerate(res.outcomes):
        pre = "[pre] " if o.expectation.precondition else ""
        first = i == 0
        out.append((sc.name if first else "", sc.fault_text() if first else "",
                    pre + o.expectation.text(), o.measured_text(), _result(o),
                    res.verdict if first else ""))
    return out


def print_row(res: ScenarioResult) -> None:
    for r in rows(res):
        print("  ".join(f"{_cut(v, w):{w}s}" for v, w in zip(r, WIDTHS, strict=True)).rstrip(),
              flush=True)


def mutant_row(res: ScenarioResult) -> str:
    sc = res.scenario
    link = sc.mutant.link if sc.mutant else ""
    m = res.mutant
    failed = [] if m is None else [o.expectation.text() for o in m.outcomes if not o.passed]
    why = m.error if m is not None and m.error else ", ".join(failed[:2])
    return f"{'':26s}  mutant: {link} off -> {res.mutant_verdict}" + (f" ({why})" if why else "")


def mutants_ok(results: list[ScenarioResult]) -> bool:
    """Every mutant that ran was caught."""
    return all(r.mutant_verdict in ("-", "caught") for r in results)


def print_summary(results: list[ScenarioResult], wall_s: float, out: Path) -> None:
    passed = sum(r.passed for r in results)
    invalid = sum(r.invalid for r in results)
    extra = (f", {invalid} INVALID (a precondition unmet: not run as intended)"
             if invalid else "")
    ran = [r for r in results if r.mutant is not None]
    if ran:
        caught = sum(r.mutant_verdict == "caught" for r in ran)
        extra += f"; {caught} of {len(ran)} mutants caught"
        weak = [r.scenario.name for r in ran if r.mutant_verdict != "caught"]
        if weak:
            extra += f" (not: {', '.join(weak)})"
    print(f"\n{passed} of {len(results)} scenarios passed{extra} in {wall_s:.0f} s; "
          f"per-scenario results under {out}/<scenario>/ (fault_report.json, metrics.json, "
          f"trace.csv, events_*.jsonl)", flush=True)


def write_matrix(out: Path, results: list[ScenarioResult]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "matrix.json", {"scenarios": [r.as_json() for r in results],
                                     "mutants_caught": sum(r.mutant_verdict == "caught"
                                                           for r in results),
                                     "mutants_run": sum(r.mutant is not None for r in results),
                                     "passed": sum(r.passed for r in results),
                                     "invalid": sum(r.invalid for r in results),
                                     "total": len(results)})
    lines = ["| scenario | fault | expected | measured | result | verdict | mutant |",
             "|---|---|---|---|---|---|---|"]
    for res in results:
        for i, r in enumerate(rows(res)):
            mut = ""
            if i == 0 and res.scenario.mutant is not None:
                mut = f"{res.scenario.mutant.link} off: {res.mutant_verdict}"
            lines.append("| " + " | ".join(v.replace("|", "/") for v in (*r, mut)) + " |")
    (out / "matrix.md").write_text("\n".join(lines) + "\n")
