"""FFRLS identification on the emulated rig, through the DAQ (Section 2.3).

The excitation is written to the DAC as raw codes and the response read back
as raw ADC counts every 5 ms, exactly what the controller would see on the
real rig; `controller.ffrls` then does the estimation.

* `step` (the paper's): 7 V from 10 mm for 1.5 s, plain 8-parameter ARX.
* `prbs`: seeded random levels beyond the dead-zone (4..8 V, both signs)
  around mid-stroke, identified with the dead-zone regressor in the
  regression (`identify_with_deadzone`), which also estimates delta.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controller.deadzone_inverse import deadzone_delta
from controller.ffrls import identify, identify_with_deadzone, prbs
from emulator.daq import dac_code, dac_volts, position_from_counts
from emulator.openloop import end_stop_s
from emulator.params import RigParams
from emulator.station import Station
from emulator.valve import deadzone
from paper.arx import PAPER_PERIOD_S, nrmse_fit_percent, simulate_arx

TICKS_PER_PERIOD = 5
EXCITATIONS = ("step", "prbs")


@dataclass(frozen=True)
class Identified:
    axis: int
    plant: str
    excitation: str
    theta: tuple[float, ...]
    fit_percent: float
    delta: tuple[float, float, float, float] | None = None
    #: When the rod reached an end stop during the record (None: it stayed in stroke).
    end_stop_s: float | None = None
    #: FFRLS forgetting factor of the fit (1: plain recursive least squares).
    forgetting_factor: float = 1.0

    def as_json(self) -> dict[str, object]:
        out: dict[str, object] = {
            "axis": self.axis,
            "plant": self.plant,
            "theta": list(self.theta),
            "fit_percent": self.fit_percent,
            "excitation": self.excitation,
        }
        if self.delta is not None:
            out["deadzone_estimate"] = list(self.delta)
        out["forgetting_factor"] = self.forgetting_factor
        out["end_stop_s"] = self.end_stop_s
        return out


def record(
    axis: int, plant: str, volts: np.ndarray, seed: int = 0, start_pos_m: float = 0.01
) -> tuple[np.ndarray, np.ndarray]:
    """Apply `volts` (one value per 5 ms) to `axis`; return (applied u [V], measured y [m])."""
    st = Station(plant=plant, seed=seed, start_pos_m=(start_pos_m, start_pos_m), pressurised=True)
    other = 2 if axis == 1 else 1
    u = np.empty(len(volts))
    y = np.empty(len(volts))
    for k, v in enumerate(volts):
        y[k] = position_from_counts(st.read_adc(axis).pos_counts)
        code = dac_code(float(v))
        u[k] = dac_volts(code)
        st.write_dac(axis, code)
        st.write_dac(other, dac_code(0.0))
        for _ in range(TICKS_PER_PERIOD):
            st.tick()
    return u, y


def identify_axis(
    axis: int, plant: str = "physics", excitation: str = "step", seed: int = 0
) -> Identified:
    if axis not in (1, 2):
        raise ValueError(f"axis must be 1 or 2, got {axis!r}")
    if excitation not in EXCITATIONS:
        raise ValueError(f"excitation must be one of {EXCITATIONS}, got {excitation!r}")
    stroke = RigParams().axis(axis).stroke_m
    if excitation == "step":
        u, y = record(axis, plant, np.full(300, 7.0), seed=seed, start_pos_m=0.01)
        res = identify(u, y, lam=1.0)
        return Identified(axis, plant, excitation, res.theta, res.fit_percent,
                          end_stop_s=end_stop_s(_times(y), y, stroke))
    v = prbs(1600, seed, level_min_v=4.0, level_max_v=8.0, min_hold=8, max_hold=30)
    u, y = record(axis, plant, v, seed=seed, start_pos_m=0.1)
    dres = identify_with_deadzone(u, y, lam=1.0)
    u_eff = np.array([deadzone_delta(float(x), dres.delta) for x in u])
    fit = nrmse_fit_percent(y, simulate_arx(dres.theta, u_eff, float(y[0])))
    return Identified(axis, plant, excitation, dres.theta, fit, dres.delta,
                      end_stop_s=end_stop_s(_times(y), y, stroke))


def _times(y: np.ndarray) -> np.ndarray:
    return np.arange(len(y)) * PAPER_PERIOD_S


def identify_both(plant: str, seed: int) -> dict[int, Identified]:
    return {a: identify_axis(a, plant, "step", seed=seed) for a in (1, 2)}


def true_delta_relative(axis: int, rig: RigParams) -> tuple[float, float, float, float]:
    """The valve's dead-zone as seen through a model identified from the 7 V step.

    That model absorbs the gain DZ(7)/7, so relative to it the slopes are
    m * 7/DZ(7) while the break-points are the valve's own.
    """
    dz = rig.axis(axis).deadzone
    g = 7.0 / deadzone(7.0, dz)
    return (dz.m_r * g, dz.m_r * g * dz.b_r_v, dz.m_l * g, dz.m_l * g * dz.b_l_v)
