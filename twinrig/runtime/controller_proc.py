"""`twinrig controller`: the synchronisation law behind the bus, every 5 ms.

Per period k (both clocks; the same :class:`ControllerCore`)::

    y_i  = latest position samples (DBC scaling of the mapped signals)
    v_i  = SyncLaw.step(r(t_k), y1, y2, 5 ms)          (controller.law)
    send TICK k, command_ax1/2 = DAC codes of v_i (TICK_LO = k)

which is the order of `twinrig.closedloop.run` (read counts at the period
start -> law -> write codes -> the plant runs 5 ms).

Clocks:

- ``lockstep``: the period starts when the samples answering tick k-1 have
  arrived (``*_tick`` signals echo k-1; the initial sample echoes 0xFFFF).
  No deadline, no waiting beyond the answer: deterministic and as fast as
  the two processes go. A lost answer is asked for again (TICK k resent
  after 0.5 s); none within ``timing.lockstep_timeout_s`` ends the run.
  A plain loop: there is nothing to wait on but the bus.
- ``realtime``: asyncio; a timerfd (:mod:`runtime.clock`) expires on
  the absolute 5 ms grid and its reader callback runs the period: drain the
  receive queue into the latest-value cache (positions with their arrival
  time: the sample age at use is reported), law, send. Missed periods come
  from the expiration count; the next period simply runs at the newest
  deadline (its row index is the grid index), never a burst of catch-up
  periods. A position older than ``timing.max_sample_age_s`` is stale: the
  period commands 0 V and is counted. So is one that, by its echo
  (``position_tick``), has reflected no newer command for that long: a frozen
  or replayed frame arrives fresh but carries old news. With ``controller.start =
  "supervisor"`` the scenario waits (0 V each period) for HB_SUPERVISOR
  RUNNING and stops when the supervisor leaves RUNNING or goes silent.

Thetas (the identified ARX models the law's MRADIC and feedforward need)
come from the config (``controller.theta1/2``) or ``--ident FILE``.
``--identify-axis N`` runs the paper's identification experiment instead of a
scenario (:class:`IdentifyCore`: 7 V step for 1.5 s on axis N, FFRLS) over
the bus and writes ``identify.json``: on a real rig, do it once and put the
models in the deployment's config.

Safety chain (each period, both clocks; ``fault_bits``): a stale period
always commands 0 V (above); stale for ``STALE_FAULT_PERIODS`` in a row
(100 ms: not a scheduling hiccup of a loaded host) is ``FAULT_STALE``; more than
``MAX_BAD_FRAMES_PER_S`` rejected frames of the ids it reads in the last
second (``FAULT_DECODE``: corrupted ADC frames, not foreign traffic on other
ids), a position outside ``POSITION_RANGE_M`` (``FAULT_POSITION``, latched
for the rest of the run: a sensor at its rail or a broken wire must not drive
a rod into its end stop): the period commands 0 V, the heartbeat goes out at
once with STATE = FAULT and FAULT_CODE = the bits (the supervisor's
CONTROLLER_FAULT interlock), and again every 100 ms while it lasts; the
event log (fault injection runs) says when. The law's output is clamped to
+-10 V (and the DAC code to its range) whatever happens.

Fault injection (a ``[faults]`` table, :mod:`runtime.faults`): the bus
is wrapped in :class:`bus.faults.FaultyBus` on the run clock (period 0 =
0 s: virtual in lockstep, monotonic in realtime); a stall blocks the loop for
its milliseconds at its time (realtime); ``RUN controller wall_s=...`` on
stdout marks period 0 for the orchestrator.

On SIGINT/SIGTERM (or at the end) the last command is 0 V on both axes, the
heartbeat says STOPPED, and the results are written: ``trace.csv`` (row by
row, flushed every ``timing.trace_flush_s``), ``metrics.json`` (the keys of
`twinrig simulate` plus a ``timing`` block), ``run.png``.
"""

from __future__ import annotations

import asyncio
import json
import math
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import can
import numpy as np

from bus.codec import Codec, Decoded
from bus.faults import FaultyBus, counts_dict
from bus.messages import SyncMode
from bus.transport import open_bus, send_all, send_now
from bus.zenoh_bus import ZenohBus
from controller.law import SyncLaw
from controller.trajectories import by_name
from runtime.clock import GcWatch, Percentiles, PeriodicTimer, Stopwatch
from runtime.common import CsvStream, RuntimeFailure
from runtime.config import Config
from runtime.output import UserError, prepare_dir, write_json
from twinrig.closedloop import RunSpec, law_params, summarise
from twinrig.paramsets import law_variant

if TYPE_CHECKING:
    from runtime.faults import ProcessFaults

NO_TICK = 0xFFFF
HOLD_TICK = 0xFFFE  # command tick of the 0 V hold before a supervised run
SUPERVISOR_RUNNING = 4  # HB_SUPERVISOR STATE (bus.messages.SupervisorState.RUNNING)
RESEND_AFTER_S = 0.5
HEARTBEAT_PERIODS = 20  # 100 ms (timing.heartbeat_s at 5 ms)
FAULT_STALE, FAULT_DECODE, FAULT_POSITION = 1, 2, 4
FAULT_NAMES = {FAULT_STALE: "samples stale", FAULT_DECODE: "decode errors",
               FAULT_POSITION: "position out of range"}
#: Rejected frames of the controller's own input ids per second above which it holds 0 V.
MAX_BAD_FRAMES_PER_S = 200
#: Consecutive stale periods that make a fault (each one commands 0 V anyway).
STALE_FAULT_PERIODS = 20
#: Plausible positions (m): the sensor spans 0..200 mm, the rods stop at 0 and the stroke.
POSITION_RANGE_M = (-0.002, 0.202)
LAW_COLUMNS = ("t_s", "r_m", "r_ref_m", "y1_m", "y2_m", "v1_v", "v2_v", "u_e_v", "u_c1_v",
               "u_c2_v", "sync_error_m", "track_error1_m", "track_error2_m",
               "d1_mr", "d1_mrbr", "d1_ml", "d1_mlbl", "d2_mr", "d2_mrbr", "d2_ml", "d2_mlbl",
               "p1_ax1_meas_pa", "p2_ax1_meas_pa", "p1_ax2_meas_pa", "p2_ax2_meas_pa")
