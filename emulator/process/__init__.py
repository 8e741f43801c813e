"""The emulator process (`twinrig emulator`): :mod:`.bus_side` (frames and the
codec), :mod:`.core` (the Station behind typed frames, no I/O, no clock) and
:mod:`.driver` (clock, signals, readiness, results)."""
