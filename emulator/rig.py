"""The two-axis rig: physics state, inputs held over each I/O tick, fixed-step integration.

Pure (no I/O, no clock): time advances only through `advance(dt_s)`.

Integration scheme: classical 4th-order Runge-Kutta with a fixed step
(default 0.2 ms, five sub-steps per 1 ms I/O tick), inputs held constant over
the tick (zero-order hold, as from a DAC). Why this is sound for these stiff
dynamics: the fastest eigenvalues of the linearised model are the end-stop
contact (omega ~ 1000 rad/s), the friction smoothing slope (F_s / (v_tanh m)
~ 4000 1/s), the hydraulic mode (omega_h ~ 400-700 rad/s) and the
pressure/orifice modes at small chamber volume (<= ~1e4 1/s); with h = 0.2 ms
all lie inside RK4's stability region (|lambda h| < 2.78 on both axes), which
`tests/unit/emulator/test_rk4.py` checks numerically from the
Jacobian over the operating envelope. RK4's 4th-order accuracy then gives
position errors far below the 0.05 mm required against a tight implicit
reference (scipy Radau). An implicit scheme would allow larger steps, but
needs a Jacobian solve per step; RK4 compiled with numba is cheaper here.
"""

from __future__ import annotations

import numpy as np

from emulator import hydraulics as hy
from emulator.model import AxisState
from emulator.params import RigParams, pack
from emulator.valve import spool_command


def initial_state(
    params: RigParams, start_pos_m: tuple[float, float], pressurised: bool
) -> np.ndarray:
    """State at rest. Pressurised: motor at speed, supply at relief setting, chambers preloaded."""
    params.check_start(start_pos_m)
    x = np.zeros(hy.N_X)
    for i, (ax, sup) in enumerate(((params.axis1, params.supply1), (params.axis2, params.supply2))):
        o = i * hy.N_AXIS_X
        x[o + hy.Y] = start_pos_m[i]
        if pressurised:
            ps = sup.p_max_pa  # no consumer: all pump flow over the relief valve
            x[o + hy.PS] = ps
            x[o + hy.WM] = 1.0
            # locked chambers at force balance p1 A1 = p2 A2
            x[o + hy.P2] = 0.4 * ps
            x[o + hy.P1] = x[o + hy.P2] * ax.annulus_area_m2 / ax.piston_area_m2
    return x


