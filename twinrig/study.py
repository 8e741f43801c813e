"""Disturbance rejection, the paper's claim for LADRC-SC, on the emulated rig.

Each controller runs the slope (Section 5.3: the axes move, so supply and
valves matter) twice per seed: clean, and with one plant disturbance from
``T0_S`` on. The disturbance's own effect on the synchronisation error is
the difference of the two runs, ``de(t) = e_disturbed(t) - e_clean(t)``: the
axes' mismatch, the same in both runs, cancels. (Before ``T0_S`` the two
runs are the same run, bit for bit: tested.) Per controller and
disturbance, over the seeds: the largest ``|de|``, its mean over the
``WINDOW_S`` after the onset, the recovery time (from the onset to the first
time after the peak that ``|de|`` is back within ``RECOVERED_FRACTION`` of
the peak, or two ADC counts, whichever is larger; later the runs can drift
apart again, as the adaptive inverse learned differently) and the price, the
valve reversals the disturbance added.

The controllers are the paper's three, PID-SC with LADRC-SC's own
equivalent PI gains (equal strength, ``controller.ladrc.equivalent_pi``)
and, given the sweep's fronts, PID-SC at matched price: on its bandwidth
knob where it reverses the valves as often as the tuned LADRC-SC on the
slope (``matched_pid_l_e``).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.paramsets import TUNED_L_E, law_variant
from controller.run import reversals
from emulator.plant_faults import (
    CouplingChange,
    FrictionIncrease,
    LoadStep,
    PlantFault,
    SupplyDrop,
    ValveSlow,
)
from twinrig.closedloop import RunResult, RunSpec, run
from twinrig.identification import Identified, identify_both
from twinrig.report import INDEX_LABELS, INDEXES, write_markdown_page

SCENARIO = "slope"
#: When each disturbance starts (s): on the slope's second extending ramp.
T0_S = 10.0
WINDOW_S = 5.0
RECOVERED_FRACTION = 0.1
#: Below this |de| counts as recovered whatever the peak: two counts of the
#: position ADC (12 bits over 0.2 m). Quantisation keeps a disturbed run a
#: count or two away from the clean one long after the disturbance.
RECOVERED_FLOOR_M = 2 * 0.2 / 4096
#: name -> the plant faults that make it (``emulator.plant_faults``).
DISTURBANCES: dict[str, tuple[PlantFault, ...]] = {
    "load_step": (LoadStep(axis=1, start_s=T0_S, end_s=T0_S + 3.0, force_n=3000.0),),
    "supply_dip": (SupplyDrop(axis=1, start_s=T0_S, end_s=T0_S + 3.0, fraction=0.4),),
    "valve_wear": (ValveSlow(axis=2, start_s=T0_S, factor=5.0),),
    "friction_wear": (FrictionIncrease(axis=1, start_s=T0_S, factor=5.0),),
    # a shared load clamped onto both rods: it pulls them together, and its
    # damping loads them while they move
    "coupling": (CouplingChange(start_s=T0_S, end_s=T0_S + 3.0, stiffness_n_m=2.0e6,
                                damping_n_s_m=2.0e4),),
}
#: label -> (sync, pid_gains) of ``controller.paramsets.law_variant`` (tuned set).
CONTROLLERS: dict[str, tuple[str, str]] = {
    "W-SC": ("none", "set"),
    "PID-SC": ("pid", "set"),
    "PID-SC equal": ("pid", "ladrc"),
    "LADRC-SC": ("ladrc", "set"),
}


@dataclass(frozen=True)
class Response:
    """What one disturbance did to one controller's synchronisation, one seed."""

    max_abs_m: float
    mean_abs_m: float
    recovery_s: float
    added_reversals: int
    seed: int = 0


