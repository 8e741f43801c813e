"""`twinrig excite`: a recording worth fitting: the excitation on the emulated rig
(in this process, lockstep) or on a rig over the bus (``--transport``, realtime)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from runtime.config import load_config
from runtime.output import UserError
from twinrig.argtypes import number, seed

HELP = "drive a rig through an excitation for `twinrig fit`, recorded (BLF or log)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="out/excite.blf",
                   help="the recording, .blf or .log (default out/excite.blf)")
    p.add_argument("--config", default=None,
                   help="deployment TOML: its DBC and [signals] are the frames recorded (the "
                        "emulator presents itself as that rig)")
    p.add_argument("--rig", default=None, metavar="PARAMS.toml",
                   help="the emulated rig's parameters (default: the defaults)")
    p.add_argument("--transport", default=None, metavar="URL",
                   help="drive the rig on this bus instead (realtime, the config's DBC and "
                        "[signals]: e.g. socketcan:can0, zenoh:CHAN?connect=tcp/HOST:PORT)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the closed-loop segment")
    p.add_argument("--scale", type=number(0.25, 20.0, "duration scale"), default=1.0,
                   help="every segment's duration times this (default 1: about 10 s)")


def _say(frac: float) -> None:
    sys.stderr.write(f"[excite] {frac * 100:3.0f} %\n")


def run(args: argparse.Namespace) -> int:
    # imported here: the emulated rig loads numba (start-up cost)
    from emulator.rigfile import load_rig
    from runtime.output import prepare_dir
    from twinrig.twin.excitation import ExcitationSpec
    from twinrig.twin.recording import record_bus, record_emulated

    if args.transport is not None:
        if args.rig:
            raise UserError("--rig is for the emulated rig; with --transport the rig is real")
        cfg = load_config(args.config, {"controller.clock": "realtime"})
        out = Path(args.out)
        prepare_dir(out.parent)
        path, periods = record_bus(cfg, out, args.transport,
                                   ExcitationSpec().scaled(args.scale), args.seed,
                                   progress=_say)
        print(f"wrote {path}: {periods} periods ({periods * cfg.timing.period_s:.1f} s) of "
              f"both axes over {args.transport}")
        return 0
    cfg = load_config(args.config, process="emulator")
    rig = load_rig(args.rig) if args.rig else (load_rig(cfg.emulator.rig) if cfg.emulator.rig
                                               else None)
    out = Path(args.out)
    prepare_dir(out.parent)

    path, periods = record_emulated(cfg, out, rig, ExcitationSpec().scaled(args.scale),
                                    args.seed, progress=_say)
    print(f"wrote {path}: {periods} periods ({periods * cfg.timing.period_s:.1f} s) of both "
          f"axes")
    return 0
