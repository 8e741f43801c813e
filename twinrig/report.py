"""The Figure 15 table (printed) and the markdown / HTML report of `twinrig paper`."""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

from controller.metrics import reduction_percent

#: The paper's LADRC-SC reductions against PID-SC (Figure 15), % of M_e, mu_e, sigma_e.
PAPER_REDUCTION_VS_PID = {"step": (22.22, 24.24, 12.96), "slope": (25.00, 20.69, 11.36)}
INDEXES = ("max_abs_m", "mean_abs_m", "std_abs_m")
INDEX_LABELS = ("M_e", "mu_e", "sigma_e")


def reductions(tab: dict[str, dict[str, float]], against: str) -> tuple[float, ...]:
    return tuple(reduction_percent(tab[against][k], tab["ladrc"][k]) for k in INDEXES)


def figure15_markdown(tab: dict[str, dict[str, dict[str, float]]]) -> str:
    lines = [
        "| signal | index | W-SC [mm] | PID-SC [mm] | LADRC-SC [mm] | LADRC vs PID | "
        "paper vs PID | LADRC vs W-SC |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for scen, rows in tab.items():
        vs_pid = reductions(rows, "pid")
        vs_none = reductions(rows, "none")
        for j, (k, lab) in enumerate(zip(INDEXES, INDEX_LABELS, strict=True)):
            lines.append(
                f"| {scen} | {lab} | {rows['none'][k] * 1e3:.3f} | {rows['pid'][k] * 1e3:.3f} | "
                f"{rows['ladrc'][k] * 1e3:.3f} | {vs_pid[j]:+.1f} % | "
                f"{PAPER_REDUCTION_VS_PID[scen][j]:+.2f} % | {vs_none[j]:+.1f} % |"
            )
    return "\n".join(lines)


def equal_strength_markdown(tab: dict[str, dict[str, dict[str, float]]],
                            runs: dict[str, Any]) -> str:
    """LADRC-SC against PID-SC with LADRC-SC's own equivalent PI gains (the
    ``pid_equal`` runs), with the price: valve reversals of both axes."""
    lines = [
        "| signal | index | PID-SC, set's gains [mm] | PID-SC, LADRC's PI [mm] | "
        "LADRC-SC [mm] | LADRC vs equal PID |",
        "|---|---|---|---|---|---|",
    ]
    for scen, rows in tab.items():
        if "pid_equal" not in rows:
            continue
        vs_equal = reductions(rows, "pid_equal")
        for j, (k, lab) in enumerate(zip(INDEXES, INDEX_LABELS, strict=True)):
            lines.append(
                f"| {scen} | {lab} | {rows['pid'][k] * 1e3:.3f} | "
                f"{rows['pid_equal'][k] * 1e3:.3f} | {rows['ladrc'][k] * 1e3:.3f} | "
                f"{vs_equal[j]:+.1f} % |"
            )
        rev = {s: sum(runs[f"{scen}_{s}"]["valve_reversals"].values())
               for s in ("pid", "pid_equal", "ladrc")}
        lines.append(f"| {scen} | valve reversals (both axes) | {rev['pid']} | "
                     f"{rev['pid_equal']} | {rev['ladrc']} | |")
    return "\n".join(lines)


#: The paper's absolute statements (Sections 5.2-5.3 and the conclusion).
PAPER_SINE_TRACKING_M = 2.5e-3  # within +-2.5 mm after about 15 s
PAPER_SLOPE_TRACKING_M = 2.5e-3  # "it can remain within +-2.5 mm"
PAPER_SLOPE_SYNC_M = 3.0e-3  # "within +-3 mm during the entire motion"
PAPER_CONCLUSION_PERCENT = {"step": 34.4, "slope": 35.7}  # "improved by", baseline not said


def absolute_markdown(tab: dict[str, dict[str, dict[str, float]]], runs: dict[str, Any]) -> str:
    """This rig's numbers beside the paper's absolute statements."""
    def worst(m: dict[str, Any], key: str) -> float:
        return max(float(m[key]["axis1"]["max_abs_m"]), float(m[key]["axis2"]["max_abs_m"]))

    lines = ["| the paper says | here | holds |", "|---|---|---|"]
    sine = runs.get("sine_ladrc", {}).get("tracking_error_after_15s_max_abs_m")
    if sine:
        here = max(sine.values())
        lines.append(f"| sine: tracking error within +-2.5 mm after ~15 s | max {here * 1e3:.2f} "
                     f"mm (both axes, MRADIC) | {_holds(here <= PAPER_SINE_TRACKING_M)} |")
    if "slope_ladrc" in runs:
        track = worst(runs["slope_ladrc"], "tracking_error")
        lines.append(f"| slope: tracking error within +-2.5 mm | max {track * 1e3:.2f} mm "
                     f"(LADRC-SC run) | {_holds(track <= PAPER_SLOPE_TRACKING_M)} |")
        for sync, label in (("none", "W-SC"), ("pid", "PID-SC"), ("ladrc", "LADRC-SC")):
            m = runs.get(f"slope_{sync}")
            if m:
                e = float(m["sync_error"]["max_abs_m"])
                lines.append(f"| slope: sync error within +-3 mm ({label}) | max {e * 1e3:.2f} mm "
                             f"| {_holds(e <= PAPER_SLOPE_SYNC_M)} |")
    for scen, paper in PAPER_CONCLUSION_PERCENT.items():
        if scen not in tab:
            continue
        vs_none = reductions(tab[scen], "none")
        vs_pid = reductions(tab[scen], "pid")
        lines.append(
            f"| conclusion: {scen} sync accuracy improved by {paper:g} % (baseline not said; "
            f"Figure 15's reductions against PID-SC average "
            f"{sum(PAPER_REDUCTION_VS_PID[scen]) / 3:.1f} %) | reduction against W-SC: M_e "
            f"{vs_none[0]:.1f} %, mean of the three {sum(vs_none) / 3:.1f} %; against "
            f"PID-SC: mean {sum(vs_pid) / 3:.1f} % | - |")
    return "\n".join(lines)


def _holds(ok: bool) -> str:
    return "yes" if ok else "no"


def print_tables(result: dict[str, Any]) -> None:
    for ps, tab in result["figure15"].items():
        print(
            f"\nFigure 15 on the emulated rig, {ps} parameters (sync error y1 - y2; "
            "reduction = how much lower LADRC-SC is):"
        )
        print(figure15_markdown(tab))
        if any("pid_equal" in rows for rows in tab.values()):
            print(f"\nEqual strength, {ps} parameters: PID-SC with LADRC-SC's equivalent PI "
                  "gains (controller.ladrc.equivalent_pi):")
            print(equal_strength_markdown(tab, result["runs"][ps]))


def write_report(out: Path, result: dict[str, Any], extra: list[str] | None = None) -> None:
    """report.md and report.html; ``extra``: more markdown lines at the end (the study's)."""
    md = _header_md(result)
    for ps, tab in result["figure15"].items():
        md += _parameter_set_md(ps, tab, result["runs"][ps])
    write_markdown_page(out, [*md, *(extra or [])])


def write_markdown_page(out: Path, md: list[str], name: str = "report") -> None:
    """``name``.md and its HTML (this module's markdown subset) in ``out``."""
    text = "\n".join(md) + "\n"
    (out / f"{name}.md").write_text(text)
    (out / f"{name}.html").write_text(_html(text))


def _header_md(result: dict[str, Any]) -> list[str]:
    """The report's title, the suite's speed and the identified models."""
    md = [
        f"# twinrig: the paper's Section 5 on the emulated rig ({result['plant']} plant, "
        f"seed {result['seed']})",
        "",
        f"{result['simulated_s']:.0f} s simulated in {result['wall_s']:.1f} s "
        f"({result['x_realtime']:.0f}x real time, wall clock, "
        f"{result['workers']} worker process(es)); "
        f"transport: {result.get('transport', 'inprocess')}, DAQ in the loop.",
        "",
        "## Identification (FFRLS, 7 V step, Section 2.3)",
        "",
    ]
    for a in (1, 2):
        ident = result["identified"][f"axis{a}"]
        th = ", ".join(f"{x:.4g}" for x in ident["theta"])
        md.append(
            f"- axis {a}: fit {ident['fit_percent']:.2f} % (paper: 98.9 / 98.84 %), theta = [{th}]"
        )
    closed = result.get("identified_closed")
    if closed:
        md += [
            "",
            "The step identifies one branch of the dead-zone and, through the 12-bit ADC, "
            "biased fast poles. The closed-loop identification (`twinrig identify "
            "--excitation closed`: random levels kept in stroke by the measured position, an "
            "output-error fit after the FFRLS, a held-out record from another seed, "
            "break-points from a staircase) on the same rig; the runs below use the step's "
            "model, as the paper does:",
            "",
        ]
        for a in (1, 2):
            v = closed[f"axis{a}"]["validation"]
            bp, st = v["breakpoints_v"], v["staircase_breakpoints_v"]
            md.append(
                f"- axis {a}: held-out free-run fit {v['held_out_fit_percent']:.2f} % (FFRLS "
                f"alone {v['ffrls_held_out_fit_percent']:.2f} %), "
                f"{v['k_step_horizon_s'] * 1e3:.0f} ms-ahead fit "
                f"{v['held_out_k_step_fit_percent']:.2f} %, velocity gain "
                f"{v['velocity_gain_m_s_v']:.5g} (m/s)/V, break-points {st[0]:.3f} / "
                f"{st[1]:.3f} V (staircase), {bp[0]:.3f} / {bp[1]:.3f} V (output error)")
    return md


def _parameter_set_md(ps: str, tab: dict[str, Any], runs: dict[str, Any]) -> list[str]:
    """One parameter set's section: the sine, Figure 15, the update-mode table, plots."""
    md = [
        "",
        f"## {ps} parameters",
        "",
        "### Sinusoidal tracking with MRADIC (Section 5.2)",
        "",
    ]
    for name, m in runs.items():
        if name.startswith("sine"):
            after = m.get("tracking_error_after_15s_max_abs_m", {})
            md.append(
                f"- `{name}` (inverse {m['inverse']}): tracking error mean |e| axis 1 "
                f"{m['tracking_error']['axis1']['mean_abs_m'] * 1e3:.3f} mm, axis 2 "
                f"{m['tracking_error']['axis2']['mean_abs_m'] * 1e3:.3f} mm; "
                "max |e| after 15 s "
                f"{after.get('axis1', float('nan')) * 1e3:.2f} / "
                f"{after.get('axis2', float('nan')) * 1e3:.2f} mm (paper: within 2.5 mm)"
            )
    md += [
        "",
        f"![sine]({ps}/sine_ladrc/run.png)",
        "",
        f"![dead-zone estimates]({ps}/sine_ladrc/deadzone.png)",
        "",
        "### Synchronisation (Section 5.3, Figure 15)",
        "",
        figure15_markdown(tab),
        "",
    ]
    md += [
        "### Against the paper's absolute values",
        "",
        "The paper's own statements, each against this rig's run (a reduction: how much "
        "lower LADRC-SC is, as in Figure 15):",
        "",
        absolute_markdown(tab, runs),
        "",
    ]
    if any("pid_equal" in rows for rows in tab.values()):
        md += [
            "### Equal strength",
            "",
            "The tuned PID-SC above has its own bandwidth rule; here PID-SC gets "
            "LADRC-SC's equivalent PI gains instead (below its lag LADRC-SC is a PI: "
            "`controller.ladrc.equivalent_pi`), so the two are equally strong at low "
            "frequency. The price is the valve reversals (sign changes of the command "
            "beyond 0.5 V).",
            "",
            equal_strength_markdown(tab, runs),
            "",
        ]
    if "pid_paper" in tab.get("step", {}):
        md.append(
            "Here PID-SC is tuned by the same bandwidth method as LADRC-SC "
            "(kps = l_e / b0, kis = kps l_e / 4). With the paper's gains "
            "(kps = 80, kis = 5) instead: "
            + "; ".join(
                f"{scen} M_e {tab[scen]['pid_paper']['max_abs_m'] * 1e3:.3f} mm, "
                f"mu_e {tab[scen]['pid_paper']['mean_abs_m'] * 1e3:.3f} mm, "
                f"sigma_e {tab[scen]['pid_paper']['std_abs_m'] * 1e3:.3f} mm"
                for scen in tab
            )
            + "."
        )
        md.append("")
    if "slope_ladrc_continuous" in runs:
        md += [
            "### The adaptive law's update mode (Section 5.2)",
            "",
            "| run | update | sync mu_e [mm] | tracking mu_e axis 1 / 2 [mm] | "
            "valve reversals axis 1 / 2 |",
            "|---|---|---|---|---|",
        ]
        for name in (
            "sine_ladrc",
            "sine_ladrc_continuous",
            "slope_ladrc",
            "slope_ladrc_continuous",
        ):
            m = runs[name]
            te = m["tracking_error"]
            mode = "continuous" if name.endswith("continuous") else "stepped"
            md.append(
                f"| {name.split('_')[0]} | {mode} | "
                f"{m['sync_error']['mean_abs_m'] * 1e3:.3f} | "
                f"{te['axis1']['mean_abs_m'] * 1e3:.3f} / "
                f"{te['axis2']['mean_abs_m'] * 1e3:.3f} | "
                f"{m['valve_reversals']['axis1']} / {m['valve_reversals']['axis2']} |"
            )
        md.append("")
    md += [
        f"![figure 15]({ps}/figure15.png)",
        "",
        f"![step]({ps}/sync_step.png)",
        "",
        f"![slope]({ps}/sync_slope.png)",
        "",
    ]
    return md


def _html(md: str) -> str:
    """Markdown to HTML for this report's own constructs: headings, lists, tables, images."""
    body: list[str] = []
    in_table = False
    for line in md.splitlines():
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if set("".join(cells)) <= set("-"):
                continue
            if not in_table:
                body.append("<table border=1 cellpadding=3>")
                in_table = True
            body.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
            continue
        if in_table:
            body.append("</table>")
            in_table = False
        if line.startswith("!["):
            alt, src = line[2:].split("](")
            body.append(
                f'<p><img src="{html.escape(src[:-1])}" alt="{html.escape(alt)}" '
                'style="max-width:100%"></p>'
            )
        elif line.startswith("#"):
            level = len(line) - len(line.lstrip("#"))
            body.append(f"<h{level}>{html.escape(line[level:].strip())}</h{level}>")
        elif line.startswith("- "):
            body.append(f"<li>{html.escape(line[2:])}</li>")
        elif line:
            body.append(f"<p>{html.escape(line)}</p>")
    if in_table:
        body.append("</table>")
    return (
        "<!doctype html><html><head><meta charset='utf-8'><title>twinrig report</title>"
        "</head><body style='font-family:sans-serif;max-width:1100px'>"
        + "\n".join(body)
        + "</body></html>\n"
    )
