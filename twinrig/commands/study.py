"""`twinrig study`: disturbance rejection of each synchronisation controller
(the paper's claim for LADRC-SC), against an equally strong PID-SC too."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from paper.names import PLANTS
from runtime.output import prepare_dir
from twinrig.argtypes import integer, jobs

HELP = ("the price of each sync controller along its bandwidth knob, and its rejection of "
        "disturbances (load step, supply dip, valve wear, friction wear)")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", type=integer("seeds", 1, 50), default=5,
                   help="seeds 0..N-1 (default 5)")
    p.add_argument("--plant", choices=PLANTS, default="physics")
    p.add_argument("--out", default="out/study", help="output folder (default out/study)")
    p.add_argument("--jobs", type=jobs, default=None,
                   help="worker processes (default: one per CPU)")


def run(args: argparse.Namespace) -> int:
    # imported here: the closed loop loads numba, the plot matplotlib (start-up cost)
    from runtime.plots import plot_fronts
    from twinrig.experiments import stderr_progress
    from twinrig.study import (
        SCENARIO,
        identified,
        markdown,
        matched_pid_l_e,
        study,
        sweep,
        sweep_markdown,
    )

    out = prepare_dir(Path(args.out))
    seeds = range(args.seeds)
    idents = identified(seeds, args.plant)  # once for both parts
    fronts = sweep(seeds=seeds, plant=args.plant, progress=stderr_progress, idents=idents,
                   jobs=args.jobs)
    text = sweep_markdown(fronts)
    (out / "sweep.json").write_text(json.dumps(fronts, indent=2) + "\n")
    (out / "sweep.md").write_text(text + "\n")
    plot_fronts(fronts["fronts"], "sync error against the price, along each controller's "
                "bandwidth knob (labels: l_e)", out / "fronts.png")
    plot_fronts(fronts["fronts"], "sync error against the RMS of the sync command, along each "
                "controller's bandwidth knob (labels: l_e)", out / "fronts_u_e_rms.png",
                price="u_e_rms_v", price_label="RMS of the sync command u_e [V] (the price)")
    print(text)
    matched = matched_pid_l_e(fronts["fronts"][SCENARIO])
    if matched is None:
        sys.stderr.write("twinrig study: PID-SC's front does not reach LADRC-SC's price on the "
                         f"{SCENARIO}: no matched-price PID-SC in the disturbance set\n")
    result = study(seeds, plant=args.plant, progress=stderr_progress, idents=idents,
                   matched_l_e=matched, jobs=args.jobs)
    text = markdown(result)
    (out / "disturbances.json").write_text(json.dumps(result, indent=2) + "\n")
    (out / "disturbances.md").write_text(text + "\n")
    print("\n" + text)
    print(f"\nwrote {out}/sweep.md, fronts.png, fronts_u_e_rms.png, disturbances.md (and .json)")
    return 0
