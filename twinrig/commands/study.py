"""`twinrig study`: disturbance rejection of each synchronisation controller
(the paper's claim for LADRC-SC), against an equally strong PID-SC too."""

from __future__ import annotations

import argparse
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
    from twinrig.experiments import stderr_progress
    from twinrig.study import markdown, run_study, sweep_markdown

    out = prepare_dir(Path(args.out))
    res = run_study(out, range(args.seeds), args.plant, progress=stderr_progress, jobs=args.jobs)
    print(sweep_markdown(res["sweep"]))
    print("\n" + markdown(res["disturbances"]))
    print(f"\nwrote {out}/report.html (and report.md), sweep.md, fronts.png, fronts_u_e_rms.png, "
          "disturbances.md (and the .json)")
    return 0
