"""Calibrate each axis' valve flow gain to the paper's identified model (Table 1).

The paper gives no supply pressure, orifice area gradient or load; what it
does give is the identified response to a 7 V step: about 0.10 m/s
(G1: 0.1020 m/s, G2: 0.1025 m/s, from B(1)/A'(1)/T of Table 1). The valve
gain k_valve (= C_d w x_v,max sqrt(2/rho), Eq. 1) is the one parameter we
fit: a secant iteration on the mean velocity over the last second of a
1.5 s, 7 V step from 10 mm. Everything else keeps its documented value.

Run `python -m emulator.calibration` to reproduce the defaults in
`emulator.params` (AXIS1_K_VALVE, AXIS2_K_VALVE).
"""

from __future__ import annotations

from dataclasses import replace

from emulator.arx import IDENT_STEP_V, TABLE1
from emulator.openloop import arx_fit_percent, mean_velocity_m_s, run_step
from emulator.params import RigParams
from paper.arx import velocity_gain


def measured_velocity(params: RigParams, axis: int) -> float:
    trace = run_step(IDENT_STEP_V, 1.5, axis=axis, start_pos_m=0.01, params=params)
    return mean_velocity_m_s(trace, params.axis(axis).stroke_m)


def calibrate_axis(params: RigParams, axis: int, tol: float = 1e-5) -> float:
    target = velocity_gain(TABLE1[axis]) * IDENT_STEP_V
    k0 = params.axis(axis).k_valve_m3_s_sqrtpa

    def err(k: float) -> float:
        p = params.with_axis(axis, replace(params.axis(axis), k_valve_m3_s_sqrtpa=k))
        return measured_velocity(p, axis) - target

    e0 = err(k0)
    k1 = k0 * (1.0 + (-e0) / (e0 + target))  # velocity roughly proportional to k
    e1 = err(k1)
    for _ in range(20):
        if abs(e1) < tol * target:
            break
        k0, e0, k1 = k1, e1, k1 - e1 * (k1 - k0) / (e1 - e0)
        e1 = err(k1)
    return k1


def main() -> None:
    params = RigParams()
    for axis in (1, 2):
        k = calibrate_axis(params, axis)
        params = params.with_axis(axis, replace(params.axis(axis), k_valve_m3_s_sqrtpa=k))
        trace = run_step(IDENT_STEP_V, 1.5, axis=axis, params=params)
        print(
            f"AXIS{axis}_K_VALVE = {k:.5e}  # v = {measured_velocity(params, axis):.5f} m/s, "
            f"target {velocity_gain(TABLE1[axis]) * IDENT_STEP_V:.5f}, "
            f"fit {arx_fit_percent(trace, axis):.2f} %"
        )


if __name__ == "__main__":
    main()
