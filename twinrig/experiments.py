"""Section 5 of the paper on the emulated rig: identification, the sine with MRADIC,
the step and slope with W-SC, PID-SC and LADRC-SC, the Figure 15 comparison.

Each run writes into its own folder: metrics.json (keys as in DESIGN.md),
trace.csv (one row per 5 ms, SI units) and run.png; the suite adds the
overlay plots, the Figure 15 bars, summary.json and report.md / report.html.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from controller.paramsets import law_base, law_variant
from controller.run import summarise
from controller.trajectories import by_name
from emulator.params import RigParams
from emulator.rigfile import load_rig
from emulator.station import StationParams
from paper.names import PARAM_SETS
from runtime import plots
from runtime.common import RuntimeFailure
from runtime.config import load_config
from runtime.output import UserError, prepare_dir, read_csv, write_csv, write_json
from twinrig.closedloop import RunResult, RunSpec, run
from twinrig.identification import (
    Identified,
    identify_both,
    identify_both_closed,
    true_delta_relative,
)
from twinrig.orchestration import network
from twinrig.orchestration.children import transports
from twinrig.orchestration.experiment import check_port_free, opcua_setting, run_experiment
from twinrig.report import write_report

Progress = Callable[[str], None]


#: The suite's PID-SC variants besides the set's: label -> ``pid_gains``.
PID_VARIANTS = {"pid_paper": "paper", "pid_equal": "ladrc"}


@dataclass(frozen=True)
class PaperRun:
    """One run of the suite: a scenario, a controller and a law variant.

    ``label`` is the controller as the report names it (``pid_paper`` = PID-SC
    with the paper's gains, ``pid_equal`` = PID-SC with LADRC-SC's equivalent
    PI gains); ``sync``/``inverse``/``pid_gains``/``mradic_update``
    are what the law takes (`paramsets.law_variant`; the same options as
    `twinrig experiment --pid-gains/--mradic-update/--inverse`)."""

    param_set: str
    scenario: str
    label: str
    inverse: str = "adaptive"
    mradic_update: str = "set"

    @property
    def sync(self) -> str:
        return "pid" if self.label in PID_VARIANTS else self.label

    @property
    def pid_gains(self) -> str:
        return PID_VARIANTS.get(self.label, "set")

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
    if "tuned" in param_sets:  # the comparison variants (inverse modes, gains, update modes)
        runs += [
            PaperRun("tuned", "sine", "ladrc", inverse="fixed"),
            PaperRun("tuned", "sine", "ladrc", inverse="none"),
            PaperRun("tuned", "step", "pid_paper"),
            PaperRun("tuned", "slope", "pid_paper"),
            PaperRun("tuned", "step", "pid_equal"),
            PaperRun("tuned", "slope", "pid_equal"),
            PaperRun("tuned", "sine", "ladrc", mradic_update="continuous"),
            PaperRun("tuned", "slope", "ladrc", mradic_update="continuous"),
        ]
    return runs


def _closed_json(plant: str, seed: int, progress: Progress) -> dict[str, Any]:
    """The identification that holds, reported beside the paper's step (the runs use the step's)."""
    progress(f"[paper] identifying both axes again (closed-loop excitation, {plant} plant)")
    return {f"axis{a}": r.as_json() for a, r in identify_both_closed(plant, seed).items()}


def stderr_progress(msg: str) -> None:
    sys.stderr.write(msg + "\n")
    sys.stderr.flush()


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
    ident = ident or identify_both(spec.plant, spec.seed, station=spec.station)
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
    job: tuple[RunSpec, tuple[float, ...], tuple[float, ...], str, Path, str, float | None],
) -> tuple[dict[str, Any], dict[str, Any]]:
    spec, th1, th2, sync, folder, title, duration_s = job
    res = run(spec, th1, th2)
    if duration_s is not None:
        res = cut_run(res, duration_s)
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
    duration_s: float | None = None,
    rig_path: str = "",
) -> dict[str, Any]:
    """All of Section 5 in this machine's processes, no bus; `jobs` worker
    processes (default: one per CPU). ``duration_s`` (tests, smoke runs): the
    first seconds of each run (computed in full, then cut: `cut_run`).
    ``rig_path``: a rig-parameters file the runs and the step identification use
    (the closed-loop identification reported beside it stays on the defaults)."""
    out = prepare_dir(out)
    t0 = time.perf_counter()
    rig = load_rig(rig_path) if rig_path else RigParams()
    progress(f"[paper] identifying both axes (FFRLS, 7 V step, {plant} plant)")
    ident = identify_both(plant, seed, station=StationParams(rig=rig))
    write_json(out / "identify.json", {f"axis{a}": ident[a].as_json() for a in (1, 2)})
    th1, th2 = ident[1].theta, ident[2].theta
    summary: dict[str, Any] = {
        "plant": plant,
        "seed": seed,
        "identified": {f"axis{a}": ident[a].as_json() for a in (1, 2)},
        "identified_closed": _closed_json(plant, seed, progress),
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
            station=StationParams(rig=rig),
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
        futures = {pool.submit(_paper_job, (*job[:6], duration_s)): job for job in jobs_list}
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
            {s: {k: v for k, v in tab[s].items() if k not in PID_VARIANTS} for s in tab},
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
        "identified_closed": summary["identified_closed"],
        "figure15": tables,
        "runs": {ps: {n: r["metrics"] for n, r in d.items()} for ps, d in summary["sets"].items()},
        "simulated_s": sim_s,
        "wall_s": cpu,
        "x_realtime": sim_s / cpu,
        "workers": workers,
        "transport": transport,
    }
    write_json(out / "summary.json", result)

    write_report(out, result)
    progress(f"[paper] done: {sim_s:.0f} s simulated in {cpu:.1f} s ({sim_s / cpu:.1f}x real time)")
    return result


def run_paper_bus(
    out: Path,
    plant: str = "physics",
    seed: int = 0,
    param_sets: tuple[str, ...] = PARAM_SETS,
    progress: Progress = stderr_progress,
    transport: str = "zenoh",
    clock: str = "lockstep",
    jobs: int | None = None,
    duration_s: float | None = None,
    launcher: str = "fork",
    opcua_port: int | None = None,
    opcua: bool | None = None,
    canopen: bool = False,
    rig_path: str = "",
) -> dict[str, Any]:
    """Section 5 over the bus: every run of :func:`paper_runs` (the same list as
    in-process, variants included: `twinrig experiment --pid-gains/--mradic-update/
    --inverse`) is one experiment across an emulator and a controller process
    (`twinrig.orchestration.experiment.run_experiment`). The identification is the
    in-process one, shared by all runs (the models `twinrig simulate` uses), so in
    lockstep every run, the Figure 15 table and the report's numbers equal the
    in-process ones bit for bit.

    Lockstep runs are independent and deterministic: ``jobs`` of them run at once
    (default: one per CPU; each pair of processes is idle half the time, waiting
    for the other). Realtime runs go one at a time (they measure timing).
    ``duration_s`` cuts every run short (tests, smoke runs). ``launcher``: each
    worker forks its runs' processes from a warm fork server (``"fork"``,
    :mod:`twinrig.orchestration.launch`) or starts fresh interpreters (``"exec"``).
    ``canopen``: the rig as CANopen devices, the controller their master (the
    encoders' 1 um instead of the ADC: not the in-process numbers; realtime runs
    without the supervisor's sequence, which reads the PLC through the DBC)."""

    # one at a time (realtime, or endpoints given): one bus for the whole suite
    one_bus = clock == "realtime" or "?" in transport
    if one_bus and clock != "realtime" and (jobs or 1) > 1:
        raise UserError(f"--transport {transport!r} fixes the bus's endpoints: the runs go one "
                        "at a time (--jobs 1)")
    out = prepare_dir(out)
    t0 = time.perf_counter()
    progress(f"[paper] identifying both axes (FFRLS, 7 V step, {plant} plant)")
    station = StationParams(rig=load_rig(rig_path)) if rig_path else None
    ident = identify_both(plant, seed, station=station)
    ident_json = {f"axis{a}": ident[a].as_json() for a in (1, 2)}
    write_json(out / "identify.json", ident_json)
    th1, th2 = ident[1].theta, ident[2].theta
    summary: dict[str, Any] = {"plant": plant, "seed": seed, "identified": ident_json,
                               "identified_closed": _closed_json(plant, seed, progress),
                               "sets": {}}
    runs = paper_runs(param_sets)
    profile = None
    if canopen:  # a file: the children read it (--config), as a deployment's
        profile = out / "canopen.toml"
        profile.write_text("[canopen]\nenabled = true\n")
    cfgs = [_bus_config(pr, plant, seed, transport, clock, th1, th2, duration_s, profile,
                        rig_path)
            for pr in runs]
    transports(cfgs[0])  # a bad transport is one error before anything starts
    if clock == "realtime":  # supervised: a taken OPC UA port too
        served = opcua_setting(cfgs[0], opcua_port, opcua)
        if served is not None:
            check_port_free(served)
    if one_bus:
        fixed = network.fixed_transport(cfgs[0]).bus.transport
        cfgs = [replace(c, bus=replace(c.bus, transport=fixed)) for c in cfgs]
        progress(f"[bus] {network.describe(network.bus_kwargs(network.urls(cfgs[0])[1]))}")
    workers = 1 if one_bus or clock == "realtime" else max(
        1, min(jobs or os.cpu_count() or 1, len(runs)))
    progress(f"[paper] {len(runs)} runs over {transport} ({clock}), {workers} at a time")
    sim_s = 0.0
    results: dict[int, dict[str, Any]] = {}
    # fork: a worker runs one experiment in its main thread, so it stops its
    # children on Ctrl-C/SIGTERM like `twinrig experiment` does
    # longest runs first: the workers finish together (the report keeps the list's order)
    order = sorted(range(len(runs)), key=lambda i: -_run_length_s(runs[i], duration_s))
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork")) as pool:
        futures = {pool.submit(_bus_job, cfgs[i], out / runs[i].param_set / runs[i].name,
                               launcher, opcua_port, opcua): i for i in order}
        for fut in as_completed(futures):
            i = futures[fut]
            pr = runs[i]
            metrics, wall = fut.result()
            if not metrics["outcome"]["ok"]:  # no table of runs that did not happen
                pool.shutdown(wait=True, cancel_futures=True)
                raise RuntimeFailure(f"{pr.param_set}/{pr.name}: {metrics['outcome']['line']} "
                                     f"(wrote {out / pr.param_set / pr.name}/)")
            metrics["sync_label"] = pr.label
            results[i] = metrics
            sim_s += metrics["duration_s"]
            progress(f"[paper] {len(results)}/{len(runs)} done: {pr.param_set} {pr.name}: "
                     f"{metrics['duration_s']:g} s in {wall:.1f} s "
                     f"({metrics['timing']['x_realtime'] or 0:.1f}x in the loop)")
    for i, pr in enumerate(runs):  # the report in the order of the list
        folder = out / pr.param_set / pr.name
        summary["sets"].setdefault(pr.param_set, {})[pr.name] = {
            "metrics": results[i],
            "trace": read_csv(folder / "trace.csv", ("t_s", "sync_error_m"))}  # the overlays
    return _finish_paper(out, plant, seed, summary, sim_s, time.perf_counter() - t0, workers,
                         progress,
                         transport=f"{transport} ({clock}{', CANopen' if canopen else ''})")


def _run_length_s(pr: PaperRun, duration_s: float | None) -> float:
    return duration_s or by_name(pr.scenario).duration_s


def _bus_config(pr: PaperRun, plant: str, seed: int, transport: str, clock: str,
                th1: tuple[float, ...], th2: tuple[float, ...],
                duration_s: float | None, profile: Path | None = None,
                rig_path: str = "") -> Any:

    return load_config(profile, {
        "emulator.rig": rig_path or None,
        "bus.transport": transport,
        "emulator.plant": plant, "emulator.seed": seed, "emulator.clock": clock,
        "controller.clock": clock, "controller.scenario": pr.scenario,
        "controller.sync": pr.sync, "controller.params": pr.param_set,
        "controller.inverse": pr.inverse, "controller.pid_gains": pr.pid_gains,
        "controller.mradic_update": pr.mradic_update,
        "controller.duration_s": duration_s,
        "controller.theta1": list(th1), "controller.theta2": list(th2),
    })


def _bus_job(cfg: Any, folder: Path, launcher: str, opcua_port: int | None = None,
             opcua: bool | None = None) -> tuple[dict[str, Any], float]:
    """One run over the bus (in a worker process): its metrics and wall time."""

    t0 = time.perf_counter()
    prepare_dir(folder)
    with (folder / "experiment.log").open("w") as log:
        # realtime runs go through the supervisor's sequence, as `twinrig experiment` does
        m = run_experiment(cfg, folder, log=log,
                           supervisor=cfg.controller.clock == "realtime"
                           and not cfg.canopen.enabled, launcher=launcher,
                           opcua_port=opcua_port, opcua=opcua)
    return m, time.perf_counter() - t0


def cut_run(res: RunResult, duration_s: float) -> RunResult:
    """The first ``duration_s`` of an in-process run, summarised as the controller
    process summarises a run of that length (a sine shorter than 15 s without its
    after-15-s criterion): what ``--duration`` gives over the bus, bit for bit."""

    n = round(duration_s / 0.005)
    cols = {k: v[:n].copy() for k, v in res.trace.items()}
    spec = res.spec
    if spec.scenario == "sine" and not (cols["t_s"] >= 15.0).any():
        spec = replace(spec, scenario="step", use_td=spec.td)
    m = summarise(spec, cols, duration_s)
    m["scenario"] = res.spec.scenario
    return RunResult(res.spec, cols, m)


def figure15(runs: dict[str, dict[str, Any]]) -> dict[str, dict[str, dict[str, float]]]:
    """Sync-error indexes per scenario and controller, from the runs of one parameter set."""
    tab: dict[str, dict[str, dict[str, float]]] = {}
    for scen in ("step", "slope"):
        tab[scen] = {}
        for sync in ("none", "pid", "ladrc", *PID_VARIANTS):
            key = f"{scen}_{sync}"
            if key in runs:
                tab[scen][sync] = dict(runs[key]["metrics"]["sync_error"])
    return tab
