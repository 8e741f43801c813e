"""`twinrig fit`: the emulated rig's parameters fitted to a recording of a rig."""

from __future__ import annotations

import argparse
import sys

from runtime.config import load_config
from twinrig.argtypes import integer, number, seed

HELP = "fit the emulated rig's physics to a recording of a rig (the twin)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("recording", help="a BLF or candump log (or a run folder holding one)")
    p.add_argument("--config", default=None,
                   help="the rig's deployment TOML: its DBC and [signals] decode the recording "
                        "(default: twinrig's DBC)")
    p.add_argument("--out", default="out/fit", help="output folder (default out/fit)")
    p.add_argument("--holdout", type=number(0.0, 0.5, "holdout fraction"), default=0.25,
                   help="the recording's last fraction kept out of the fit, to validate on "
                        "(default 0.25)")
    p.add_argument("--prior", default=None, metavar="PARAMS.toml",
                   help="rig parameters to start from and to keep where the data say nothing "
                        "(default: the defaults)")
    p.add_argument("--axis", type=integer("axis", 1, 2), action="append", default=None,
                   help="fit only this axis (repeatable; default both)")
    p.add_argument("--starts", type=integer("starts", 1, 20), default=3,
                   help="starting points of the optimiser (default 3: the prior and 2 random)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the random starts")


def run(args: argparse.Namespace) -> int:
    # imported here: the fit loads numba, scipy and matplotlib (start-up cost)
    from emulator.rigfile import load_rig
    from twinrig.twin.fit import FitSettings
    from twinrig.twin.run import fit_recording

    cfg = load_config(args.config)
    prior = load_rig(args.prior) if args.prior else None
    settings = FitSettings(holdout=args.holdout, starts=args.starts, seed=args.seed)

    def say(msg: str) -> None:
        sys.stderr.write(msg + "\n")
        sys.stderr.flush()

    res = fit_recording(args.recording, cfg, args.out, prior, settings,
                        tuple(args.axis or (1, 2)), say)
    for axis, f in res.fits.items():
        fixed = [r.name for r in f.results if not r.identifiable]
        print(f"axis {axis}: position fit {f.fit_percent:.2f} %, held out "
              f"{f.held_out_percent:.2f} %; not identifiable: {', '.join(fixed) or 'none'}")
    print(f"wrote {res.paths['rig']}, {res.paths['md']}, {res.paths['png']}")
    return 0
