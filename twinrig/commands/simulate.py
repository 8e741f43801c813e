"""`twinrig simulate`: one closed-loop experiment in one process, no bus."""

from __future__ import annotations

import argparse
from pathlib import Path

from paper.names import INVERSES, PARAM_SETS, SCENARIOS, SYNCS
from runtime.config import load_config
from twinrig.argtypes import PLANT_HELP, plant, seed

HELP = "one closed-loop experiment in one process, no bus"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", choices=SCENARIOS)
    p.add_argument("--sync", choices=SYNCS, default="ladrc")
    p.add_argument("--plant", type=plant, default=None,
                   help=PLANT_HELP + " (default: --config's, else physics)")
    p.add_argument("--config", default=None,
                   help="deployment TOML: its [emulator] plant, rig and [plant.fmu] are used here")
    p.add_argument("--inverse", choices=INVERSES, default="adaptive")
    p.add_argument(
        "--params",
        choices=PARAM_SETS,
        default="tuned",
        help="controller parameter set (default: tuned; see README)",
    )
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--rig", default=None, metavar="PARAMS.toml",
                   help="rig parameters (`twinrig fit` writes them; default: the defaults)")
    p.add_argument("--out", default=None, help="output folder (default out/<scenario>_<sync>)")


def run(args: argparse.Namespace) -> int:
    # imported here: the closed loop loads numba and matplotlib (start-up cost)
    from emulator.params import RigParams
    from emulator.rigfile import load_rig
    from emulator.station import StationParams
    from twinrig.closedloop import RunSpec
    from twinrig.experiments import simulate, stderr_progress

    cfg = load_config(args.config, {  # (the FMU and the rig file checked too)
        "emulator.plant": args.plant,
        "emulator.rig": args.rig and str(Path(args.rig).resolve())})
    rig = load_rig(cfg.emulator.rig) if cfg.emulator.rig else RigParams()
    out = Path(args.out or f"out/{args.scenario}_{args.sync}")
    spec = RunSpec(
        args.scenario,
        sync=args.sync,
        plant=cfg.emulator.plant,
        station=StationParams(rig=rig, fmu=cfg.fmu),
        seed=args.seed,
        inverse=args.inverse,
        param_set=args.params,
    )
    res = simulate(spec, out, progress=stderr_progress)
    m = res.metrics
    se = m["sync_error"]
    print(
        f"{args.scenario} / {args.sync} / {spec.plant} / {args.params}: sync error "
        f"M_e {se['max_abs_m'] * 1e3:.3f} mm, mu_e {se['mean_abs_m'] * 1e3:.3f} mm, "
        f"sigma_e {se['std_abs_m'] * 1e3:.3f} mm; tracking M_e "
        f"{m['tracking_error']['axis1']['max_abs_m'] * 1e3:.3f} / "
        f"{m['tracking_error']['axis2']['max_abs_m'] * 1e3:.3f} mm; wrote {out}/"
    )
    return 0
