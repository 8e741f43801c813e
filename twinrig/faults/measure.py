"""What a fault scenario can expect, measured from what the run left behind.

A run leaves (:class:`RunRecord`): the controller's trace with the
emulator's truth joined (``trace.csv``), the emulator's truth trace, the
controller's ``metrics.json`` (absent when it was killed), the emulator's
counters, each process's event log (``events_<process>.jsonl``) and the
runner's own actions (kills, restarts) with their wall-clock times.

Times: ``t_run`` is run time (0 = the controller's period 0); ``*_ms``
measures count from the first fault event of the scenario (its ``start_s`` or
``at_s``) on the wall clock, which all processes on this machine share. What
happened before the fault is measured as it was (a negative time), and every
``*_ms`` measure below ``-EARLY_SLACK_MS`` (5 ms: the slack of the wall-clock
estimate of a bus or plant fault's time) fails, whatever ``min`` says.

Missing data is missing (None: the expectation fails), not "nothing
happened": a measure whose source was not read (a process's event log that is
absent, no ``metrics.json`` and no emulator counters, a counter the emulator
did not report) is None; a log that is there but holds no such event is 0 or
false. A measure over a window of samples (``sync_error_*``,
``measured_sync_error_max_mm``) is None when more than ``NAN_LIMIT`` (1 %) of
the window's samples are NaN (a truth row without a position; a period the
controller held at 0 V, stale, and so did not measure), else it is taken over
the finite ones.

Preconditions (``precondition = true``: the fault was applied, the run was
cut short) say whether the scenario ran as intended; a scenario with an unmet
one is INVALID (:mod:`twinrig.faults.matrix`), neither a pass nor a fail.

``MEASURES`` (name: what, unit):
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from supervisor.interlocks import ALARM_NAMES
from twinrig.faults.expectation import Expectation, ScenarioError


@dataclass
class RunRecord:
    period_s: float = 0.005
    trace: Mapping[str, np.ndarray] | None = None  # controller rows + truth columns
    truth: Mapping[str, np.ndarray] | None = None  # emulator rows (tick, y*_true_m, ...)
    #: the emulator's plant log: every advance, through outages (PLANT_COLUMNS)
    plant: Mapping[str, np.ndarray] | None = None
    #: a restarted emulator's plant log (``restarted_emulator/plant_log.csv``)
    restarted_plant: Mapping[str, np.ndarray] | None = None
    metrics: Mapping[str, Any] | None = None
    restarted_metrics: Mapping[str, Any] | None = None
    emulator: Mapping[str, int] = field(default_factory=dict)
    events: Mapping[str, list[dict[str, Any]]] = field(default_factory=dict)
    actions: list[dict[str, Any]] = field(default_factory=list)
    run0_wall_s: float | None = None
    first_fault_s: float = 0.0
    cut_short: bool = False

    @property
    def fault_wall_s(self) -> float | None:
        """Wall time of the first fault: a runner action's own time, else period 0 + start."""
        if self.actions:
            return float(self.actions[0]["wall_s"])
        if self.run0_wall_s is None:
            return None
        return self.run0_wall_s + self.first_fault_s


Measure = Callable[[RunRecord, Expectation], Any]

EARLY_SLACK_MS = 5.0  # a *_ms measure below -this: before the fault, fails
NAN_LIMIT = 0.01  # more than this share of a window's samples NaN: the measure is missing


def _log(r: RunRecord, process: str) -> list[dict[str, Any]] | None:
    """``process``'s event log; None when it was not read (no file)."""
    return r.events.get(process)


def _finite(values: np.ndarray) -> np.ndarray | None:
    """The finite samples of a window; None when it is empty or more than
    ``NAN_LIMIT`` of it is NaN."""
    ok = np.isfinite(values)
    if not len(values) or (~ok).sum() > NAN_LIMIT * len(values):
        return None
    finite: np.ndarray = values[ok]
    return finite


