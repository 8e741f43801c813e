"""`twinrig plant`: open-loop step of one axis, trace + plot + fit against Table 1."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from emulator.arx import TABLE1
from emulator.params import RigParams
from paper.arx import simulate_arx
from paper.names import PLANTS
from runtime.output import prepare_dir, write_csv, write_json
from twinrig.argtypes import axis, duration, start_mm, volts

HELP = "open-loop step of one axis on the emulated rig"
#: Samples in stroke (5 ms each) below which no fit is reported.
MIN_FIT_SAMPLES = 20


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--volts", type=volts, default=7.0, help="valve input, V (default 7)")
    p.add_argument("--duration", type=duration, default=1.5, help="seconds (default 1.5)")
    p.add_argument("--start-mm", type=start_mm, default=10.0, help="start position, mm")
    p.add_argument("--axis", type=axis, default=1)
    p.add_argument("--plant", choices=PLANTS, default="physics")
    p.add_argument("--out", default=None, help="output folder (default out/plant)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    # imported here: the physics loads numba, the plot matplotlib (start-up cost)
    from emulator.openloop import end_stop_s, mean_velocity_m_s, run_step
    from paper.arx import nrmse_fit_percent
    from runtime.plots import plot_step

    out = prepare_dir(args.out or "out/plant")
    params = RigParams()
    trace = run_step(
        args.volts,
        args.duration,
        axis=args.axis,
        start_pos_m=args.start_mm / 1e3,
        plant=args.plant,
        params=params,
    )
    y_arx = simulate_arx(TABLE1[args.axis], trace.volts, y0=float(trace.pos_m[0]))
    stroke = params.axis(args.axis).stroke_m
    stop = end_stop_s(trace.t_s, trace.pos_m, stroke)
    # what the rod did in stroke: the model knows no end stop, so nothing after one counts
    n_free = len(trace.t_s) if stop is None else int(np.searchsorted(trace.t_s, stop))
    fit: float | None = None
    if n_free >= MIN_FIT_SAMPLES:
        try:
            fit = nrmse_fit_percent(y_arx[:n_free], trace.pos_m[:n_free])
        except ValueError:  # the rod did not move (inside the dead-zone): fit undefined
            fit = None
    try:
        vel: float | None = mean_velocity_m_s(trace, stroke)
    except ValueError:
        vel = None
    if stop is not None:
        sys.stderr.write(
            f"twinrig plant: warning: axis {args.axis} reached its end stop at {stop:.3f} s "
            f"of {trace.t_s[-1]:.3f} s: velocity and fit are over the {stop:.3f} s before it"
            f"{'' if fit is not None else ' (too short for a fit)'}\n")
    result = {
        "axis": args.axis,
        "plant": args.plant,
        "volts": args.volts,
        "velocity_m_s": vel,
        "arx_fit_percent": fit,
        "end_stop_s": stop,
    }
    stem = f"plant_axis{args.axis}_{args.plant}"
    cols = trace.columns()
    cols["arx_pos_m"] = y_arx
    write_csv(out / f"{stem}.csv", cols)
    write_json(out / f"{stem}.json", result)
    plot_step(
        trace,
        y_arx,
        f"axis {args.axis}, {args.plant} plant, {args.volts:g} V step",
        out / f"{stem}.png",
    )
    if args.json:
        print(json.dumps(result))
    else:
        v = "n/a" if vel is None else f"{vel:.4f} m/s"
        f = "n/a" if fit is None else f"{fit:.2f} %"
        print(
            f"axis {args.axis} ({args.plant}): {args.volts:g} V -> velocity {v}, "
            f"fit vs Table 1 {f}; wrote {out}/{stem}.csv/.png"
        )
    return 0
