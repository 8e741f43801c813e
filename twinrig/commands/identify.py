"""`twinrig identify`: FFRLS identification of one axis on the emulated rig."""

from __future__ import annotations

import argparse
import json
import sys

from paper.names import PLANTS
from twinrig.argtypes import axis, seed

HELP = "FFRLS identification of one axis on the emulated rig"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--axis", type=axis, default=1)
    p.add_argument("--plant", choices=PLANTS, default="physics")
    p.add_argument(
        "--excitation",
        choices=("step", "prbs"),
        default="step",
        help="the paper's 7 V step (default) or a PRBS beyond the dead-zone",
    )
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    # imported here: the emulated rig loads numba (start-up cost, see the package)
    from twinrig.identification import identify_axis

    try:
        res = identify_axis(args.axis, args.plant, args.excitation, seed=args.seed)
    except ValueError as exc:  # ill-conditioned record (e.g. a PRBS that drifted to a stop)
        sys.stderr.write(f"twinrig: identification failed: {exc}; try another --seed\n")
        return 1
    if res.end_stop_s is not None:
        sys.stderr.write(
            f"twinrig identify: warning: axis {res.axis} reached an end stop at "
            f"{res.end_stop_s:.3f} s of the record: the fit includes samples against the "
            "stop, which no ARX model describes\n")
    if args.json:
        print(json.dumps(res.as_json()))
    else:
        names = ("a1", "a2", "a3", "a4", "b1", "b2", "b3", "b4")
        print(f"axis {res.axis} ({res.plant}, {res.excitation}): fit {res.fit_percent:.2f} % "
              f"(FFRLS, forgetting factor {res.forgetting_factor:g})")
        for n, v in zip(names, res.theta, strict=True):
            print(f"  {n} = {v:+.5g}")
        if res.delta is not None:
            print("  delta = [" + ", ".join(f"{d:.4g}" for d in res.delta) + "]")
    return 0
