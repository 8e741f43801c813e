"""Fault and latency injection scenarios: `twinrig faults SCENARIO`, `twinrig faults --matrix`.

- :mod:`twinrig.faults.spec`: the scenario file (TOML): the run, timed fault
  events (bus, plant, process) and the expected outcomes; validated with
  one-line errors.
- :mod:`runtime.faults`: what a process does with its part of a
  scenario (the ``[faults]`` table of the run's config): its bus wrapped in
  :class:`bus.faults.FaultyBus` on the run's clock, the plant faults of
  :mod:`emulator.plant_faults`, a stalled loop, and an event log (JSON lines,
  flushed per event) that survives a kill -9.
- :mod:`twinrig.faults.runner`: runs one scenario across the processes, kills
  and restarts them when the scenario says so, measures the outcomes.
- :mod:`twinrig.faults.measure`: the measurable outcomes and the pass/fail
  check of the expectations.
- :mod:`twinrig.faults.matrix`: the shipped scenarios (``scenarios/*.toml``),
  run one after the other, as a table.
"""
