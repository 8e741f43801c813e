"""FFRLS identification on the emulated rig, through the DAQ (Section 2.3).

The excitation is written to the DAC as raw codes and the response read back
as raw ADC counts every control period (the paper's 5 ms unless ``period_s``
says otherwise: whole milliseconds, the station's 1 ms ticks), exactly what
the controller would see on the real rig; `controller.ffrls` then does the
estimation. A model is discrete at the period it was identified at: it
carries that ``period_s`` (``Identified.period_s``, the JSON's ``period_s``).

* `step` (the paper's): 7 V from 10 mm for 1.5 s, plain 8-parameter ARX; at
  any control period.
* `prbs`: seeded random levels beyond the dead-zone (4..8 V, both signs)
  around mid-stroke, identified with the dead-zone regressor in the
  regression (`identify_with_deadzone`), which also estimates delta.
  Open loop: the PRBS balances the command, not the dead-zone's output, so
  the rod can drift to a stop (a warning says when). At any control period
  (the record's 8 s and its 40..150 ms holds in periods).
* `closed`: the identification that holds through the DAQ. Random levels
  beyond the dead-zone (4.5..8 V), each held 40..150 ms; a level's sign is
  random while the measured rod is within +-30 mm of mid-stroke and points
  back towards it outside (a relay position loop, so the rod never nears a
  stop). The FFRLS estimate (with the dead-zone regressor, lambda = 1) starts
  an output-error fit (`controller.refine`), which removes the bias that
  the quantised outputs put into the equation-error estimate. A second
  record, from another seed, validates the model: free-run fit and the
  20-step (100 ms) ahead fit. A staircase of constant commands (0.5..7 V
  both ways, re-centred between steps) gives the break-points a second time,
  from steady velocities. At any control period (its records, holds and
  the 100 ms horizon are written in the paper's 5 ms samples and scaled).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from controller.deadzone_inverse import deadzone_delta
from controller.ffrls import identify, identify_with_deadzone, prbs
from controller.refine import (
    breakpoints,
    hinge_breakpoint,
    k_step_fit_percent,
    refine_output_error,
    simulate,
)
from emulator.daq import dac_code, dac_volts, position_from_counts
from emulator.openloop import end_stop_s
from emulator.params import RigParams
from emulator.station import IO_TICK_S, Station, StationParams
from emulator.valve import deadzone
from paper.arx import (
    PAPER_PERIOD_S,
    TABLE1_G1,
    TABLE1_G2,
    nrmse_fit_percent,
    simulate_arx,
    velocity_gain,
)

EXCITATIONS = ("step", "prbs", "closed")

#: The paper's step: 7 V for this long (300 samples at 5 ms).
STEP_S = 1.5
#: The closed-loop excitation: its record and its held-out record, in 5 ms samples.
CLOSED_SAMPLES = 1600
HELD_OUT_SAMPLES = 800
#: The held-out record's seed is the fit's plus this (another excitation, other noise).
HELD_OUT_SEED_OFFSET = 1000
#: The short-horizon metric: predictions this many samples ahead (100 ms).
K_STEP_HORIZON = 20
#: The staircase: command magnitudes (V) and how long each step is held (samples).
STAIRCASE_V = tuple(float(x) for x in np.arange(0.5, 7.01, 0.25))
STAIRCASE_HOLD = 60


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
    #: `closed` only: what the model does on the held-out record, and the rest.
    validation: Validation | None = None
    #: The sample period the model is discrete at (the control period it was identified at).
    period_s: float = PAPER_PERIOD_S

    def as_json(self) -> dict[str, object]:
        out: dict[str, object] = {
            "axis": self.axis,
            "plant": self.plant,
            "theta": list(self.theta),
            "period_s": self.period_s,
            "fit_percent": self.fit_percent,
            "excitation": self.excitation,
        }
        if self.delta is not None:
            out["deadzone_estimate"] = list(self.delta)
        out["forgetting_factor"] = self.forgetting_factor
        out["end_stop_s"] = self.end_stop_s
        if self.validation is not None:
            out["validation"] = self.validation.as_json()
        return out


@dataclass(frozen=True)
class Validation:
    """The closed-loop identification's evidence: each number from a run."""

    ffrls_fit_percent: float
    """Free-run fit of the FFRLS model (before the output-error fit), fit record."""
    held_out_fit_percent: float
    """Free-run fit of the final model on the held-out record."""
    held_out_k_step_fit_percent: float
    """`K_STEP_HORIZON`-step-ahead fit on the held-out record."""
    ffrls_held_out_fit_percent: float
    velocity_gain_m_s_v: float
    """Steady velocity per volt of the model, B(1) / (T A'(1))."""
    breakpoints_v: tuple[float, float]
    """(b_r, b_l) of the output-error fit."""
    staircase_breakpoints_v: tuple[float, float]
    """(b_r, b_l) from the staircase's steady velocities."""
    samples_used: int
    seed_held_out: int

    def as_json(self) -> dict[str, object]:
        return {
            "ffrls_fit_percent": self.ffrls_fit_percent,
            "ffrls_held_out_fit_percent": self.ffrls_held_out_fit_percent,
            "held_out_fit_percent": self.held_out_fit_percent,
            "held_out_k_step_fit_percent": self.held_out_k_step_fit_percent,
            "k_step_horizon_s": K_STEP_HORIZON * PAPER_PERIOD_S,
            "velocity_gain_m_s_v": self.velocity_gain_m_s_v,
            "breakpoints_v": list(self.breakpoints_v),
            "staircase_breakpoints_v": list(self.staircase_breakpoints_v),
            "samples_used": self.samples_used,
            "seed_held_out": self.seed_held_out,
        }


