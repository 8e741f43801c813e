"""A fake vendor rig: two electro-hydraulic axes behind a vendor's own DBC.

The independent party of the "drop-in deployment" tests: what a user's rig
looks like to the controller, written with python-can, cantools, numpy and
scipy only. Nothing of twinrig is imported here (the tests check it); the
Zenoh transport is reached through python-can's ``can.Bus(interface="zenoh")``,
the public plugin, exactly as a user's own tool would.

The DBC family (``dbc_text(variant)``; ``python vendor_rig.py --write-dbc DIR``
writes every variant, the files in ``vendor_dbc/`` are its output)::

    0x181 / 0x182  POS_AX1 / POS_AX2      rod position (m; mm in "mm")
    0x201 / 0x202  VALVE_CMD_AX1 / _AX2   SETPOINT (V; % in "percent"),
                                          ALIVE (8 bit; 4 bit [0|14] in "counter4"),
                                          ENABLE (in "enable"), OPMODE [1|4] (in "opmode")
    0x281          HPU_STATUS             supply pressure (bar), pump running
    0x70A          VENDOR_HB              NMT_STATE, ERROR_CODE, HB_CNT
    0x70B          CTRL_HB (in "status")  the controller's heartbeat as the rig wants it:
                                          STATE (value table CTRL_STATES), FAULT (16 bit),
                                          CNT (4 bit), NODE (4 bit, 5), CHK (XOR of bytes 0-3)
    0x70C          RIG_CMD (in "status")  the operator panel: RESET (1 while pressed)
    0x191          REF_POS                REF_AX1, REF_AX2: a reference per axis, mm
                                          (in "reference"; sent with --reference-csv)
    "extras" adds what the controller must ignore: an extended-id message
    (0x18FF0A0A), a multiplexed one (0x301) and one with a float signal (0x290).
    "big_endian": every signal Motorola.

Physics, per axis, SI inside: valve dead-zone (break-points different per
axis, unknown to the controller), first-order spool lag, rod velocity
proportional to the spool opening (about the paper's Table 1 gain,
0.0146 (m/s)/V), end stops at 0 and the 0.2 m stroke, position sensor noise;
exact zero-order-hold discretisation at 1 ms (``scipy.linalg.expm``). No
supply pressure, no motion.

Device behaviour: positions every ``cycle_ms`` (1 or 5); a command is applied
only if it decodes, its ENABLE bit (if the DBC has one) is set, its OPMODE
(if any) is ``OPMODE_SETPOINT``, and its ALIVE counter (if any) advanced by
1 (or 2: one lost frame) modulo the signal's range; a stuck or jumping counter
latches the rig's own fault (valve 0 V, ``ERROR_CODE`` bit ``ERR_ALIVE``,
``NMT_STATE`` = ``NMT_STOPPED``) until the rig restarts. A watchdog puts the
valve to 0 V when no valid command came for ``WATCHDOG_S``.

Reference source (``--reference-csv FILE``, variant "reference"): the rig
plays a profile (header ``t [s], r [mm]`` or ``t, r1, r2``; units s, ms, m,
mm) from its first command on, r(0) before it, interpolated linearly, and
sends REF_POS with the positions; ``--reference-stop-at-s`` ends the frames
at that time after the first command (a reference source gone silent).

Everything is recorded (:class:`Record`: per 1 ms tick the true positions and
the applied valve voltages; every command frame with its arrival time) and
written as CSV + a JSON summary at the end (``read_record``).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import signal
import sys
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import can
import cantools
import numpy as np
from scipy.linalg import expm

STROKE_M = 0.2
TICK_S = 0.001
WATCHDOG_S = 0.015
NOISE_M = 2e-5  # sensor noise, standard deviation
P_NOMINAL_BAR = 160.0
P_MOVE_BAR = 20.0  # below: the valves pass no flow worth speaking of
HPU_TAU_S = 0.15
STATUS_PERIOD_S = 0.1

OPMODE_SETPOINT = 2
NMT_OPERATIONAL, NMT_STOPPED = 0x05, 0x04
ERR_ALIVE, ERR_WATCHDOG, ERR_HPU = 1, 2, 4

VARIANTS = ("base", "mm", "percent", "big_endian", "enable", "counter4", "opmode", "extras",
            "status", "reference")
#: "status": the controller's heartbeat in the rig's layout (CTRL_HB's STATE names).
CTRL_STATES = {0: "OFF", 1: "BOOTING", 2: "STANDBY", 3: "ACTIVE", 4: "ERROR", 5: "HALTED"}
CTRL_HB_TIMEOUT_S = 0.3


# --------------------------------------------------------------------------- the DBC family


@dataclass(frozen=True)
class _Sig:
    name: str
    start: int  # little-endian: lsb bit; big-endian: msb bit (DBC convention)
    length: int
    signed: bool
    factor: float
    offset: float
    lo: float
    hi: float
    unit: str = ""
    mux: str = ""  # "M" (multiplexer), "m0", "m1", ...

    def line(self, big: bool) -> str:
        order = "0" if big else "1"
        sign = "-" if self.signed else "+"
        mux = f" {self.mux}" if self.mux else ""
        return (f' SG_ {self.name}{mux} : {self.start}|{self.length}@{order}{sign} '
                f'({self.factor:g},{self.offset:g}) [{self.lo:g}|{self.hi:g}] '
                f'"{self.unit}" CONTROLLER')


def _big_start(lsb_start: int, length: int) -> int:
    """The Motorola start bit (msb) of a signal occupying the same bytes as a
    byte-aligned little-endian signal at ``lsb_start`` (whole bytes, or a
    field within one byte)."""
    if length % 8 == 0 and lsb_start % 8 == 0:
        return lsb_start + 7  # msb of the first byte, bytes in network order
    return lsb_start + length - 1  # inside one byte


def dbc_text(variant: str) -> str:
    """The vendor DBC of ``variant`` (one of :data:`VARIANTS`)."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r} (valid: {', '.join(VARIANTS)})")
    big = variant == "big_endian"
    if variant == "mm":
        pos = _Sig("POSITION", 0, 16, False, 0.005, 0.0, 0.0, 250.0, "mm")
    else:
        pos = _Sig("POSITION", 0, 16, False, 5e-6, 0.0, 0.0, 0.25, "m")
    if variant == "percent":
        setpoint = _Sig("SETPOINT", 0, 16, True, 0.01, 0.0, -100.0, 100.0, "%")
    else:
        setpoint = _Sig("SETPOINT", 0, 16, True, 0.001, 0.0, -10.0, 10.0, "V")
    if variant == "counter4":
        alive = _Sig("ALIVE", 16, 4, False, 1, 0, 0, 14)
    else:
        alive = _Sig("ALIVE", 16, 8, False, 1, 0, 0, 255)
    cmd = [setpoint, alive]
    if variant == "enable":
        cmd.append(_Sig("ENABLE", 24, 1, False, 1, 0, 0, 1))
    if variant == "opmode":
        cmd.append(_Sig("OPMODE", 24, 4, False, 1, 0, 1, 4))
    messages: list[tuple[int, str, int, list[_Sig], str]] = [
        (0x181, "POS_AX1", 3, [pos, _Sig("SAMPLE_CNT", 16, 8, False, 1, 0, 0, 255)], "RIG_IO"),
        (0x182, "POS_AX2", 3, [pos, _Sig("SAMPLE_CNT", 16, 8, False, 1, 0, 0, 255)], "RIG_IO"),
        (0x201, "VALVE_CMD_AX1", 4, cmd, "CONTROLLER"),
        (0x202, "VALVE_CMD_AX2", 4, cmd, "CONTROLLER"),
        (0x281, "HPU_STATUS", 3, [_Sig("SUPPLY_P", 0, 16, False, 0.01, 0, 0, 400, "bar"),
                                  _Sig("PUMP_RUNNING", 16, 1, False, 1, 0, 0, 1)], "RIG_IO"),
        (0x70A, "VENDOR_HB", 3, [_Sig("NMT_STATE", 0, 8, False, 1, 0, 0, 127),
                                 _Sig("ERROR_CODE", 8, 8, False, 1, 0, 0, 255),
                                 _Sig("HB_CNT", 16, 8, False, 1, 0, 0, 255)], "RIG_IO"),
    ]
    if variant == "status":
        messages.append((0x70B, "CTRL_HB", 5, [_Sig("STATE", 0, 8, False, 1, 0, 0, 7),
                                              _Sig("FAULT", 8, 16, False, 1, 0, 0, 65535),
                                              _Sig("CNT", 24, 4, False, 1, 0, 0, 15),
                                              _Sig("NODE", 28, 4, False, 1, 0, 0, 15),
                                              _Sig("CHK", 32, 8, False, 1, 0, 0, 255)],
                         "CONTROLLER"))
        messages.append((0x70C, "RIG_CMD", 1, [_Sig("RESET", 0, 1, False, 1, 0, 0, 1)],
                         "RIG_IO"))
    if variant == "reference":
        messages.append((0x191, "REF_POS", 4,
                         [_Sig("REF_AX1", 0, 16, False, 0.005, 0.0, 0.0, 250.0, "mm"),
                          _Sig("REF_AX2", 16, 16, False, 0.005, 0.0, 0.0, 250.0, "mm")],
                         "RIG_IO"))
    if variant == "extras":
        messages += [
            (0x80000000 | 0x18FF0A0A, "VENDOR_EXT_DIAG", 8,
             [_Sig("RUN_HOURS", 0, 32, False, 0.05, 0, 0, 214748364.75, "h"),
              _Sig("BOOTS", 32, 16, False, 1, 0, 0, 65535)], "RIG_IO"),
            (0x301, "VENDOR_MUX", 4,
             [_Sig("PAGE", 0, 8, False, 1, 0, 0, 255, mux="M"),
              _Sig("SERIAL_LO", 8, 24, False, 1, 0, 0, 16777215, mux="m0"),
              _Sig("FW_VERSION", 8, 16, False, 1, 0, 0, 65535, mux="m1")], "RIG_IO"),
            (0x290, "VENDOR_OIL", 4, [_Sig("OIL_TEMP", 0, 32, False, 1, 0, -50, 150, "degC")],
             "RIG_IO"),
        ]
    lines = ['VERSION "vendor rig 1.0"', "", "", "NS_ :", "\tCM_", "\tVAL_", "\tSIG_VALTYPE_", "",
             "BS_:", "", "BU_: CONTROLLER RIG_IO", "", ""]
    for frame_id, name, length, sigs, sender in messages:
        lines.append(f"BO_ {frame_id} {name}: {length} {sender}")
        for s in sigs:
            if big:
                s = _Sig(**{**asdict(s), "start": _big_start(s.start, s.length)})
            receiver = "RIG_IO" if sender == "CONTROLLER" else "CONTROLLER"
            lines.append(s.line(big).replace('" CONTROLLER', f'" {receiver}'))
        lines.append("")
    lines += ["", f'CM_ "Fake vendor rig, variant {variant}: two valve-cylinder axes.";',
              'CM_ SG_ 513 ALIVE "Alive counter, +1 per command modulo its range; '
              'a stuck or jumping counter stops the axis.";']
    if variant == "opmode":
        lines.append("VAL_ 513 OPMODE 1 \"HOLD\" 2 \"SETPOINT\" 3 \"JOG\" 4 \"SERVICE\" ;")
        lines.append("VAL_ 514 OPMODE 1 \"HOLD\" 2 \"SETPOINT\" 3 \"JOG\" 4 \"SERVICE\" ;")
    lines.append("VAL_ 1802 NMT_STATE 0 \"BOOTUP\" 4 \"STOPPED\" 5 \"OPERATIONAL\" "
                 "127 \"PRE_OPERATIONAL\" ;")
    if variant == "status":
        lines.append("VAL_ 1803 STATE " + " ".join(f'{k} "{v}"' for k, v in CTRL_STATES.items())
                     + " ;")
    if variant == "extras":
        lines.append("SIG_VALTYPE_ 656 OIL_TEMP : 1;")
    return "\n".join(lines) + "\n"


