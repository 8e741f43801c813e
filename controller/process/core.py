"""The controller's core: the law, the reference and the per-period record.

No I/O, no clock: :class:`ControllerCore` is stepped once per period with the
positions a bus side decoded, by the controller process's driver over a bus
and by :func:`twinrig.closedloop.run` in one process: the same core both ways.

The reference is one of Section 5's trajectories, a profile file (scenario
``file``: ``runtime.profile``, read when the core is built) or, scenario
``bus``, the value the bus side last decoded, handed in before each period
(:meth:`ControllerCore.set_bus_reference`). Common to both axes or one per
axis: the trace's ``r_m``/``r_ref_m`` are axis 1's (both axes' when common),
``r2_m``/``r2_ref_m`` axis 2's; with a reference per axis ``sync_error_m`` is
the deviation from the commanded difference, (y1 - y2) - (r1_td - r2_td).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from controller.approach import Approach
from controller.ffrls import identify
from controller.law import SyncLaw
from controller.limits import Limits
from controller.paramsets import law_variant
from controller.run import ControlSpec, law_params, summarise
from controller.trajectories import Trajectory, by_name, feasibility, from_samples
from paper.arx import resample_arx, velocity_gain
from runtime.common import RuntimeFailure
from runtime.config import Config
from runtime.profile import load_profile

LAW_COLUMNS = ("t_s", "r_m", "r_ref_m", "y1_m", "y2_m", "v1_v", "v2_v", "u_e_v", "u_c1_v",
               "u_c2_v", "sync_error_m", "track_error1_m", "track_error2_m",
               "d1_mr", "d1_mrbr", "d1_ml", "d1_mlbl", "d2_mr", "d2_mrbr", "d2_ml", "d2_mlbl",
               "p1_ax1_meas_pa", "p2_ax1_meas_pa", "p1_ax2_meas_pa", "p2_ax2_meas_pa",
               "r2_m", "r2_ref_m")
TIMING_COLUMNS = ("tick", "lateness_s", "compute_s", "sensor_age_s", "round_trip_s", "stale")
TRACE_COLUMNS = LAW_COLUMNS + TIMING_COLUMNS
_N_LAW = len(LAW_COLUMNS)


def checked_command(v1: float, v2: float) -> tuple[float, float, bool]:
    """The law's output as the command to send: ``(v1, v2, False)`` when both are
    finite; else ``(0.0, 0.0, True)``: a NaN or an infinity (a numeric blow-up
    of the law) is never encoded (the DAC code of NaN would silently be 0 V on
    that axis while the other one drives on), it is the controller's
    ``FAULT_LAW``: 0 V on both axes from that period on."""
    if math.isfinite(v1) and math.isfinite(v2):
        return v1, v2, False
    return 0.0, 0.0, True


def deadzone_delta(start: tuple[float, ...]) -> tuple[float, float, float, float]:
    """``[m_r, b_r, m_l, b_l]`` (config ``deadzone_start_ax*``) as the inverse's
    parameter vector delta = (m_r, m_r b_r, m_l, m_l b_l) (controller.mradic)."""
    m_r, b_r, m_l, b_l = start
    return (m_r, m_r * b_r, m_l, m_l * b_l)


def trace_table(n: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The per-period record: one row per period (a trace row is one slice) and
    the columns by name (views into it)."""
    table = np.full((n, len(TRACE_COLUMNS)), np.nan)
    return table, {name: table[:, i] for i, name in enumerate(TRACE_COLUMNS)}


def models_at(theta1: tuple[float, ...], theta2: tuple[float, ...], model_period_s: float,
              period_s: float) -> tuple[tuple[float, ...], tuple[float, ...], dict[str, Any]]:
    """The identified models at the control period: as they are when identified at
    it, else resampled (``paper.arx.resample_arx``, zero-order hold); with the
    record of what was done (metrics.json's ``models``)."""
    record: dict[str, Any] = {"period_s": period_s, "identified_period_s": model_period_s,
                              "resampled": False}
    if abs(model_period_s - period_s) < 1e-9:
        return theta1, theta2, record
    th1 = resample_arx(theta1, model_period_s, period_s, name="theta1")
    th2 = resample_arx(theta2, model_period_s, period_s, name="theta2")
    record.update(resampled=True, method="zero-order hold",
                  identified={"axis1": list(theta1), "axis2": list(theta2)})
    return th1, th2, record


