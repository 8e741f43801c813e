"""The paper's identified models (Table 1) and the `arx` plant mode.

Table 1 gives, per axis, a 4th-order ARX model in the regressor form of
Eqs. (24)-(25), sampled at T = 5 ms, input the valve command in volts, output
the rod position in metres:

    y(k) = -a1 y(k-1) - a2 y(k-2) - a3 y(k-3) - a4 y(k-4)
           + b1 u(k-1) + b2 u(k-2) + b3 u(k-3) + b4 u(k-4)

Correction: the paper prints a14 = -0.0761 for G1. With that sign
1 + a1 + a2 + a3 + a4 = -0.152 and A(z) has a real pole at z = 1.12 (an
unstable model that cannot have fitted the data at 98.9 %); with +0.0761 the
coefficients sum to 0, i.e. the model has the integrator at z = 1 that a
valve-controlled cylinder must have, exactly like G2 (whose coefficients also
sum to 0). We use +0.0761.

`arx` plant mode: the Table 1 models were identified from the applied 7 V
step, so they map the *command* to position around that operating point,
dead-zone included. To run them behind an explicit dead-zone DZ (Eq. 20),
the input is DZ(v) and the b coefficients are scaled by 7 / DZ(7), which
leaves the 7 V response exactly as in the paper while giving the plant the
dead-zone the controller has to compensate.
"""

from __future__ import annotations

from dataclasses import dataclass

from emulator.params import DeadZone
from emulator.valve import deadzone
from paper.arx import PAPER_PERIOD_S, TABLE1_G1, TABLE1_G2

SAMPLE_S = PAPER_PERIOD_S
# One copy of Table 1 (with a14 = +0.0761) and of the ARX free-run simulation, in
# paper.arx: the plant mode here and the controller's identification use the same.
TABLE1 = {1: TABLE1_G1, 2: TABLE1_G2}
IDENT_STEP_V = 7.0


@dataclass
class ArxAxis:
    """One Table 1 model behind the dead-zone, stepped every 5 ms (input held between)."""

    theta: tuple[float, ...]
    dz: DeadZone
    pos_m: float = 0.0

    def __post_init__(self) -> None:
        gain = IDENT_STEP_V / deadzone(IDENT_STEP_V, self.dz)
        self._a = [float(v) for v in self.theta[:4]]
        self._b = [float(v) * gain for v in self.theta[4:]]
        self._y0 = self.pos_m
        self._y = [0.0] * 4  # y(k-1) .. y(k-4) as deviations from the start position
        self._u = [0.0] * 4
        self.vel_m_s = 0.0

    def reset_at(self, pos_m: float) -> None:
        """Restart from rest at pos_m keeping the input history (an end stop was hit)."""
        self._y0 = pos_m
        self._y = [0.0] * 4
        self.pos_m = pos_m

    def step(self, volts: float) -> float:
        """Advance one 5 ms sample with valve input `volts`; returns the new position."""
        u = self._u = [deadzone(volts, self.dz), *self._u[:3]]  # u(k) is held over (k, k+1]
        a, b, y = self._a, self._b, self._y
        y_prev = self._y[0]
        dy = (
            -a[0] * y[0]
            - a[1] * y[1]
            - a[2] * y[2]
            - a[3] * y[3]
            + b[0] * u[0]
            + b[1] * u[1]
            + b[2] * u[2]
            + b[3] * u[3]
        )
        self._y = [dy, y[0], y[1], y[2]]
        self.vel_m_s = (dy - y_prev) / SAMPLE_S
        self.pos_m = self._y0 + dy
        return self.pos_m