def _window(t: np.ndarray, e: Expectation) -> np.ndarray:
    if e.window_s is None:
        return np.ones(len(t), dtype=bool)
    return (t >= e.window_s[0]) & (t < e.window_s[1])


def _truth_rows(r: RunRecord) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    if r.truth is None or not len(r.truth.get("tick", ())):
        return None
    t = r.truth["tick"] * r.period_s
    ok = ~np.isnan(r.truth["y1_true_m"])
    return t[ok], r.truth["y1_true_m"][ok], r.truth["y2_true_m"][ok]


def sync_error(stat: str) -> Measure:
    def measure(r: RunRecord, e: Expectation) -> float | None:
        if r.truth is None or not len(r.truth.get("tick", ())):
            return None
        t = r.truth["tick"] * r.period_s
        err = _finite(np.abs(r.truth["y1_true_m"] - r.truth["y2_true_m"])[_window(t, e)])
        if err is None:
            return None
        return float(1e3 * (err.max() if stat == "max" else err.mean()))
    return measure


def tracking_error_max_mm(r: RunRecord, e: Expectation) -> float | None:
    if r.trace is None or not len(r.trace.get("t_s", ())):
        return None
    t = r.trace["t_s"]
    sel = _window(t, e) & ~np.isnan(r.trace["y1_true_m"])
    axes = (e.axis,) if e.axis else (1, 2)
    errs = [np.abs(r.trace["r_m"] - r.trace[f"y{a}_true_m"])[sel] for a in axes]
    if not all(len(x) for x in errs):
        return None
    return float(1e3 * max(x.max() for x in errs))


def measured_sync_error_max_mm(r: RunRecord, e: Expectation) -> float | None:
    if r.trace is None or not len(r.trace.get("t_s", ())):
        return None
    err = _finite(np.abs(r.trace["sync_error_m"][_window(r.trace["t_s"], e)]))
    return None if err is None else float(1e3 * err.max())


def _metric(*path: str) -> Measure:
    def measure(r: RunRecord, e: Expectation) -> Any:
        obj: Any = r.metrics
        for p in path:
            if not isinstance(obj, Mapping) or p not in obj:
                return None
            obj = obj[p]
        return obj
    return measure


def _emulator(key: str) -> Measure:
    return lambda r, e: int(r.emulator[key]) if key in r.emulator else None


def _events(r: RunRecord, process: str, name: str) -> list[dict[str, Any]]:
    return [ev for ev in r.events.get(process, []) if ev.get("event") == name]


def _count(process: str, name: str) -> Measure:
    """How many ``name`` events ``process`` logged (None: its log was not read)."""
    def measure(r: RunRecord, e: Expectation) -> int | None:
        return None if _log(r, process) is None else len(_events(r, process, name))
    return measure


def _since_fault_ms(walls: list[float], t0: float) -> float:
    """The latest of ``walls`` after ``t0``, ms; the earliest when it is before the fault."""
    ms = [1e3 * (w - t0) for w in walls]
    return min(ms) if min(ms) < -EARLY_SLACK_MS else max(ms)


def valves_centred_ms(r: RunRecord, e: Expectation) -> float | None:
    """First fault -> both axes' amplifier watchdog centred the spool (0 V); an axis
    centred before the fault (beyond the slack of its time): that, negative."""
    t0 = r.fault_wall_s
    if t0 is None:
        return None
    trips: dict[int, float] = {}  # each axis's first trip, before the fault too
    for ev in _events(r, "emulator", "command_timeout"):
        trips.setdefault(int(ev["axis"]), float(ev["wall_s"]))
    axes = (e.axis,) if e.axis else (1, 2)
    if any(a not in trips for a in axes):
        return None
    return _since_fault_ms([trips[a] for a in axes], t0)


