"""`twinrig export-fmu`: twinrig's plant as an FMI 2 co-simulation FMU (pythonfmu).

Both axes and their power units, the emulator's own physics (the same
compiled code), with every rig parameter as an FMU parameter; its variables
are :mod:`emulator.fmu_vars`'."""

from __future__ import annotations

import argparse

from emulator.params import RigParams

HELP = "write twinrig's plant as a co-simulation FMU (FMI 2)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="twinrig_plant.fmu",
                   help="the FMU file to write (default twinrig_plant.fmu)")


def rig_params(args: argparse.Namespace) -> RigParams:
    """The rig parameters the FMU carries (their start values): the defaults."""
    return RigParams()


def run(args: argparse.Namespace) -> int:
    # imported here: pythonfmu and the physics (numba) load only for this command
    from emulator.fmu_export import ExportError, export_fmu
    from runtime.output import UserError

    try:
        path = export_fmu(args.out, rig_params(args))
    except ExportError as exc:
        raise UserError(str(exc)) from None
    print(f"wrote {path} (FMI 2.0 co-simulation; inputs ax1/ax2.valve_v, supply_on, "
          f"load_force_n; outputs pos_m, vel_m_s, p1_pa, p2_pa, ps_pa, spool)")
    return 0
