"""The `twinrig` command. User mistakes give one line on stderr and exit code 2."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from runtime.output import UserError
from twinrig.argtypes import axis as _axis
from twinrig.argtypes import bounded
from twinrig.argtypes import duration as _duration
from twinrig.argtypes import seed as _seed
from twinrig.argtypes import start_mm as _start_mm
from twinrig.argtypes import volts as _volts


def _jobs(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if not 1 <= n <= 64:
        raise argparse.ArgumentTypeError(f"jobs must be within 1..64, got {n}")
    return n


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="twinrig", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    pl = sub.add_parser("plant", help="open-loop step of one axis on the emulated rig")
    pl.add_argument("--volts", type=_volts, default=7.0, help="valve input, V (default 7)")
    pl.add_argument("--duration", type=_duration, default=1.5, help="seconds (default 1.5)")
    pl.add_argument("--start-mm", type=_start_mm, default=10.0, help="start position, mm")
    pl.add_argument("--axis", type=_axis, default=1)
    pl.add_argument("--plant", choices=("physics", "arx"), default="physics")
    pl.add_argument("--out", default=None, help="output folder (default out/plant)")
    pl.add_argument("--json", action="store_true", help="print the result as JSON")

    idf = sub.add_parser("identify", help="FFRLS identification of one axis on the emulated rig")
    idf.add_argument("--axis", type=_axis, default=1)
    idf.add_argument("--plant", choices=("physics", "arx"), default="physics")
    idf.add_argument(
        "--excitation",
        choices=("step", "prbs"),
        default="step",
        help="the paper's 7 V step (default) or a PRBS beyond the dead-zone",
    )
    idf.add_argument("--seed", type=_seed, default=0)
    idf.add_argument("--json", action="store_true")

    sim = sub.add_parser("simulate", help="one closed-loop experiment in one process, no bus")
    sim.add_argument("scenario", choices=("sine", "step", "slope"))
    sim.add_argument("--sync", choices=("none", "pid", "ladrc"), default="ladrc")
    sim.add_argument("--plant", choices=("physics", "arx"), default="physics")
    sim.add_argument("--inverse", choices=("adaptive", "fixed", "none"), default="adaptive")
    sim.add_argument(
        "--params",
        choices=("tuned", "paper"),
        default="tuned",
        help="controller parameter set (default: tuned; see README)",
    )
    sim.add_argument("--seed", type=_seed, default=0)
    sim.add_argument("--out", default=None, help="output folder (default out/<scenario>_<sync>)")

    pap = sub.add_parser(
        "paper", help="all of the paper's Section 5, the Figure 15 table, a report"
    )
    pap.add_argument("--plant", choices=("physics", "arx"), default="physics")
    pap.add_argument("--params", choices=("both", "tuned", "paper"), default="both")
    pap.add_argument(
        "--transport",
        default="zenoh",
        help="zenoh (default) or socketcan:vcan0: every run is an experiment across an "
        "emulator and a controller process over that bus; inprocess: the same runs in "
        "one process each, no bus",
    )
    pap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep",
                     help="with a bus transport (default lockstep: the in-process numbers, "
                     "bit for bit; realtime runs go one at a time)")
    pap.add_argument("--jobs", type=_jobs, default=None,
                     help="runs at once (default: one per CPU; realtime: 1)")
    pap.add_argument("--duration", type=bounded("duration", 0.005, 600.0, "s"), default=None,
                     help="for tests and smoke runs only: cut every run to this many "
                     "seconds (the table is then not the paper's experiment)")
    pap.add_argument("--seed", type=_seed, default=0)
    pap.add_argument("--out", default="out/paper")
    from runtime.common import LAUNCHERS

    pap.add_argument("--launcher", choices=LAUNCHERS, default="fork",
                     help="with a bus transport: each run's processes are forked from a warm "
                     "fork server (default; no start-up cost per run) or fresh interpreters")

    from twinrig.runtime.commands import add_commands

    add_commands(sub)  # emulator, controller, experiment

    from supervisor.command import add_command as add_supervisor

    add_supervisor(sub)

    from twinrig.faults.command import add_command as add_faults

    add_faults(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "plant":
            from twinrig.cmd_plant import run

            return run(args)
        if args.command == "identify":
            return _identify(args)
        if args.command == "simulate":
            return _simulate(args)
        if args.command == "paper":
            return _paper(args)
        if args.command in ("emulator", "controller", "experiment"):
            from twinrig.runtime.commands import run as run_runtime

            return run_runtime(args)
        if args.command == "supervisor":
            from supervisor.command import run as run_supervisor

            return run_supervisor(args)
        if args.command == "faults":
            from twinrig.faults.command import run as run_faults

            return run_faults(args)
    except UserError as exc:
        sys.stderr.write(f"twinrig: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("twinrig: interrupted\n")
        return 130
    raise AssertionError(f"unhandled command {args.command!r}")


def _identify(args: argparse.Namespace) -> int:
    import json

    from twinrig.identification import identify_axis

    try:
        res = identify_axis(args.axis, args.plant, args.excitation, seed=args.seed)
    except ValueError as exc:  # ill-conditioned record (e.g. a PRBS that drifted to a stop)
        sys.stderr.write(f"twinrig: identification failed: {exc}; try another --seed\n")
        return 1
    if args.json:
        print(json.dumps(res.as_json()))
    else:
        names = ("a1", "a2", "a3", "a4", "b1", "b2", "b3", "b4")
        print(f"axis {res.axis} ({res.plant}, {res.excitation}): fit {res.fit_percent:.2f} %")
        for n, v in zip(names, res.theta, strict=True):
            print(f"  {n} = {v:+.5g}")
        if res.delta is not None:
            print("  delta = [" + ", ".join(f"{d:.4g}" for d in res.delta) + "]")
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from twinrig.closedloop import RunSpec
    from twinrig.experiments import simulate, stderr_progress

    out = Path(args.out or f"out/{args.scenario}_{args.sync}")
    spec = RunSpec(
        args.scenario,
        sync=args.sync,
        plant=args.plant,
        seed=args.seed,
        inverse=args.inverse,
        param_set=args.params,
    )
    res = simulate(spec, out, progress=stderr_progress)
    m = res.metrics
    se = m["sync_error"]
    print(
        f"{args.scenario} / {args.sync} / {args.plant} / {args.params}: sync error "
        f"M_e {se['max_abs_m'] * 1e3:.3f} mm, mu_e {se['mean_abs_m'] * 1e3:.3f} mm, "
        f"sigma_e {se['std_abs_m'] * 1e3:.3f} mm; tracking M_e "
        f"{m['tracking_error']['axis1']['max_abs_m'] * 1e3:.3f} / "
        f"{m['tracking_error']['axis2']['max_abs_m'] * 1e3:.3f} mm; wrote {out}/"
    )
    return 0


def _paper(args: argparse.Namespace) -> int:
    from pathlib import Path

    from runtime.common import RuntimeFailure
    from twinrig.experiments import run_paper, run_paper_bus
    from twinrig.report import print_tables

    sets = ("tuned", "paper") if args.params == "both" else (args.params,)
    if args.transport == "inprocess":
        result = run_paper(Path(args.out), plant=args.plant, seed=args.seed, param_sets=sets,
                           jobs=args.jobs, duration_s=args.duration)
    else:
        if args.transport.split(":")[0] not in ("zenoh", "socketcan") or "?" in args.transport:
            raise UserError(f"--transport {args.transport!r}: use zenoh, socketcan:<interface> "
                            "or inprocess")
        try:
            result = run_paper_bus(Path(args.out), plant=args.plant, seed=args.seed,
                                   param_sets=sets, transport=args.transport, clock=args.clock,
                                   jobs=args.jobs, duration_s=args.duration,
                                   launcher=args.launcher)
        except RuntimeFailure as exc:
            sys.stderr.write(f"twinrig paper: error: {exc}\n")
            return 1
    print_tables(result)
    print(
        f"\nreport: {args.out}/report.html (and report.md); per-run metrics.json, trace.csv, "
        f"plots under {args.out}/<set>/"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