class _Probe:
    """One axis of an emulated station, driven and read through the DAQ every period."""

    def __init__(self, axis: int, plant: str, seed: int, start_pos_m: float,
                 period_s: float = PAPER_PERIOD_S, station: StationParams | None = None) -> None:
        self.axis = axis
        self.other = 2 if axis == 1 else 1
        self.ticks = round(period_s / IO_TICK_S)
        if self.ticks < 1 or abs(self.ticks * IO_TICK_S - period_s) > 1e-12:
            raise ValueError(f"period_s must be a whole number of the station's "
                             f"{IO_TICK_S * 1e3:g} ms ticks, got {period_s}")
        self.st = Station(station, plant=plant, seed=seed,
                          start_pos_m=(start_pos_m, start_pos_m), pressurised=True)

    def position_m(self) -> float:
        return position_from_counts(self.st.read_adc(self.axis).pos_counts)

    def apply(self, volts: float) -> float:
        """Command `volts` for one period; return the volts the DAC gave."""
        code = dac_code(volts)
        self.st.write_dac(self.axis, code)
        self.st.write_dac(self.other, dac_code(0.0))
        for _ in range(self.ticks):
            self.st.tick()
        return dac_volts(code)


def record(
    axis: int, plant: str, volts: np.ndarray, seed: int = 0, start_pos_m: float = 0.01,
    period_s: float = PAPER_PERIOD_S, station: StationParams | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Apply `volts` (one value per period) to `axis`; return (applied u [V], measured y [m])."""
    probe = _Probe(axis, plant, seed, start_pos_m, period_s, station)
    u = np.empty(len(volts))
    y = np.empty(len(volts))
    for k, v in enumerate(volts):
        y[k] = probe.position_m()
        u[k] = probe.apply(float(v))
    return u, y


def record_closed(
    axis: int, plant: str, n: int, seed: int, *, mid_m: float = 0.1, band_m: float = 0.03,
    levels_v: tuple[float, float] = (4.5, 8.0), hold: tuple[int, int] = (8, 30),
    period_s: float = PAPER_PERIOD_S,
) -> tuple[np.ndarray, np.ndarray]:
    """The `closed` excitation: return (applied v [V], measured y [m]), n samples
    (``hold``: periods)."""
    probe = _Probe(axis, plant, seed, mid_m, period_s)
    rng = np.random.default_rng(seed)
    u = np.empty(n)
    y = np.empty(n)
    left, level = 0, 0.0
    for k in range(n):
        y[k] = probe.position_m()
        if left == 0:
            left = int(rng.integers(hold[0], hold[1] + 1))
            magnitude = float(rng.uniform(*levels_v))
            if y[k] > mid_m + band_m:
                sign = -1.0
            elif y[k] < mid_m - band_m:
                sign = 1.0
            else:
                sign = 1.0 if rng.random() < 0.5 else -1.0
            level = sign * magnitude
        left -= 1
        u[k] = probe.apply(level)
    return u, y


def staircase(
    axis: int, plant: str, seed: int, levels_v: tuple[float, ...] = STAIRCASE_V,
    hold: int = STAIRCASE_HOLD, mid_m: float = 0.1, recentre_v: float = 5.0,
    period_s: float = PAPER_PERIOD_S,
) -> np.ndarray:
    """Steady velocity at each command of a staircase: rows (v [V], velocity [m/s]).

    Each magnitude is applied both ways from mid-stroke; before each step a
    bang-bang move at `recentre_v` brings the rod back across mid-stroke and
    0.1 s at 0 V lets it settle. The velocity is the slope of a line through
    the last two thirds of the step's samples.
    """
    probe = _Probe(axis, plant, seed, mid_m, period_s)
    t = np.arange(hold) * period_s
    tail = slice(hold // 3, hold)
    per = PAPER_PERIOD_S / period_s
    rows = []
    for magnitude in levels_v:
        for sign in (1.0, -1.0):
            _recentre(probe, mid_m, recentre_v, round(400 * per), round(20 * per), period_s)
            ys = np.empty(hold)
            v = 0.0
            for k in range(hold):
                ys[k] = probe.position_m()
                v = probe.apply(sign * magnitude)
            rows.append((v, float(np.polyfit(t[tail], ys[tail], 1)[0])))
    return np.array(rows)


def _recentre(probe: _Probe, mid_m: float, volts: float, max_periods: int = 400,
              settle_periods: int = 20, period_s: float = PAPER_PERIOD_S) -> None:
    below = probe.position_m() < mid_m
    for _ in range(max_periods):
        if (probe.position_m() < mid_m) != below:
            break
        probe.apply(volts if below else -volts)
    else:
        raise ValueError(f"the rod did not cross mid-stroke within "
                         f"{max_periods * period_s * 1e3:g} ms at {volts} V: is the valve's "
                         f"dead-zone wider than that?")
    for _ in range(settle_periods):
        probe.apply(0.0)


def staircase_breakpoints(rows: np.ndarray) -> tuple[float, float]:
    pos = rows[rows[:, 0] > 0.0]
    neg = rows[rows[:, 0] < 0.0]
    return hinge_breakpoint(pos[:, 0], pos[:, 1]), -hinge_breakpoint(-neg[:, 0], -neg[:, 1])


def in_stroke_prefix(y: np.ndarray, stroke_m: float, margin_m: float = 0.005) -> int:
    """How many samples from the start stay more than `margin_m` from both stops."""
    near = np.nonzero((y <= margin_m) | (y >= stroke_m - margin_m))[0]
    return len(y) if len(near) == 0 else int(near[0])


def identify_closed(axis: int, plant: str, seed: int,
                    period_s: float = PAPER_PERIOD_S) -> Identified:
    """The `closed` identification (see the module's docstring), at ``period_s``: its
    records, holds and horizon are the 5 ms ones' times in periods."""
    stroke = RigParams().axis(axis).stroke_m
    per = PAPER_PERIOD_S / period_s
    n, n_held = round(CLOSED_SAMPLES * per), round(HELD_OUT_SAMPLES * per)
    hold = (max(1, round(8 * per)), max(1, round(30 * per)))
    u, y = record_closed(axis, plant, n, seed, hold=hold, period_s=period_s)
    used = in_stroke_prefix(y, stroke)
    if used < n // 2:
        raise ValueError(f"axis {axis} came within 5 mm of an end stop at "
                         f"{used * period_s:.3f} s of the closed-loop record")
    u, y = u[:used], y[:used]
    start = identify_with_deadzone(u, y, lam=1.0)
    oe = refine_output_error(u, y, start.theta, start.delta)
    held = seed + HELD_OUT_SEED_OFFSET
    uv, yv = record_closed(axis, plant, n_held, held, hold=hold, period_s=period_s)
    y0 = float(yv[0])
    rows = staircase(axis, plant, seed, hold=round(STAIRCASE_HOLD * per), period_s=period_s)
    validation = Validation(
        ffrls_fit_percent=oe.start_fit_percent,
        ffrls_held_out_fit_percent=nrmse_fit_percent(
            yv, simulate(start.theta, start.delta, uv, y0)),
        held_out_fit_percent=nrmse_fit_percent(yv, simulate(oe.theta, oe.delta, uv, y0)),
        held_out_k_step_fit_percent=k_step_fit_percent(oe.theta, oe.delta, uv, yv,
                                                       round(K_STEP_HORIZON * per)),
        velocity_gain_m_s_v=velocity_gain(oe.theta, period_s),
        breakpoints_v=breakpoints(oe.delta),
        staircase_breakpoints_v=staircase_breakpoints(rows),
        samples_used=used,
        seed_held_out=held,
    )
    return Identified(axis, plant, "closed", oe.theta, oe.fit_percent, oe.delta,
                      end_stop_s=end_stop_s(_times(y, period_s), y, stroke),
                      validation=validation, period_s=period_s)


def identify_axis(
    axis: int, plant: str = "physics", excitation: str = "step", seed: int = 0,
    period_s: float = PAPER_PERIOD_S, station: StationParams | None = None,
) -> Identified:
    """One axis' model, discrete at ``period_s`` (the control period it is for);
    ``station``: the station's settings (its rig, an FMU plant's variables) for the step."""
    if axis not in (1, 2):
        raise ValueError(f"axis must be 1 or 2, got {axis!r}")
    if excitation not in EXCITATIONS:
        raise ValueError(f"excitation must be one of {EXCITATIONS}, got {excitation!r}")
    if excitation == "closed":
        return identify_closed(axis, plant, seed, period_s)
    stroke = (station.rig if station else RigParams()).axis(axis).stroke_m
    if excitation == "step":
        n = round(STEP_S / period_s)
        u, y = record(axis, plant, np.full(n, 7.0), seed=seed, start_pos_m=0.01,
                      period_s=period_s, station=station)
        res = identify(u, y, lam=1.0)
        return Identified(axis, plant, excitation, res.theta, res.fit_percent,
                          end_stop_s=end_stop_s(_times(y, period_s), y, stroke),
                          period_s=period_s)
    per = PAPER_PERIOD_S / period_s  # the record is written in the paper's 5 ms samples
    v = prbs(round(1600 * per), seed, level_min_v=4.0, level_max_v=8.0,
             min_hold=max(1, round(8 * per)), max_hold=max(1, round(30 * per)))
    u, y = record(axis, plant, v, seed=seed, start_pos_m=0.1, period_s=period_s)
    dres = identify_with_deadzone(u, y, lam=1.0)
    u_eff = np.array([deadzone_delta(float(x), dres.delta) for x in u])
    fit = nrmse_fit_percent(y, simulate_arx(dres.theta, u_eff, float(y[0])))
    return Identified(axis, plant, excitation, dres.theta, fit, dres.delta,
                      end_stop_s=end_stop_s(_times(y, period_s), y, stroke), period_s=period_s)


def _times(y: np.ndarray, period_s: float = PAPER_PERIOD_S) -> np.ndarray:
    return np.arange(len(y)) * period_s


def identify_both(plant: str, seed: int, period_s: float = PAPER_PERIOD_S,
                  station: StationParams | None = None) -> dict[int, Identified]:
    """Both axes' step models at the control period ``period_s``."""
    return {a: identify_axis(a, plant, "step", seed=seed, period_s=period_s, station=station)
            for a in (1, 2)}


def identify_both_closed(plant: str, seed: int) -> dict[int, Identified]:
    return {a: identify_closed(a, plant, seed) for a in (1, 2)}


def true_delta_relative(axis: int, rig: RigParams) -> tuple[float, float, float, float]:
    """The valve's dead-zone as seen through a model identified from the 7 V step.

    That model absorbs the gain DZ(7)/7, so relative to it the slopes are
    m * 7/DZ(7) while the break-points are the valve's own.
    """
    dz = rig.axis(axis).deadzone
    g = 7.0 / deadzone(7.0, dz)
    return (dz.m_r * g, dz.m_r * g * dz.b_r_v, dz.m_l * g, dz.m_l * g * dz.b_l_v)


#: The closed-loop identification's targets on the emulated rig (held-out fit,
#: break-points, velocity gain against Table 1 on the arx plant).
TARGET_HELD_OUT_FIT_PERCENT = 95.0
TARGET_BREAKPOINT_V = 0.1
TARGET_VELOCITY_GAIN = 0.02


def closed_rows(
    seeds: range, plants: tuple[str, ...], progress: Callable[[str], None] | None = None
) -> list[dict[str, object]]:
    """The `closed` identification for every plant, axis and seed: one row each."""
    rows = []
    rig = RigParams()
    runs = [(p, a, s) for p in plants for a in (1, 2) for s in seeds]
    for i, (plant, ax, s) in enumerate(runs, 1):
        res = identify_closed(ax, plant, s)
        v = res.validation
        assert v is not None  # identify_closed always validates
        dz = rig.axis(ax).deadzone
        table1 = TABLE1_G1 if ax == 1 else TABLE1_G2
        rows.append({
            "plant": plant, "axis": ax, "seed": s,
            "ffrls_held_out_fit_percent": v.ffrls_held_out_fit_percent,
            "held_out_fit_percent": v.held_out_fit_percent,
            "held_out_k_step_fit_percent": v.held_out_k_step_fit_percent,
            "velocity_gain_error": v.velocity_gain_m_s_v / velocity_gain(table1) - 1.0,
            "breakpoints_v": list(v.breakpoints_v),
            "staircase_breakpoints_v": list(v.staircase_breakpoints_v),
            "true_breakpoints_v": [dz.b_r_v, dz.b_l_v],
            "staircase_breakpoint_error_v": max(
                abs(v.staircase_breakpoints_v[0] - dz.b_r_v),
                abs(v.staircase_breakpoints_v[1] - dz.b_l_v)),
            "theta": list(res.theta),
        })
        rows[-1]["meets_targets"] = _meets_targets(rows[-1])
        if progress is not None:
            progress(f"[identify] {i}/{len(runs)} {plant} axis {ax} seed {s}: held-out fit "
                     f"{v.held_out_fit_percent:.1f} %")
    return rows


def closed_markdown(rows: list[dict[str, object]]) -> str:
    """The table of `closed_rows`, with the targets and whether each row meets them."""
    head = (
        "| plant | axis | seed | held-out fit, FFRLS | held-out fit | 100 ms-ahead fit "
        "| velocity gain vs Table 1 | b_r, b_l (output error) | b_r, b_l (staircase) "
        "| true b_r, b_l | targets |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        oe = r["breakpoints_v"]
        sc = r["staircase_breakpoints_v"]
        tr = r["true_breakpoints_v"]
        assert isinstance(oe, list) and isinstance(sc, list) and isinstance(tr, list)
        ok = r["meets_targets"]
        lines.append(
            f"| {r['plant']} | {r['axis']} | {r['seed']} "
            f"| {r['ffrls_held_out_fit_percent']:.1f} % | {r['held_out_fit_percent']:.1f} % "
            f"| {r['held_out_k_step_fit_percent']:.1f} % | {r['velocity_gain_error']:+.2%} "
            f"| {oe[0]:.3f}, {oe[1]:.3f} | {sc[0]:.3f}, {sc[1]:.3f} | {tr[0]:.2f}, {tr[1]:.2f} "
            f"| {'met' if ok else 'MISSED'} |")
    note = (
        f"\nTargets: held-out free-run fit >= {TARGET_HELD_OUT_FIT_PERCENT:g} %, staircase "
        f"break-points within {TARGET_BREAKPOINT_V:g} V of the valve's, and on the arx plant the "
        f"velocity gain within {TARGET_VELOCITY_GAIN:.0%} of Table 1's. Held-out: a record of "
        f"{HELD_OUT_SAMPLES * PAPER_PERIOD_S:g} s from another seed; FFRLS lambda = 1.\n")
    return head + "\n".join(lines) + "\n" + note


def _meets_targets(r: dict[str, object]) -> bool:
    fit = r["held_out_fit_percent"]
    bp = r["staircase_breakpoint_error_v"]
    vg = r["velocity_gain_error"]
    assert isinstance(fit, float) and isinstance(bp, float) and isinstance(vg, float)
    gain_ok = r["plant"] != "arx" or abs(vg) <= TARGET_VELOCITY_GAIN
    return fit >= TARGET_HELD_OUT_FIT_PERCENT and bp <= TARGET_BREAKPOINT_V and gain_ok
