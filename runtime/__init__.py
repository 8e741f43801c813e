"""What the three processes (emulator, controller, supervisor) share below them.

- :mod:`runtime.clock`: absolute periodic deadlines (timerfd), percentiles, the
  GC watch, the run loop's stopwatch, scheduling priorities;
- :mod:`runtime.config`: one deployment's settings (TOML + overrides);
- :mod:`runtime.faults`: a process's part of a fault scenario (wrapped bus,
  stalls, event log);
- :mod:`runtime.common`: the CSV stream and the run-failure exception;
- :mod:`runtime.output`: result files (metrics.json, traces, user errors);
- :mod:`runtime.plots`: PNG plots of a run.

It imports only :mod:`bus` and :mod:`paper`; the processes import it.
"""
