"""`twinrig paper`: all of the paper's Section 5, the Figure 15 table, a report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from paper.names import PLANTS
from runtime.common import LAUNCHERS, RuntimeFailure
from runtime.output import UserError
from twinrig.argtypes import bounded, bus_options, bus_transport, jobs, port, seed

HELP = "all of the paper's Section 5, the Figure 15 table, a report"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant", choices=PLANTS, default="physics")
    p.add_argument("--params", choices=("both", "tuned", "paper"), default="both")
    p.add_argument(
        "--transport",
        default="zenoh",
        help="zenoh (default) or socketcan:vcan0: every run is an experiment across an "
        "emulator and a controller process over that bus; inprocess: the same runs in "
        "one process each, no bus",
    )
    bus_options(p)
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                   help="with a bus transport (default lockstep: the in-process numbers, "
                   "bit for bit; realtime runs go one at a time)")
    p.add_argument("--jobs", type=jobs, default=None,
                   help="runs at once (default: one per CPU; realtime: 1)")
    p.add_argument("--duration", type=bounded("duration", 0.005, 600.0, "s"), default=None,
                   help="for tests and smoke runs only: cut every run to this many "
                   "seconds (the table is then not the paper's experiment)")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--rig", default=None, metavar="PARAMS.toml",
                   help="the emulated rig's parameters (`twinrig fit` writes them; default: "
                        "the defaults)")
    p.add_argument("--out", default="out/paper")
    p.add_argument("--profile", choices=("twinrig", "canopen"), default="twinrig",
                   help="with a bus transport: the rig on twinrig's DBC (default) or as "
                        "CANopen devices, the controller their master ([canopen] enabled)")
    p.add_argument("--study", action="store_true",
                   help="then the fair comparison (`twinrig study`, seeds 0-4, in-process) "
                   "into <out>/study, its tables and plots in the report (~1.5 min on 2 CPUs)")
    p.add_argument("--opcua", action=argparse.BooleanOptionalAction, default=None,
                   help="realtime: serve OPC UA from each run's supervisor (default on, "
                   "127.0.0.1:4840)")
    p.add_argument("--opcua-port", type=port, default=None,
                   help="realtime: the OPC UA port (default 4840)")
    p.add_argument("--launcher", choices=LAUNCHERS, default="fork",
                   help="with a bus transport: each run's processes are forked from a warm "
                   "fork server (default; no start-up cost per run) or fresh interpreters")


def run(args: argparse.Namespace) -> int:
    # imported here: the experiments load numba, matplotlib and Zenoh (start-up cost)
    from twinrig.experiments import run_paper, run_paper_bus
    from twinrig.report import print_tables

    sets = ("tuned", "paper") if args.params == "both" else (args.params,)
    rig_path = ""
    if args.rig:
        # imported here with the experiments above (numba)
        from emulator.rigfile import load_rig

        load_rig(args.rig)  # its mistakes as one-line errors before anything runs
        rig_path = str(Path(args.rig).resolve())
    if args.transport == "inprocess" and (args.channel or args.listen):
        raise UserError("--channel and --listen are for a bus transport, not inprocess")
    if args.transport != "inprocess":
        args.transport = bus_transport(args)
    if args.transport == "inprocess" and args.profile != "twinrig":
        raise UserError(f"--profile {args.profile} is a bus profile: not with --transport "
                        f"inprocess")
    if args.transport == "inprocess":
        result = run_paper(Path(args.out), plant=args.plant, seed=args.seed, param_sets=sets,
                           jobs=args.jobs, duration_s=args.duration, rig_path=rig_path)
    else:
        if args.transport.split(":")[0].split("?")[0] not in ("zenoh", "socketcan"):
            raise UserError(f"--transport {args.transport!r}: use zenoh[:CHANNEL][?...], "
                            "socketcan:<interface> or inprocess")
        try:
            result = run_paper_bus(Path(args.out), plant=args.plant, seed=args.seed,
                                   param_sets=sets, transport=args.transport, clock=args.clock,
                                   jobs=args.jobs, duration_s=args.duration,
                                   launcher=args.launcher, opcua_port=args.opcua_port,
                                   opcua=args.opcua, canopen=args.profile == "canopen",
                                   rig_path=rig_path)
        except RuntimeFailure as exc:
            sys.stderr.write(f"twinrig paper: error: {exc}\n")
            return 1
    print_tables(result)
    if args.study:
        # imported here with the experiments above (numba, matplotlib)
        from runtime.output import prepare_dir
        from twinrig.experiments import stderr_progress
        from twinrig.report import write_report
        from twinrig.study import run_study, sweep_markdown, with_prefix

        folder = prepare_dir(Path(args.out) / "study")
        res = run_study(folder, range(5), args.plant, progress=stderr_progress, jobs=args.jobs)
        write_report(Path(args.out), result, extra=with_prefix(res["sections"], "study/"))
        print("\n" + sweep_markdown(res["sweep"]))
    print(
        f"\nreport: {args.out}/report.html (and report.md); per-run metrics.json, trace.csv, "
        f"plots under {args.out}/<set>/"
    )
    return 0
