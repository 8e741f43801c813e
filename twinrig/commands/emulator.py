"""`twinrig emulator`: the emulated rig behind the bus, one process.

Options left out (``None``) keep the config file's value (or the default);
given options override it."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from runtime.config import CLOCKS, load_config
from twinrig.argtypes import PLANT_HELP, number, plant, seed

HELP = "the emulated rig behind the bus (one process)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="deployment TOML (e.g. config/local.toml)")
    p.add_argument("--transport", default=None,
                   help="bus URL: zenoh[:chan][?listen=..&connect=..], socketcan:vcan0")
    p.add_argument("--plant", type=plant, default=None, help=PLANT_HELP)
    p.add_argument("--seed", type=seed, default=None)
    p.add_argument("--clock", choices=CLOCKS, default=None)
    p.add_argument("--start-mm", type=number(0.0, 200.0, "start position"), default=None,
                   help="both rods' start position, mm")
    p.add_argument("--command-timeout", type=number(0.001, 10.0, "command timeout"),
                   default=None, help="amplifier watchdog, s (default 0.015)")
    p.add_argument("--rig", default=None, metavar="PARAMS.toml",
                   help="rig parameters (`twinrig fit` writes them; default: the defaults)")
    p.add_argument("--trace", default=None, help="truth trace CSV (one row per period)")
    p.add_argument("--profile", choices=("dbc", "canopen"), default=None,
                   help="the rig as twinrig's DBC (default) or as CANopen devices "
                        "(CiA 408 valves, CiA 406 encoders, CiA 401 I/O: [canopen] enabled)")
    p.add_argument("--replay", default=None, metavar="RECORDING",
                   help="answer a lockstep controller from a recording (.log/.blf of "
                        "`twinrig experiment --record`) instead of the physics")


def run(args: argparse.Namespace) -> int:
    # imported here: the emulator loads numba and the bus libraries (start-up cost)
    from emulator.process import driver
    from emulator.rigfile import load_rig

    o: dict[str, Any] = {
        "emulator.transport": args.transport, "emulator.plant": args.plant,
        "emulator.seed": args.seed, "emulator.clock": args.clock,
        "emulator.start_mm": args.start_mm,
        "emulator.command_timeout_s": args.command_timeout, "emulator.trace": args.trace,
        "emulator.replay": args.replay, "emulator.rig": args.rig and str(Path(args.rig).resolve()),
        "canopen.enabled": None if args.profile is None else args.profile == "canopen"}
    cfg = load_config(args.config, o, process="emulator")
    if cfg.emulator.rig:
        load_rig(cfg.emulator.rig)  # its mistakes as one-line errors, before the bus opens
    return driver.main(cfg)
