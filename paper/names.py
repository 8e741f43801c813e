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
  ARX models (:mod:`paper.arx`);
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
PARAM_SETS = ("tuned", "paper")
PID_GAINS = ("set", "paper", "ladrc")
MRADIC_UPDATES = ("set", "stepped", "continuous")
