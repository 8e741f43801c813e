"""The supervisor's input image: what one PLC scan latches.

One frozen record per scan, read once at the start of the scan, as a PLC
latches its process image (emulator.plc does the same on the other side):

* ``di``: the PLC's digital inputs, ``bus.messages.PlcInputs`` (PLC_DI).
  The supervisor uses the bus records as its I/O types throughout because it
  only ever sees the PLC through the bus; ``twinrig.station_link`` maps
  them to and from ``emulator.plc`` exactly as the emulator process does.
* ``supply_pa``: supply pressure per axis from the ADC (PS_COUNTS of
  ADC_AXn scaled by the DBC), ``None`` while no sample has arrived.
* ``hb_age_emulator_s`` / ``hb_age_controller_s``: seconds since the last
  HB_EMULATOR / HB_CONTROLLER frame; ``math.inf`` (the default) = never
  seen. NaN counts as missing.
* ``controller_fault``: HB_CONTROLLER reported STATE = FAULT or a non-zero
  FAULT_CODE.
* ``sync_error_m``: y1 - y2 from CTRL_STATUS, ``None`` = not reported.
* ``position_m``: each axis's position from its ADC frame, the supervisor's
  own reading (not the controller's report), ``None`` while none has arrived.
* ``sensor_finding``: per axis, what ``supervisor.plausibility`` found wrong
  with that reading ("jump", "frozen") or ``None``.
* ``canopen_emcy`` / ``canopen_silent``: on a CANopen network
  (``supervisor.canopen_watch``), the first node with an active EMCY and the
  first node whose heartbeat is late, as text; ``None``: none (or no CANopen).

No clock here: the host computes ages from its own clock and passes them in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from bus.messages import PlcInputs


@dataclass(frozen=True)
class SupervisorInputs:
    di: PlcInputs = field(default_factory=PlcInputs)
    supply_pa: tuple[float | None, float | None] = (None, None)
    hb_age_emulator_s: float = math.inf
    hb_age_controller_s: float = math.inf
    controller_fault: bool = False
    sync_error_m: float | None = None
    position_m: tuple[float | None, float | None] = (None, None)
    sensor_finding: tuple[str | None, str | None] = (None, None)
    canopen_emcy: str | None = None
    canopen_silent: str | None = None

    def __post_init__(self) -> None:
        if len(self.position_m) != 2 or len(self.sensor_finding) != 2:
            raise ValueError("SupervisorInputs.position_m and sensor_finding must have two "
                             "entries each")
        if len(self.supply_pa) != 2:
            raise ValueError(
                f"SupervisorInputs.supply_pa must have two entries, got {self.supply_pa!r}")
        for name in ("hb_age_emulator_s", "hb_age_controller_s"):
            age = getattr(self, name)
            if age < 0.0:  # NaN passes: it is treated as missing
                raise ValueError(f"SupervisorInputs.{name} must be >= 0, got {age!r}")


def pumps_running(di: PlcInputs) -> tuple[bool, bool]:
    return (di.pump_running_ax1, di.pump_running_ax2)


def pressures_ok(di: PlcInputs) -> tuple[bool, bool]:
    return (di.pressure_ok_ax1, di.pressure_ok_ax2)


def amps_enabled(di: PlcInputs) -> tuple[bool, bool]:
    return (di.amp_enabled_ax1, di.amp_enabled_ax2)