def write_dbcs(folder: str | Path) -> list[Path]:
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for v in VARIANTS:
        p = out / f"vendor_{v}.dbc"
        p.write_text(dbc_text(v))
        paths.append(p)
    return paths


# --------------------------------------------------------------------------- physics


@dataclass(frozen=True)
class AxisParams:
    b_r_v: float  # right break-point
    b_l_v: float  # left break-point
    m_r: float
    m_l: float
    spool_tau_s: float
    vel_gain_m_s_v: float  # rod velocity per volt of spool opening


AXES = (AxisParams(2.6, -3.1, 1.00, 1.05, 0.006, 0.0146),
        AxisParams(3.2, -2.7, 0.95, 1.00, 0.005, 0.0125))
"""Break-points of the paper's size (its valve: +2.8 / -3.0 V), not its values."""
SMALL_DEADZONES_V = (0.8, -0.6, 0.7, -0.9)
"""A valve with a small dead-zone (``--deadzones``): far from the paper's."""


def deadzone(p: AxisParams, v: float) -> float:
    if v >= p.b_r_v:
        return p.m_r * (v - p.b_r_v)
    if v <= p.b_l_v:
        return p.m_l * (v - p.b_l_v)
    return 0.0


class Axis:
    """x = (spool opening s in V, rod position y in m): ds/dt = (u - s)/tau,
    dy/dt = K s (while the supply holds pressure); exact ZOH over one tick."""

    def __init__(self, p: AxisParams, y0_m: float, h_s: float = TICK_S) -> None:
        self.p = p
        a = np.array([[-1.0 / p.spool_tau_s, 0.0], [p.vel_gain_m_s_v, 0.0]])
        b = np.array([[1.0 / p.spool_tau_s], [0.0]])
        m = np.zeros((3, 3))
        m[:2, :2], m[:2, 2:] = a * h_s, b * h_s
        e = expm(m)
        self.ad, self.bd = e[:2, :2], e[:2, 2]
        self.x = np.array([0.0, y0_m])

    def step(self, valve_v: float, flowing: bool) -> None:
        u = deadzone(self.p, valve_v) if flowing else 0.0
        if not flowing:  # no pressure: the spool still moves, the rod does not
            y = self.x[1]
            self.x = self.ad @ self.x + self.bd * u
            self.x[1] = y
        else:
            self.x = self.ad @ self.x + self.bd * u
        if self.x[1] <= 0.0 or self.x[1] >= STROKE_M:  # end stop: no penetration
            self.x[1] = min(max(self.x[1], 0.0), STROKE_M)

    @property
    def y_m(self) -> float:
        return float(self.x[1])


