"""Command-line side of the runtime: `twinrig emulator | controller | experiment`.

Options left out (``None``) keep the config file's value (or the default);
given options override it. Errors: bad config, bad transport, a port in use
-> :class:`~runtime.output.UserError` (one line, exit 2); a run that cannot
go on (peer lost, child crashed) -> one line, exit 1.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from runtime.common import LAUNCHERS, RuntimeFailure
from runtime.config import (
    CLOCKS,
    INVERSES,
    MRADIC_UPDATES,
    PARAM_SETS,
    PID_GAINS,
    PLANTS,
    SCENARIOS,
    SYNCS,
    Config,
    load_config,
)
from runtime.output import UserError
from twinrig.argtypes import seed

COMMANDS = ("emulator", "controller", "experiment")


def _number(lo: float, hi: float, what: str) -> Any:
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{what} must be within {lo:g}..{hi:g}, got {v:g}")
        return v

    return parse


def _hold_band(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"hold band must be within [0, 1) V, got {v:g}")
    return v


def _law_options(p: argparse.ArgumentParser) -> None:
    """The law's comparison variants (config [controller], paramsets.law_variant)."""
    p.add_argument("--pid-gains", choices=PID_GAINS, default=None,
                   help="PID-SC gains: the parameter set's (set) or the paper's kps = 80, "
                        "kis = 5 (paper)")
    p.add_argument("--mradic-update", choices=MRADIC_UPDATES, default=None,
                   help="adaptive law update: the set's, stepped or continuous")
    p.add_argument("--hold-band", type=_hold_band, default=None, metavar="V",
                   help="hold band on the inverse's input, V in [0, 1) (default: the set's)")


def add_commands(sub: Any) -> None:
    """Add the three runtime subcommands to the `twinrig` subparsers."""
    em = sub.add_parser("emulator", help="the emulated rig behind the bus (one process)")
    em.add_argument("--config", default=None, help="deployment TOML (e.g. config/local.toml)")
    em.add_argument("--transport", default=None,
                    help="bus URL: zenoh[:chan][?listen=..&connect=..], socketcan:vcan0")
    em.add_argument("--plant", choices=PLANTS, default=None)
    em.add_argument("--seed", type=seed, default=None)
    em.add_argument("--clock", choices=CLOCKS, default=None)
    em.add_argument("--start-mm", type=_number(0.0, 200.0, "start position"), default=None,
                    help="both rods' start position, mm")
    em.add_argument("--command-timeout", type=_number(0.001, 10.0, "command timeout"),
                    default=None, help="amplifier watchdog, s (default 0.015)")
    em.add_argument("--trace", default=None, help="truth trace CSV (one row per period)")
    em.add_argument("--replay", default=None, metavar="RECORDING",
                    help="answer a lockstep controller from a recording (.log/.blf of "
                         "`twinrig experiment --record`) instead of the physics")

    co = sub.add_parser("controller", help="the 5 ms synchronisation controller (one process)")
    co.add_argument("--config", default=None)
    co.add_argument("--transport", default=None)
    co.add_argument("--scenario", choices=SCENARIOS, default=None)
    co.add_argument("--sync", choices=SYNCS, default=None)
    co.add_argument("--params", choices=PARAM_SETS, default=None)
    co.add_argument("--inverse", choices=INVERSES, default=None)
    _law_options(co)
    co.add_argument("--clock", choices=CLOCKS, default=None)
    co.add_argument("--duration", type=_number(0.005, 600.0, "duration"), default=None,
                    help="seconds (default: the scenario's)")
    co.add_argument("--ident", default=None,
                    help="identified models, JSON (identify.json of `twinrig paper`)")
    co.add_argument("--identify-axis", type=int, choices=(1, 2), default=None,
                    help="instead of a scenario: the 7 V step identification of this axis "
                         "(writes identify.json)")
    co.add_argument("--out", default=None, help="output folder")
    co.add_argument("--plots", action=argparse.BooleanOptionalAction, default=None,
                    help="draw run.png at the end (default: [controller] plots; "
                         "`twinrig experiment` draws it itself)")

    ex = sub.add_parser("experiment", help="one experiment across the processes, over the bus")
    ex.add_argument("scenario", choices=SCENARIOS)
    ex.add_argument("--config", default=None)
    ex.add_argument("--sync", choices=SYNCS, default=None)
    ex.add_argument("--params", choices=PARAM_SETS, default=None)
    ex.add_argument("--inverse", choices=INVERSES, default=None)
    _law_options(ex)
    ex.add_argument("--plant", choices=PLANTS, default=None)
    ex.add_argument("--seed", type=seed, default=None)
    ex.add_argument("--transport", default=None,
                    help="zenoh (default), socketcan:vcan0; virtual is one process only")
    ex.add_argument("--clock", choices=CLOCKS, default=None)
    ex.add_argument("--duration", type=_number(0.005, 600.0, "duration"), default=None)
    ex.add_argument("--ident", default=None, help="identified models JSON (skip identification)")
    ex.add_argument("--identify", choices=("inprocess", "bus"), default="inprocess",
                    help="identify the emulated rig in this process (default; same models) or "
                         "over the bus: emulator + controller --identify-axis, per axis")
    ex.add_argument("--supervisor", action=argparse.BooleanOptionalAction, default=None,
                    help="sequence the run by the supervisor (pumps, pressure, amplifiers, "
                         "profile, stop) as an operator would; default: on for realtime "
                         "(lockstep starts the rig pressurised: the PLC scans on the wall clock)")
    ex.add_argument("--record", default=None,
                    help="record the bus to this file (.blf or .log, candump format)")
    ex.add_argument("--out", default=None, help="output folder (default out/<scenario>_<sync>_bus)")
    ex.add_argument("--launcher", choices=LAUNCHERS, default="exec",
                    help="how the children start: exec (default: fresh interpreters) or fork "
                         "(from a warm fork server, as `twinrig paper` does)")


