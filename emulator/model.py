"""What the station needs of a rig model, whichever it is: the nonlinear
physics (:class:`emulator.rig.Rig`) or Table 1's ARX models
(:class:`emulator.arx_rig.ArxRig`); a co-simulated model (an FMU) would be a
third. SI units; axes are 1 and 2."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from emulator.params import RigParams


@dataclass(frozen=True)
class AxisState:
    pos_m: float
    vel_m_s: float
    p1_pa: float
    p2_pa: float
    ps_pa: float
    spool: float
    motor_speed: float


class RigModel(Protocol):
    params: RigParams

    def set_params(self, params: RigParams) -> None: ...

    def set_valve_input(self, axis: int, volts: float) -> None: ...

    def set_supply(self, axis: int, motor_on: bool, unload_closed: bool) -> None: ...

    def set_load_force(self, axis: int, force_n: float) -> None: ...

    def advance(self, dt_s: float) -> None: ...

    def axis_state(self, axis: int) -> AxisState: ...

    def sensed(self, axis: int) -> tuple[float, float, float, float]:
        """(position, p1, p2, p_s): what the sensors see."""
        ...

    def position_m(self, axis: int) -> float: ...

    def valve_input_v(self, axis: int) -> float: ...