# --------------------------------------------------------------------------- the rig


@dataclass
class Options:
    dbc: str
    bus_kwargs: dict[str, Any] = field(default_factory=dict)
    out: str = ""
    cycle_ms: int = 5
    tick_ms: int = 1
    """The physics' step (1 ms; 5 ms for a slow host: the same exact ZOH, five
    times fewer wake-ups); ``cycle_ms`` must be a multiple of it."""
    start_mm: tuple[float, float] = (0.0, 0.0)
    max_s: float = 60.0
    """Lifetime bound (a forgotten rig ends by itself)."""
    silence_at_s: float = -1.0
    silence_for_s: float = 0.0
    """Stop sending positions for this long, from this time after the first command."""
    hpu_trip_at_s: float = -1.0
    """Pump trips (latched) at this time after the first command."""
    reset_at_s: float = -1.0
    """The operator presses RESET (RIG_CMD, "status") for 50 ms at this time after
    the first command; RIG_CMD goes out every 100 ms (RESET = 0), every 10 ms
    while pressed."""
    seed: int = 0
    deadzones_v: tuple[float, float, float, float] | None = None
    """(b_r1, b_l1, b_r2, b_l2) instead of ``AXES``' break-points."""
    reference_csv: str = ""
    """A profile the rig sends as REF_POS (see the module docstring)."""
    reference_stop_at_s: float = -1.0
    """No more REF_POS from this time after the first command."""


