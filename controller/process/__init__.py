"""The controller process (`twinrig controller`): :mod:`.bus_side` (frames and
the signal map), :mod:`.core` (the law and the per-period record, no I/O, no
clock) and :mod:`.driver` (clock, signals, readiness, results)."""