def alarm_ms(r: RunRecord, e: Expectation) -> float | None:
    """First fault -> the supervisor first latched alarm ``alarm`` (or the first of
    several; negative: before it)."""
    t0, t = r.fault_wall_s, _first_alarm_wall_s(r, e.alarms())
    return None if t0 is None or t is None else 1e3 * (t - t0)


def supervisor_state(r: RunRecord, e: Expectation) -> str | None:
    states = [ev["state"] for ev in r.events.get("supervisor", []) if "state" in ev]
    return states[-1] if states else None


def supervisor_alarms(r: RunRecord, e: Expectation) -> int | None:
    log = _log(r, "supervisor")
    return None if log is None else sum(len(ev.get("tripped", ())) for ev in log)


def controller_fault(r: RunRecord, e: Expectation) -> bool | None:
    return None if _log(r, "controller") is None else bool(_events(r, "controller", "fault"))


def controller_fault_bits(r: RunRecord, e: Expectation) -> int | None:
    """All fault bits the controller reported (1 stale, 2 decode errors, 4 position,
    8 law output not finite, 16 another node sends its ids)."""
    if _log(r, "controller") is None:
        return None
    bits = 0
    for ev in _events(r, "controller", "fault"):
        bits |= int(ev.get("bits", 0))
    return bits


def controller_fault_ms(r: RunRecord, e: Expectation) -> float | None:
    """First fault -> the controller's first fault report (negative: before it)."""
    t0 = r.fault_wall_s
    faults = _events(r, "controller", "fault")
    if t0 is None or not faults:
        return None
    return 1e3 * (float(faults[0]["wall_s"]) - t0)


def trace_kept_ms(r: RunRecord, e: Expectation) -> float | None:
    """A kill -> how much of the run before it is missing from trace.csv (ms)."""
    kills = [a for a in r.actions if a["action"] == "kill" and a["process"] == "controller"]
    if not kills or r.trace is None or r.run0_wall_s is None:
        return None
    t_kill = float(kills[0]["wall_s"]) - r.run0_wall_s
    t = r.trace["t_s"][~np.isnan(r.trace["t_s"])]
    before = t[t <= t_kill]
    if not len(before):
        return None
    return max(0.0, 1e3 * (t_kill - (float(before.max()) + r.period_s)))


def truth_kept_ms(r: RunRecord, e: Expectation) -> float | None:
    """A kill of the emulator -> how much of the run before it is missing from its
    truth trace (ms; rows are per applied command period)."""
    kills = [a for a in r.actions if a["action"] == "kill" and a["process"] == "emulator"]
    rows = _truth_rows(r)
    if not kills or rows is None or r.run0_wall_s is None:
        return None
    t_kill = float(kills[0]["wall_s"]) - r.run0_wall_s
    before = rows[0][rows[0] <= t_kill]
    if not len(before):
        return None
    return max(0.0, 1e3 * (t_kill - (float(before.max()) + r.period_s)))


def bus_faults(r: RunRecord, e: Expectation) -> int | None:
    """Frames the bus injectors acted on, all processes (None: no metrics.json and no
    emulator counters)."""
    if r.metrics is None and r.restarted_metrics is None and not r.emulator:
        return None
    n = 0
    for src in (r.metrics, r.restarted_metrics):
        if src:
            n += sum(int(v) for v in src.get("faults", {}).values())
    n += sum(int(v) for k, v in r.emulator.items() if k.startswith("fault_"))
    return n


def restarted_completed(r: RunRecord, e: Expectation) -> bool | None:
    return None if r.restarted_metrics is None else bool(r.restarted_metrics.get("completed"))


def cut_short(r: RunRecord, e: Expectation) -> bool:
    return r.cut_short


def restarted_valve_max_v(r: RunRecord, e: Expectation) -> float | None:
    """max |valve input| (both axes, or ``axis``) over a restarted emulator's plant
    log, V: what the controller drove the fresh plant with (None: no such log)."""
    p = r.restarted_plant
    if p is None or not len(p.get("t_s", ())):
        return None
    axes = (e.axis,) if e.axis else (1, 2)
    v = np.concatenate([np.asarray(p[f"valve{a}_v"], dtype=float) for a in axes])
    return None if np.isnan(v).any() else float(np.max(np.abs(v)))