TIMING_COLUMNS = ("tick", "lateness_s", "compute_s", "sensor_age_s", "round_trip_s", "stale")
TRACE_COLUMNS = LAW_COLUMNS + TIMING_COLUMNS
_N_LAW = len(LAW_COLUMNS)


def trace_table(n: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The per-period record: one row per period (a trace row is one slice) and
    the columns by name (views into it)."""
    table = np.full((n, len(TRACE_COLUMNS)), np.nan)
    return table, {name: table[:, i] for i, name in enumerate(TRACE_COLUMNS)}


_STATE = {"INIT": 0, "READY": 1, "RUNNING": 2, "STOPPING": 3, "STOPPED": 4, "FAULT": 5}


# --------------------------------------------------------------------------- bus side


@dataclass
class Reading:
    value: float
    echo: int | None
    arrival: float  # time.time() when the frame reached this process's bus
    fresh: float = math.nan
    """When the first frame with this ``echo`` arrived: a sample that still echoes an
    old command (a frozen or replayed frame) ages from there, whatever its arrival."""


@dataclass
class _Role:
    role: str
    signal: str


class ControllerIO:
    """The controller's view of the bus through the signal map (config ``[signals]``)."""

    def __init__(self, cfg: Config, codec: Codec) -> None:
        self.cfg = cfg
        self.codec = codec
        sm = cfg.signals
        self._by_msg: dict[str, list[_Role]] = {}
        for role in ("position_ax1", "position_ax2", "position_tick_ax1", "position_tick_ax2",
                     "p1_ax1", "p2_ax1", "p1_ax2", "p2_ax2", "pressure_tick_ax1",
                     "pressure_tick_ax2"):
            split = sm.split(role)
            if split is not None:
                self._by_msg.setdefault(split[0], []).append(_Role(role, split[1]))
        self.readings: dict[str, Reading] = {}
        self.has_pressures = bool(sm.p1_ax1 and sm.p1_ax2)
        self.has_echo = bool(sm.position_tick_ax1 and sm.position_tick_ax2)
        self.has_pressure_echo = self.has_pressures and bool(
            sm.pressure_tick_ax1 and sm.pressure_tick_ax2)
        self.emulator_state: int | None = None
        self.emulator_fault = 0
        self.emulator_seen = 0.0
        self.supervisor_state: int | None = None
        self.supervisor_seen = 0.0
        self.frames_in = 0
        self.rejected = 0
        self._first_echo: dict[int, dict[int, float]] = {}  # tick_lo -> axis -> arrival
        self._cmd: dict[int, tuple[str, str]] = {}
        for axis in (1, 2):
            split = sm.split(f"command_ax{axis}")
            assert split is not None
            self._cmd[axis] = split
        self._seq = 0
        self.superseded = 0  # older frames of an id a newer valid frame replaced, never decoded
        self.ignored = 0  # frames of ids the controller does not read (other nodes' traffic)
        # the ids whose frames the controller reads (others are not decoded)
        pos = [sm.split(f"position_ax{a}") for a in (1, 2)]
        self.position_ids = [codec.frame_id(p[0]) for p in pos if p is not None]
        self.wanted_ids = {codec.frame_id(name) for name in self._by_msg}
        for hb in (sm.emulator_heartbeat, sm.supervisor_heartbeat):
            if hb:
                self.wanted_ids.add(codec.frame_id(hb))
        self._plans()

    # ------------------------------------------------------------------ in

    def handle(self, msg: can.Message) -> bool:
        """Decode ``msg`` into the cache; False if the codec refused it (counted)."""
        d = self.codec.try_decode(msg)
        if d is None:
            self.rejected += 1
            return False
        self.frames_in += 1
        roles = self._by_msg.get(d.name)
        if roles is not None:
            self._readings(d, roles, msg.timestamp)
        elif d.name == self.cfg.signals.emulator_heartbeat:
            self.emulator_state = int(d.raw.get("STATE", 0))
            self.emulator_fault = int(d.raw.get("FAULT_CODE", 0))
            self.emulator_seen = time.monotonic()
        elif d.name == self.cfg.signals.supervisor_heartbeat:
            self.supervisor_state = int(d.raw.get("STATE", 0))
            self.supervisor_seen = time.monotonic()
        return True

    def _readings(self, d: Decoded, roles: list[_Role], arrival: float) -> None:
        echo: int | None = None
        for r in roles:
            if r.role.startswith(("position_tick", "pressure_tick")):
                echo = int(d.raw[r.signal])
        for r in roles:
            if not r.role.startswith(("position_tick", "pressure_tick")):
                old = self.readings.get(r.role)
                fresh = arrival
                if (echo is not None and echo < HOLD_TICK and old is not None
                        and old.echo == echo):
                    fresh = old.fresh
                self.readings[r.role] = Reading(float(d.values[r.signal]), echo, arrival, fresh)
                if echo is not None and r.role.startswith("position_ax"):
                    axis = int(r.role[-1])
                    self._first_echo.setdefault(echo, {}).setdefault(axis, arrival)

    def position(self, axis: int) -> Reading | None:
        return self.readings.get(f"position_ax{axis}")

    def pressure(self, name: str) -> float:
        r = self.readings.get(name)
        return math.nan if r is None else r.value

    def answered(self, tick_lo: int) -> bool:
        """Both positions (and pressures, if mapped) reflect the command of ``tick_lo``."""
        roles = ["position_ax1", "position_ax2"]
        if self.has_pressure_echo:
            roles += ["p1_ax1", "p1_ax2"]
        for role in roles:
            r = self.readings.get(role)
            if r is None or r.echo != tick_lo:
                return False
        return True

    def answer_arrival(self, tick_lo: int) -> float | None:
        """When the first samples of both axes reflecting ``tick_lo`` arrived."""
        got = self._first_echo.get(tick_lo)
        if got is None or len(got) < 2:
            return None
        return max(got.values())

    def forget_echo(self, tick_lo: int) -> None:
        self._first_echo.pop(tick_lo, None)
        if len(self._first_echo) > 64:  # answers that never completed
            for key in list(self._first_echo)[:-8]:
                del self._first_echo[key]

    # ------------------------------------------------------------------ out

    def _plans(self) -> None:
        """What the 5 ms path encodes, worked out once: per command frame the
        template, the code window and the counter masks; the tick frame's."""
        sm, codec = self.cfg.signals, self.codec
        self._cmd_plan: dict[int, tuple[str, dict[str, int], str, tuple[int, int, float, float],
                                        int, int]] = {}
        for axis in (1, 2):
            name, sig = self._cmd[axis]
            template = dict.fromkeys(codec.signal_names(name), 0)
            seq_mask = codec.scaling(name, sm.command_seq).raw_max if sm.command_seq else 0
            tick_mask = codec.scaling(name, sm.command_tick).raw_max if sm.command_tick else 0
            self._cmd_plan[axis] = (name, template, sig, self._code_window(name, sig),
                                    seq_mask, tick_mask)
        self._tick_plan: tuple[str, dict[str, int], str, int] | None = None
        split = sm.split("tick")
        if split is not None:
            name, sig = split
            template = dict.fromkeys(codec.signal_names(name), 0)
            per = sm.split("tick_period_us")
            if per is not None and per[0] == name:
                template[per[1]] = round(self.cfg.timing.period_s * 1e6)
            self._tick_plan = (name, template, sig, codec.scaling(name, sig).raw_max)

    def _code_window(self, name: str, sig: str) -> tuple[int, int, float, float]:
        """(lowest code, highest code, factor, offset) of a command signal."""
        sc = self.codec.scaling(name, sig)
        lo_raw = math.ceil(sc.to_raw(sc.minimum) - 1e-9)
        hi_raw = math.floor(sc.to_raw(sc.maximum) + 1e-9)
        if lo_raw > hi_raw:
            lo_raw, hi_raw = hi_raw, lo_raw
        return max(lo_raw, sc.raw_min), min(hi_raw, sc.raw_max), sc.factor, sc.offset

    def command_messages(self, v1: float, v2: float, tick: int) -> list[can.Message]:
        out = []
        sm = self.cfg.signals
        self._seq = (self._seq + 1) & 0xFF
        for axis, volts in ((1, v1), (2, v2)):
            name, template, sig, window, seq_mask, tick_mask = self._cmd_plan[axis]
            raw = template.copy()
            raw[sig] = _to_code(window, volts)
            if seq_mask:
                raw[sm.command_seq] = self._seq & seq_mask
            if tick_mask:
                raw[sm.command_tick] = tick & tick_mask
            out.append(self.codec.encode(name, raw, scaling=False))
        return out

    def command_volts(self, volts: float, axis: int = 1) -> float:
        """The voltage the code sent for ``volts`` stands for (DBC scaling)."""
        name, _, sig, window, _, _ = self._cmd_plan[axis]
        return self.codec.scaling(name, sig).to_physical(_to_code(window, volts))

    def tick_message(self, k: int) -> can.Message | None:
        plan = self._tick_plan
        if plan is None:
            return None
        name, template, sig, mask = plan
        raw = template.copy()
        raw[sig] = k & mask
        return self.codec.encode(name, raw, scaling=False)

    def heartbeat(self, state: str, alive: int, fault: int = 0) -> can.Message | None:
        name = self.cfg.signals.controller_heartbeat
        if not name:
            return None
        return self.codec.encode(name, {"STATE": _STATE[state], "ALIVE_CNT": alive & 0xFF,
                                        "FAULT_CODE": fault}, scaling=False)

    def status(self, sync: str, sync_err_m: float, tick: int) -> can.Message | None:
        name = self.cfg.signals.status
        if not name:
            return None
        mode = {"none": SyncMode.NONE, "pid": SyncMode.PID, "ladrc": SyncMode.LADRC}[sync]
        err = min(max(sync_err_m, -8.388608), 8.388607) if sync_err_m == sync_err_m else 0.0
        return self.codec.encode(name, {"MODE": int(mode), "SYNC_ERR": err,
                                        "TICK_LO": tick & 0xFFFF})

    def deadzone(self, axis: int, delta: tuple[float, ...]) -> can.Message | None:
        name = getattr(self.cfg.signals, f"deadzone_ax{axis}")
        if not name:
            return None
        vals = [min(max(round(v, 3), -32.768), 32.767) if v == v else 0.0 for v in delta]
        return self.codec.encode(name, dict(zip(("M_R", "M_R_B_R", "M_L", "M_L_B_L"), vals,
                                                strict=True)))


def _to_code(window: tuple[int, int, float, float], physical: float) -> int:
    """The DAQ policy on the command side: nearest code, clamped to the signal's
    range (NaN: the code of 0 V, spool centred)."""
    lo_raw, hi_raw, factor, offset = window
    if physical != physical:
        physical = 0.0
    raw = round((physical - offset) / factor)
    return lo_raw if raw < lo_raw else (hi_raw if raw > hi_raw else int(raw))


# --------------------------------------------------------------------------- the law side


@dataclass
class Timing:
    lateness: Percentiles = field(default_factory=Percentiles)
    compute: Percentiles = field(default_factory=Percentiles)
    round_trip: Percentiles = field(default_factory=Percentiles)
    sensor_age: Percentiles = field(default_factory=Percentiles)
    ticks: int = 0
    missed: int = 0
    stale: int = 0
    scheduler: str = "SCHED_OTHER"
    gc: dict[str, float | int] = field(default_factory=dict)
    unanswered: int = 0
    resent: int = 0
    wall_s: float = 0.0
    cpu_s: float = 0.0  # of the whole process (every thread) during the run loop
    loop_cpu_s: float = 0.0  # of those, the run loop's own thread


class ControllerCore:
    """Law, reference and the per-period record; no I/O, no clock."""

    def __init__(self, cfg: Config, theta1: tuple[float, ...], theta2: tuple[float, ...]) -> None:
        c = cfg.controller
        self.cfg = cfg
        self.traj = by_name(c.scenario)
        self.period_s = cfg.timing.period_s
        self.duration_s = c.duration_s if c.duration_s > 0.0 else self.traj.duration_s
        self.n = round(self.duration_s / self.period_s)
        law = law_variant(c.params, theta1, theta2, pid_gains=c.pid_gains,
                          mradic_update=c.mradic_update, hold_band_v=c.hold_band_v)
        self.spec = RunSpec(c.scenario, sync=c.sync, inverse=c.inverse, param_set=c.params,
                            law=law)
        self.theta1, self.theta2 = theta1, theta2
        self.law = SyncLaw(law_params(self.spec, theta1, theta2))
        self.table, self.cols = trace_table(self.n)
        self.last_v = (0.0, 0.0)

    def step(self, k: int, y1: float, y2: float,
             pressures: tuple[float, ...]) -> tuple[float, float]:
        """Period k: law on (y1, y2) at t = k T; records the row; returns (v1, v2)."""
        t = k * self.period_s
        r = self.traj(t)
        v1, v2 = self.law.step(r, y1, y2, self.period_s)
        r_td, u_e, u_c1, u_c2, *deltas = self.law.trace_values()
        row = (t, r, r_td, y1, y2, v1, v2, u_e, u_c1, u_c2, y1 - y2, r_td - y1, r_td - y2,
               *deltas, *pressures)
        self.table[k, :_N_LAW] = row
        cols = self.cols
        cols["tick"][k] = k
        cols["stale"][k] = 0.0
        self.last_v = (v1, v2)
        return v1, v2

    def hold(self, k: int, pressures: tuple[float, ...]) -> tuple[float, float]:
        """Period k with stale sensors: 0 V, the law is not stepped."""
        t = k * self.period_s
        r = self.traj(t)
        row = (t, r, math.nan, math.nan, math.nan, 0.0, 0.0, *(math.nan,) * 14, *pressures)
        self.table[k, :_N_LAW] = row
        self.cols["tick"][k] = k
        self.cols["stale"][k] = 1.0
        self.last_v = (0.0, 0.0)
        return 0.0, 0.0

    def row(self, k: int) -> list[float]:
        """Trace row k, in TRACE_COLUMNS order."""
        return self.table[k].tolist()  # type: ignore[no-any-return]

    def metrics(self, timing: Timing, completed: bool) -> dict[str, Any]:
        done = ~np.isnan(self.cols["tick"]) & (self.cols["stale"] == 0.0)
        cols = {k: v[done] for k, v in self.cols.items()}
        if not np.any(done):
            raise RuntimeFailure("no control period ran: nothing to report")
        duration = self.duration_s if completed and timing.stale == 0 and timing.missed == 0 \
            else float(np.sum(done)) * self.period_s
        spec = self.spec
        if spec.scenario == "sine" and not np.any(cols["t_s"] >= 15.0):
            # summarise's after-15-s criterion needs rows past 15 s: a short
            # sine is summarised without it (labels restored below)
            spec = replace(spec, scenario="step", use_td=spec.td)
        m = summarise(spec, cols, duration)
        m["scenario"] = self.spec.scenario
        c = self.cfg.controller
        m["plant"] = c.plant_label or None
        m["seed"] = c.seed_label if c.seed_label >= 0 else None
        m["transport"] = _transport_kind(c.transport)
        m["clock"] = c.clock
        m["completed"] = completed
        m["thetas"] = {"axis1": list(self.theta1), "axis2": list(self.theta2)}
        m["timing"] = self.timing_block(timing)
        return m

    def timing_block(self, timing: Timing) -> dict[str, Any]:
        c = self.cfg.controller
        block: dict[str, Any] = {
            "clock": c.clock,
            "period_s": self.period_s,
            "ticks": timing.ticks,
            "missed_periods": timing.missed,
            "stale_periods": timing.stale,
            "unanswered_commands": timing.unanswered,
            "lateness_s": timing.lateness.summary(),
            "compute_s": timing.compute.summary(),
            "round_trip_s": timing.round_trip.summary(),
            "sensor_age_s": timing.sensor_age.summary(),
            "wall_s": timing.wall_s,
            "x_realtime": (timing.ticks * self.period_s / timing.wall_s) if timing.wall_s else None,
            # CPU of this process (all its threads) in the run loop, and as a share of one core
            "cpu_s": timing.cpu_s,
            "cpu_share": timing.cpu_s / timing.wall_s if timing.wall_s else None,
            # of it, the loop's own thread (the rest: the bus's threads, e.g. Zenoh's)
            "loop_cpu_s": timing.loop_cpu_s,
            "gc": timing.gc,
        }
        if c.clock == "lockstep":
            block["resent_ticks"] = timing.resent
        else:
            block["scheduler"] = timing.scheduler
        return block

    def deadzone_values(self) -> tuple[float, ...] | None:
        return self.law.trace_values()[4:]


class IdentifyCore(ControllerCore):
    """The paper's identification experiment on one axis (Section 2.3): 7 V
    for 1.5 s (300 periods) on ``axis``, 0 V on the other, the measured
    position recorded, then FFRLS (``controller.ffrls.identify``, lambda = 1)
    on (applied volts, measured metres) -- `twinrig.identification` over the
    bus. ``quantise`` maps a commanded voltage to the one the DAC code sent
    for it stands for (the DBC's scaling), so u is what the valve received."""

    VOLTS = 7.0
    PERIODS = 300

    def __init__(self, cfg: Config, axis: int, quantise: Callable[[float], float]) -> None:
        self.cfg = cfg
        self.axis = axis
        self.period_s = cfg.timing.period_s
        self.n = self.PERIODS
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

    def metrics(self, timing: Timing, completed: bool) -> dict[str, Any]:
        from controller.ffrls import identify

        if not completed or np.isnan(self.y).any():
            raise RuntimeFailure("identification did not complete: no models")
        res = identify(self.u, self.y, lam=1.0)
        c = self.cfg.controller
        return {"axis": self.axis, "plant": c.plant_label or None, "excitation": "step",
                "theta": list(res.theta), "fit_percent": res.fit_percent,
                "transport": _transport_kind(c.transport), "clock": c.clock,
                "completed": True, "timing": self.timing_block(timing)}


def _transport_kind(url: str) -> str:
    base = url.split("?", 1)[0]
    return base if base.startswith("socketcan") else base.split(":", 1)[0]


# --------------------------------------------------------------------------- drivers


class Session:
    """One run: bus, IO, core, trace file, timing; shared by both drivers."""

    def __init__(self, cfg: Config, out_dir: Path, bus: can.BusABC, log: TextIO,
                 faults: ProcessFaults | None = None, out: TextIO | None = None) -> None:
        self.cfg = cfg
        self.bus = bus
        self.log = log
        self.faults = faults
        self.out = out
        self.virtual_t = 0.0  # lockstep run time (the fault clock there)
        self.announced = False  # run_started() done
        self.fault_bits = 0
        self._hb_index = -HEARTBEAT_PERIODS  # grid index of the last heartbeat while gated
        self._hb_k = 0  # period of the last heartbeat while running
        self._latched_bits = 0
        self._stale_run = 0
        self._bad: deque[tuple[float, int]] = deque()
        self._bad_total = 0
        self._rejected_seen = 0
        self.codec = cfg.codec()
        self.io = ControllerIO(cfg, self.codec)
        c = cfg.controller
        self.core: ControllerCore
        if c.identify_axis:
            self.core = IdentifyCore(cfg, c.identify_axis, self.io.command_volts)
        else:
            self.core = ControllerCore(cfg, c.theta1, c.theta2)
        self.timing = Timing()
        self.out_dir = out_dir
        self.trace = CsvStream(out_dir / "trace.csv", TRACE_COLUMNS, cfg.timing.trace_flush_s)
        self._alive = 0
        self._pending_row: int | None = None
        self._sent_at: dict[int, float] = {}
        self.last_tick = -1
        self.completed = False

    def send(self, msg: can.Message | None) -> None:
        if msg is None:
            return
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            self.log.write(f"controller: send 0x{msg.arbitration_id:03X}: {exc}\n")

    def send_all(self, msgs: list[can.Message]) -> None:
        """The period's frames as one burst (:func:`bus.transport.send_all`)."""
        try:
            send_all(self.bus, msgs)
        except can.CanError as exc:
            self.log.write(f"controller: send {len(msgs)} frames: {exc}\n")

    def drain(self) -> None:
        """Everything received since the last period into the cache.

        Only what the cache keeps is decoded: per id the controller reads, the
        newest frame the codec accepts (a refused newer frame does not hide a
        valid older one: it is counted and the next older is tried), and, for
        the round trip, position frames in arrival order up to the first that
        reflects the newest command. Every frame is counted once: decoded
        (``frames_in``), refused (``rejected``), replaced by a newer valid frame
        of its id (``superseded``) or of an id not read here (``ignored``)."""
        bus, io = self.bus, self.io
        batch: list[can.Message] = []
        while (msg := bus.recv(timeout=0)) is not None:
            batch.append(msg)
        if not batch:
            return
        handled: set[int] = set()
        if self._sent_at and io.has_echo:
            newest_tick = (self.last_tick & 0xFFFF) if self.last_tick >= 0 else NO_TICK
            for axis, frame_id in enumerate(io.position_ids, 1):
                for msg in batch:
                    if msg.arbitration_id != frame_id or msg.is_extended_id:
                        continue
                    io.handle(msg)
                    handled.add(id(msg))
                    r = io.position(axis)
                    if r is not None and r.echo == newest_tick:
                        break
        done: set[int] = set()  # ids whose newest valid frame is in
        for msg in reversed(batch):
            if id(msg) in handled:
                continue
            fid = msg.arbitration_id
            if msg.is_extended_id or fid not in io.wanted_ids:
                io.ignored += 1
            elif fid in done:
                io.superseded += 1
            elif io.handle(msg):
                done.add(fid)

    def heartbeat(self, state: str) -> None:
        self.send(self.heartbeat_message(state))

    def heartbeat_message(self, state: str) -> can.Message | None:
        """The next heartbeat frame (``RUNNING`` reads ``FAULT`` while a fault is on)."""
        if self.fault_bits and state == "RUNNING":
            state = "FAULT"
        msg = self.io.heartbeat(state, self._alive, self.fault_bits)
        self._alive += 1
        return msg

    def run_started(self) -> None:
        """Period 0 is now: anchor the fault clock, tell the orchestrator."""
        self.announced = True
        if self.faults is not None and self.faults.clock.anchor(0.0):
            self.faults.event("run_start")
        if self.out is not None:
            self.out.write(f"RUN controller wall_s={time.time():.6f}\n")
            self.out.flush()

    def safety(self, k: int, p1: Reading | None, p2: Reading | None, stale: bool) -> int:
        """This period's fault bits (see the module docstring); reports changes."""
        now = time.monotonic()
        self._stale_run = self._stale_run + 1 if stale else 0
        bits = self._latched_bits
        if self._stale_run >= STALE_FAULT_PERIODS:
            bits |= FAULT_STALE
        new_bad = self.io.rejected - self._rejected_seen
        self._rejected_seen = self.io.rejected
        if new_bad:
            self._bad.append((now, new_bad))
            self._bad_total += new_bad
        while self._bad and self._bad[0][0] < now - 1.0:
            self._bad_total -= self._bad.popleft()[1]
        if self._bad_total > MAX_BAD_FRAMES_PER_S:
            bits |= FAULT_DECODE
        lo, hi = POSITION_RANGE_M
        for axis, r in ((1, p1), (2, p2)):
            if r is not None and not lo <= r.value <= hi:
                if not self._latched_bits & FAULT_POSITION:
                    self.log.write(f"controller: axis {axis} position {r.value * 1e3:.1f} mm out "
                                   f"of range: 0 V for the rest of the run\n")
                bits |= FAULT_POSITION
                self._latched_bits |= FAULT_POSITION
        if bits != self.fault_bits:
            raised = bits & ~self.fault_bits
            names = [FAULT_NAMES[b] for b in FAULT_NAMES if bits & b]
            if raised:
                self.log.write(f"controller: FAULT at period {k}: {', '.join(names)}: 0 V\n")
                if self.faults is not None:
                    self.faults.event("fault", bits=bits, period=k, what=names)
            else:
                self.log.write(f"controller: fault cleared at period {k}"
                               f"{': ' + ', '.join(names) if names else ''}\n")
                if self.faults is not None:
                    self.faults.event("fault_cleared", bits=bits, period=k)
            self.fault_bits = bits
            self.heartbeat("FAULT" if bits else "RUNNING")  # at once, not at the next 100 ms
            self.log.flush()
        return bits

    def wait_ready(self, lockstep: bool, stop: Callable[[], bool]) -> None:
        """Until the emulator's heartbeat and first samples of both axes are in."""
        deadline = time.monotonic() + self.cfg.timing.ready_timeout_s
        inner = getattr(self.bus, "inner", self.bus)  # under a fault injector
        if isinstance(inner, ZenohBus):
            inner.wait_for_peers(1, timeout=self.cfg.timing.ready_timeout_s)
        next_hb = 0.0
        while not stop():
            now = time.monotonic()
            if now >= next_hb:
                self.heartbeat("INIT")
                next_hb = now + self.cfg.timing.heartbeat_s
            msg = self.bus.recv(timeout=0.02)
            if msg is not None:
                self.io.handle(msg)
            io = self.io
            p1, p2 = io.position(1), io.position(2)
            hb_ok = io.emulator_state is not None or not self.cfg.signals.emulator_heartbeat
            if hb_ok and p1 is not None and p2 is not None and (
                    not lockstep or io.answered(NO_TICK)):
                io.forget_echo(NO_TICK)
                return
            if now > deadline:
                what = "samples of both axes" if hb_ok else "heartbeat"
                raise RuntimeFailure(
                    f"no emulator {what} on {self.cfg.controller.transport} within "
                    f"{self.cfg.timing.ready_timeout_s:g} s: is the emulator running?")

    def supervisor_allows(self, grid_index: int, started: bool) -> bool:
        """``start = "supervisor"``: True while HB_SUPERVISOR says RUNNING and is
        fresh. Before the run, every period sends 0 V (the amplifier
        watchdog stays fed, the spools centred) and a READY heartbeat."""
        io = self.io
        fresh = time.monotonic() - io.supervisor_seen <= self.cfg.controller.supervisor_timeout_s
        if fresh and io.supervisor_state == SUPERVISOR_RUNNING:
            return True
        if started:
            why = "went silent" if not fresh else f"left RUNNING (state {io.supervisor_state})"
            self.log.write(f"controller: the supervisor {why}: stopping\n")
            self.log.flush()
            return False
        for f in io.command_messages(0.0, 0.0, HOLD_TICK):
            self.send(f)
        if grid_index - self._hb_index >= HEARTBEAT_PERIODS:
            self._hb_index = grid_index
            self.heartbeat("READY")
        return False

    def pressures(self) -> tuple[float, ...]:
        p = self.io.pressure
        return (p("p1_ax1"), p("p2_ax1"), p("p1_ax2"), p("p2_ax2"))

    def period(self, k: int, started: float, lateness: float | None) -> None:
        """Run period k (law + send) from the cache; ``started`` = monotonic."""
        io, core, cfg = self.io, self.core, self.cfg
        p1, p2 = io.position(1), io.position(2)
        now_wall = time.time()
        age = None
        echo_age = math.inf  # since the samples last reflected a newer command
        if p1 is not None and p2 is not None:
            age = now_wall - min(p1.arrival, p2.arrival)
            echo_age = now_wall - min(p1.fresh, p2.fresh)
        realtime = cfg.controller.clock == "realtime"
        self.virtual_t = k * cfg.timing.period_s
        stale = p1 is None or p2 is None or age is None or (
            realtime and max(age, echo_age) > cfg.timing.max_sample_age_s)
        bits = self.safety(k, p1, p2, stale) if not isinstance(core, IdentifyCore) else 0
        if stale or bits:
            v1, v2 = core.hold(k, self.pressures())
            if self.timing.stale == 0:
                why = "position samples stale" if stale else "fault"
                self.log.write(f"controller: {why} at period {k}: 0 V\n")
            self.timing.stale += 1
        else:
            assert p1 is not None and p2 is not None
            v1, v2 = core.step(k, p1.value, p2.value, self.pressures())
        frames = [io.tick_message(k), *io.command_messages(v1, v2, k)]
        sent = time.time()
        if k % 2 == 0:  # the status rides along (one burst)
            frames.append(io.status(cfg.controller.sync, float(core.cols["sync_error_m"][k]), k))
        # by elapsed periods, not k % 20: missed periods skip k values, and a
        # heartbeat skipped with them is an e-stop at the supervisor
        if k - self._hb_k >= HEARTBEAT_PERIODS or k == 0:  # in the same burst
            self._hb_k = k
            frames.append(self.heartbeat_message("RUNNING"))
            d = core.deadzone_values()
            if d is not None:
                frames += [io.deadzone(1, d[:4]), io.deadzone(2, d[4:])]
        self.send_all([f for f in frames if f is not None])
        self._sent_at[k & 0xFFFF] = sent
        done = time.monotonic()
        compute = done - started
        t = self.timing
        t.ticks += 1
        t.compute.add(compute)
        if lateness is not None:
            t.lateness.add(lateness)
        if age is not None:
            t.sensor_age.add(age)
        cols = core.cols
        cols["compute_s"][k] = compute
        cols["lateness_s"][k] = math.nan if lateness is None else lateness
        cols["sensor_age_s"][k] = math.nan if age is None else age
        self.last_tick = k

    def collect_round_trips(self) -> None:
        for tick_lo, sent in list(self._sent_at.items()):
            got = self.io.answer_arrival(tick_lo)
            if got is not None:
                rtt = got - sent
                self.timing.round_trip.add(rtt)
                k = self._row_for(tick_lo)
                if k is not None:
                    self.core.cols["round_trip_s"][k] = rtt
                del self._sent_at[tick_lo]
                self.io.forget_echo(tick_lo)
        if len(self._sent_at) > 8:  # commands never answered
            for key in sorted(self._sent_at, key=self._sent_at.__getitem__)[:-8]:
                del self._sent_at[key]
                self.timing.unanswered += 1

    def _row_for(self, tick_lo: int) -> int | None:
        k = (self.last_tick & ~0xFFFF) | tick_lo
        if k > self.last_tick:
            k -= 0x10000
        return k if 0 <= k < self.core.n else None

    def write_row_up_to(self, k: int) -> None:
        """Stream rows (one period late, so the round trip is in)."""
        if self._pending_row is not None and self._pending_row < k:
            self.trace.write(self.core.row(self._pending_row))
            self._pending_row = None
        if self._pending_row is None:
            self._pending_row = k

    def stop_outputs(self) -> None:
        """Last command 0 V on both axes, heartbeat STOPPED."""
        self.heartbeat("STOPPING")
        nxt = self.last_tick + 1
        for _ in range(2):  # twice: a single lost frame must not leave the valve open
            for f in self.io.command_messages(0.0, 0.0, nxt):
                self.send(f)
        self.heartbeat("STOPPED")

    def finish(self) -> dict[str, Any]:
        if self._pending_row is not None:
            self.trace.write(self.core.row(self._pending_row))
            self._pending_row = None
        self.trace.close()
        m = self.core.metrics(self.timing, self.completed)
        m["bus"] = {"frames_in": self.io.frames_in, "rejected": self.io.rejected}
        m["fault_bits"] = self.fault_bits | self._latched_bits
        if isinstance(self.bus, FaultyBus):
            m["faults"] = counts_dict(self.bus.counts)
        if isinstance(self.core, IdentifyCore):
            write_json(self.out_dir / "identify.json", {f"axis{self.core.axis}": m})
        write_json(self.out_dir / "metrics.json", m)
        return m


def run_lockstep(s: Session, stop: threading.Event) -> None:
    """Periods 0..n-1, each started by the answer to the previous (after :meth:`wait_ready`)."""
    timeout = s.cfg.timing.lockstep_timeout_s
    watch = Stopwatch()
    bus, io = s.bus, s.io
    for k in range(s.core.n):
        if stop.is_set():
            break
        started = time.monotonic()
        if k == 0:
            s.virtual_t = 0.0
            s.run_started()
        s.period(k, started, None)
        send_now(bus)  # the period's frames go out now; the previous row while the emulator works
        s.write_row_up_to(k)
        tick_lo = k & 0xFFFF
        asked = started
        while not io.answered(tick_lo):
            if stop.is_set():
                break
            msg = bus.recv(timeout=0.05)
            if msg is not None:
                io.handle(msg)
                continue
            s.trace.flush_if_due()
            now = time.monotonic()
            if now - started > timeout:
                raise RuntimeFailure(f"lockstep: no answer to tick {k} within {timeout:g} s "
                                     f"(emulator gone?)")
            if now - asked > RESEND_AFTER_S:
                for f in [io.tick_message(k), *io.command_messages(*s.core.last_v, k)]:
                    s.send(f)
                s.timing.resent += 1
                asked = now
        s.collect_round_trips()
    else:
        s.completed = True
    s.timing.wall_s, s.timing.cpu_s = watch.elapsed()
    s.timing.loop_cpu_s = watch.thread_cpu_s()


async def run_realtime(s: Session, stop: asyncio.Event) -> None:
    """Periods on the timerfd grid until n or ``stop`` (after :meth:`wait_ready`)."""
    loop = asyncio.get_running_loop()
    done = asyncio.Event()
    n = s.core.n

    c = s.cfg.controller
    gated = c.start == "supervisor"
    k0: list[int] = [] if gated else [0]  # grid index of the scenario's period 0

    def on_expiry(exp: Any) -> None:
        if done.is_set():  # an expiry read before the loop got to stop: not the run's
            return
        if k0 and exp.index - k0[0] >= n:  # past the end (the last periods may be missed)
            # the periods missed before the end count; those after it are not the run's
            s.timing.missed += max(0, n - 1 - s.last_tick)  # no expiry since the last
            s.completed = True
            done.set()
            return
        if stop.is_set():
            done.set()
            return
        s.drain()
        if gated and not s.supervisor_allows(exp.index, started=bool(k0)):
            if k0:  # it left RUNNING (or went silent) during the run: stop here
                done.set()
            return
        if not k0:
            k0.append(exp.index)
            if gated:
                s.log.write(f"controller: supervisor RUNNING: {c.scenario} starts\n")
                s.log.flush()
        if not s.announced:
            s.run_started()
        k = exp.index - k0[0]
        s.timing.missed += exp.missed
        s.period(k, exp.woke, exp.lateness_s)
        s.collect_round_trips()
        s.write_row_up_to(k)
        if k == n - 1:
            s.completed = True
        stall = s.faults.due_stall() if s.faults is not None else None
        if stall is not None:  # fault injection: the loop blocked (e.g. a GC pause, a lock)
            s.faults.event("stall", ms=stall.ms, period=k)  # type: ignore[union-attr]
            s.log.write(f"controller: stalled {stall.ms:g} ms at period {k} (injected)\n")
            time.sleep(stall.ms / 1e3)

    timer = PeriodicTimer(s.cfg.timing.period_s, nonblocking=True)
    watch = Stopwatch()
    try:
        timer.attach(loop, on_expiry)
        timer.start()
        stopper = asyncio.ensure_future(stop.wait())
        finisher = asyncio.ensure_future(done.wait())
        await asyncio.wait({stopper, finisher}, return_when=asyncio.FIRST_COMPLETED)
        for fut in (stopper, finisher):
            fut.cancel()
    finally:
        timer.close()
    s.timing.wall_s, s.timing.cpu_s = watch.elapsed()
    s.timing.loop_cpu_s = watch.thread_cpu_s()
    # answers to the last commands
    end = time.monotonic() + 0.02
    while time.monotonic() < end:
        s.drain()
        await asyncio.sleep(0.002)
    s.collect_round_trips()


def load_thetas(path: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``--ident FILE``: ``{"axis1": {"theta": [...]}, "axis2": {...}}`` (identify.json)
    or ``{"theta1": [...], "theta2": [...]}``."""
    try:
        obj = json.loads(Path(path).read_text())
    except OSError as exc:
        raise UserError(f"cannot read --ident file {path!r}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise UserError(f"--ident file {path!r} is not JSON: {exc}") from None
    try:
        if "axis1" in obj:
            th = (obj["axis1"]["theta"], obj["axis2"]["theta"])
        else:
            th = (obj["theta1"], obj["theta2"])
        out = tuple(tuple(float(v) for v in t) for t in th)
    except (KeyError, TypeError, ValueError):
        raise UserError(f"--ident file {path!r}: expected axis1/axis2 theta lists") from None
    if any(len(t) != 8 for t in out):
        raise UserError(f"--ident file {path!r}: each theta needs 8 values")
    return out[0], out[1]


def serve(cfg: Config, stop: threading.Event | None = None, *,
          out: TextIO = sys.stdout, log: TextIO = sys.stderr,
          install_signals: bool = False) -> dict[str, Any]:
    """Run one experiment against whatever rig is on the bus; returns metrics."""
    c = cfg.controller
    if not (c.theta1 and c.theta2) and not c.identify_axis:
        raise UserError("the controller needs the identified models: set controller.theta1/2 "
                        "in the config, pass --ident FILE, or identify first (--identify-axis)")
    out_dir = prepare_dir(c.out)
    stop = stop or threading.Event()
    from runtime.faults import load_for

    holder: list[Session] = []
    lockstep = c.clock == "lockstep"
    faults = load_for("controller", cfg.source, cfg.bus.dbc,
                      (lambda: holder[0].virtual_t if holder else 0.0) if lockstep
                      else time.monotonic)
    if not lockstep:
        from runtime.clock import bus_thread_priority

        bus_thread_priority(cfg.timing.rt_priority)
    # CanInitializationError: the CLI's one-line user error
    bus = open_bus(c.transport, faults=None if faults is None else faults.bus_config,
                   fault_clock=None if faults is None else faults.clock)
    scheduler = "SCHED_OTHER"
    if not lockstep:  # this thread: above the bus library's threads (bus_thread_priority)
        from runtime.clock import realtime_priority

        scheduler = realtime_priority(cfg.timing.rt_priority)
        log.write(f"controller: realtime loop under {scheduler}\n")
    s = Session(cfg, out_dir, bus, log, faults, out)
    s.timing.scheduler = scheduler
    holder.append(s)
    gc_watch = GcWatch()
    try:
        if c.clock == "lockstep":
            if install_signals:
                _signals(lambda: stop.set())
            s.wait_ready(lockstep=True, stop=stop.is_set)
            _ready(out, cfg)
            gc_watch.start()
            run_lockstep(s, stop)
        else:
            async def main_async() -> None:
                aio_stop = asyncio.Event()
                loop = asyncio.get_running_loop()
                if install_signals:
                    for sig in (signal.SIGINT, signal.SIGTERM):
                        loop.add_signal_handler(sig, aio_stop.set)

                async def watch() -> None:  # a threading stop (tests) -> the loop's
                    while not stop.is_set():
                        await asyncio.sleep(0.05)
                    aio_stop.set()

                w = asyncio.ensure_future(watch())
                await loop.run_in_executor(
                    None, lambda: s.wait_ready(lockstep=False, stop=aio_stop.is_set))
                _ready(out, cfg)
                gc_watch.start()
                await run_realtime(s, aio_stop)
                w.cancel()

            asyncio.run(main_async())
    finally:
        try:
            s.stop_outputs()
        finally:
            bus.shutdown()
            gc_watch.stop()
            s.timing.gc = gc_watch.summary()
            if faults is not None:
                faults.event("stop", completed=s.completed)
                faults.close()
    m = s.finish()
    if not c.identify_axis and c.plots:
        _plot(s, m)
    t = m["timing"]
    out.write(f"DONE controller ticks={t['ticks']} missed={t['missed_periods']} "
              f"completed={m['completed']} out={out_dir}\n")
    out.flush()
    return m


def _ready(out: TextIO, cfg: Config) -> None:
    c = cfg.controller
    out.write(f"READY controller clock={c.clock} scenario={c.scenario} sync={c.sync} "
              f"transport={c.transport}\n")
    out.flush()


def _signals(handler: Callable[[], None]) -> None:
    def on_signal(signum: int, frame: object) -> None:
        handler()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)


def _plot(s: Session, m: dict[str, Any]) -> None:
    from runtime import plots

    cols = s.core.cols
    done = ~np.isnan(cols["tick"])
    if np.sum(done) < 2:
        return
    trace = {k: v[done] for k, v in cols.items()}
    c = s.cfg.controller
    plots.plot_run(trace, f"{c.scenario}, {c.sync}, {c.clock} over {m['transport']}, {c.params}",
                   s.out_dir / "run.png")


def main(cfg: Config) -> int:
    """The `twinrig controller` process."""
    serve(cfg, install_signals=True)
    return 0