class Rig:
    """Both axes and their power units. Inputs are held until changed."""

    def __init__(
        self,
        params: RigParams | None = None,
        start_pos_m: tuple[float, float] = (0.01, 0.01),
        pressurised: bool = True,
    ) -> None:
        self.params = params or RigParams()
        self._p = pack(self.params)
        self.x = initial_state(self.params, start_pos_m, pressurised)
        self.u = np.zeros(hy.N_U)
        self.t_s = 0.0
        self._valve_v = [0.0, 0.0]
        self._spool_frozen = [False, False]
        for i in (1, 2):
            self.set_supply(i, motor_on=pressurised, unload_closed=pressurised)
        self._h = 1.0e-3 / self.params.substeps_per_ms

    # ---- inputs ----
    def set_params(self, params: RigParams) -> None:
        """Swap parameters mid-run (wear, coupling change, pump trip scenarios)."""
        self.params = params
        self._p = pack(params)
        for i in (1, 2):
            self.set_valve_input(i, self._valve_v[i - 1])

    def set_valve_input(self, axis: int, volts: float) -> None:
        """Voltage at the valve amplifier output (what the valve's dead-zone sees)."""
        ax = self.params.axis(axis)
        self._valve_v[axis - 1] = volts
        if self._spool_frozen[axis - 1]:
            return
        self.u[(axis - 1) * hy.N_AXIS_U + hy.U_XCMD] = spool_command(
            volts, ax.deadzone, ax.full_scale_v
        )

    def freeze_spool(self, axis: int, frozen: bool) -> None:
        """Stuck spool (a fault): it stays where it is and ignores the valve input.

        The spool command is set to the spool's own position, so Eq. (18) gives
        x_s' = 0 exactly; unfreezing makes the spool follow the held input again.
        """
        self._spool_frozen[axis - 1] = False
        if frozen:
            i = (axis - 1) * hy.N_AXIS_U + hy.U_XCMD
            self.u[i] = self.x[(axis - 1) * hy.N_AXIS_X + hy.XS]
            self._spool_frozen[axis - 1] = True
        else:
            self.set_valve_input(axis, self._valve_v[axis - 1])

    def set_supply(self, axis: int, motor_on: bool, unload_closed: bool) -> None:
        o = (axis - 1) * hy.N_AXIS_U
        self.u[o + hy.U_MOTOR] = 1.0 if motor_on else 0.0
        self.u[o + hy.U_UNLOAD_CLOSED] = 1.0 if unload_closed else 0.0

    def set_load_force(self, axis: int, force_n: float) -> None:
        """External force on rod `axis`, positive opposing extension."""
        self.u[(axis - 1) * hy.N_AXIS_U + hy.U_FORCE] = force_n

    def load_force_n(self, axis: int) -> float:
        return float(self.u[(axis - 1) * hy.N_AXIS_U + hy.U_FORCE])

    # ---- time ----
    def advance(self, dt_s: float) -> None:
        """Integrate dt_s (a whole number of sub-steps) with the inputs held."""
        n = round(dt_s / self._h)
        if n < 1 or abs(n * self._h - dt_s) > 1e-12:
            raise ValueError(
                f"dt_s must be a positive multiple of the {self._h} s sub-step, got {dt_s!r}"
            )
        hy.rk4_advance(self.x, self.u, self._p, self._h, n)
        self.t_s += dt_s

    def advance_commanded(self, axis: int, volts: np.ndarray, tick_s: float) -> np.ndarray:
        """Hold ``volts[i]`` at ``axis``'s valve over tick i (``tick_s`` each) in turn;
        returns (len(volts), 3): the axis' position, p1 and p2 after each tick. The
        same as :meth:`set_valve_input` and :meth:`advance` tick by tick, in one
        compiled loop (a fit runs the plant thousands of times)."""
        n = round(tick_s / self._h)
        if n < 1 or abs(n * self._h - tick_s) > 1e-12:
            raise ValueError(
                f"tick_s must be a positive multiple of the {self._h} s sub-step, got {tick_s!r}"
            )
        ax = self.params.axis(axis)
        cache: dict[float, float] = {}
        x_cmd = np.empty(len(volts))
        for i, v in enumerate(volts):
            fv = float(v)
            c = cache.get(fv)
            if c is None:
                c = cache[fv] = spool_command(fv, ax.deadzone, ax.full_scale_v)
            x_cmd[i] = c
        out = np.empty((len(volts), 3))
        i_cmd = (axis - 1) * hy.N_AXIS_U + hy.U_XCMD
        hy.rk4_commanded(self.x, self.u, self._p, self._h, n, i_cmd, x_cmd,
                         (axis - 1) * hy.N_AXIS_X, out)
        if len(volts):
            self._valve_v[axis - 1] = float(volts[-1])
        self.t_s += len(volts) * tick_s
        return out

    # ---- outputs ----
    def axis_state(self, axis: int) -> AxisState:
        o = (axis - 1) * hy.N_AXIS_X
        x = self.x
        return AxisState(
            float(x[o + hy.Y]),
            float(x[o + hy.V]),
            float(x[o + hy.P1]),
            float(x[o + hy.P2]),
            float(x[o + hy.PS]),
            float(x[o + hy.XS]),
            float(x[o + hy.WM]),
        )

    def sensed(self, axis: int) -> tuple[float, float, float, float]:
        """(position, p1, p2, p_s): what the sensors see; cheaper than axis_state()."""
        o = (axis - 1) * hy.N_AXIS_X
        x = self.x
        return (float(x[o + hy.Y]), float(x[o + hy.P1]), float(x[o + hy.P2]), float(x[o + hy.PS]))

    def position_m(self, axis: int) -> float:
        return float(self.x[(axis - 1) * hy.N_AXIS_X + hy.Y])

    def valve_input_v(self, axis: int) -> float:
        return self._valve_v[axis - 1]