def restarted_plant_s(r: RunRecord, e: Expectation) -> float | None:
    """How long a restarted emulator's plant ran while the controller still ran
    (its plant log's run time against the end of the controller's trace), s."""
    p = r.restarted_plant
    if p is None or r.trace is None or not len(p.get("t_s", ())):
        return None
    t_run = p["t_run_s"][np.isfinite(p["t_run_s"])]
    t_ctrl = r.trace["t_s"][np.isfinite(r.trace["t_s"])]
    if not len(t_run) or not len(t_ctrl):
        return None
    return max(0.0, float(t_ctrl.max()) + r.period_s - float(t_run.min()))


STROKE_M = 0.2  # the rods' stroke (emulator.params.STROKE_M, Table 2)
#: A spool counts as centred below this fraction of its stroke.
SPOOL_CENTRED = 0.01


def _plant(r: RunRecord) -> Mapping[str, np.ndarray] | None:
    return r.plant if r.plant is not None and len(r.plant.get("t_s", ())) else None


def stroke_margin_mm(r: RunRecord, e: Expectation) -> float | None:
    """The closest either rod (or ``axis``) came to an end stop, from the plant log, mm."""
    p = _plant(r)
    if p is None:
        return None
    axes = (e.axis,) if e.axis else (1, 2)
    ys = [_finite(p[f"y{a}_m"]) for a in axes]
    if any(y is None for y in ys):
        return None
    return float(1e3 * min(float(np.min(np.minimum(y, STROKE_M - y))) for y in ys if y is not None))


def plant_sync_error_max_mm(r: RunRecord, e: Expectation) -> float | None:
    """max |y1 - y2| over the whole plant log (every advance: outages and the
    safe state included, where the truth trace has no rows), mm."""
    p = _plant(r)
    if p is None:
        return None
    err = _finite(np.abs(p["y1_m"] - p["y2_m"]))
    return None if err is None else float(1e3 * err.max())


def spools_centred_ms(r: RunRecord, e: Expectation) -> float | None:
    """First fault -> both spools (or ``axis``'s) centred and their valve inputs at
    0 V, to the end of the log, from the plant itself (not the watchdog's own
    log line), ms; the plant log's run time (``t_run_s``) against the fault's."""
    p = _plant(r)
    t0 = r.fault_wall_s
    if p is None or t0 is None or r.run0_wall_s is None:
        return None
    t = p["t_run_s"]
    axes = (e.axis,) if e.axis else (1, 2)
    rest = np.ones(len(t), dtype=bool)
    for a in axes:
        rest &= (np.abs(p[f"spool{a}"]) < SPOOL_CENTRED) & (p[f"valve{a}_v"] == 0.0)
    if not rest[-1]:
        return None  # not at rest at the end
    moving = np.nonzero(~rest)[0]
    k = 0 if not len(moving) else int(moving[-1]) + 1
    if math.isnan(float(t[k])):
        return None
    return 1e3 * (float(t[k]) - (t0 - r.run0_wall_s))


# ---- the PLC I/O watchdog

def io_timeout_ms(r: RunRecord, e: Expectation) -> float | None:
    """First fault -> the PLC I/O modules' watchdog set the outputs to their
    substitute values (the emulator's first ``io_timeout`` event), ms."""
    t0 = r.fault_wall_s
    trips = _events(r, "emulator", "io_timeout")
    if t0 is None or not trips:
        return None
    return _since_fault_ms([float(trips[0]["wall_s"])], t0)