def _no_bus_reference(t_s: float) -> float:
    return math.nan


def reference_trajectory(spec: ControlSpec) -> Trajectory:
    """The reference of ``spec``: a Section 5 trajectory, the profile file's, or
    (``bus``) none of its own: NaN until the bus side hands a value in."""
    if spec.scenario == "file":
        p = load_profile(spec.profile)
        return from_samples("file", p.t_s, p.r1_m, p.r2_m)
    if spec.scenario == "bus":
        return Trajectory("bus", 0.0, _no_bus_reference)
    return by_name(spec.scenario)


class ControllerCore:
    """Law, reference and the per-period record of one run of ``spec``.

    ``theta1``/``theta2`` are discrete at ``model_period_s`` (None: at
    ``period_s``); models of another period are resampled to ``period_s``
    (:func:`models_at`) before the law is built from them. ``bus_per_axis``:
    scenario ``bus`` with a reference signal per axis."""

    def __init__(self, spec: ControlSpec, theta1: tuple[float, ...], theta2: tuple[float, ...],
                 period_s: float, duration_s: float = 0.0,
                 model_period_s: float | None = None, bus_per_axis: bool = False) -> None:
        self.spec = spec
        self.traj = reference_trajectory(spec)
        self.bus = spec.scenario == "bus"
        self.per_axis = bus_per_axis if self.bus else self.traj.per_axis
        self.bus_r: tuple[float, float] = (math.nan, math.nan)
        self.period_s = period_s
        self.duration_s = duration_s if duration_s > 0.0 else self.traj.duration_s
        if not self.duration_s > 0.0:
            raise ValueError(f"scenario {spec.scenario!r} needs a duration > 0")
        self.n = round(self.duration_s / self.period_s)
        theta1, theta2, self.models = models_at(
            theta1, theta2, period_s if model_period_s is None else model_period_s, period_s)
        self.theta1, self.theta2 = theta1, theta2
        self.law = SyncLaw(law_params(spec, theta1, theta2, period_s))
        self.n_profile = self.n
        r0 = self.start_reference()
        self.approach = Approach(r0[0], r0[0], 1.0, 0, period_s,
                                 r0[1] if self.per_axis else None)
        self.table, self.cols = trace_table(self.n)
        self.last_v = (0.0, 0.0)
        self._segments: list[tuple[int, Approach | None, float]] = [(0, self.approach, 0.0)]
        """(first period, its approach or None: paused, profile time it starts at)."""

    def set_bus_reference(self, r1_m: float, r2_m: float) -> None:
        """Scenario ``bus``: the reference of the coming periods (the latest decoded)."""
        self.bus_r = (r1_m, r2_m)

    def start_reference(self) -> tuple[float, float]:
        """(r1(0), r2(0)): where the profile starts (the bus: its latest value)."""
        return self.bus_r if self.bus else self.traj.pair(0.0)

    def begin(self, y1: float, y2: float, speed_m_s: float, tolerance_m: float) -> Approach:
        """Before period 0: the approach from the measured (y1, y2) to r(0)
        (:mod:`controller.approach`); its periods come first (profile time
        negative), then the profile's ``n_profile``. Zero-length when the rods
        are within ``tolerance_m`` of r(0): the run is then exactly the profile."""
        r1, r2 = self.start_reference()
        self.approach = Approach.plan(y1, y2, r1, speed_m_s, self.period_s, tolerance_m,
                                      r2 if self.per_axis else None)
        self.n = self.approach.periods + self.n_profile
        self.table, self.cols = trace_table(self.n)
        self._segments = [(0, self.approach, 0.0)]
        return self.approach

    def reference(self, k: int) -> tuple[float, float, float]:
        """(t, r1, r2) of run period k: t is the run's time since the first
        approach ended (negative before; a trace's time axis, through pauses
        too); r the first approach's, then the profile's (:meth:`profile`)."""
        _, r1, r2 = self.profile(k)
        return (k - self.approach.periods) * self.period_s, r1, r2

    def _at(self, t_s: float) -> tuple[float, float]:
        """(r1, r2) of the profile at its time ``t_s`` (the bus: its latest value)."""
        return self.bus_r if self.bus else self.traj.pair(t_s)

    def profile(self, k: int) -> tuple[float, float, float]:
        """(profile time, r1, r2) of run period k: the approach's periods first
        (profile time < 0), then the profile; while paused (a fault) the
        profile's time stands still; after a reset a new approach, then the
        profile on from where it stopped (its time lags the run's by the pause
        and the approach)."""
        k0, a, t0 = self._segments[-1]
        for seg in reversed(self._segments):
            if seg[0] <= k:
                k0, a, t0 = seg
                break
        if a is None:  # paused
            return (t0, *self._at(t0))
        j = k - k0
        if j < a.periods:
            return (t0 + (j - a.periods) * self.period_s, *a.pair(j))
        t = t0 + (j - a.periods) * self.period_s
        return (t, *self._at(t))

    def pause(self, k: int) -> None:
        """A fault from period k on: the profile's time stops there (the law is
        not stepped, ``hold`` records the periods)."""
        if self._segments[-1][1] is None:
            return
        t = self.profile(k)[0]
        self._segments.append((k, None, max(t, 0.0)))

    def resume(self, k: int, y1: float, y2: float, speed_m_s: float,
               tolerance_m: float) -> Approach:
        """After a reset at period k: the approach from the measured (y1, y2) to the
        reference where the profile stopped, then the rest of the profile; the
        run grows by the pause and the approach. The law restarts
        (:meth:`SyncLaw.restart`: the dead-zone estimates carry on)."""
        _, a, t_pause = self._segments[-1]
        if a is not None:
            raise ValueError("resume() without a pause")
        r1, r2 = self._at(t_pause)
        approach = Approach.plan(y1, y2, r1, speed_m_s, self.period_s, tolerance_m,
                                 r2 if self.per_axis else None)
        self._segments.append((k, approach, t_pause))
        left = max(self.n_profile - round(t_pause / self.period_s), 0)
        n = k + approach.periods + left
        if n > self.n:
            table, cols = trace_table(n)
            table[:self.n] = self.table
            self.table, self.cols = table, cols
        self.n = n
        self.law.restart()
        return approach

    def approach_rows(self) -> np.ndarray:
        """True for the periods of an approach (the first one and after each reset)."""
        mask = np.zeros(self.n, dtype=bool)
        for k0, a, _ in self._segments:
            if a is not None and a.periods:
                mask[k0:k0 + a.periods] = True
        return mask

    @classmethod
    def from_config(cls, cfg: Config, theta1: tuple[float, ...],
                    theta2: tuple[float, ...]) -> ControllerCore:
        """The core of the controller process: the ``[controller]`` table's run."""
        c, period = cfg.controller, cfg.timing.period_s
        # the set's gains (b0, the equivalent PI) from the models at the control period
        at1, at2, _ = models_at(theta1, theta2, c.theta_period_s, period)
        law = law_variant(c.params, at1, at2, pid_gains=c.pid_gains,
                          mradic_update=c.mradic_update, hold_band_v=c.hold_band_v,
                          period_s=period)
        if c.deadzone_start_ax1:
            law = replace(law, delta10=deadzone_delta(c.deadzone_start_ax1))
        if c.deadzone_start_ax2:
            law = replace(law, delta20=deadzone_delta(c.deadzone_start_ax2))
        spec = ControlSpec(c.scenario, sync=c.sync, inverse=c.inverse, param_set=c.params,
                           law=law, profile=c.profile)
        return cls(spec, theta1, theta2, period, c.duration_s, model_period_s=c.theta_period_s,
                   bus_per_axis=bool(cfg.signals.reference_ax1))

    def step(self, k: int, y1: float, y2: float,
             pressures: tuple[float, ...]) -> tuple[float, float]:
        """Period k: law on (y1, y2) at the reference of period k (the approach's,
        then the profile's at t = (k - approach periods) T); records the row;
        returns (v1, v2)."""
        t, r, r2 = self.reference(k)
        if self.per_axis:
            v1, v2 = self.law.step(r, y1, y2, self.period_s, r2)
        else:
            v1, v2 = self.law.step(r, y1, y2, self.period_s)
        r_td, u_e, u_c1, u_c2, *deltas = self.law.trace_values()
        r2_td = self.law.reference2()[1]
        sync = (y1 - y2) - (r_td - r2_td) if self.per_axis else y1 - y2
        row = (t, r, r_td, y1, y2, v1, v2, u_e, u_c1, u_c2, sync, r_td - y1, r2_td - y2,
               *deltas, *pressures, r2, r2_td)
        self.table[k, :_N_LAW] = row
        cols = self.cols
        cols["tick"][k] = k
        cols["stale"][k] = 0.0
        self.last_v = (v1, v2)
        return v1, v2

    def hold(self, k: int, pressures: tuple[float, ...]) -> tuple[float, float]:
        """Period k with stale sensors: 0 V, the law is not stepped."""
        t, r, r2 = self.reference(k)
        row = (t, r, math.nan, math.nan, math.nan, 0.0, 0.0, *(math.nan,) * 14, *pressures,
               r2, math.nan)
        self.table[k, :_N_LAW] = row
        self.cols["tick"][k] = k
        self.cols["stale"][k] = 1.0
        self.last_v = (0.0, 0.0)
        return 0.0, 0.0

    def row(self, k: int) -> list[float]:
        """Trace row k, in TRACE_COLUMNS order."""
        return self.table[k].tolist()  # type: ignore[no-any-return]

    def metrics(self, completed: bool, stale: int = 0, missed: int = 0) -> dict[str, Any]:
        """The run's metrics (``controller.run.summarise``) over the periods that ran
        the law; ``duration_s`` is the run's when it completed with no stale or
        missed period, else what ran. The caller adds where it ran. The profile
        only: the approach's rows (t < 0) are not in them."""
        done = ~np.isnan(self.cols["tick"]) & (self.cols["stale"] == 0.0)
        done[self.approach_rows()] = False
        cols = {k: v[done] for k, v in self.cols.items()}
        if not np.any(done):
            raise RuntimeFailure("no control period ran: nothing to report")
        duration = self.duration_s if completed and stale == 0 and missed == 0 \
            else float(np.sum(done)) * self.period_s
        spec = self.spec
        if spec.scenario == "sine" and not np.any(cols["t_s"] >= 15.0):
            # summarise's after-15-s criterion needs rows past 15 s: a short
            # sine is summarised without it (labels restored below)
            spec = replace(spec, scenario="step", use_td=spec.td)
        m = summarise(spec, cols, duration)
        m["scenario"] = self.spec.scenario
        if self.spec.profile:
            m["profile"] = self.spec.profile
        m["per_axis_reference"] = self.per_axis
        m["completed"] = completed
        m["thetas"] = {"axis1": list(self.theta1), "axis2": list(self.theta2)}
        p = self.law.params
        m["deadzone_start"] = {"axis1": list(p.delta10), "axis2": list(p.delta20)}
        m["models"] = self.models
        return m

    def deadzone_values(self) -> tuple[float, ...] | None:
        return self.law.trace_values()[4:]


