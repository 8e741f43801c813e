"""The names of the paper's experiments and their variants, defined once for
the configuration, the command line, the controller and the emulator.

- ``SCENARIOS``: Section 5's reference signals (sine with MRADIC, step, slope);
  ``REFERENCES``: what the controller can run besides them: a profile file
  (``file``) or a reference signal from the bus (``bus``);
- ``SYNCS``: the synchronisation structures compared there: none (W-SC),
  PID-SC, LADRC-SC;
- ``INVERSES``: the dead-zone inverse: adaptive (MRADIC), fixed (its initial
  estimate), none;
- ``PLANTS``: the emulated rig's models: the nonlinear physics, or Table 1's
  ARX models (:mod:`paper.arx`); besides them a co-simulation FMU,
  ``fmu:PATH.fmu`` (``FMU_PLANT``, :func:`plant_error`);
- ``PARAM_SETS``: the controller's parameter sets: the paper's values as
  printed, or those tuned for this rig (``controller.paramsets``), and their
  comparison variants ``PID_GAINS`` (the set's PID-SC, the paper's gains, or
  LADRC-SC's equivalent PI: equal strength) and ``MRADIC_UPDATES``.

The ``Literal`` types are the same names for the type checker. On the bus the
synchronisation mode is a number (``bus.messages.SyncMode``, CTRL_STATUS
``MODE``: the same names, upper case).
"""

from __future__ import annotations

from typing import Literal, get_args

Scenario = Literal["sine", "step", "slope"]
Sync = Literal["none", "pid", "ladrc"]
Inverse = Literal["adaptive", "fixed", "none"]

SCENARIOS: tuple[Scenario, ...] = get_args(Scenario)
REFERENCES: tuple[str, ...] = (*SCENARIOS, "file", "bus")
SYNCS: tuple[Sync, ...] = get_args(Sync)
INVERSES: tuple[Inverse, ...] = get_args(Inverse)
PLANTS = ("physics", "arx")
FMU_PLANT = "fmu:"  # prefix of a plant that is an FMU file: fmu:PATH.fmu


def fmu_path(plant: str) -> str | None:
    """The FMU file of a plant ``fmu:PATH``, or None for the built-in plants."""
    return plant[len(FMU_PLANT):] if plant.startswith(FMU_PLANT) else None


def plant_error(plant: str) -> str | None:
    """Why ``plant`` names no plant, or None: one of ``PLANTS`` or ``fmu:PATH``."""
    if plant in PLANTS or fmu_path(plant):
        return None
    return f"plant must be {', '.join(PLANTS)} or fmu:PATH.fmu, got {plant!r}"
PARAM_SETS = ("tuned", "paper")
PID_GAINS = ("set", "paper", "ladrc")
MRADIC_UPDATES = ("set", "stepped", "continuous")
