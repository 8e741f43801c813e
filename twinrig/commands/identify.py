"""`twinrig identify`: FFRLS identification of one axis on the emulated rig."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from paper.arx import PAPER_PERIOD_S
from paper.names import PLANTS
from twinrig.argtypes import axis, integer, period, seed

HELP = "FFRLS identification of one axis on the emulated rig"

NAMES = ("a1", "a2", "a3", "a4", "b1", "b2", "b3", "b4")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--axis", type=axis, default=1)
    p.add_argument("--plant", choices=PLANTS, default=None,
                   help="physics (default) or arx; with --table both unless given")
    p.add_argument(
        "--excitation",
        choices=("step", "prbs", "closed"),
        default="step",
        help="the paper's 7 V step (default), an open-loop PRBS beyond the dead-zone, or "
             "closed: random levels kept in stroke by the measured position, refined by an "
             "output-error fit, validated on a held-out record, break-points from a staircase",
    )
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--period", type=period, default=PAPER_PERIOD_S,
                   help="the control period the model is for, s: whole ms within 1..20 ms "
                        "(default the paper's 0.005); the model is discrete at it (the JSON's "
                        "period_s)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--table", action="store_true",
                   help="closed identification of both axes for seeds 0..N-1 (--seeds), a "
                        "table against the targets, written to --out")
    p.add_argument("--seeds", type=integer("seeds", 1, 50), default=5,
                   help="with --table: seeds 0..N-1 (default 5)")
    p.add_argument("--out", default="out/identify",
                   help="with --table: output folder (default out/identify)")


def run(args: argparse.Namespace) -> int:
    # imported here: the emulated rig loads numba (start-up cost, see the package)
    from twinrig.identification import identify_axis

    if args.table:
        return _table(args)
    plant = args.plant or "physics"
    try:
        res = identify_axis(args.axis, plant, args.excitation, seed=args.seed,
                            period_s=args.period)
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
        return 0
    print(f"axis {res.axis} ({res.plant}, {res.excitation}, {res.period_s * 1e3:g} ms "
          f"samples): fit {res.fit_percent:.2f} % "
          f"(FFRLS, forgetting factor {res.forgetting_factor:g}"
          + (", then an output-error fit)" if res.validation is not None else ")"))
    for n, v in zip(NAMES, res.theta, strict=True):
        print(f"  {n} = {v:+.5g}")
    if res.delta is not None:
        print("  delta = [" + ", ".join(f"{d:.4g}" for d in res.delta) + "]")
    if (val := res.validation) is not None:
        print(f"  held-out record (seed {val.seed_held_out}): free-run fit "
              f"{val.held_out_fit_percent:.2f} % (FFRLS alone {val.ffrls_held_out_fit_percent:.2f}"
              f" %), 100 ms-ahead fit {val.held_out_k_step_fit_percent:.2f} %")
        print(f"  velocity gain {val.velocity_gain_m_s_v:.5g} (m/s)/V")
        print(f"  break-points b_r, b_l: {val.breakpoints_v[0]:.3f}, {val.breakpoints_v[1]:.3f} V"
              f" (output error); {val.staircase_breakpoints_v[0]:.3f}, "
              f"{val.staircase_breakpoints_v[1]:.3f} V (staircase)")
    return 0


def _table(args: argparse.Namespace) -> int:
    # imported here with identify_axis above (numba start-up cost)
    from runtime.output import prepare_dir, write_json
    from twinrig.experiments import stderr_progress
    from twinrig.identification import closed_markdown, closed_rows

    if args.excitation != "closed":
        sys.stderr.write("twinrig identify: --table is for --excitation closed\n")
        return 2
    out = prepare_dir(Path(args.out))  # UserError: one line, exit 2 (cli)
    plants = (args.plant,) if args.plant else PLANTS
    try:
        rows = closed_rows(range(args.seeds), plants, progress=stderr_progress)
    except ValueError as exc:
        sys.stderr.write(f"twinrig: identification failed: {exc}\n")
        return 1
    md = closed_markdown(rows)
    (out / "identification.md").write_text(md)
    write_json(out / "identification.json", {"rows": rows})
    print(md, end="")
    met = sum(1 for r in rows if r["meets_targets"])
    print(f"{met} of {len(rows)} rows meet the targets")
    print(f"wrote {out / 'identification.md'} and identification.json")
    return 0