class IdentifyCore(ControllerCore):
    """The paper's identification experiment on one axis (Section 2.3): 7 V
    for 1.5 s (300 periods at 5 ms) on ``axis``, 0 V on the other, the measured
    position recorded every period, then FFRLS (``controller.ffrls.identify``,
    lambda = 1) on (applied volts, measured metres) -- `twinrig.identification`
    over the bus. The model is discrete at the control period (its
    ``period_s``). ``quantise`` maps a commanded voltage to the one the DAC
    code sent for it stands for (the DBC's scaling), so u is what the valve
    received."""

    VOLTS = 7.0
    DURATION_S = 1.5

    def __init__(self, axis: int, quantise: Callable[[float], float], period_s: float) -> None:
        self.axis = axis
        self.period_s = period_s
        self.n = round(self.DURATION_S / period_s)
        self.duration_s = self.n * self.period_s
        self.table, self.cols = trace_table(self.n)
        self.last_v = (0.0, 0.0)
        self._quantise = quantise
        self.u = np.full(self.n, np.nan)
        self.y = np.full(self.n, np.nan)

    def step(self, k: int, y1: float, y2: float,
             pressures: tuple[float, ...]) -> tuple[float, float]:
        v = (self.VOLTS, 0.0) if self.axis == 1 else (0.0, self.VOLTS)
        self.u[k] = self._quantise(self.VOLTS)
        self.y[k] = y1 if self.axis == 1 else y2
        row = dict(zip(LAW_COLUMNS, (k * self.period_s, math.nan, math.nan, y1, y2, *v),
                       strict=False))
        for name, value in row.items():
            self.cols[name][k] = value
        self.cols["tick"][k] = k
        self.cols["stale"][k] = 0.0
        self.last_v = v
        return v

    def hold(self, k: int, pressures: tuple[float, ...]) -> tuple[float, float]:
        raise RuntimeFailure(f"identification: position samples stale at period {k}")

    def deadzone_values(self) -> tuple[float, ...] | None:
        return None

    def metrics(self, completed: bool, stale: int = 0, missed: int = 0) -> dict[str, Any]:
        if not completed or np.isnan(self.y).any():
            raise RuntimeFailure("identification did not complete: no models")
        res = identify(self.u, self.y, lam=1.0)
        return {"axis": self.axis, "excitation": "step", "theta": list(res.theta),
                "period_s": self.period_s, "fit_percent": res.fit_percent, "completed": True}


