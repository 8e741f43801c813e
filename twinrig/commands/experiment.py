"""`twinrig experiment`: one experiment across the emulator and controller
processes (and the supervisor's), over the bus.

Options left out (``None``) keep the config file's value (or the default);
given options override it."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from paper.names import INVERSES, PARAM_SETS, SCENARIOS, SYNCS
from runtime.common import LAUNCHERS
from runtime.config import CLOCKS, Config
from twinrig.argtypes import (
    PLANT_HELP,
    bus_options,
    bus_transport,
    law_options,
    law_overrides,
    number,
    plant,
    port,
    seed,
)
from twinrig.orchestration.validate import load_run_config

HELP = "one experiment across the processes, over the bus"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", choices=SCENARIOS)
    p.add_argument("--config", default=None)
    p.add_argument("--sync", choices=SYNCS, default=None)
    p.add_argument("--params", choices=PARAM_SETS, default=None)
    p.add_argument("--inverse", choices=INVERSES, default=None)
    law_options(p)
    p.add_argument("--plant", type=plant, default=None, help=PLANT_HELP)
    p.add_argument("--seed", type=seed, default=None)
    p.add_argument("--rig", default=None, metavar="PARAMS.toml",
                   help="the emulated rig's parameters (`twinrig fit` writes them)")
    p.add_argument("--transport", default=None,
                   help="zenoh (default), zenoh:CHANNEL?mode=client&connect=tcp/HOST:7447 (through "
                        "a router: `twinrig router`), socketcan:vcan0; virtual is one "
                        "process only")
    bus_options(p)
    p.add_argument("--clock", choices=CLOCKS, default=None)
    p.add_argument("--duration", type=number(0.005, 600.0, "duration"), default=None)
    p.add_argument("--start-mm", type=number(0.0, 200.0, "start position"), default=None,
                   help="where the emulated rods are at the start (default: the profile's "
                        "start; elsewhere, the controller's approach move brings them there)")
    p.add_argument("--ident", default=None, help="identified models JSON (skip identification)")
    p.add_argument("--identify", choices=("inprocess", "bus"), default="inprocess",
                   help="identify the emulated rig in this process (default; same models) or "
                        "over the bus: emulator + controller --identify-axis, per axis")
    p.add_argument("--supervisor", action=argparse.BooleanOptionalAction, default=None,
                   help="sequence the run by the supervisor (pumps, pressure, amplifiers, "
                        "profile, stop) as an operator would; default: on for realtime "
                        "(lockstep starts the rig pressurised: the PLC scans on the wall clock)")
    p.add_argument("--opcua", action=argparse.BooleanOptionalAction, default=None,
                   help="serve OPC UA from the supervisor (default: as [supervisor] "
                        "opcua_enabled says, on: 127.0.0.1:4840)")
    p.add_argument("--opcua-port", type=port, default=None,
                   help="OPC UA port of a supervised run (default [supervisor.opcua] port, "
                        "4840)")
    p.add_argument("--record", default=None,
                   help="record the bus to this file (.blf or .log, candump format)")
    p.add_argument("--out", default=None, help="output folder (default out/<scenario>_<sync>_bus)")
    p.add_argument("--launcher", choices=LAUNCHERS, default="exec",
                   help="how the children start: exec (default: fresh interpreters) or fork "
                        "(from a warm fork server, as `twinrig paper` does)")


def config(args: argparse.Namespace) -> Config:
    """The run's settings: the config file under the options given."""
    # imported here: the controller process's module loads the bus libraries (start-up)
    from controller.process.driver import load_thetas

    o: dict[str, Any] = {
        "controller.scenario": args.scenario, "controller.sync": args.sync,
        "controller.params": args.params, "controller.inverse": args.inverse,
        "controller.duration_s": args.duration, "emulator.plant": args.plant,
        "emulator.seed": args.seed, "emulator.rig": args.rig and str(Path(args.rig).resolve()),
        "bus.transport": bus_transport(args),
        **law_overrides(args)}
    if args.clock is not None:
        o["controller.clock"] = o["emulator.clock"] = args.clock
    if args.ident:
        th1, th2 = load_thetas(args.ident)
        o["controller.theta1"], o["controller.theta2"] = list(th1), list(th2)
    return load_run_config(args.config, o)


def run(args: argparse.Namespace) -> int:
    # imported here: orchestration loads the experiments (numba, matplotlib; start-up cost)
    from twinrig.orchestration import experiment as orchestrate

    cfg = config(args)
    supervised = args.supervisor
    if supervised is None:
        supervised = cfg.controller.clock == "realtime"
    return orchestrate.main(cfg, args.out, clock_given=args.clock is not None,
                            record=args.record, identify=args.identify,
                            supervisor=supervised, launcher=args.launcher,
                            opcua_port=args.opcua_port, opcua=args.opcua,
                            start_mm=args.start_mm)