def config_from_args(args: argparse.Namespace) -> Config:
    o: dict[str, Any] = {}
    if args.command == "emulator":
        o = {"emulator.transport": args.transport, "emulator.plant": args.plant,
             "emulator.seed": args.seed, "emulator.clock": args.clock,
             "emulator.start_mm": args.start_mm,
             "emulator.command_timeout_s": args.command_timeout, "emulator.trace": args.trace,
             "emulator.replay": args.replay}
    elif args.command == "controller":
        o = {"controller.transport": args.transport, "controller.scenario": args.scenario,
             "controller.sync": args.sync, "controller.params": args.params,
             "controller.inverse": args.inverse, "controller.clock": args.clock,
             "controller.duration_s": args.duration, "controller.out": args.out,
             "controller.identify_axis": args.identify_axis, "controller.plots": args.plots,
             **_law_overrides(args)}
        if args.ident:
            from twinrig.runtime.controller_proc import load_thetas

            th1, th2 = load_thetas(args.ident)
            o["controller.theta1"], o["controller.theta2"] = list(th1), list(th2)
    else:
        o = {"controller.scenario": args.scenario, "controller.sync": args.sync,
             "controller.params": args.params, "controller.inverse": args.inverse,
             "controller.duration_s": args.duration, "emulator.plant": args.plant,
             "emulator.seed": args.seed, "bus.transport": args.transport,
             **_law_overrides(args)}
        if args.clock is not None:
            o["controller.clock"] = o["emulator.clock"] = args.clock
        if args.ident:
            from twinrig.runtime.controller_proc import load_thetas

            th1, th2 = load_thetas(args.ident)
            o["controller.theta1"], o["controller.theta2"] = list(th1), list(th2)
    return load_config(args.config, o)


def _law_overrides(args: argparse.Namespace) -> dict[str, Any]:
    return {"controller.pid_gains": args.pid_gains,
            "controller.mradic_update": args.mradic_update,
            "controller.hold_band_v": args.hold_band}


def run(args: argparse.Namespace) -> int:
    """Dispatch one runtime command; UserError propagates to the CLI (exit 2)."""
    import can

    try:
        cfg = config_from_args(args)
        if args.command == "emulator":
            from twinrig.runtime import emulator_proc

            return emulator_proc.main(cfg)
        if args.command == "controller":
            from twinrig.runtime import controller_proc

            return controller_proc.main(cfg)
        from twinrig.runtime import orchestrate

        supervised = args.supervisor
        if supervised is None:
            supervised = cfg.controller.clock == "realtime"
        return orchestrate.main(cfg, args.out, clock_given=args.clock is not None,
                                record=args.record, identify=args.identify,
                                supervisor=supervised, launcher=args.launcher)
    except can.CanInitializationError as exc:
        raise UserError(f"cannot open the bus: {exc}") from None
    except RuntimeFailure as exc:
        sys.stderr.write(f"twinrig {args.command}: error: {exc}\n")
        return 1