def reference_problems(cfg: Config) -> list[str]:
    """Before a run (the CLI's one-line errors, exit 2): what the run would trip
    on from the start. A profile file that asks for more than the axes can do
    (``controller.trajectories.feasibility``: its ramps, or the tracking
    differentiator's moves through its steps, beyond the identified models'
    speed at full valve, by more than the following-error limit); an approach
    faster than that speed. Needs the identified models (none: nothing to say)."""
    c = cfg.controller
    if not (c.theta1 and c.theta2) or c.identify_axis:
        return []
    src, period_s = cfg.source, cfg.timing.period_s
    at1, at2, _ = models_at(c.theta1, c.theta2, c.theta_period_s, period_s)
    law = law_variant(c.params, at1, at2, pid_gains=c.pid_gains,
                      mradic_update=c.mradic_update, hold_band_v=c.hold_band_v,
                      period_s=period_s)
    spec = ControlSpec(c.scenario, sync=c.sync, inverse=c.inverse, param_set=c.params,
                       law=law, profile=c.profile)
    lp = law_params(spec, at1, at2)
    gains = [velocity_gain(th, period_s) for th in (lp.theta1, lp.theta2)]
    bad = [f"theta{axis}" for axis, g in enumerate(gains, 1) if not g > 0.0]
    if bad:  # b1..b4 summing to <= 0: a positive command would drive the rod back
        return [f"{src}: [controller] {', '.join(bad)}: the identified model's velocity gain "
                f"is not positive ({', '.join(f'{g * 1e3:.3g}' for g in gains)} (mm/s)/V): "
                f"the valve's sign or the model is wrong; identify the axis again"]
    top = min(gains) * lp.v_limit_v
    out: list[str] = []
    if c.approach_speed_m_s > top:
        out.append(f"{src}: [controller] approach_speed_m_s = {c.approach_speed_m_s:g} m/s is "
                   f"faster than the axes' top speed ({top * 1e3:.0f} mm/s at full valve, "
                   f"from the identified models): the approach would trip the "
                   f"following-error limit")
    if c.scenario == "file":
        limits = Limits.from_stroke(c.stroke_m, c.position_window_m, c.following_error_max_m,
                                    c.sync_error_max_m)
        traj = reference_trajectory(spec)
        duration = c.duration_s if c.duration_s > 0.0 else traj.duration_s
        why = feasibility(traj, period_s, duration, lp.td if lp.use_td else None, top,
                          limits.following_max_m)
        if why is not None:
            out.append(f"{c.profile}: {why}")
    return out
