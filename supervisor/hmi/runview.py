"""A finished run's output folder as the HMI page's data (read-only viewer).

Reads what a run wrote: ``trace.csv`` (the controller's trace, one row per
5 ms: the reference the controller followed, positions, sync error, valve
commands, dead-zone estimates, chamber pressures, lateness, sensor age, round
trip), ``metrics.json`` (the
timing summary, the outcome), and, when the supervisor sequenced the run,
``events_supervisor.jsonl`` (state changes and latched alarms with wall
times). The
trace is thinned to one row every ``step_s`` (50 ms: the live page's rate).
A folder without ``trace.csv`` and ``metrics.json`` is a one-line error.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from runtime.output import UserError, read_csv

#: trace.csv column -> the live sample's key (supervisor.hmi.feed). The reference is
#: ``r_m``, what the controller followed (the tracking differentiator's output where it
#: smooths the profile); ``r_ref_m``, the profile itself, only in a trace without it.
COLUMNS = {"t_s": "t", "r_m": "ref", "y1_m": "y1", "y2_m": "y2", "sync_error_m": "sync",
           "v1_v": "v1", "v2_v": "v2", "p1_ax1_meas_pa": "pa1", "p2_ax1_meas_pa": "pb1",
           "p1_ax2_meas_pa": "pa2", "p2_ax2_meas_pa": "pb2", "lateness_s": "lateness",
           "sensor_age_s": "sensor_age", "round_trip_s": "round_trip"}
_DZ = ("d{a}_mr", "d{a}_mrbr", "d{a}_ml", "d{a}_mlbl")


def _list(a: np.ndarray) -> list[float | None]:
    return [None if not math.isfinite(x) else float(x) for x in a]


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den != 0.0, num / den, np.nan)


def load(folder: str | Path, step_s: float = 0.05) -> dict[str, Any]:
    d = Path(folder)
    trace, metrics = d / "trace.csv", d / "metrics.json"
    if not d.is_dir():
        raise UserError(f"run folder {str(d)!r} not found")
    missing = [p.name for p in (trace, metrics) if not p.is_file()]
    if missing:
        raise UserError(f"{d}: not a run's output folder (no {' or '.join(missing)})")
    try:
        m = json.loads(metrics.read_text())
        cols = read_csv(trace)
    except (OSError, ValueError) as exc:
        raise UserError(f"{d}: cannot read the run: {exc}") from None
    if "t_s" not in cols or not isinstance(m, dict):
        raise UserError(f"{d}: trace.csv has no t_s column, or metrics.json is not an object")
    t = cols["t_s"]
    keep = np.isfinite(t)
    if "stale" in cols:
        keep &= cols["stale"] != 1.0
    idx = np.flatnonzero(keep)
    if idx.size:
        period = float(np.median(np.diff(t[idx]))) if idx.size > 1 else step_s
        every = max(1, round(step_s / period)) if period > 0 else 1
        idx = idx[::every]
    series: dict[str, list[float | None]] = {}
    for col, key in COLUMNS.items():
        if col in cols:
            series[key] = _list(cols[col][idx])
    if "ref" not in series and "r_ref_m" in cols:
        series["ref"] = _list(cols["r_ref_m"][idx])
    for a in (1, 2):
        names = [n.format(a=a) for n in _DZ]
        if all(n in cols for n in names):
            mr, mrbr, ml, mlbl = (cols[n][idx] for n in names)
            series[f"dzr{a}"] = _list(_ratio(mrbr, mr))
            series[f"dzl{a}"] = _list(_ratio(mlbl, ml))
    events: list[dict[str, Any]] = []
    ev_path = d / "events_supervisor.jsonl"
    if ev_path.is_file():
        for line in ev_path.read_text().splitlines():
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            if isinstance(ev, dict) and "state" in ev:
                events.append({"t": ev.get("wall_s"), "state": ev["state"],
                               "tripped": ev.get("tripped", []), "alarms": ev.get("alarms", []),
                               "phase": ev.get("phase")})
    return {"title": str(d), "series": series, "events": events,
            "metrics": {k: m[k] for k in _METRICS if k in m}}


_METRICS = ("scenario", "sync", "plant", "transport", "clock", "duration_s", "completed",
            "cut_short", "reason", "stop_reason", "timing", "sync_error", "tracking_error",
            "supervisor")
