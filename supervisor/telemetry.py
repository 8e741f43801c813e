"""What the supervisor shows operators besides its own state: measurements and timing.

SI units; NaN = not known (no frame received yet, or not measured here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

NAN = math.nan



@dataclass(frozen=True)
class AxisTelemetry:
    pos_m: float = NAN
    supply_pa: float = NAN
    p1_pa: float = NAN
    p2_pa: float = NAN
    deadzone: tuple[float, float, float, float] = (NAN, NAN, NAN, NAN)


@dataclass(frozen=True)
class TimingTelemetry:
    scan_period_s: float = NAN
    scan_lateness_p50_s: float = NAN
    scan_lateness_p99_s: float = NAN
    scan_lateness_max_s: float = NAN
    missed_scans: int = 0


@dataclass(frozen=True)
class CanopenNodeTelemetry:
    """One CANopen node as the supervisor hears it (``supervisor.canopen_watch``)."""

    role: str
    node_id: int
    nmt_state: str = "UNKNOWN"
    heartbeat_age_s: float = NAN
    boot_ups: int = 0
    emcy_count: int = 0
    last_emcy: int = 0


@dataclass(frozen=True)
class Telemetry:
    """Measurements the supervisor shows but does not act on (beyond its inputs)."""

    axis1: AxisTelemetry = field(default_factory=AxisTelemetry)
    axis2: AxisTelemetry = field(default_factory=AxisTelemetry)
    sync_error_m: float = NAN
    timing: TimingTelemetry = field(default_factory=TimingTelemetry)
    canopen: tuple[CanopenNodeTelemetry, ...] = ()
    canopen_syncs: int = 0
