"""Section 5 of the paper on the emulated rig: identification, the sine with MRADIC,
the step and slope with W-SC, PID-SC and LADRC-SC, the Figure 15 comparison.

Each run writes into its own folder: metrics.json (keys as in DESIGN.md),
trace.csv (one row per 5 ms, SI units) and run.png; the suite adds the
overlay plots, the Figure 15 bars, summary.json and report.md / report.html.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from controller.metrics import reduction_percent
from emulator.params import RigParams
from emulator.valve import deadzone
from twinrig import plots
from twinrig.closedloop import RunResult, RunSpec, run
from twinrig.identification import Identified, identify_axis
from twinrig.output import prepare_dir, write_csv, write_json
from twinrig.paramsets import PARAM_SETS, law_base, law_variant

# Paper Section 5.3: LADRC-SC reductions against PID-SC, % (M_e, mu_e, sigma_e).
PAPER_REDUCTION_VS_PID = {"step": (22.22, 24.24, 12.96), "slope": (25.00, 20.69, 11.36)}
INDEXES = ("max_abs_m", "mean_abs_m", "std_abs_m")
INDEX_LABELS = ("M_e", "mu_e", "sigma_e")

Progress = Callable[[str], None]


@dataclass(frozen=True)
class PaperRun:
    """One run of the suite: a scenario, a controller and a law variant.

    ``label`` is the controller as the report names it (``pid_paper`` = PID-SC
    with the paper's gains); ``sync``/``inverse``/``pid_gains``/``mradic_update``
    are what the law takes (`paramsets.law_variant`; the same options as
    `twinrig experiment --pid-gains/--mradic-update/--inverse`)."""

    param_set: str
    scenario: str
    label: str
    inverse: str = "adaptive"
    mradic_update: str = "set"

    @property
    def sync(self) -> str:
        return "pid" if self.label == "pid_paper" else self.label

    @property
    def pid_gains(self) -> str:
        return "paper" if self.label == "pid_paper" else "set"

    @property
    def name(self) -> str:
        """The run's folder (and key in summary.json)."""
        if self.mradic_update == "continuous":
            return f"{self.scenario}_{self.label}_continuous"
        if self.inverse != "adaptive":
            return f"{self.scenario}_{self.label}_{self.inverse}inverse"
        return f"{self.scenario}_{self.label}"

    def title(self, plant: str) -> str:
        inv = "continuous" if self.mradic_update == "continuous" else self.inverse
        return f"{self.scenario}, {self.label}, inverse {inv}, {plant}, {self.param_set}"

    def law(self, th1: tuple[float, ...], th2: tuple[float, ...]) -> Any:
        return law_variant(self.param_set, th1, th2, pid_gains=self.pid_gains,
                           mradic_update=self.mradic_update)


def paper_runs(param_sets: tuple[str, ...] = PARAM_SETS) -> list[PaperRun]:
    """Every run of `twinrig paper`, in report order (both transports run these)."""
    runs: list[PaperRun] = []
    for ps in param_sets:
        runs.append(PaperRun(ps, "sine", "ladrc"))
        runs.extend(PaperRun(ps, scen, sync) for scen in ("step", "slope")
                    for sync in ("none", "pid", "ladrc"))
    if "tuned" in param_sets:  # the comparisons the issue asks for
        runs += [
            PaperRun("tuned", "sine", "ladrc", inverse="fixed"),
            PaperRun("tuned", "sine", "ladrc", inverse="none"),
            PaperRun("tuned", "step", "pid_paper"),
            PaperRun("tuned", "slope", "pid_paper"),
            PaperRun("tuned", "sine", "ladrc", mradic_update="continuous"),
            PaperRun("tuned", "slope", "ladrc", mradic_update="continuous"),
        ]
    return runs


def stderr_progress(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


def identify_both(plant: str, seed: int) -> dict[int, Identified]:
    return {a: identify_axis(a, plant, "step", seed=seed) for a in (1, 2)}


def true_delta_relative(axis: int, rig: RigParams) -> tuple[float, float, float, float]:
    """The valve's dead-zone as seen through a model identified from the 7 V step.

    That model absorbs the gain DZ(7)/7, so relative to it the slopes are
    m * 7/DZ(7) while the break-points are the valve's own.
    """
    dz = rig.axis(axis).deadzone
    g = 7.0 / deadzone(7.0, dz)
    return (dz.m_r * g, dz.m_r * g * dz.b_r_v, dz.m_l * g, dz.m_l * g * dz.b_l_v)


def write_run(res: RunResult, folder: Path, title: str) -> None:
    prepare_dir(folder)
    write_csv(folder / "trace.csv", res.trace)
    write_json(folder / "metrics.json", res.metrics)
    plots.plot_run(res.trace, title, folder / "run.png")
    if res.spec.inverse == "adaptive":
        rig = res.spec.station.rig
        truth = {a: true_delta_relative(a, rig) for a in (1, 2)}
        plots.plot_deadzone(
            res.trace, truth, f"dead-zone estimates: {title}", folder / "deadzone.png"
        )


def simulate(
    spec: RunSpec,
    out: Path,
    ident: dict[int, Identified] | None = None,
    progress: Progress | None = None,
) -> RunResult:
    """`twinrig simulate`: identification, one closed-loop run, its files."""
    ident = ident or identify_both(spec.plant, spec.seed)
    th1, th2 = ident[1].theta, ident[2].theta
    base = law_base(spec.param_set, th1, th2)
    spec = replace(spec, law=base)

    def tick(frac: float) -> None:
        if progress is not None:
            progress(f"  {spec.scenario}/{spec.sync}: {frac * 100:3.0f} %")

    res = run(spec, th1, th2, progress=tick)
    res.metrics["identified"] = {f"axis{a}": ident[a].as_json() for a in (1, 2)}
    write_run(res, out, f"{spec.scenario}, {spec.sync}, {spec.plant} plant, {spec.param_set}")
    return res


def _paper_job(
    job: tuple[RunSpec, tuple[float, ...], tuple[float, ...], str, Path, str],
) -> tuple[dict[str, Any], dict[str, Any]]:
    spec, th1, th2, sync, folder, title = job
    res = run(spec, th1, th2)
    res.metrics["sync_label"] = sync
    write_run(res, folder, title)
    return res.metrics, res.trace


def run_paper(
    out: Path,
    plant: str = "physics",
    seed: int = 0,
    param_sets: tuple[str, ...] = PARAM_SETS,
    progress: Progress = stderr_progress,
    jobs: int | None = None,
) -> dict[str, Any]:
    """All of Section 5; `jobs` worker processes (default: one per CPU)."""
    out = prepare_dir(out)
    t0 = time.perf_counter()
    progress(f"[paper] identifying both axes (FFRLS, 7 V step, {plant} plant)")
    ident = identify_both(plant, seed)
    write_json(out / "identify.json", {f"axis{a}": ident[a].as_json() for a in (1, 2)})
    th1, th2 = ident[1].theta, ident[2].theta
    summary: dict[str, Any] = {
        "plant": plant,
        "seed": seed,
        "identified": {f"axis{a}": ident[a].as_json() for a in (1, 2)},
        "sets": {},
    }
    sim_s = 0.0
    jobs_list = []
    for pr in paper_runs(param_sets):
        spec = RunSpec(
            pr.scenario,
            sync=pr.sync,
            plant=plant,
            seed=seed,
            inverse=pr.inverse,
            law=pr.law(th1, th2),
            param_set=pr.param_set,
        )
        jobs_list.append(
            (spec, th1, th2, pr.label, out / pr.param_set / pr.name, pr.title(plant),
             pr.param_set, pr.name)
        )
    workers = max(1, min(jobs or os.cpu_count() or 1, len(jobs_list)))
    progress(f"[paper] {len(jobs_list)} runs on {workers} worker process(es)")
    done = 0
    # Runs are independent and seeded: the result does not depend on the order or the pool.
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork")) as pool:
        futures = {pool.submit(_paper_job, job[:6]): job for job in jobs_list}
        for fut in as_completed(futures):
            job = futures[fut]
            metrics, trace = fut.result()
            done += 1
            progress(f"[paper] {done}/{len(jobs_list)} done: {job[6]} {job[7]}")
            sim_s += metrics["duration_s"]
            summary["sets"].setdefault(job[6], {})[job[7]] = {"metrics": metrics, "trace": trace}
    for ps in summary["sets"]:  # keep the report in the order the runs were listed
        order = [j[7] for j in jobs_list if j[6] == ps]
        summary["sets"][ps] = {n: summary["sets"][ps][n] for n in order}
    return _finish_paper(out, plant, seed, summary, sim_s, time.perf_counter() - t0, workers,
                         progress)


def _finish_paper(out: Path, plant: str, seed: int, summary: dict[str, Any], sim_s: float,
                  cpu: float, workers: int, progress: Progress,
                  transport: str = "inprocess") -> dict[str, Any]:
    tables = {ps: figure15(summary["sets"][ps]) for ps in summary["sets"]}
    for ps, tab in tables.items():
        plots.plot_indexes(
            {s: {k: v for k, v in tab[s].items() if k != "pid_paper"} for s in tab},
            f"Figure 15 on the emulated rig ({ps} parameters)",
            out / ps / "figure15.png",
        )
        for scen in ("step", "slope"):
            traces = {
                sync: summary["sets"][ps][f"{scen}_{sync}"]["trace"]
                for sync in ("none", "pid", "ladrc")
            }
            plots.plot_sync_overlay(
                traces,
                f"{scen}: synchronisation error ({ps} parameters)",
                out / ps / f"sync_{scen}.png",
            )
    result = {
        "plant": plant,
        "seed": seed,
        "identified": summary["identified"],
        "figure15": tables,
        "runs": {ps: {n: r["metrics"] for n, r in d.items()} for ps, d in summary["sets"].items()},
        "simulated_s": sim_s,
        "wall_s": cpu,
        "x_realtime": sim_s / cpu,
        "workers": workers,
        "transport": transport,
    }
    write_json(out / "summary.json", result)
    from twinrig.report import write_report

    write_report(out, result)
    progress(f"[paper] done: {sim_s:.0f} s simulated in {cpu:.1f} s ({sim_s / cpu:.0f}x real time)")
    return result


def run_paper_bus(
    out: Path,
    plant: str = "physics",
    seed: int = 0,
    param_sets: tuple[str, ...] = PARAM_SETS,
    progress: Progress = stderr_progress,
    transport: str = "zenoh",
    clock: str = "lockstep",
) -> dict[str, Any]:
    """Section 5 over the bus: each run is `twinrig experiment` (emulator + controller
    processes); the identification is the in-process one, shared by all runs (the same
    models `twinrig simulate` uses, so lockstep runs equal the in-process ones).
    The comparison variants that need law options the controller process does not take
    (paper-gain PID-SC, continuous adaptation, fixed/no inverse) are not run here:
    `--transport inprocess` has them."""
    import subprocess

    from twinrig.output import read_csv

    out = prepare_dir(out)
    t0 = time.perf_counter()
    progress(f"[paper] identifying both axes (FFRLS, 7 V step, {plant} plant)")
    ident = identify_both(plant, seed)
    ident_json = {f"axis{a}": ident[a].as_json() for a in (1, 2)}
    write_json(out / "identify.json", ident_json)
    summary: dict[str, Any] = {"plant": plant, "seed": seed, "identified": ident_json, "sets": {}}
    runs = [(ps, "sine", "ladrc") for ps in param_sets]
    runs += [(ps, scen, sync) for ps in param_sets for scen in ("step", "slope")
             for sync in ("none", "pid", "ladrc")]
    exe = str(Path(sys.executable).parent / "twinrig")
    sim_s = 0.0
    for i, (ps, scen, sync) in enumerate(runs, 1):
        folder = out / ps / f"{scen}_{sync}"
        progress(f"[paper] run {i}/{len(runs)}: {ps} {scen} {sync} over {transport} ({clock})")
        proc = subprocess.run(
            [exe, "experiment", scen, "--sync", sync, "--params", ps, "--plant", plant,
             "--seed", str(seed), "--transport", transport, "--clock", clock,
             "--ident", str(out / "identify.json"), "--out", str(folder)],
            capture_output=True, text=True)
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
            raise RuntimeError(f"experiment {ps} {scen} {sync} failed: {last}")
        metrics = json.loads((folder / "metrics.json").read_text())
        metrics["sync_label"] = sync
        sim_s += metrics["duration_s"]
        summary["sets"].setdefault(ps, {})[f"{scen}_{sync}"] = {
            "metrics": metrics, "trace": read_csv(folder / "trace.csv")}
    return _finish_paper(out, plant, seed, summary, sim_s, time.perf_counter() - t0, 1,
                         progress, transport=f"{transport} ({clock})")


def figure15(runs: dict[str, dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Sync-error indexes per scenario and controller, from the runs of one parameter set."""
    tab: dict[str, dict[str, dict[str, float]]] = {}
    for scen in ("step", "slope"):
        tab[scen] = {}
        for sync in ("none", "pid", "ladrc", "pid_paper"):
            key = f"{scen}_{sync}"
            if key in runs:
                tab[scen][sync] = dict(runs[key]["metrics"]["sync_error"])
    return tab


def reductions(tab: dict[str, dict[str, float]], against: str) -> tuple[float, ...]:
    return tuple(reduction_percent(tab[against][k], tab["ladrc"][k]) for k in INDEXES)