def response(clean: RunResult, disturbed: RunResult) -> Response:
    t = clean.trace["t_s"]
    de = disturbed.trace["sync_error_m"] - clean.trace["sync_error_m"]
    after = t >= T0_S - 1e-9
    window = after & (t < T0_S + WINDOW_S)
    peak = float(np.max(np.abs(de[after])))
    band = max(RECOVERED_FRACTION * peak, RECOVERED_FLOOR_M)
    k_peak = int(np.argmax(np.where(after, np.abs(de), -1.0)))
    back = np.nonzero(np.abs(de[k_peak:]) <= band)[0]
    recovery = float(t[k_peak + int(back[0])] - T0_S) if len(back) else float(t[-1] - T0_S)

    def valve_reversals(r: RunResult) -> int:
        return sum(reversals(r.trace[f"v{a}_v"][after]) for a in (1, 2))

    return Response(peak, float(np.mean(np.abs(de[window]))), recovery,
                    valve_reversals(disturbed) - valve_reversals(clean), clean.spec.seed)


def _disturbed_job(spec: RunSpec, th1: tuple[float, ...], th2: tuple[float, ...],
                   disturbances: tuple[str, ...]) -> list[Response]:
    """One controller on one seed: the clean run and each disturbed one (a worker's job)."""
    clean = run(spec, th1, th2)
    return [response(clean, run(spec, th1, th2, plant_faults=DISTURBANCES[name]))
            for name in disturbances]


def _in_pool(fn: Callable[..., Any], work: Sequence[tuple[Any, tuple[Any, ...]]],
             jobs: int | None) -> Iterator[tuple[Any, Any]]:
    """(key, fn(*args)) for each (key, args) of ``work``, in completion order,
    from ``jobs`` forked worker processes (one: in this process)."""
    workers = max(1, min(jobs or os.cpu_count() or 1, len(work)))
    if workers == 1:
        for key, args in work:
            yield key, fn(*args)
        return
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork")) as pool:
        futures = {pool.submit(fn, *args): key for key, args in work}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()


Identifications = Mapping[int, dict[int, Identified]]


def identified(seeds: Sequence[int], plant: str) -> dict[int, dict[int, Identified]]:
    """Both axes identified (the paper's 7 V step) for each seed, once for a study."""
    return {seed: identify_both(plant, seed) for seed in seeds}


#: The study's label of PID-SC at matched price (needs ``matched_l_e``).
MATCHED = "PID-SC matched"


def study(seeds: Sequence[int] = range(5), plant: str = "physics",
          disturbances: Sequence[str] = tuple(DISTURBANCES),
          controllers: Sequence[str] = tuple(CONTROLLERS),
          progress: Callable[[str], None] | None = None,
          idents: Identifications | None = None,
          matched_l_e: float | None = None, jobs: int | None = None) -> dict[str, Any]:
    """Every controller against every disturbance on every seed; per
    disturbance and controller the seeds' mean of each ``Response`` field.
    ``idents``: the seeds' identified models, if already at hand.
    ``matched_l_e``: PID-SC's bandwidth at matched price (``matched_pid_l_e``):
    adds the controller ``MATCHED``. ``jobs``: worker processes (default one
    per CPU); the runs are seeded, so the result does not depend on it."""
    idents = idents or identified(seeds, plant)
    labels = [*controllers, *([MATCHED] if matched_l_e is not None else [])]
    per: dict[str, dict[str, list[Response]]] = {d: {c: [] for c in labels}
                                                 for d in disturbances}
    work = []
    for seed in seeds:
        th1, th2 = idents[seed][1].theta, idents[seed][2].theta
        for label in labels:
            if label == MATCHED:
                assert matched_l_e is not None  # MATCHED is listed only with it
                sync, law = "pid", _swept_law("PID-SC", matched_l_e, th1, th2)
            else:
                sync, gains = CONTROLLERS[label]
                law = law_variant("tuned", th1, th2, pid_gains=gains)
            spec = RunSpec(SCENARIO, sync=sync, plant=plant, seed=seed, law=law)
            work.append(((seed, label), (spec, th1, th2, tuple(disturbances))))
    for (seed, label), responses in _in_pool(_disturbed_job, work, jobs):
        for name, r in zip(disturbances, responses, strict=True):
            per[name][label].append(r)
        if progress is not None:
            progress(f"[study] seed {seed}: {label} done")
    # the pool returns in completion order; the table's means want the seeds' order
    for by_c in per.values():
        for rs in by_c.values():
            rs.sort(key=lambda r: r.seed)
    table = {d: {c: {f: float(np.mean([getattr(r, f) for r in rs]))
                     for f in Response.__dataclass_fields__ if f != "seed"}
                 for c, rs in by_c.items()} for d, by_c in per.items()}
    return {"scenario": SCENARIO, "plant": plant, "seeds": list(seeds), "t0_s": T0_S,
            "window_s": WINDOW_S, "matched_l_e": matched_l_e, "table": table}


