"""An experiment's results: the controller's trace joined with the emulator's
truth on the tick, metrics.json completed, the run and dead-zone plots."""

from __future__ import annotations

import contextlib
import json
import signal
from pathlib import Path
from typing import Any

import numpy as np

from controller.metrics import error_metrics
from emulator.params import RigParams
from runtime import plots
from runtime.common import RuntimeFailure
from runtime.config import Config
from runtime.output import read_csv, write_json
from twinrig.closedloop import INPROCESS_COLUMNS, TRUTH_JOIN
from twinrig.identification import true_delta_relative
from twinrig.orchestration import network

#: What the run and dead-zone plots read of the joined trace.
PLOT_COLUMNS = ("t_s", "r_m", "r_ref_m", "y1_m", "y2_m", "track_error1_m", "track_error2_m",
                "sync_error_m", "v1_v", "v2_v", "u_e_v")
DEADZONE_COLUMNS = tuple(f"d{a}_{k}" for a in (1, 2) for k in ("mr", "mrbr", "ml", "mlbl"))
# --------------------------------------------------------------------------- results


def collect(cfg: Config, out: Path, ident: dict[str, Any] | None,
            emulator_stats: dict[str, int]) -> dict[str, Any]:
    """Join the truth trace, complete metrics.json, draw the run and dead-zone plots."""
    metrics_path = out / "metrics.json"
    try:
        m: dict[str, Any] = json.loads(metrics_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise RuntimeFailure(f"the controller left no readable metrics.json: {exc}") from None
    join_truth(out / "trace.csv", out / "emulator_trace.csv")
    e = cfg.emulator
    m["plant"] = e.plant
    m["seed"] = e.seed
    m["transport"] = network.kind(cfg.bus.transport)  # its endpoints: bus.json
    if ident is not None:
        m["identified"] = ident
    m["emulator"] = emulator_stats
    write_json(metrics_path, m)
    c = cfg.controller
    adaptive = c.inverse == "adaptive"
    if not c.plots:
        return m
    trace = read_csv(out / "trace.csv", PLOT_COLUMNS + (DEADZONE_COLUMNS if adaptive else ()))
    if len(trace["t_s"]) > 1:

        plots.plot_run(trace, f"{c.scenario}, {c.sync}, {c.clock} over {m['transport']}, "
                       f"{c.params}", out / "run.png")
        if adaptive:

            rig = RigParams()
            plots.plot_deadzone(trace, {a: true_delta_relative(a, rig) for a in (1, 2)},
                                f"dead-zone estimates: {cfg.controller.scenario}, "
                                f"{cfg.controller.sync}, over the bus", out / "deadzone.png")
    return m


def join_truth(trace_path: Path, truth_path: Path) -> None:
    """Rewrite the controller's ``trace_path`` with the emulator's truth row of the
    same tick (``TRUTH_JOIN``; empty where the emulator has none), in the column
    order of `twinrig simulate`, then the runtime's extra columns.

    On the text: both files are :class:`CsvStream`'s (floats as ``repr``, NaN
    empty: what ``write_csv`` writes), so no value is parsed or formatted but the
    ticks, and the file is the one ``write_csv`` would write of the joined columns.
    A row cut short (the last line of a controller that was killed) is dropped."""
    names, rows = _csv_text(trace_path)
    t_names, t_rows = _csv_text(truth_path) if truth_path.exists() else ([], [])
    merged = [*names, *[k for k in TRUTH_JOIN if k not in names]]
    order = [*INPROCESS_COLUMNS, *[k for k in merged if k not in INPROCESS_COLUMNS]]
    index: dict[int, list[str]] = {}
    if "tick" in t_names:
        tk = t_names.index("tick")
        index = {int(float(r[tk])): r for r in t_rows if r[tk]}
    t_col = {n: i for i, n in enumerate(t_names)}
    col = {n: i for i, n in enumerate(names)}
    # where each output column comes from: (from the truth row?, index)
    source = [(True, t_col.get(n, -1)) if n in TRUTH_JOIN else (False, col[n]) for n in order]
    k = col["tick"]
    lines = [",".join(order)]
    for r in rows:
        t = index.get(int(float(r[k]))) if r[k] else None
        lines.append(",".join(
            ((t[i] if t is not None and i >= 0 else "") if from_truth else r[i])
            for from_truth, i in source))
    tmp = trace_path.with_suffix(".csv.tmp")
    tmp.write_text("\r\n".join(lines) + "\r\n", newline="")
    tmp.replace(trace_path)  # a crash meanwhile leaves the controller's file whole


def _csv_text(path: Path) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a CSV of numbers, as strings; rows of another width dropped."""
    lines = path.read_text().splitlines()
    if not lines:
        raise ValueError(f"{path}: empty")
    names = lines[0].split(",")
    width = len(names)
    return names, [r for r in (ln.split(",") for ln in lines[1:]) if len(r) == width]


# --------------------------------------------------------------------------- outcome

#: The supervisor's states a run must not end in.
SAFE_STOP_STATES = ("FAULT", "ESTOP")


def partial_metrics(cfg: Config, out: Path, emulator_stats: dict[str, int],
                    reason: str) -> dict[str, Any]:
    """metrics.json of a run whose controller left none (killed, or never ran): from
    its trace as far as it got (flushed every 100 ms), the truth joined,
    ``cut_short`` and ``reason``."""

    c, e = cfg.controller, cfg.emulator
    m: dict[str, Any] = {"scenario": c.scenario, "sync": c.sync, "plant": e.plant,
                         "transport": cfg.bus.transport, "clock": c.clock, "seed": e.seed,
                         "completed": False, "cut_short": True, "cut_short_reason": reason,
                         "emulator": emulator_stats}
    trace_path = out / "trace.csv"
    try:
        join_truth(trace_path, out / "emulator_trace.csv")
        trace = read_csv(trace_path)
    except (OSError, ValueError, KeyError, StopIteration):
        trace = {}
    if trace and len(trace.get("t_s", ())):
        held = trace["stale"] != 0.0
        err = trace["sync_error_m"][~held & ~np.isnan(trace["sync_error_m"])]
        m["duration_s"] = float(trace["t_s"][-1] + cfg.timing.period_s)
        m["periods_recorded"] = len(trace["t_s"])
        if len(err):
            m["sync_error"] = error_metrics(err)
    write_json(out / "metrics.json", m)
    return m


def exit_text(code: int) -> str:
    """``exit code 3`` or ``killed by SIGKILL``."""
    if code < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-code).name}"
        return f"killed by signal {-code}"
    return f"exit code {code}"


def judge(m: dict[str, Any], periods: int, codes: dict[str, int | None],
          failure: str = "", supervisor_events: list[dict[str, Any]] | None = None
          ) -> dict[str, Any]:
    """How the run ended, honestly: ``ok`` only when it completed, no child died or
    failed and the supervisor (if any) did not end in FAULT or ESTOP. ``line`` says
    which and why, e.g. ``incomplete at period 924 of 4000: supervisor FAULT
    AMP_FEEDBACK_AX1``; ``child`` names the process at fault (if one is)."""

    causes: list[tuple[str, str]] = []  # (child, why), the first is the reason
    for name, code in codes.items():
        if code is not None and code < 0 and code != -signal.SIGTERM:
            causes.append((name, f"{name} {exit_text(code)}"))
    fault = m.get("fault")
    if fault:  # first: a supervisor's CONTROLLER_FAULT is this fault, seen from the PLC
        causes.append(("controller", f"controller FAULT {', '.join(fault.get('names', []))}"))
    states = [ev for ev in supervisor_events or () if "state" in ev]
    if states and states[-1]["state"] in SAFE_STOP_STATES:
        last = states[-1]
        alarms = last.get("alarms") or [a for ev in states for a in ev.get("tripped", ())]
        causes.append(("supervisor", f"supervisor {last['state']} "
                                     f"{' '.join(dict.fromkeys(alarms)) or '(no alarm)'}"))
    if failure:
        causes.append(("", failure))
    for name, code in codes.items():
        if code is not None and code > 0 and not any(c == name for c, _ in causes):
            causes.append((name, f"{name} {exit_text(code)}"))
    completed = bool(m.get("completed")) and not m.get("cut_short")
    t = m.get("timing") or {}
    approach = (m.get("approach") or {}).get("periods", 0) or 0
    total = periods + approach
    if "ticks" in t:
        done = min(int(t["ticks"]) + int(t.get("missed_periods", 0)), total)
    else:
        done = int(m.get("periods_recorded", 0))
    if fault and isinstance(fault.get("period"), int):  # 0 V from there to the end
        done = min(done, int(fault["period"]))
    stop = m.get("stop_reason") or m.get("cut_short_reason") or "stopped"
    why = causes[0][1] if causes else stop
    if not completed:
        line = f"incomplete at period {done} of {total}: {why}"
    elif causes:
        line = f"completed, then {why}"
    else:
        line = "completed"
    return {"ok": completed and not causes, "line": line,
            "child": causes[0][0] if causes else "", "periods_done": done,
            "periods": total}
