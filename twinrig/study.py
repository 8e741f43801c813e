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

The controllers are the paper's three and PID-SC with LADRC-SC's own
equivalent PI gains (equal strength, ``controller.ladrc.equivalent_pi``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from controller.paramsets import law_variant
from controller.run import reversals
from emulator.plant_faults import LoadStep, PlantFault, SupplyDrop, ValveSlow
from twinrig.closedloop import RunResult, RunSpec, run
from twinrig.identification import identify_both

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
                    valve_reversals(disturbed) - valve_reversals(clean))


def study(seeds: Sequence[int] = range(5), plant: str = "physics",
          disturbances: Sequence[str] = tuple(DISTURBANCES),
          controllers: Sequence[str] = tuple(CONTROLLERS),
          progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every controller against every disturbance on every seed; per
    disturbance and controller the seeds' mean of each ``Response`` field."""
    per: dict[str, dict[str, list[Response]]] = {d: {c: [] for c in controllers}
                                                 for d in disturbances}
    for seed in seeds:
        ident = identify_both(plant, seed)
        th1, th2 = ident[1].theta, ident[2].theta
        for label in controllers:
            sync, gains = CONTROLLERS[label]
            spec = RunSpec(SCENARIO, sync=sync, plant=plant, seed=seed,
                           law=law_variant("tuned", th1, th2, pid_gains=gains))
            clean = run(spec, th1, th2)
            for name in disturbances:
                per[name][label].append(
                    response(clean, run(spec, th1, th2, plant_faults=DISTURBANCES[name])))
            if progress is not None:
                progress(f"[study] seed {seed}: {label} done")
    table = {d: {c: {f: float(np.mean([getattr(r, f) for r in rs]))
                     for f in Response.__dataclass_fields__}
                 for c, rs in by_c.items()} for d, by_c in per.items()}
    return {"scenario": SCENARIO, "plant": plant, "seeds": list(seeds), "t0_s": T0_S,
            "window_s": WINDOW_S, "table": table}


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
    for name, by_c in result["table"].items():
        for label, r in by_c.items():
            lines.append(f"| {name} | {label} | {r['max_abs_m'] * 1e3:.3f} | "
                         f"{r['mean_abs_m'] * 1e3:.4f} | {r['recovery_s']:.2f} | "
                         f"{r['added_reversals']:.1f} |")
    return "\n".join(lines)