def _first_alarm_wall_s(r: RunRecord, alarms: tuple[str, ...]) -> float | None:
    """Wall time of the supervisor's first latched alarm (of ``alarms``, when given)."""
    for ev in r.events.get("supervisor", []):
        tripped = ev.get("tripped", ())
        if set(alarms).intersection(tripped) if alarms else tripped:
            return float(ev["wall_s"])
    return None


def plant_sync_error_at_trip_mm(r: RunRecord, e: Expectation) -> float | None:
    """|y1 - y2| of the truth when the supervisor latched its first alarm (``alarm``'s,
    when given), mm: the plant log's last row at or before the alarm, the alarm's
    wall time on the plant log's run time (``t_run_s``) as in ``spools_centred_ms``."""
    p = _plant(r)
    t_alarm = _first_alarm_wall_s(r, e.alarms())
    if p is None or t_alarm is None or r.run0_wall_s is None:
        return None
    t = p["t_run_s"]
    before = np.nonzero(t <= t_alarm - r.run0_wall_s)[0]  # NaN rows (not anchored) never are
    if not len(before):
        return None
    k = int(before[-1])
    err = abs(float(p["y1_m"][k]) - float(p["y2_m"][k]))
    return None if math.isnan(err) else 1e3 * err


#: ``supply_vented_ms``: "vented" below this many bar unless the expectation's ``bar``.
VENTED_BAR = 10.0


def supply_vented_ms(r: RunRecord, e: Expectation) -> float | None:
    """First fault -> both truth supplies (or ``axis``'s) below ``bar`` (default
    ``VENTED_BAR``) for good, to the end of the plant log, ms; on the plant log's run
    time as ``spools_centred_ms``. Not vented at the end of the log: missing."""
    p = _plant(r)
    t0 = r.fault_wall_s
    if p is None or t0 is None or r.run0_wall_s is None:
        return None
    limit_pa = 1e5 * (VENTED_BAR if e.bar is None else e.bar)
    t = p["t_run_s"]
    axes = (e.axis,) if e.axis else (1, 2)
    low = np.ones(len(t), dtype=bool)
    for a in axes:
        low &= p[f"ps{a}_pa"] < limit_pa  # NaN is not low
    if not low[-1]:
        return None
    high = np.nonzero(~low)[0]
    k = 0 if not len(high) else int(high[-1]) + 1
    if math.isnan(float(t[k])):
        return None
    return 1e3 * (float(t[k]) - (t0 - r.run0_wall_s))


def do_switched(r: RunRecord, e: Expectation) -> int | None:
    """Changes of the DO image driving the hardware (contactors, unloading valves,
    amplifier enables: the emulator's ``do_applied`` events) from the first fault
    on, or within ``window_s`` (run time)."""
    if _log(r, "emulator") is None:
        return None
    lo, hi = e.window_s if e.window_s is not None else (r.first_fault_s, math.inf)
    return sum(1 for ev in _events(r, "emulator", "do_applied")
               if "t_run_s" in ev and lo <= float(ev["t_run_s"]) < hi)


def _stops(r: RunRecord) -> list[dict[str, Any]] | None:
    """Every process's ``stop`` event (its codec and received-fault counters); None
    when a process whose log is there has none (killed: its counts are unknown)."""
    if not r.events:
        return None
    out = []
    for process in r.events:
        stops = [ev for ev in _events(r, process, "stop") if "codec" in ev]
        if not stops:
            return None
        out.append(stops[-1])
    return out


def crc_rejected(r: RunRecord, e: Expectation) -> int | None:
    """Frames the receivers rejected for a bad CRC8, all processes."""
    stops = _stops(r)
    return None if stops is None else sum(int(s["codec"].get("bad_checksum", 0)) for s in stops)


def corruptions_unrejected(r: RunRecord, e: Expectation) -> int | None:
    """Frames corrupted on their way into a process minus the frames that process
    rejected for a bad CRC8, summed (0: each corruption rejected, none besides)."""
    stops = _stops(r)
    if stops is None:
        return None
    return sum(int(s["faults_rx"].get("corrupted", 0)) - int(s["codec"].get("bad_checksum", 0))
               for s in stops)


