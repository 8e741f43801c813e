"""The `arx` plant mode with the Rig's interface: Table 1 models behind the true dead-zones.

Each ARX model steps every 5 ms (its sampling period) using the valve input
held at the start of that sample. Pressures are not part of the model: the
supply pressure follows a first-order lag to its nominal value while the
motor runs and the unloading valve is closed, and the rod moves only while
the supply is above half of nominal ("without pressure nothing moves");
chamber pressures read NaN (the ADC reads 0 counts).
"""

from __future__ import annotations

import math

from emulator.arx import SAMPLE_S, TABLE1, ArxAxis
from emulator.model import AxisState
from emulator.params import RigParams

_SUPPLY_TAU_S = 0.2


class ArxRig:
    def __init__(
        self,
        params: RigParams | None = None,
        start_pos_m: tuple[float, float] = (0.01, 0.01),
        pressurised: bool = True,
    ) -> None:
        self.params = params or RigParams()
        self.params.check_start(start_pos_m)
        self.t_s = 0.0
        self._models = [
            ArxAxis(TABLE1[i + 1], self.params.axis(i + 1).deadzone, start_pos_m[i])
            for i in range(2)
        ]
        self._valve_v = [0.0, 0.0]
        self._supply_on = [pressurised, pressurised]
        self._motor = [1.0 if pressurised else 0.0] * 2
        self._ps = [self._nominal(i) if pressurised else 0.0 for i in range(2)]
        self._pos = list(start_pos_m)
        self._vel = [0.0, 0.0]
        self._since_sample_s = 0.0

    def _nominal(self, i: int) -> float:
        return self.params.supply1.p_max_pa if i == 0 else self.params.supply2.p_max_pa

    def set_params(self, params: RigParams) -> None:
        self.params = params
        for i, m in enumerate(self._models):
            m.dz = params.axis(i + 1).deadzone  # wear scenarios change the true dead-zone

    def set_valve_input(self, axis: int, volts: float) -> None:
        self._valve_v[axis - 1] = volts

    def set_supply(self, axis: int, motor_on: bool, unload_closed: bool) -> None:
        self._motor[axis - 1] = 1.0 if motor_on else 0.0
        self._supply_on[axis - 1] = motor_on and unload_closed

    def set_load_force(self, axis: int, force_n: float) -> None:
        """Not modelled by Table 1 (identified without load); accepted and ignored."""

    def advance(self, dt_s: float) -> None:
        if dt_s <= 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        for i in range(2):
            target = self._nominal(i) if self._supply_on[i] else 0.0
            self._ps[i] += (target - self._ps[i]) * (1.0 - math.exp(-dt_s / _SUPPLY_TAU_S))
        self._since_sample_s += dt_s
        self.t_s += dt_s
        while self._since_sample_s >= SAMPLE_S - 1e-12:
            self._since_sample_s -= SAMPLE_S
            for i, m in enumerate(self._models):
                pressurised = self._ps[i] > 0.5 * self._nominal(i)
                y_prev = self._pos[i]
                y = m.step(self._valve_v[i] if pressurised else 0.0)
                stroke = self.params.axis(i + 1).stroke_m
                if y < 0.0 or y > stroke:  # end stops: the integrator model cannot pass them
                    y = min(max(y, 0.0), stroke)
                    m.pos_m = y
                    m.reset_at(y)
                self._pos[i] = y
                self._vel[i] = (y - y_prev) / SAMPLE_S

    def axis_state(self, axis: int) -> AxisState:
        i = axis - 1
        return AxisState(
            self._pos[i], self._vel[i], math.nan, math.nan, self._ps[i], math.nan, self._motor[i]
        )

    def sensed(self, axis: int) -> tuple[float, float, float, float]:
        i = axis - 1
        return (self._pos[i], math.nan, math.nan, self._ps[i])

    def position_m(self, axis: int) -> float:
        return self._pos[axis - 1]

    def valve_input_v(self, axis: int) -> float:
        return self._valve_v[axis - 1]
