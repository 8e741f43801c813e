"""Preloaded by the fork server of :mod:`twinrig.orchestration.launch`: every module a
child imports, and the physics' numba kernels loaded (one scratch tick), so
each child forked from the server starts without that work. Never raises:
what fails here is simply done again in the child."""

from __future__ import annotations

import contextlib

with contextlib.suppress(Exception):
    import emulator.process.driver  # noqa: F401
    from emulator.station import Station, StationParams

    Station(StationParams(), plant="physics", seed=0, start_pos_m=(0.0, 0.0)).tick()