def counter_refused(r: RunRecord, e: Expectation) -> int | None:
    """Frames the receivers refused because their counter did not move on, all processes."""
    stops = _stops(r)
    return None if stops is None else sum(int(s.get("refused_counter", 0)) for s in stops)


def forged_unrejected(r: RunRecord, e: Expectation) -> int | None:
    """Frames forged into a process (``forge``) minus the frames it rejected (a bad CRC,
    a counter that does not move on, a range), summed over the processes; frames of
    ids a process does not read are not forged into it when the scenario says so
    (``ids``); the rest it ignores undecoded and counts here as unrejected."""
    stops = _stops(r)
    if stops is None:
        return None
    return sum(int(s["faults_rx"].get("forged", 0)) - int(s.get("rejected", 0)) for s in stops)


MEASURES: Mapping[str, tuple[Measure, str]] = {
    "sync_error_max_mm": (sync_error("max"), "max |y1 - y2| of the truth, mm"),
    "sync_error_mean_mm": (sync_error("mean"), "mean |y1 - y2| of the truth, mm"),
    "measured_sync_error_max_mm": (measured_sync_error_max_mm,
                                   "max |y1 - y2| as the controller measured it, mm"),
    "tracking_error_max_mm": (tracking_error_max_mm, "max |r - y| of the truth (axis or both), mm"),
    "completed": (_metric("completed"), "the controller ran every period of the scenario"),
    "missed_periods": (_metric("timing", "missed_periods"), "timerfd periods missed"),
    "stale_periods": (_metric("timing", "stale_periods"), "periods held at 0 V: samples stale"),
    "controller_rejected": (_metric("bus", "rejected"), "frames the controller rejected"),
    "emulator_rejected": (_emulator("rejected"), "frames the emulator rejected"),
    "watchdog_trips": (_emulator("watchdog_trips"), "amplifier command timeouts"),
    "valves_centred_ms": (valves_centred_ms, "first fault -> both valves at 0 V, ms"),
    "alarm_ms": (alarm_ms, "first fault -> supervisor alarm latched, ms"),
    "supervisor_state": (supervisor_state, "the supervisor's last state"),
    "supervisor_alarms": (supervisor_alarms, "alarms the supervisor latched"),
    "controller_fault": (controller_fault, "the controller reported a fault"),
    "controller_fault_ms": (controller_fault_ms, "first fault -> controller fault, ms"),
    "controller_fault_bits": (controller_fault_bits,
                              "fault bits reported: 1 stale, 2 decode errors, 4 position, "
                              "8 law not finite, 16 own ids from another node"),
    "trace_kept_ms": (trace_kept_ms, "run before a kill missing from trace.csv, ms"),
    "truth_kept_ms": (truth_kept_ms, "run before an emulator kill missing from its trace, ms"),
    "bus_faults": (bus_faults, "frames the bus injectors acted on"),
    "commands_resumed": (_count("emulator", "commands_resumed"),
                         "emulator: valid commands again after a timeout"),
    "restarted_completed": (restarted_completed, "the restarted controller ran its periods"),
    "cut_short": (cut_short, "the report says the run was cut short"),
    "restarted_valve_max_v": (restarted_valve_max_v,
                              "max |valve input| of a restarted emulator's plant log, V"),
    "restarted_plant_s": (restarted_plant_s,
                          "a restarted emulator's plant running while the controller ran, s"),
    "command_faults_applied": (_count("controller", "command_fault_on"),
                               "faults inside the controller's loop switched on"),
    "stroke_margin_mm": (stroke_margin_mm,
                         "closest approach of a rod (or axis) to an end stop, plant log, mm"),
    "plant_sync_error_max_mm": (plant_sync_error_max_mm,
                                "max |y1 - y2| over the plant log (outages included), mm"),
    "spools_centred_ms": (spools_centred_ms,
                          "first fault -> spools centred at 0 V for good, plant log, ms"),
    "plant_faults_applied": (_count("emulator", "plant_fault_on"),
                             "plant faults the emulator switched on"),
    "plant_sync_error_at_trip_mm": (plant_sync_error_at_trip_mm,
                                    "|y1 - y2| of the truth at the supervisor's first alarm "
                                    "(or alarm's), plant log, mm"),
    "supply_vented_ms": (supply_vented_ms,
                         "first fault -> both supplies (or axis's) below bar (default 10) "
                         "for good, plant log, ms"),
    "io_timeout_ms": (io_timeout_ms, "first fault -> PLC I/O watchdog: outputs off, ms"),
    "do_switched": (do_switched, "changes of the DO image on the hardware after the fault"),
    "crc_rejected": (crc_rejected, "frames the receivers rejected for a bad CRC8"),
    "counter_refused": (counter_refused,
                        "frames the receivers refused: their counter did not move on"),
    "forged_unrejected": (forged_unrejected,
                          "forged frames (forge) minus the frames the receivers rejected"),
    "canopen_fault_code": (_metric("canopen", "fault", "code"),
                           "the controller's first CANopen device fault: its code (EMCY, "
                           "status word, NMT state; 0: heartbeat lost)"),
    "canopen_fault_node": (_metric("canopen", "fault", "node"),
                           "the node id of that device fault"),
    "late_rpdos": (_metric("canopen", "late_rpdos"),
                   "RPDOs the master sent after the synchronous window"),
    "rpdos_outside_window": (_emulator("canopen_rpdos_outside_window"),
                             "RPDOs the CANopen devices discarded: after the window"),
    "corruptions_unrejected": (corruptions_unrejected,
                               "frames corrupted into a process minus its CRC rejects"),
}

