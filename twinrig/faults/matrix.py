"""The fault matrix: fault, expected outcome, measured outcome, pass or fail.

Printed row by row as the scenarios run, and written as ``matrix.json`` and
``matrix.md`` (one row per expectation) into the output folder.
"""

from __future__ import annotations

from pathlib import Path

from runtime.output import write_json
from twinrig.faults.runner import ScenarioResult

WIDTHS = (26, 40, 44, 12, 4)


def _cut(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 1] + "~"


def table_header() -> str:
    names = ("scenario", "fault", "expected", "measured", "")
    line = "  ".join(f"{n:{w}s}" for n, w in zip(names, WIDTHS, strict=True))
    return line.rstrip() + "\n" + "-" * (sum(WIDTHS) + 2 * (len(WIDTHS) - 1))


def rows(res: ScenarioResult) -> list[tuple[str, str, str, str, str]]:
    sc = res.scenario
    if res.error:
        return [(sc.name, sc.fault_text(), "the run completes", res.error, "FAIL")]
    out = []
    for i, o in enumerate(res.outcomes):
        out.append((sc.name if i == 0 else "", sc.fault_text() if i == 0 else "",
                    o.expectation.text(), o.measured_text(), "pass" if o.passed else "FAIL"))
    return out


def print_row(res: ScenarioResult) -> None:
    for r in rows(res):
        print("  ".join(f"{_cut(v, w):{w}s}" for v, w in zip(r, WIDTHS, strict=True)).rstrip(),
              flush=True)


def print_summary(results: list[ScenarioResult], wall_s: float, out: Path) -> None:
    passed = sum(r.passed for r in results)
    print(f"\n{passed} of {len(results)} scenarios passed in {wall_s:.0f} s; "
          f"per-scenario results under {out}/<scenario>/ (fault_report.json, metrics.json, "
          f"trace.csv, events_*.jsonl)", flush=True)


def write_matrix(out: Path, results: list[ScenarioResult]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "matrix.json", {"scenarios": [r.as_json() for r in results],
                                     "passed": sum(r.passed for r in results),
                                     "total": len(results)})
    lines = ["| scenario | fault | expected | measured | result |", "|---|---|---|---|---|"]
    for res in results:
        for r in rows(res):
            lines.append("| " + " | ".join(v.replace("|", "/") for v in r) + " |")
    (out / "matrix.md").write_text("\n".join(lines) + "\n")
