"""Open-loop runs of one axis: the 7 V step of the paper's identification (Section 2.3).

Pure: returns arrays, writes nothing. Used by `twinrig plant`, by the
calibration and by the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from emulator import hydraulics as hy
from emulator.arx import SAMPLE_S, TABLE1, ArxAxis
from emulator.params import RigParams
from emulator.rig import Rig
from paper.arx import nrmse_fit_percent, simulate_arx
from paper.names import PLANTS


@dataclass(frozen=True)
class StepTrace:
    """One row per 5 ms sample, SI units. Pressures are NaN in the `arx` plant (not modelled)."""

    t_s: np.ndarray
    volts: np.ndarray
    pos_m: np.ndarray
    vel_m_s: np.ndarray
    p1_pa: np.ndarray
    p2_pa: np.ndarray
    ps_pa: np.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        return {
            "t_s": self.t_s,
            "valve_cmd_v": self.volts,
            "pos_m": self.pos_m,
            "vel_m_s": self.vel_m_s,
            "p1_pa": self.p1_pa,
            "p2_pa": self.p2_pa,
            "ps_pa": self.ps_pa,
        }


def run_step(
    volts: float,
    duration_s: float,
    axis: int = 1,
    start_pos_m: float = 0.01,
    plant: str = "physics",
    params: RigParams | None = None,
) -> StepTrace:
    """Constant valve input `volts` from t = 0 on a pressurised, resting rig."""
    if plant not in PLANTS:
        raise ValueError(f"plant must be one of {PLANTS}, got {plant!r}")
    if axis not in (1, 2):
        raise ValueError(f"axis must be 1 or 2, got {axis!r}")
    if not -10.0 <= volts <= 10.0:
        raise ValueError(f"volts must be within -10..+10 V, got {volts!r}")
    if not 0.0 < duration_s <= 600.0:
        raise ValueError(f"duration must be within (0, 600] s, got {duration_s!r}")
    params = params or RigParams()
    n = round(duration_s / SAMPLE_S)
    t = np.arange(n + 1) * SAMPLE_S
    pos = np.empty(n + 1)
    vel = np.empty(n + 1)
    p1 = np.full(n + 1, np.nan)
    p2 = np.full(n + 1, np.nan)
    ps = np.full(n + 1, np.nan)
    if plant == "physics":
        start = (start_pos_m, start_pos_m)
        rig = Rig(params, start_pos_m=start, pressurised=True)
        rig.set_valve_input(axis, volts)
        for k in range(n + 1):
            s = rig.axis_state(axis)
            pos[k], vel[k], p1[k], p2[k], ps[k] = s.pos_m, s.vel_m_s, s.p1_pa, s.p2_pa, s.ps_pa
            if k < n:
                rig.advance(SAMPLE_S)
    else:
        model = ArxAxis(TABLE1[axis], params.axis(axis).deadzone, pos_m=start_pos_m)
        pos[0], vel[0] = start_pos_m, 0.0
        for k in range(1, n + 1):
            pos[k] = model.step(volts)
            vel[k] = model.vel_m_s
    return StepTrace(t, np.full(n + 1, volts), pos, vel, p1, p2, ps)


def arx_fit_percent(trace: StepTrace, axis: int) -> float:
    """Fit of a run against the Table 1 model driven by the same command from the same start."""
    y_arx = simulate_arx(TABLE1[axis], trace.volts, y0=float(trace.pos_m[0]))
    return nrmse_fit_percent(y_arx, trace.pos_m)


def end_stop_s(t_s: np.ndarray, pos_m: np.ndarray, stroke_m: float,
               margin_m: float = 0.002) -> float | None:
    """When the rod first reached an end stop (within ``margin_m`` of 0 or of
    the stroke), or None if it stayed in stroke for the whole record."""
    at_stop = (pos_m <= margin_m) | (pos_m >= stroke_m - margin_m)
    hits = np.nonzero(at_stop)[0]
    return None if len(hits) == 0 else float(t_s[int(hits[0])])


def mean_velocity_m_s(
    trace: StepTrace, stroke_m: float, window_s: float = 1.0, margin_m: float = 0.002
) -> float:
    """Mean velocity over the last `window_s` before an end stop (or the end of the run)."""
    in_stroke = (trace.pos_m > margin_m) & (trace.pos_m < stroke_m - margin_m)
    moving = np.nonzero(~in_stroke[1:])[0]
    end = len(trace.t_s) - 1 if len(moving) == 0 else int(moving[0])
    start = max(0, end - round(window_s / SAMPLE_S))
    dt = trace.t_s[end] - trace.t_s[start]
    if dt <= 0.0:
        raise ValueError("run too short to measure a velocity")
    return float((trace.pos_m[end] - trace.pos_m[start]) / dt)


def run_commands(
    params: RigParams,
    axis: int,
    volts: np.ndarray,
    period_s: float,
    start_pos_m: float,
    settle_s: float = 0.0,
    start_pressures_pa: tuple[float, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The physics plant (the emulator's :class:`Rig`, its numba right-hand side)
    driven on ``axis`` by ``volts[k]`` held over period k, from rest, pressurised,
    at ``start_pos_m`` (the other axis at rest at 0 V). Returns (pos, p1, p2)
    sampled at the start of every period and after the last: n + 1 values each.

    ``settle_s``: first that long at 0 V, a rig that stood still before the record
    (the chambers' leakage moves the rod a little until friction holds it); the
    positions returned are then shifted by what it moved, so that they start at
    ``start_pos_m`` (a shift of a fraction of a millimetre: putting the rod back
    instead would compress the locked chambers). ``start_pressures_pa``: the
    chambers' pressures at the start (recorded ones), after the settling."""
    if axis not in (1, 2):
        raise ValueError(f"axis must be 1 or 2, got {axis!r}")
    rig = Rig(params, start_pos_m=(start_pos_m, start_pos_m), pressurised=True)
    o = (axis - 1) * hy.N_AXIS_X
    shift = 0.0
    if settle_s > 0.0:
        rig.advance(round(settle_s / 1e-3) * 1e-3)
        shift = start_pos_m - float(rig.x[o + hy.Y])
    if start_pressures_pa is not None:
        rig.x[o + hy.P1], rig.x[o + hy.P2] = start_pressures_pa
    n = len(volts)
    pos = np.empty(n + 1)
    p1 = np.empty(n + 1)
    p2 = np.empty(n + 1)
    pos[0], p1[0], p2[0], _ = rig.sensed(axis)
    out = rig.advance_commanded(axis, np.asarray(volts, dtype=float), period_s)
    pos[1:], p1[1:], p2[1:] = out[:, 0], out[:, 1], out[:, 2]
    return pos + shift, p1, p2