__doc__ = (__doc__ or "") + "\n".join(f"- ``{k}``: {v[1]}" for k, v in MEASURES.items()) + "\n"


def check_expectation(where: str, e: Expectation) -> None:
    if e.measure not in MEASURES:
        raise ScenarioError(f"{where}: unknown measure {e.measure!r} (valid: "
                            f"{', '.join(MEASURES)})")
    if e.measure == "alarm_ms" and not e.alarm:
        raise ScenarioError(f"{where}: alarm_ms needs alarm = \"<ALARM NAME>\"")
    if e.bar is not None and e.measure != "supply_vented_ms":
        raise ScenarioError(f"{where}: bar is a key of supply_vented_ms only")
    bad = [a for a in e.alarms() if a not in ALARM_NAMES]
    if bad:
        raise ScenarioError(f"{where}: unknown alarm {bad[0]!r} (valid: "
                            f"{', '.join(ALARM_NAMES)})")


@dataclass(frozen=True)
class Outcome:
    expectation: Expectation
    measured: Any
    passed: bool

    def measured_text(self) -> str:
        v = self.measured
        if v is None:
            return "not seen"
        if isinstance(v, bool):
            return str(v).lower()
        if isinstance(v, float):
            return f"{v:.3g}"
        return str(v)


def evaluate(r: RunRecord, e: Expectation) -> Outcome:
    value = MEASURES[e.measure][0](r, e)
    ok = value is not None
    if ok and e.equals is not None:
        # True == 1 in Python: a count must not satisfy equals = true, nor a flag equals = 1
        ok = isinstance(value, bool) == isinstance(e.equals, bool) and value == e.equals
    lo = e.min
    if e.measure.endswith("_ms"):  # before the fault: never a pass
        lo = -EARLY_SLACK_MS if lo is None else max(lo, -EARLY_SLACK_MS)
    if ok and (lo is not None or e.max is not None):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value):
            ok = False
        else:
            ok = (lo is None or value >= lo) and (e.max is None or value <= e.max)
    return Outcome(e, value, ok)
