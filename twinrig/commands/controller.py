"""`twinrig controller`: the 5 ms synchronisation controller, one process.

Options left out (``None``) keep the config file's value (or the default);
given options override it."""

from __future__ import annotations

import argparse
from typing import Any

from paper.names import INVERSES, PARAM_SETS, REFERENCES, SYNCS
from runtime.config import CLOCKS, load_config
from twinrig.argtypes import law_options, law_overrides, number

HELP = "the 5 ms synchronisation controller (one process)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None)
    p.add_argument("--transport", default=None)
    p.add_argument("--scenario", choices=REFERENCES, default=None,
                   help="sine, step, slope; file (with --profile); bus (the [signals] "
                        "reference roles)")
    p.add_argument("--profile", default=None, metavar="FILE.csv",
                   help="the profile of scenario file: columns t, r (or t, r1, r2), units "
                        "in brackets (t [s], r [mm]); --profile alone implies --scenario file")
    p.add_argument("--sync", choices=SYNCS, default=None)
    p.add_argument("--params", choices=PARAM_SETS, default=None)
    p.add_argument("--inverse", choices=INVERSES, default=None)
    law_options(p)
    p.add_argument("--clock", choices=CLOCKS, default=None)
    p.add_argument("--duration", type=number(0.005, 600.0, "duration"), default=None,
                   help="seconds (default: the scenario's)")
    p.add_argument("--ident", default=None,
                   help="identified models, JSON (identify.json of `twinrig paper`)")
    p.add_argument("--identify-axis", type=int, choices=(1, 2), default=None,
                   help="instead of a scenario: the 7 V step identification of this axis "
                        "(writes identify.json)")
    p.add_argument("--out", default=None, help="output folder")
    p.add_argument("--plots", action=argparse.BooleanOptionalAction, default=None,
                   help="draw run.png at the end (default: [controller] plots; "
                        "`twinrig experiment` draws it itself)")


def run(args: argparse.Namespace) -> int:
    # imported here: the controller process loads the bus libraries (start-up cost)
    from controller.process import driver

    o: dict[str, Any] = {
        "controller.transport": args.transport, "controller.scenario": args.scenario,
        "controller.sync": args.sync, "controller.params": args.params,
        "controller.inverse": args.inverse, "controller.clock": args.clock,
        "controller.duration_s": args.duration, "controller.out": args.out,
        "controller.identify_axis": args.identify_axis, "controller.plots": args.plots,
        "controller.profile": args.profile, **law_overrides(args)}
    if args.profile is not None and args.scenario is None:
        o["controller.scenario"] = "file"
    elif args.scenario not in (None, "file") and args.profile is None:
        o["controller.profile"] = ""  # another scenario than the file's profile
    if args.ident:
        th1, th2 = driver.load_thetas(args.ident)
        o["controller.theta1"], o["controller.theta2"] = list(th1), list(th2)
        o["controller.theta_period_s"] = driver.load_model_period(args.ident)
    return driver.main(load_config(args.config, o))