_TIME_UNITS = {"": 1.0, "s": 1.0, "ms": 1e-3}
_LENGTH_UNITS = {"": 1.0, "m": 1.0, "mm": 1e-3}


def read_reference(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s, r1_m, r2_m) of a profile CSV (the rig's own reading: numpy, a few units)."""
    with open(path, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    cols: dict[str, np.ndarray] = {}
    for i, head in enumerate(rows[0]):
        name, _, unit = head.strip().partition("[")
        unit = unit.rstrip("] ").strip()
        scale = (_TIME_UNITS if name.strip() == "t" else _LENGTH_UNITS)[unit]
        cols[name.strip()] = np.array([float(r[i]) for r in rows[1:]]) * scale
    r1 = cols.get("r", cols.get("r1"))
    r2 = cols.get("r", cols.get("r2"))
    assert r1 is not None and r2 is not None, f"{path}: columns t, r or t, r1, r2"
    return cols["t"], r1, r2


@dataclass
class Record:
    ticks: list[tuple[float, ...]] = field(default_factory=list)
    """(t_s, y1_m, y2_m, v1_applied, v2_applied, error_code, supply_bar, enabled1, enabled2)"""
    commands: list[tuple[float, ...]] = field(default_factory=list)
    """(t_s, axis, setpoint_v, alive, enable, opmode, accepted, stamp_s): ``t_s`` when
    the rig got the frame, ``stamp_s`` the frame's timestamp (the sender's wall
    clock where the transport keeps it, e.g. Zenoh with ``preserve_timestamps``)"""
    rejected: list[tuple[float, int, str]] = field(default_factory=list)
    controller_hb: list[tuple[float, ...]] = field(default_factory=list)
    """(t_s, state, fault, cnt, node, checksum_ok) of every CTRL_HB frame ("status")."""
    first_command_s: float = math.nan
    fault_events: list[tuple[float, str]] = field(default_factory=list)


TICK_COLUMNS = ("t_s", "y1_m", "y2_m", "v1_v", "v2_v", "error_code", "supply_bar",
                "enabled1", "enabled2")
COMMAND_COLUMNS = ("t_s", "axis", "setpoint_v", "alive", "enable", "opmode", "accepted",
                   "stamp_s")
CONTROLLER_HB_COLUMNS = ("t_s", "state", "fault", "cnt", "node", "checksum_ok")


class VendorRig:
    def __init__(self, opts: Options, bus: can.BusABC | None = None) -> None:
        self.opts = opts
        self.db = cantools.database.load_file(opts.dbc, strict=True)
        self._own_bus = bus is None
        self.bus = bus if bus is not None else can.Bus(**opts.bus_kwargs)
        axes = AXES
        if opts.deadzones_v is not None:
            b = opts.deadzones_v
            axes = (replace(AXES[0], b_r_v=b[0], b_l_v=b[1]),
                    replace(AXES[1], b_r_v=b[2], b_l_v=b[3]))
        if opts.cycle_ms % opts.tick_ms:
            raise ValueError(f"cycle_ms={opts.cycle_ms} is not a multiple of "
                             f"tick_ms={opts.tick_ms}")
        self.tick_s = opts.tick_ms * TICK_S
        self.axes = [Axis(p, s / 1e3, self.tick_s)
                     for p, s in zip(axes, opts.start_mm, strict=True)]
        self.rng = np.random.default_rng(opts.seed)
        self.rec = Record()
        self.t0 = time.monotonic()
        self.supply_bar = P_NOMINAL_BAR
        self.pump = True
        self.error_code = 0
        self._valve = [0.0, 0.0]  # last accepted setpoint, V
        self._last_valid = [-math.inf, -math.inf]
        self._alive: list[int | None] = [None, None]
        self._enabled = [False, False]
        self._sample_cnt = 0
        self._hb_cnt = 0
        self._ext_cnt = 0
        cmd = self.db.get_message_by_name("VALVE_CMD_AX1")
        self._cmd_ids = {self.db.get_message_by_name(f"VALVE_CMD_AX{a}").frame_id: a
                         for a in (1, 2)}
        sigs = {s.name: s for s in cmd.signals}
        self.has_enable = "ENABLE" in sigs
        self.has_opmode = "OPMODE" in sigs
        self.alive_mod = int(sigs["ALIVE"].maximum) + 1 if "ALIVE" in sigs else 0
        self.setpoint_unit = sigs["SETPOINT"].unit
        self.reference = read_reference(opts.reference_csv) if opts.reference_csv else None
        self.position_unit = self.db.get_message_by_name("POS_AX1").get_signal_by_name(
            "POSITION").unit
        names = {m.name for m in self.db.messages}
        self._ctrl_hb_id = (self.db.get_message_by_name("CTRL_HB").frame_id
                            if "CTRL_HB" in names else None)
        self._has_rig_cmd = "RIG_CMD" in names

    def now(self) -> float:
        return time.monotonic() - self.t0

    # ------------------------------------------------------------------ commands

    def _fault(self, bit: int, why: str) -> None:
        if not self.error_code & bit:
            self.rec.fault_events.append((self.now(), why))
        self.error_code |= bit

    def _controller_hb(self, msg: can.Message, t: float) -> None:
        data = bytes(msg.data)
        ok = len(data) == 5 and data[4] == data[0] ^ data[1] ^ data[2] ^ data[3]
        try:
            d = self.db.decode_message(msg.arbitration_id, data, decode_choices=False)
        except Exception as exc:  # a frame the DBC does not describe
            self.rec.rejected.append((t, 0, f"CTRL_HB decode: {exc}"))
            return
        self.rec.controller_hb.append((t, int(d["STATE"]), int(d["FAULT"]), int(d["CNT"]),
                                       int(d["NODE"]), int(ok)))

    def handle(self, msg: can.Message, t: float) -> None:
        if msg.arbitration_id == self._ctrl_hb_id and not msg.is_extended_id:
            self._controller_hb(msg, t)
            return
        axis = self._cmd_ids.get(msg.arbitration_id)
        if axis is None or msg.is_extended_id:
            return
        try:
            d = self.db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
        except Exception as exc:  # a frame the DBC does not describe: not a command
            self.rec.rejected.append((t, axis, f"decode: {exc}"))
            return
        i = axis - 1
        volts = float(d["SETPOINT"])
        if self.setpoint_unit == "%":
            volts *= 0.1
        alive = int(d.get("ALIVE", -1))
        enable = int(d.get("ENABLE", 1))
        opmode = int(d.get("OPMODE", OPMODE_SETPOINT))
        ok = True
        if self.alive_mod:
            prev = self._alive[i]
            if prev is not None and (alive - prev) % self.alive_mod not in (1, 2):
                self._fault(ERR_ALIVE, f"axis {axis} alive counter {prev} -> {alive}")
            self._alive[i] = alive
        if self.error_code & ERR_ALIVE:
            ok = False
        self._enabled[i] = bool(enable) and opmode == OPMODE_SETPOINT
        if math.isnan(self.rec.first_command_s):
            self.rec.first_command_s = t
        self.rec.commands.append((t, axis, volts, alive, enable, opmode, int(ok),
                                  msg.timestamp))
        if ok:
            self._valve[i] = volts if self._enabled[i] else 0.0
            self._last_valid[i] = t

    # ------------------------------------------------------------------ the 1 ms tick

    def _since_first(self, t: float) -> float:
        return t - self.rec.first_command_s if not math.isnan(self.rec.first_command_s) \
            else -math.inf

    def tick(self, k: int, t: float) -> None:
        o = self.opts
        rel = self._since_first(t)
        if 0.0 <= o.hpu_trip_at_s <= rel and self.pump:
            self.pump = False
            self._fault(ERR_HPU, "pump tripped")
        target = P_NOMINAL_BAR if self.pump else 0.0
        self.supply_bar += (target - self.supply_bar) * (1.0 - math.exp(-self.tick_s / HPU_TAU_S))
        applied = []
        watchdog = False
        for i, ax in enumerate(self.axes):
            v = self._valve[i]
            if t - self._last_valid[i] > WATCHDOG_S:
                v = 0.0
                watchdog = watchdog or not math.isinf(self._last_valid[i])
            if self.error_code & (ERR_ALIVE | ERR_HPU):
                v = 0.0
            ax.step(v, self.supply_bar > P_MOVE_BAR)
            applied.append(v)
        self.error_code = (self.error_code & ~ERR_WATCHDOG) | (ERR_WATCHDOG if watchdog else 0)
        self.rec.ticks.append((t, self.axes[0].y_m, self.axes[1].y_m, applied[0], applied[1],
                               self.error_code, self.supply_bar,
                               int(self._enabled[0]), int(self._enabled[1])))
        silent = o.silence_at_s >= 0.0 and o.silence_at_s <= rel < o.silence_at_s + o.silence_for_s
        ms = k * o.tick_ms  # the rig's time in whole milliseconds
        if ms % o.cycle_ms == 0 and not silent:
            self._sample_cnt = (self._sample_cnt + 1) & 0xFF
            scale = 1e3 if self.position_unit == "mm" else 1.0
            for a, ax in enumerate(self.axes, 1):
                y = ax.y_m + float(self.rng.normal(0.0, NOISE_M))
                y = min(max(y, 0.0), STROKE_M) * scale
                self._send(f"POS_AX{a}", {"POSITION": y, "SAMPLE_CNT": self._sample_cnt})
        if ms % o.cycle_ms == 0 and self.reference is not None and not (
                0.0 <= o.reference_stop_at_s <= rel):
            t_ref, r1, r2 = self.reference
            at = max(rel, 0.0)
            self._send("REF_POS", {"REF_AX1": float(np.interp(at, t_ref, r1)) * 1e3,
                                   "REF_AX2": float(np.interp(at, t_ref, r2)) * 1e3})
        if ms % round(STATUS_PERIOD_S / TICK_S) == 0:
            self._status()
        if self._has_rig_cmd:
            pressed = 0.0 <= o.reset_at_s <= rel < o.reset_at_s + 0.05
            if (pressed and ms % 10 == 0) or ms % round(STATUS_PERIOD_S / TICK_S) == 0:
                self._send("RIG_CMD", {"RESET": int(pressed)})

    def _send(self, name: str, values: dict[str, float | int]) -> None:
        m = self.db.get_message_by_name(name)
        data = m.encode(values, strict=False)
        with contextlib.suppress(can.CanError):
            self.bus.send(can.Message(arbitration_id=m.frame_id, data=data,
                                      is_extended_id=m.is_extended_frame))

    def _status(self) -> None:
        self._hb_cnt = (self._hb_cnt + 1) & 0xFF
        self._send("HPU_STATUS", {"SUPPLY_P": round(self.supply_bar, 2),
                                  "PUMP_RUNNING": int(self.pump)})
        state = NMT_STOPPED if self.error_code & (ERR_ALIVE | ERR_HPU) else NMT_OPERATIONAL
        self._send("VENDOR_HB", {"NMT_STATE": state, "ERROR_CODE": self.error_code,
                                 "HB_CNT": self._hb_cnt})
        names = {m.name for m in self.db.messages}
        if "VENDOR_EXT_DIAG" in names:
            self._ext_cnt += 1
            self._send("VENDOR_EXT_DIAG", {"RUN_HOURS": 1234.5, "BOOTS": 7})
            page = self._ext_cnt % 2
            self._send("VENDOR_MUX", {"PAGE": page, **({"SERIAL_LO": 4711} if page == 0
                                                       else {"FW_VERSION": 312})})
            self._send("VENDOR_OIL", {"OIL_TEMP": 41.25})

    # ------------------------------------------------------------------ the loop

    def run(self, stop: threading.Event, ready: threading.Event | None = None) -> None:
        self.t0 = time.monotonic()
        deadline = self.t0
        k = 0
        while not stop.is_set() and self.now() < self.opts.max_s:
            now = time.monotonic()
            left = deadline - now
            if left > 0:
                msg = self.bus.recv(timeout=left)
                if msg is not None:
                    self.handle(msg, time.monotonic() - self.t0)
                continue
            self.tick(k, deadline - self.t0)
            if k == 0 and ready is not None:
                ready.set()
            k += 1
            deadline += self.tick_s
            if time.monotonic() - deadline > 0.05:  # far behind (a stalled host): resync
                skipped = int((time.monotonic() - deadline) / self.tick_s)
                k += skipped
                deadline += skipped * self.tick_s

    def close(self) -> None:
        if self._own_bus:
            self.bus.shutdown()

    # ------------------------------------------------------------------ results

    def summary(self) -> dict[str, Any]:
        return {"first_command_s": self.rec.first_command_s,
                "commands": len(self.rec.commands), "rejected": len(self.rec.rejected),
                "rejected_first": self.rec.rejected[:3],
                "error_code": self.error_code, "fault_events": self.rec.fault_events,
                "position_unit": self.position_unit, "setpoint_unit": self.setpoint_unit}

    def write(self, out: str | Path) -> None:
        folder = Path(out)
        folder.mkdir(parents=True, exist_ok=True)
        for name, cols, rows in (("ticks.csv", TICK_COLUMNS, self.rec.ticks),
                                 ("commands.csv", COMMAND_COLUMNS, self.rec.commands),
                                 ("controller_hb.csv", CONTROLLER_HB_COLUMNS,
                                  self.rec.controller_hb)):
            with (folder / name).open("w", newline="") as fh:
                w = csv.writer(fh)
                w.writerow(cols)
                w.writerows(rows)
        (folder / "summary.json").write_text(json.dumps(self.summary(), indent=1))


@dataclass
class Recorded:
    """A finished run as the tests read it."""

    ticks: dict[str, np.ndarray]
    commands: dict[str, np.ndarray]
    summary: dict[str, Any]
    controller_hb: dict[str, np.ndarray] = field(default_factory=dict)

    def command_times(self, axis: int, column: str = "t_s") -> np.ndarray:
        return self.commands[column][self.commands["axis"] == axis]

    def since_first_command(self, t: np.ndarray) -> np.ndarray:
        return t - float(self.summary["first_command_s"])


def _columns(path: Path, cols: tuple[str, ...]) -> dict[str, np.ndarray]:
    if path.read_text().count("\n") <= 1:  # the header only: nothing happened
        return {c: np.empty(0) for c in cols}
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {c: data[:, i] for i, c in enumerate(cols)}


def read_record(out: str | Path) -> Recorded:
    folder = Path(out)
    return Recorded(_columns(folder / "ticks.csv", TICK_COLUMNS),
                    _columns(folder / "commands.csv", COMMAND_COLUMNS),
                    json.loads((folder / "summary.json").read_text()),
                    _columns(folder / "controller_hb.csv", CONTROLLER_HB_COLUMNS))


# --------------------------------------------------------------------------- command line


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    p.add_argument("--write-dbc", metavar="DIR", help="write every variant's DBC and exit")
    p.add_argument("--dbc")
    p.add_argument("--bus-kwargs", default="{}", help="JSON: can.Bus(**kwargs)")
    p.add_argument("--out", default="")
    p.add_argument("--cycle-ms", type=int, choices=(1, 5), default=5)
    p.add_argument("--tick-ms", type=int, choices=(1, 5), default=1)
    p.add_argument("--start-mm", type=float, nargs=2, default=(0.0, 0.0))
    p.add_argument("--max-s", type=float, default=60.0)
    p.add_argument("--silence-at-s", type=float, default=-1.0)
    p.add_argument("--silence-for-s", type=float, default=0.0)
    p.add_argument("--hpu-trip-at-s", type=float, default=-1.0)
    p.add_argument("--reset-at-s", type=float, default=-1.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--deadzones", type=float, nargs=4, metavar=("BR1", "BL1", "BR2", "BL2"))
    p.add_argument("--reference-csv", default="", help="send this profile as REF_POS (mm)")
    p.add_argument("--reference-stop-at-s", type=float, default=-1.0)
    a = p.parse_args(argv)
    if a.write_dbc:
        for path in write_dbcs(a.write_dbc):
            print(path)
        return 0
    if not a.dbc:
        p.error("--dbc is required")
    opts = Options(dbc=a.dbc, bus_kwargs=json.loads(a.bus_kwargs), out=a.out,
                   cycle_ms=a.cycle_ms, tick_ms=a.tick_ms, start_mm=tuple(a.start_mm),
                   max_s=a.max_s,
                   silence_at_s=a.silence_at_s, silence_for_s=a.silence_for_s,
                   hpu_trip_at_s=a.hpu_trip_at_s, reset_at_s=a.reset_at_s, seed=a.seed,
                   deadzones_v=tuple(a.deadzones) if a.deadzones else None,
                   reference_csv=a.reference_csv, reference_stop_at_s=a.reference_stop_at_s)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    rig = VendorRig(opts)
    ready = threading.Event()
    printer = threading.Thread(
        target=lambda: ready.wait(30) and print("READY vendor_rig", flush=True), daemon=True)
    printer.start()
    try:
        rig.run(stop, ready)
    finally:
        rig.close()
        if opts.out:
            rig.write(opts.out)
    print(f"DONE vendor_rig commands={len(rig.rec.commands)} error_code={rig.error_code}",
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