def markdown(result: dict[str, Any]) -> str:
    lines = [
        f"Disturbance rejection on the {result['scenario']} ({result['plant']} plant, seeds "
        f"{', '.join(map(str, result['seeds']))}; de = disturbed - clean sync error, from "
        f"{result['t0_s']:g} s; means over the seeds):",
        "",
        "| disturbance | controller | max |de| [mm] | mean |de| [mm] | recovery [s] | "
        "added valve reversals |",
        "|---|---|---|---|---|---|",
    ]
    if result.get("matched_l_e") is not None:
        lines[1:1] = ["", f"{MATCHED}: PID-SC on its bandwidth knob at l_e = "
                      f"{result['matched_l_e']:.2f} 1/s, where it reverses the valves as often "
                      "as the tuned LADRC-SC on the clean slope (matched price)."]
    for name, by_c in result["table"].items():
        for label, r in by_c.items():
            lines.append(f"| {name} | {label} | {r['max_abs_m'] * 1e3:.3f} | "
                         f"{r['mean_abs_m'] * 1e3:.4f} | {r['recovery_s']:.2f} | "
                         f"{r['added_reversals']:.1f} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------- the price

#: LADRC-SC's controller bandwidth l_e (rad/s) swept, with w_o = W_O_FACTOR l_e;
#: PID-SC by the tuned set's rule at the same l_e (kps = l_e / b0, kis = kps l_e / 4).
SWEEP_L_E = (4.0, 6.0, 8.0, 10.0, 13.0, 16.0, 20.0)
W_O_FACTOR = 4.0


def _swept_law(label: str, l_e: float, th1: tuple[float, ...], th2: tuple[float, ...]) -> Any:
    base = law_variant("tuned", th1, th2)
    b0 = base.ladrc.b0
    if label == "LADRC-SC":
        return replace(base, ladrc=replace(base.ladrc, l_e=l_e, w_o=W_O_FACTOR * l_e))
    kps = l_e / b0
    return replace(base, pid=replace(base.pid, kps_v_m=kps, kis_v_ms=kps * l_e / 4.0))


def sweep(l_es: Sequence[float] = SWEEP_L_E, seeds: Sequence[int] = range(5),
          scenarios: Sequence[str] = ("step", "slope"), plant: str = "physics",
          progress: Callable[[str], None] | None = None,
          idents: Identifications | None = None, jobs: int | None = None) -> dict[str, Any]:
    """Each index against the price (valve reversals per second of both axes,
    and the sync command's RMS in V) for LADRC-SC and PID-SC along their
    bandwidth knob; the seeds' means. The two curves are the trade-off fronts."""
    rows: dict[str, dict[str, list[dict[str, float]]]] = {
        s: {"LADRC-SC": [], "PID-SC": []} for s in scenarios}
    idents = idents or identified(seeds, plant)
    work = []
    for scen in scenarios:
        for label, sync in (("LADRC-SC", "ladrc"), ("PID-SC", "pid")):
            for l_e in l_es:
                for seed in seeds:
                    th1, th2 = idents[seed][1].theta, idents[seed][2].theta
                    spec = RunSpec(scen, sync=sync, plant=plant, seed=seed,
                                   law=_swept_law(label, l_e, th1, th2))
                    work.append(((scen, label, l_e, seed), (spec, th1, th2)))
    got: dict[tuple[str, str, float, int], dict[str, float]] = {}
    for i, (key, point) in enumerate(_in_pool(_sweep_job, work, jobs), 1):
        got[key] = point
        if progress is not None and (i % 10 == 0 or i == len(work)):
            progress(f"[study] sweep: {i}/{len(work)} runs")
    for scen in scenarios:
        for label in ("LADRC-SC", "PID-SC"):
            for l_e in l_es:
                acc = [got[(scen, label, l_e, seed)] for seed in seeds]
                rows[scen][label].append(
                    {"l_e": l_e, **{k: float(np.mean([a[k] for a in acc])) for k in acc[0]}})
    return {"plant": plant, "seeds": list(seeds), "w_o_factor": W_O_FACTOR, "fronts": rows,
            "matched": {s: matched_price(rows[s]) for s in scenarios},
            "matched_u_e_rms": {s: matched_price(rows[s], "u_e_rms_v") for s in scenarios}}


#: The prices a front is read against: valve reversals per second of both
#: axes, and the RMS of the sync command u_e (the noise the controller passes on).
PRICES = ("reversals_per_s", "u_e_rms_v")


def _sweep_job(spec: RunSpec, th1: tuple[float, ...], th2: tuple[float, ...]) -> dict[str, float]:
    """One point of a front on one seed (a worker's job)."""
    r = run(spec, th1, th2)
    t = r.trace["t_s"]
    span = float(t[-1] - t[0]) or 1.0
    return {
        **{k: r.metrics["sync_error"][k] for k in INDEXES},
        "reversals_per_s": sum(r.metrics["valve_reversals"].values()) / span,
        "u_e_rms_v": float(np.sqrt(np.mean(r.trace["u_e_v"] ** 2))),
    }


def matched_pid_l_e(fronts: dict[str, list[dict[str, float]]],
                    l_e: float = TUNED_L_E) -> float | None:
    """PID-SC's l_e at which it reverses the valves as often as LADRC-SC at
    ``l_e`` (linear interpolation along PID-SC's front; None outside it)."""
    lad = [r for r in fronts["LADRC-SC"] if r["l_e"] == l_e]
    if not lad:
        raise ValueError(f"l_e = {l_e:g} is not on LADRC-SC's front")
    target = lad[0]["reversals_per_s"]
    pid = sorted(fronts["PID-SC"], key=lambda r: r["reversals_per_s"])
    prices = [r["reversals_per_s"] for r in pid]
    if not prices[0] <= target <= prices[-1]:
        return None
    return float(np.interp(target, prices, [r["l_e"] for r in pid]))


def matched_price(fronts: dict[str, list[dict[str, float]]],
                  price: str = "reversals_per_s") -> dict[str, float | None]:
    """Per index, LADRC-SC against PID-SC at the same price (``price``, a key of
    ``PRICES``): the mean over the overlapping price range of (LADRC - PID) / PID,
    in % (negative: LADRC-SC lower at the same price). None without overlap."""
    lad = sorted(fronts["LADRC-SC"], key=lambda r: r[price])
    pid = sorted(fronts["PID-SC"], key=lambda r: r[price])
    lo = max(lad[0][price], pid[0][price])
    hi = min(lad[-1][price], pid[-1][price])
    out: dict[str, float | None] = {}
    for k in INDEXES:
        if hi <= lo:
            out[k] = None
            continue
        grid = np.linspace(lo, hi, 20)
        a = np.interp(grid, [r[price] for r in lad], [r[k] for r in lad])
        b = np.interp(grid, [r[price] for r in pid], [r[k] for r in pid])
        out[k] = float(np.mean((a - b) / b) * 100.0)
    return out


def sweep_markdown(result: dict[str, Any]) -> str:
    lines = [
        f"Trade-off along the bandwidth knob (l_e, w_o = {result['w_o_factor']:g} l_e; "
        f"PID-SC: kps = l_e / b0, kis = kps l_e / 4), seeds "
        f"{', '.join(map(str, result['seeds']))}:",
        "",
        "| signal | controller | l_e [1/s] | M_e [mm] | mu_e [mm] | sigma_e [mm] | "
        "valve reversals [1/s] | u_e RMS [V] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for scen, fronts in result["fronts"].items():
        for label, rows in fronts.items():
            for r in rows:
                lines.append(
                    f"| {scen} | {label} | {r['l_e']:g} | {r['max_abs_m'] * 1e3:.3f} | "
                    f"{r['mean_abs_m'] * 1e3:.4f} | {r['std_abs_m'] * 1e3:.4f} | "
                    f"{r['reversals_per_s']:.2f} | {r['u_e_rms_v']:.3f} |")
    for key, what in (("matched", "the same valve reversals per second"),
                      ("matched_u_e_rms", "the same RMS of the sync command u_e")):
        lines += ["", f"At matched price ({what}), LADRC-SC against PID-SC, mean over the "
                  "overlapping range (negative: LADRC-SC lower):", ""]
        for scen, m in result.get(key, {}).items():
            parts = [f"{lab} {'n/a (no overlap)' if m[k] is None else f'{m[k]:+.1f} %'}"
                     for k, lab in zip(INDEXES, INDEX_LABELS, strict=True)]
            lines.append(f"- {scen}: " + ", ".join(parts))
    return "\n".join(lines)


# --------------------------------------------------------------------------- the command


def run_study(out: Path, seeds: Sequence[int] = range(5), plant: str = "physics",
              progress: Callable[[str], None] | None = None,
              jobs: int | None = None, l_es: Sequence[float] = SWEEP_L_E,
              disturbances: Sequence[str] = tuple(DISTURBANCES)) -> dict[str, Any]:
    """The sweep, then the disturbance set (with PID-SC at matched price), into
    ``out``: sweep.md/.json, fronts.png, fronts_u_e_rms.png, disturbances.md/.json
    and report.md/.html. Returns {"sweep", "disturbances", "sections"}, the
    sections being the report's markdown lines (images relative to ``out``)."""
    # imported here: matplotlib (start-up cost) only for the command, not the study's API
    from runtime.plots import plot_fronts

    idents = identified(seeds, plant)  # once for both parts
    fronts = sweep(l_es=l_es, seeds=seeds, plant=plant, progress=progress, idents=idents,
                   jobs=jobs)
    sweep_text = sweep_markdown(fronts)
    (out / "sweep.json").write_text(json.dumps(fronts, indent=2) + "\n")
    (out / "sweep.md").write_text(sweep_text + "\n")
    plot_fronts(fronts["fronts"], "sync error against the price, along each controller's "
                "bandwidth knob (labels: l_e)", out / "fronts.png")
    plot_fronts(fronts["fronts"], "sync error against the RMS of the sync command, along each "
                "controller's bandwidth knob (labels: l_e)", out / "fronts_u_e_rms.png",
                price="u_e_rms_v", price_label="RMS of the sync command u_e [V] (the price)")
    matched = matched_pid_l_e(fronts["fronts"][SCENARIO])
    if matched is None and progress is not None:
        progress(f"[study] PID-SC's front does not reach LADRC-SC's price on the {SCENARIO}: "
                 "no matched-price PID-SC in the disturbance set")
    result = study(seeds, plant=plant, disturbances=disturbances, progress=progress,
                   idents=idents, matched_l_e=matched, jobs=jobs)
    dist_text = markdown(result)
    (out / "disturbances.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "disturbances.md").write_text(dist_text + "\n")
    sections = [
        "",
        f"## The fair comparison ({plant} plant, seeds {', '.join(map(str, seeds))})",
        "",
        "### The price along each controller's bandwidth knob",
        "",
        sweep_text,
        "",
        "![fronts](fronts.png)",
        "",
        "![fronts against the sync command's RMS](fronts_u_e_rms.png)",
        "",
        "### Disturbance rejection",
        "",
        dist_text,
        "",
    ]
    write_markdown_page(out, [f"# twinrig study ({plant} plant)", *sections])
    return {"sweep": fronts, "disturbances": result, "sections": sections}


def with_prefix(sections: list[str], prefix: str) -> list[str]:
    """The sections with their images under ``prefix`` (for another folder's report)."""
    return [line.replace("](", f"]({prefix}") if line.startswith("![") else line
            for line in sections]
