"""One deployment's settings: a TOML file plus command-line overrides, loaded once.

Layout (every table and key optional; see ``config/local.toml``)::

    [bus]        dbc, transport (what `twinrig experiment` uses), channel, crc_check,
                 counter_check
    [emulator]   transport URL, plant, seed, clock, start_mm, pressurised,
                 command_timeout_s, io_timeout_s, adc_schedule, commands_act, trace,
                 sample_cycle_s
    [controller] transport URL, clock, scenario, profile, sync, params, inverse, out,
                 duration_s, theta1, theta2, theta_period_s, resample_models,
                 deadzone_start_ax1/2, start, supervisor_timeout_s,
                 pid_gains, mradic_update, hold_band_v, stroke_m,
                 position_window_m, following_error_max_m, sync_error_max_m, limit_periods,
                 approach_speed_m_s, approach_tolerance_m
    [timing]     period_s, ready_timeout_s, lockstep_timeout_s,
                 max_sample_age_s, trace_flush_s, heartbeat_s, stop_hold_s
    [signals]    signal map: axis role -> "MESSAGE.SIGNAL" of the DBC (or a table
                 { signal, scale, offset }), command_full_scale_v;
                 [signals.extras]: the other command signals' values
                 (runtime.signalplan)
    [canopen]    enabled, node ids (valve_ax1/2, encoder_ax1/2, io, master_id),
                 heartbeat_ms, heartbeat_timeout_ms, sync_window_us, boot_timeout_s,
                 encoder_noise_um; [canopen.master]: the controller's master
                 (``CanopenConfig``)
    [plant.fmu]  an FMU plant's variable map (``plant = "fmu:PATH.fmu"``,
                 runtime.plant_fmu)
    [supervisor] `twinrig supervisor`'s own table (skipped here, checked there)

The law's comparison variants (what `twinrig paper` compares besides the
parameter sets; ``controller.paramsets.law_variant`` applies them, in-process
and in the controller process alike):

- ``pid_gains``: ``"set"`` (the parameter set's PID-SC gains) or ``"paper"``
  (kps = 80 V/m, kis = 5 V/(m s), Section 5.3);
- ``mradic_update``: ``"set"``, ``"stepped"`` (the paper's stepped
  convergence) or ``"continuous"`` (the inverse takes every new estimate);
- ``hold_band_v``: -1 (the set's: tuned 0.1 V, paper 0) or a band in
  [0, 1) V on the inverse's input (|u| below it centres the valve);
- ``inverse``: ``adaptive`` (MRADIC), ``fixed`` (the initial estimates) or
  ``none``.

The result is a frozen :class:`Config` tree passed down to the processes; no
module keeps mutable defaults. Every mistake (unknown table or key, wrong
type, value out of its set, a signal the DBC does not have, a unit that
cannot be converted, an undeclared command signal) is found at load, all of
them at once: one :class:`ConfigError` (a :class:`~runtime.output.UserError`)
with one line per mistake; the CLI prints each line and exits 2.
Command-line options override the file
(``overrides`` maps ``"section.key"`` to a value; ``None`` means "not given").

Relative paths in the file (``bus.dbc``, ``controller.profile``) are relative
to the file's folder.

The control period, ``[timing] period_s``: a whole number of milliseconds
within 1..20 ms (``PERIOD_MIN_S``, ``PERIOD_MAX_S``; the emulator's plant
ticks at ``PLANT_TICK_S`` = 1 ms and a period is a whole number of ticks, in
both clocks); the paper's 5 ms by default. What is counted in time follows
it where the file does not set it: the amplifiers' command watchdog
(``[emulator] command_timeout_s``: 3 periods) and the stale-sample age
(``[timing] max_sample_age_s``: 4 periods, at least 20 ms); a sample age the
file sets must exceed one period. The identified models ``theta1``/``theta2``
are discrete at ``[controller] theta_period_s`` (the paper's 5 ms unless
set; ``--ident FILE`` sets it from the file's ``period_s``): a model of
another period than the control period is refused, or, with
``resample_models = true``, resampled (``paper.arx.resample_arx``: zero-
order hold) by the controller, which says so on stderr and in metrics.json
(``models``); one that cannot be resampled is refused at load.

The reference (``[controller] scenario``): one of Section 5's (sine, step,
slope), ``"file"`` with ``profile = "path.csv"`` (``runtime.profile``: read
and checked here, against the stroke within the position window), or
``"bus"``: the ``[signals]`` role ``reference`` (both axes) or
``reference_ax1`` and ``reference_ax2`` (one per axis), a length converted
from its DBC unit like the positions; ``duration_s`` is then required.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bus import DBC_PATH
from bus.codec import Codec
from bus.transport import parse_bus_url
from paper.arx import PAPER_PERIOD_S, resample_arx
from paper.names import (
    INVERSES,
    MRADIC_UPDATES,
    PARAM_SETS,
    PID_GAINS,
    REFERENCES,
    SYNCS,
    fmu_path,
    plant_error,
)
from runtime.output import UserError, read_toml
from runtime.plant_fmu import FmuMap, fmu_problems
from runtime.profile import read_profile
from runtime.signalplan import LAYOUT_ROLES, VALUE_ROLES, resolve

if TYPE_CHECKING:
    from bus.codec import Codec

CLOCKS = ("lockstep", "realtime")
EXPERIMENT_TRANSPORTS = ("zenoh", "socketcan:<ifname>", "virtual")
PERIOD_S = PAPER_PERIOD_S  # the default control period: the paper's (Table 1 is discrete at it)
PERIOD_MIN_S = 0.001
PERIOD_MAX_S = 0.020
PLANT_TICK_S = 0.001  # the emulator's I/O tick: a control period is a whole number of them
#: What the file does not set follows the period: the amplifiers' command watchdog
#: (periods), the stale-sample age (periods, and never below the floor).
COMMAND_TIMEOUT_PERIODS = 3
SAMPLE_AGE_PERIODS = 4
SAMPLE_AGE_FLOOR_S = 0.02


def ticks_per_period(period_s: float) -> int:
    """The emulator's 1 ms ticks in one control period (a checked period: whole ms)."""
    return round(period_s / PLANT_TICK_S)


def period_error(period_s: float) -> str | None:
    """Why ``period_s`` is not an allowed control period, or None."""
    if not PERIOD_MIN_S - 1e-12 <= period_s <= PERIOD_MAX_S + 1e-12:
        return (f"must be within {PERIOD_MIN_S:g}..{PERIOD_MAX_S:g} s "
                f"({PERIOD_MIN_S * 1e3:g}..{PERIOD_MAX_S * 1e3:g} ms), got {period_s:g}")
    if abs(period_s / PLANT_TICK_S - ticks_per_period(period_s)) > 1e-9:
        return (f"must be a whole number of milliseconds (the emulator's plant ticks at "
                f"{PLANT_TICK_S * 1e3:g} ms), got {period_s:g}")
    return None


class ConfigError(UserError):
    """A bad configuration value; the message names the file, table and key."""


def _choices(*values: str) -> dict[str, Any]:
    return {"choices": values}


@dataclass(frozen=True)
class BusConfig:
    dbc: str = str(DBC_PATH)
    transport: str = "zenoh"
    """What `twinrig experiment` starts the processes on: zenoh, socketcan:<if>."""
    channel: str = "twinrig"
    crc_check: bool = True
    """Every process's codec verifies the CRC8 of the frames it decodes. ``false``
    only for a fault scenario's mutant (``[run] crc_check = false``): each
    process then logs ``bus.codec.CRC_OFF_WARNING``; the supervisor reads this
    key of the same file."""
    counter_check: bool = True
    """The receivers of the frames that switch something (PLC_DO at the emulator;
    PLC_DI, HB_CONTROLLER, CTRL_STATUS at the supervisor) take one only when its
    counter moves on (``bus.counter``). ``false`` only for a fault scenario's
    mutant (``[run] counter_check = false``), logged loudly."""


@dataclass(frozen=True)
class EmulatorConfig:
    transport: str = "zenoh:twinrig?listen=tcp/127.0.0.1:7450"
    plant: str = "physics"
    """physics, arx, or fmu:PATH.fmu (a co-simulation FMU; relative to the config
    file; its variables: ``[plant.fmu]``)."""
    seed: int = 0
    clock: str = field(default="lockstep", metadata=_choices(*CLOCKS))
    start_mm: float = 10.0
    """Both rods' start position (the orchestrator sets the scenario's r(0))."""
    pressurised: bool = True
    """Start with pumps running and amplifiers enabled (what the supervisor's
    start sequence ends with); PLC_DO frames, if any arrive, still apply."""
    command_timeout_s: float = 0.015
    """The amplifiers' command watchdog: no valid command for this long centres the
    spool. Unset: 3 control periods (15 ms at 5 ms)."""
    io_timeout_s: float = 0.1
    """The PLC I/O modules' communication watchdog: armed by the first valid
    PLC_DO, no valid PLC_DO for this long -> all outputs off (contactors and
    unloading valves open, amplifiers disabled) until PLC_DO frames return.
    The supervisor sends PLC_DO every ``do_every_scans`` (2) scans of 10 ms,
    20 ms: 3 cycles (60 ms) and 40 ms for its scan jitter on a loaded host.
    0: no watchdog (a fault scenario's mutant)."""
    adc_schedule: str = field(default="phased", metadata=_choices("phased", "every_tick"))
    """Realtime: when ADC_AXn goes out. ``phased``: in the tick that applied a
    new command (the answer) and 2 and 3 ticks later (fresh for the
    controller's next period), every 5 ms without commands; ``every_tick``:
    each 1 ms."""
    commands_act: str = field(default="at_arrival", metadata=_choices("at_arrival",
                                                                      "next_tick"))
    """Realtime: when a period's commands (both axes) reach the valves.
    ``at_arrival``: at once: the next 1 ms tick is run when they arrive
    instead of at its deadline (a DAQ card's output changes when it is
    written; the grid still counts the ticks, so the plant keeps pace with the
    wall clock); ``next_tick``: at the next deadline of the 1 ms grid (a
    command that just missed one waits a whole tick)."""
    trace: str = ""
    """Truth trace CSV (one row per applied command period); empty: none."""
    plant_log: str = ""
    """Plant log CSV: the plant's state after every advance (each 1 ms tick in
    realtime, each period in lockstep), whatever the bus does: through outages,
    stalls and the safe state (``PLANT_COLUMNS``); empty: none."""
    rig: str = ""
    """A rig-parameters TOML (``emulator.rigfile.load_rig``; `twinrig fit` writes
    one): the emulated rig's physics; empty: the defaults. Relative to the
    config file."""
    replay: str = ""
    """A lockstep recording (.log/.blf) to answer from instead of the physics
    (emulator.process.replay: the recorded plant, for controller regression runs)."""
    sample_cycle_s: float = 0.0
    """A vendor DBC (``[bus] dbc`` other than twinrig's): the positions (and the
    mapped pressures) go out every this long, a whole number of 1 ms ticks up to
    0.1 s; 0: the position message's cycle time in the DBC (``GenMsgCycleTime``),
    else 5 ms. twinrig's DBC: ``adc_schedule``."""


@dataclass(frozen=True)
class ControllerConfig:
    transport: str = "zenoh:twinrig?connect=tcp/127.0.0.1:7450"
    clock: str = field(default="lockstep", metadata=_choices(*CLOCKS))
    scenario: str = field(default="step", metadata=_choices(*REFERENCES))
    """Section 5's sine, step or slope; ``file`` (``profile``); ``bus`` (the
    ``[signals]`` reference role(s))."""
    profile: str = ""
    """scenario ``file``: the profile CSV (``runtime.profile``), relative to the
    config file."""
    sync: str = field(default="ladrc", metadata=_choices(*SYNCS))
    params: str = field(default="tuned", metadata=_choices(*PARAM_SETS))
    inverse: str = field(default="adaptive", metadata=_choices(*INVERSES))
    pid_gains: str = field(default="set", metadata=_choices(*PID_GAINS))
    """PID-SC gains: the parameter set's, or the paper's kps = 80, kis = 5."""
    mradic_update: str = field(default="set", metadata=_choices(*MRADIC_UPDATES))
    """The adaptive law's update mode: the set's, stepped or continuous."""
    hold_band_v: float = -1.0
    """Hold band on the inverse's input, V, within [0, 1); -1: the set's."""
    out: str = "out/controller"
    duration_s: float = 0.0
    """Run length; 0 = the scenario's own duration."""
    theta1: tuple[float, ...] = ()
    theta2: tuple[float, ...] = ()
    """Identified ARX models (8 values: a1..a4, b1..b4, `twinrig identify`)."""
    deadzone_start_ax1: tuple[float, ...] = ()
    deadzone_start_ax2: tuple[float, ...] = ()
    """The dead-zone inverse's initial estimates [m_r, b_r, m_l, b_l] (slopes, and
    break-points in V, b_l < 0 < b_r), where it starts adapting; () = the paper's
    (b = +-3.3 V). A valve much smaller than that starts over-compensated."""
    theta_period_s: float = PERIOD_S
    """The period theta1/theta2 were identified at (`twinrig identify`'s ``period_s``)."""
    resample_models: bool = False
    """theta_period_s other than [timing] period_s: false refuses the config, true
    resamples the models to the control period (zero-order hold) and says so."""
    start: str = field(default="at_once", metadata=_choices("at_once", "supervisor"))
    """Realtime: start the scenario at once, or hold 0 V until the supervisor's
    heartbeat says RUNNING and stop when it leaves RUNNING (the PLC sequence
    owns the rig; see supervisor.state_machine)."""
    supervisor_timeout_s: float = 0.5
    """start = "supervisor": a supervisor heartbeat older than this stops the run."""
    identify_axis: int = 0
    """1 or 2: run the 7 V step identification of that axis instead of a
    scenario, write its model (identify.json); 0: run the scenario."""
    plots: bool = True
    """Draw run.png (and the experiment's deadzone.png) at the end; the fault
    matrix turns them off (dozens of short runs, the numbers are the point)."""
    stroke_m: float = 0.2
    """The rods' stroke; the defaults of the limits below follow from it."""
    position_window_m: tuple[float, ...] = ()
    """(lowest, highest) plausible position, m; () = -1 % .. 101 % of the stroke.
    A position outside is FAULT_POSITION (latched)."""
    following_error_max_m: float = 0.0
    """|r - y| of either axis (r: the law's smoothed reference) above this is that
    axis' following-error fault (latched); 0 = a tenth of the stroke."""
    sync_error_max_m: float = 0.0
    """|y1 - y2| above this is the sync-error fault (latched); 0 = a twentieth
    of the stroke."""
    limit_periods: int = 3
    """A following or sync error over its limit in this many periods in a row is
    the fault (3: 15 ms; a one-sample sensor spike is not a runaway axis)."""
    approach_speed_m_s: float = 0.02
    """The approach from the measured positions to the profile's start r(0):
    both axes on one ramp at this speed, then the profile starts."""
    approach_tolerance_m: float = 0.001
    """Rods within this of r(0) at the start: no approach (zero length)."""
    plant_label: str = ""
    """What the controller is connected to, for metrics.json only."""
    seed_label: int = -1


@dataclass(frozen=True)
class TimingConfig:
    period_s: float = PERIOD_S
    """The control period: whole milliseconds within 1..20 ms (the paper's 5 ms)."""
    ready_timeout_s: float = 30.0
    lockstep_timeout_s: float = 10.0
    """Lockstep: give up when the answer to a tick takes longer than this."""
    max_sample_age_s: float = 0.02
    """Realtime: older position samples are stale: the controller commands 0 V.
    Unset: 4 control periods, at least 20 ms."""
    trace_flush_s: float = 0.1
    heartbeat_s: float = 0.1
    stop_hold_s: float = 0.1
    """Realtime: at the end of a run (its end, a signal, a fault, the supervisor)
    0 V commands go on every period for this long, then the last frames; the
    stream never pauses longer than one period before them."""
    rt_priority: int = 20
    """Realtime: run the 5 ms loop (controller) and the 1 ms loop (emulator) under
    SCHED_FIFO at this priority where the OS allows it (root, CAP_SYS_NICE or an
    rtprio limit); otherwise they stay at normal priority and say so. 0: never."""


@dataclass(frozen=True)
class SignalMap:
    """Axis roles -> ``"MESSAGE.SIGNAL"`` of the DBC. Empty roles are not used;
    with a DBC other than twinrig's, every role the file does not set is empty
    (the twinrig-only ones: ticks, pressures, heartbeats, status, dead-zone
    frames) and the four required ones must be given. ``*_tick`` signals echo
    the tick of the command a sample reflects (needed by lockstep and for the
    round trip); ``command_seq``/``command_tick`` are signal names inside the
    command messages (an alive counter, the tick echo).

    Values are converted to SI from their DBC unit (``runtime.units``), or by a
    role's own ``{ signal = "M.S", scale = k, offset = c }`` (si = physical * k + c);
    a command in ``%`` is a fraction of ``command_full_scale_v``. The other
    signals of a command message get the values declared in ``[signals.extras]``
    (``runtime.signalplan``)."""

    position_ax1: str = "ADC_AX1.POS_COUNTS"
    position_ax2: str = "ADC_AX2.POS_COUNTS"
    position_tick_ax1: str = "ADC_AX1.TICK_LO"
    position_tick_ax2: str = "ADC_AX2.TICK_LO"
    p1_ax1: str = "ADC_P_AX1.P1_COUNTS"
    p2_ax1: str = "ADC_P_AX1.P2_COUNTS"
    p1_ax2: str = "ADC_P_AX2.P1_COUNTS"
    p2_ax2: str = "ADC_P_AX2.P2_COUNTS"
    pressure_tick_ax1: str = "ADC_P_AX1.TICK_LO"
    pressure_tick_ax2: str = "ADC_P_AX2.TICK_LO"
    command_ax1: str = "DAC_CMD_AX1.DAC_CODE"
    command_ax2: str = "DAC_CMD_AX2.DAC_CODE"
    command_seq: str = "SEQ"
    command_tick: str = "TICK_LO"
    tick: str = "TICK.TICK_CNT"
    tick_period_us: str = "TICK.PERIOD_US"
    reference: str = ""
    reference_ax1: str = ""
    reference_ax2: str = ""
    """scenario ``bus``: the reference of both axes, or one per axis (a length)."""
    emulator_heartbeat: str = "HB_EMULATOR"
    supervisor_heartbeat: str = "HB_SUPERVISOR"
    controller_heartbeat: str = "HB_CONTROLLER"
    status: str = "CTRL_STATUS"
    deadzone_ax1: str = "CTRL_DZ_AX1"
    deadzone_ax2: str = "CTRL_DZ_AX2"
    reset: str = ""
    """A signal the rig sends to reset the controller's latched faults (a change
    from 0 to non-zero is one request; the operator's panel)."""
    command_full_scale_v: float = 10.0
    """What 100 % stands for on a command signal whose unit is ``%`` (V)."""
    scaling: tuple[tuple[str, float, float], ...] = field(default=(), metadata={"table": True})
    """(role, scale, offset) of the roles given as tables (instead of the unit)."""
    extras: tuple[tuple[str, Any], ...] = field(default=(), metadata={"table": True})
    """``[signals.extras]``: (``SIGNAL`` or ``MESSAGE.SIGNAL``, declared value)."""
    layouts: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = field(
        default=(), metadata={"table": True})
    """Heartbeat roles given in the rig's own layout (``runtime.signalplan.LAYOUT_ROLES``):
    (role, the table's items); the role's string is then its message."""

    def as_table(self) -> dict[str, Any]:
        """``[signals]`` as the file writes it (``load_config`` reads it back the same):
        a role with its own scaling as ``{signal, scale, offset}``, the extras as
        ``[signals.extras]``."""
        out: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)
                               if not f.metadata.get("table")}
        for role, scale, offset in self.scaling:
            out[role] = {"signal": getattr(self, role), "scale": scale, "offset": offset}
        for role, items in self.layouts:
            out[role] = dict(items)
        if self.extras:
            out["extras"] = dict(self.extras)
        return out

    def split(self, role: str) -> tuple[str, str] | None:
        text: str = getattr(self, role)
        if not text:
            return None
        msg, _, sig = text.partition(".")
        return msg, sig


@dataclass(frozen=True)
class CanopenMasterConfig:
    """``[canopen.master]``: the controller as the CANopen master (its own settings)."""


#: The CANopen node-id keys of ``[canopen]``.
CANOPEN_NODE_KEYS = ("valve_ax1", "valve_ax2", "encoder_ax1", "encoder_ax2", "io", "master_id")


@dataclass(frozen=True)
class CanopenConfig:
    """``[canopen]``: the rig as CANopen devices (``bus.canopen.dictionary``) instead of
    twinrig's DBC; the emulator serves them, the controller is their master."""

    enabled: bool = False
    """The emulator presents the CANopen devices (``twinrig emulator --profile canopen``),
    the controller drives them as the master."""
    valve_ax1: int = 0x11
    valve_ax2: int = 0x12
    encoder_ax1: int = 0x21
    encoder_ax2: int = 0x22
    io: int = 0x30
    master_id: int = 0x01
    """The controller's own node id (its heartbeat producer, 0x700 + id). (Not
    ``master``: that name is the ``[canopen.master]`` table.)"""
    heartbeat_ms: int = 50
    """The devices' producer heartbeat time (0x1017)."""
    heartbeat_timeout_ms: int = 150
    """The master's consumer heartbeat time for each device (its 0x1016)."""
    sync_window_us: int = 4000
    """0x1007: the synchronous window after each SYNC (RPDOs within it)."""
    boot_timeout_s: float = 3.0
    """The master waits this long for every device's boot-up."""
    encoder_noise_um: float = 0.5
    """The emulated encoders' noise (standard deviation, um) before their 1 um
    quantisation (0x6005.1); seeded by ``[emulator] seed``."""
    master: CanopenMasterConfig = field(default_factory=CanopenMasterConfig,
                                        metadata={"table": True})

    def node_ids(self) -> dict[str, int]:
        """Device name (``valve_ax1`` ...) -> node id, the master's excluded."""
        return {k: getattr(self, k) for k in CANOPEN_NODE_KEYS if k != "master_id"}


_SIGNAL_ROLES = ("position_ax1", "position_ax2", "position_tick_ax1", "position_tick_ax2",
                 "p1_ax1", "p2_ax1", "p1_ax2", "p2_ax2", "pressure_tick_ax1",
                 "pressure_tick_ax2", "command_ax1", "command_ax2", "tick", "tick_period_us",
                 "reset", "reference", "reference_ax1", "reference_ax2")
_MESSAGE_ROLES = ("emulator_heartbeat", "supervisor_heartbeat", "controller_heartbeat", "status",
                  "deadzone_ax1", "deadzone_ax2")
_REQUIRED_ROLES = ("position_ax1", "position_ax2", "command_ax1", "command_ax2")


@dataclass(frozen=True)
class Config:
    bus: BusConfig = field(default_factory=BusConfig)
    emulator: EmulatorConfig = field(default_factory=EmulatorConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    signals: SignalMap = field(default_factory=SignalMap)
    canopen: CanopenConfig = field(default_factory=CanopenConfig)
    fmu: FmuMap = field(default_factory=FmuMap)
    """``[plant.fmu]``: an FMU plant's variables (runtime.plant_fmu)."""
    source: str = "defaults"

    def codec(self) -> Codec:

        return Codec(self.bus.dbc, check_crc=self.bus.crc_check)


#: Tables of the same deployment file read elsewhere (`twinrig supervisor`; the fault
#: injection of a `twinrig faults` run, runtime.faults).
_FOREIGN_TABLES = ("supervisor", "faults")

_SECTIONS: Mapping[str, type] = {"bus": BusConfig, "emulator": EmulatorConfig,
                                 "controller": ControllerConfig, "timing": TimingConfig,
                                 "signals": SignalMap, "canopen": CanopenConfig}


# --------------------------------------------------------------------------- loading


def load_config(path: str | Path | None = None,
                overrides: Mapping[str, Any] | None = None, *,
                process: str | None = None) -> Config:
    """Read ``path`` (TOML) if given, apply ``overrides``, validate everything: all
    the mistakes found, one line each, in one :class:`ConfigError`. ``process =
    "emulator"``: checked for `twinrig emulator` (its clock, the messages it sends
    on a vendor DBC) instead of the controller's clock."""
    source = "defaults"
    raw: dict[str, Any] = {}
    base_dir = Path.cwd()
    if path is not None:
        p = Path(path)
        source = str(p)
        raw = read_toml(p, "config file", ConfigError)
        base_dir = p.resolve().parent
    errs: list[str] = []
    sections: dict[str, Any] = {}
    for name, value in raw.items():
        if name in _FOREIGN_TABLES:  # another process's table, validated by that process
            continue
        if name == "plant":
            sections.update(_plant_tables(source, value, errs))
            continue
        if name not in _SECTIONS:
            valid = ", ".join(f"[{s}]" for s in (*_SECTIONS, "plant.fmu", *_FOREIGN_TABLES))
            errs.append(f"{source}: unknown table [{name}] (valid: {valid})")
            continue
        if not isinstance(value, dict):
            errs.append(f"{source}: [{name}] must be a table")
            continue
        if name == "canopen":
            sections[name] = _canopen(source, value, errs)
        elif name != "signals":  # after [bus]: its defaults depend on the DBC
            sections[name] = _section(source, name, _SECTIONS[name], value, errs)
    if "bus" in sections and "dbc" in raw.get("bus", {}):
        dbc = Path(sections["bus"].dbc)
        if not dbc.is_absolute():
            sections["bus"] = replace(sections["bus"], dbc=str(base_dir / dbc))
    if "controller" in sections and sections["controller"].profile:
        prof = Path(sections["controller"].profile)
        if not prof.is_absolute():
            sections["controller"] = replace(sections["controller"],
                                             profile=str(base_dir / prof))
    if "emulator" in sections:
        fmu = fmu_path(sections["emulator"].plant)
        if fmu and not Path(fmu).is_absolute():
            sections["emulator"] = replace(sections["emulator"],
                                           plant=f"fmu:{base_dir / fmu}")
    if "emulator" in sections and sections["emulator"].rig:
        rig = Path(sections["emulator"].rig)
        if not rig.is_absolute():
            sections["emulator"] = replace(sections["emulator"], rig=str(base_dir / rig))
    signals = raw.get("signals", {})
    own_dbc = _same_file(sections["bus"].dbc if "bus" in sections else DBC_PATH, DBC_PATH)
    if isinstance(signals, dict) and (signals or not own_dbc):
        sections["signals"] = _signals(source, signals, errs, twinrig_defaults=own_dbc)
    cfg = Config(source=source, **sections)
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    given = {f"{name}.{key}" for name, table in raw.items() if isinstance(table, dict)
             for key in table}
    given |= {k for k, v in (overrides or {}).items() if v is not None}
    cfg = _follow_period(cfg, given)
    _validate(cfg, errs, process)
    if errs:
        raise ConfigError("\n".join(errs))
    return cfg


def _plant_tables(source: str, value: Any, errs: list[str]) -> dict[str, Any]:
    """``[plant]``: its one table, ``[plant.fmu]`` (the FMU plant's variable map)."""
    if not isinstance(value, dict) or set(value) - {"fmu"}:
        extra = sorted(set(value) - {"fmu"}) if isinstance(value, dict) else []
        errs.append(f"{source}: [plant] has one table, [plant.fmu]"
                    f"{f', not {extra[0]}' if extra else ''}")
        return {}
    if not isinstance(value.get("fmu"), dict):
        errs.append(f"{source}: [plant.fmu] must be a table")
        return {}
    return {"fmu": FmuMap.from_table(value["fmu"], source, errs)}


def vendor_dbc(cfg: Config) -> bool:
    """The deployment speaks a DBC other than twinrig's (through the signal map)."""
    return not _same_file(cfg.bus.dbc, DBC_PATH)


def _same_file(a: str | Path, b: str | Path) -> bool:
    """The same file, or a copy of it (twinrig.dbc copied next to a deployment's
    config keeps twinrig's roles)."""
    try:
        pa, pb = Path(a).resolve(), Path(b).resolve()
        return pa == pb or (pa.is_file() and pa.read_bytes() == pb.read_bytes())
    except OSError:  # pragma: no cover - an unreadable path (the DBC check says so)
        return False


def _signals(source: str, values: Mapping[str, Any], errs: list[str], *,
             twinrig_defaults: bool) -> SignalMap:
    """``[signals]``: roles as strings or ``{ signal, scale, offset }`` tables, and
    the ``[signals.extras]`` table. With another DBC than twinrig's, a role not
    given is off (empty), not twinrig's name."""
    where = f"{source}: [signals]"
    plain: dict[str, Any] = {}
    scaling: list[tuple[str, float, float]] = []
    extras: tuple[tuple[str, Any], ...] = ()
    layouts: list[tuple[str, tuple[tuple[str, Any], ...]]] = []
    for key, value in values.items():
        if key in LAYOUT_ROLES and isinstance(value, dict):
            msg = value.get("message", "")
            plain[key] = msg if isinstance(msg, str) else ""  # (signalplan says what is wrong)
            layouts.append((key, tuple(value.items())))
        elif key == "extras":
            if not isinstance(value, dict):
                errs.append(f"{where} extras must be a table ([signals.extras])")
                continue
            bad = [k for k, v in value.items() if isinstance(v, dict | list)]
            for k in bad:
                errs.append(f"{where} extras: {k} must be a number or a string (a "
                            f"MESSAGE.SIGNAL key is quoted: \"{k}.SIGNAL\" = ...)")
            extras = tuple((k, v) for k, v in value.items() if k not in bad)
        elif isinstance(value, dict):
            unknown = sorted(set(value) - {"signal", "scale", "offset"})
            if isinstance(value.get("signal"), str):  # no follow-up "is required"
                plain[key] = value["signal"]
            if unknown or "signal" not in value:
                errs.append(f"{where} {key}: a role table has signal (required), scale and "
                            f"offset{f', not {unknown[0]}' if unknown else ''}")
                continue
            nums = [_checked(errs, f"{where} {key}.{k}", float, value.get(k, d))
                    for k, d in (("scale", 1.0), ("offset", 0.0))]
            if None in nums:
                continue
            scale, offset = (float(v) for v in nums)
            if scale == 0.0:
                errs.append(f"{where} {key}.scale must not be 0")
                continue
            if key not in VALUE_ROLES:
                errs.append(f"{where} {key}: scale/offset only apply to "
                            f"{', '.join(VALUE_ROLES)}")
                continue
            plain[key] = value["signal"]
            scaling.append((key, scale, offset))
        else:
            plain[key] = value
    section: SignalMap = _section(source, "signals", SignalMap, plain, errs)
    if not twinrig_defaults:
        off: dict[str, Any] = {f.name: "" for f in fields(SignalMap)
               if f.type in ("str", str) and f.name not in plain}
        section = replace(section, **off)
    return replace(section, scaling=tuple(scaling), extras=extras, layouts=tuple(layouts))


def _canopen(source: str, values: Mapping[str, Any], errs: list[str]) -> CanopenConfig:
    """``[canopen]`` and its ``[canopen.master]`` table."""
    values = dict(values)
    master = values.pop("master", {})
    if not isinstance(master, dict):
        errs.append(f"{source}: [canopen] master is the [canopen.master] table (the master's "
                    f"node id is master_id), got {master!r}")
        master = {}
    section: CanopenConfig = _section(source, "canopen", CanopenConfig, values, errs)
    return replace(section, master=_section(source, "canopen.master", CanopenMasterConfig,
                                            master, errs))


def _check_canopen(cfg: Config, errs: list[str]) -> None:
    src, co = cfg.source, cfg.canopen
    ids: dict[int, str] = {}
    for key in CANOPEN_NODE_KEYS:
        nid = getattr(co, key)
        if not 1 <= nid <= 127:
            errs.append(f"{src}: [canopen] {key} must be a node id within 1..127, got {nid}")
        elif nid in ids:
            errs.append(f"{src}: [canopen] {key} = {nid:#04x} is also {ids[nid]}'s node id")
        else:
            ids[nid] = key
    for key, lo, hi in (("heartbeat_ms", 1, 0xFFFF), ("heartbeat_timeout_ms", 1, 0xFFFF),
                        ("sync_window_us", 1, 0xFFFFFFFF)):
        v = getattr(co, key)
        if not lo <= v <= hi:
            errs.append(f"{src}: [canopen] {key} must be within {lo}..{hi}, got {v}")
    if co.heartbeat_timeout_ms <= co.heartbeat_ms:
        errs.append(f"{src}: [canopen] heartbeat_timeout_ms ({co.heartbeat_timeout_ms}) must "
                    f"exceed heartbeat_ms ({co.heartbeat_ms}): every heartbeat would be late")
    if co.enabled and not period_error(cfg.timing.period_s) \
            and not co.sync_window_us < cfg.timing.period_s * 1e6:
        errs.append(f"{src}: [canopen] sync_window_us ({co.sync_window_us}) must be shorter "
                    f"than the period ([timing] period_s {cfg.timing.period_s:g} s)")
    if not co.boot_timeout_s > 0.0:
        errs.append(f"{src}: [canopen] boot_timeout_s must be > 0, got {co.boot_timeout_s}")
    if not co.encoder_noise_um >= 0.0:
        errs.append(f"{src}: [canopen] encoder_noise_um must be >= 0, got "
                    f"{co.encoder_noise_um}")
    if co.enabled and cfg.emulator.replay:
        errs.append(f"{src}: [canopen] enabled = true does not go with [emulator] replay (a "
                    f"recording of twinrig's DBC)")
    if co.enabled and vendor_dbc(cfg):
        errs.append(f"{src}: [canopen] enabled = true replaces the DBC side: it does not go "
                    f"with [bus] dbc = {cfg.bus.dbc!r}")


def _checked(errs: list[str], where: str, hint: Any, value: Any) -> Any:
    try:
        return _check(where, hint, value, None)
    except ConfigError as exc:
        errs.append(str(exc))
        return None


def apply_overrides(cfg: Config, overrides: Mapping[str, Any]) -> Config:
    """``{"controller.sync": "pid", ...}``; ``None`` values are skipped."""
    per: dict[str, dict[str, Any]] = {}
    for dotted, value in overrides.items():
        if value is None:
            continue
        sec, _, key = dotted.partition(".")
        if sec not in _SECTIONS:
            raise ConfigError(f"unknown option section {sec!r}")
        per.setdefault(sec, {})[key] = value
    changes = {}
    for sec, values in per.items():
        cls = _SECTIONS[sec]
        current = getattr(cfg, sec)
        errs: list[str] = []
        checked = _section("command line", sec, cls, values, errs)
        if errs:
            raise ConfigError("\n".join(errs))
        changes[sec] = replace(current, **{k: getattr(checked, k) for k in values})
    return replace(cfg, **changes)


def _section(source: str, name: str, cls: type, values: Mapping[str, Any],
             errs: list[str]) -> Any:
    hints = typing.get_type_hints(cls)
    known = {f.name: f for f in fields(cls) if not f.metadata.get("table")}
    kwargs: dict[str, Any] = {}
    for key, value in values.items():
        f = known.get(key)
        if f is None:
            errs.append(f"{source}: unknown key {key!r} in [{name}] "
                        f"(valid: {', '.join(known)})")
            continue
        try:
            kwargs[key] = _check(f"{source}: [{name}] {key}", hints[key], value,
                                 f.metadata.get("choices"))
        except ConfigError as exc:
            errs.append(str(exc))
    return cls(**kwargs)


def _check(where: str, hint: Any, value: Any, choices: tuple[str, ...] | None) -> Any:
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise ConfigError(f"{where} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        if choices and value not in choices:
            raise ConfigError(f"{where} must be one of {', '.join(choices)}, got {value!r}")
        return value
    if typing.get_origin(hint) is tuple:
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                for v in value):
            raise ConfigError(f"{where} must be a list of numbers, got {value!r}")
        return tuple(float(v) for v in value)
    raise AssertionError(f"unhandled config type {hint!r}")  # pragma: no cover


# --------------------------------------------------------------------------- validation


def _check_limits(cfg: Config, errs: list[str]) -> None:
    src, c = cfg.source, cfg.controller
    if not c.stroke_m > 0.0:
        errs.append(f"{src}: [controller] stroke_m must be > 0, got {c.stroke_m}")
    for key in ("following_error_max_m", "sync_error_max_m"):
        if not getattr(c, key) >= 0.0:
            errs.append(f"{src}: [controller] {key} must be >= 0 (0: the stroke's "
                              f"default), got {getattr(c, key)}")
    w = c.position_window_m
    if w and not (len(w) == 2 and w[0] < w[1]):
        errs.append(f"{src}: [controller] position_window_m must be [lowest, highest] "
                    f"with lowest < highest, got {list(w)}")
    if not 1 <= c.limit_periods <= 100:
        errs.append(f"{src}: [controller] limit_periods must be within 1..100, "
                    f"got {c.limit_periods}")
    if not c.approach_speed_m_s > 0.0:
        errs.append(f"{src}: [controller] approach_speed_m_s must be > 0, "
                    f"got {c.approach_speed_m_s}")
    if not c.approach_tolerance_m >= 0.0:
        errs.append(f"{src}: [controller] approach_tolerance_m must be >= 0, "
                    f"got {c.approach_tolerance_m}")
    for axis in (1, 2):
        key = f"deadzone_start_ax{axis}"
        d = getattr(c, key)
        if d and not _deadzone_start_ok(d):
            errs.append(f"{src}: [controller] {key} must be [m_r, b_r, m_l, b_l] with slopes "
                        f"in [{DZ_M_RANGE[0]:g}, {DZ_M_RANGE[1]:g}] and {DZ_B_RANGE_V[0]:g} "
                        f"<= b_r, -b_l <= {DZ_B_RANGE_V[1]:g} V, got {list(d)}")
    if not cfg.timing.stop_hold_s >= 0.0:
        errs.append(f"{src}: [timing] stop_hold_s must be >= 0, got "
                    f"{cfg.timing.stop_hold_s}")


def _check_reference(cfg: Config, errs: list[str]) -> None:
    """The reference: a profile file with scenario "file" (read and checked here),
    the bus reference's roles with scenario "bus"."""
    src, c, sm = cfg.source, cfg.controller, cfg.signals
    if c.scenario == "file" and not c.profile:
        errs.append(f"{src}: [controller] scenario = \"file\" needs profile = \"FILE.csv\" "
                    f"(columns t, r or t, r1, r2)")
    elif c.profile and c.scenario != "file":
        errs.append(f"{src}: [controller] profile is set but scenario = {c.scenario!r}: "
                    f"set scenario = \"file\" to run it, or remove profile")
    elif c.scenario == "file" and c.stroke_m > 0.0:
        w = c.position_window_m if len(c.position_window_m) == 2 else (-math.inf, math.inf)
        window = (max(0.0, w[0]), min(c.stroke_m, w[1]))
        read_profile(c.profile, errs, window,
                     " (the stroke [controller] stroke_m within position_window_m)")
    per_axis = [r for r in ("reference_ax1", "reference_ax2") if getattr(sm, r)]
    mapped = per_axis + (["reference"] if sm.reference else [])
    if c.scenario == "bus":
        if not mapped:
            errs.append(f"{src}: [controller] scenario = \"bus\" needs the [signals] "
                        f"reference (both axes) or reference_ax1 and reference_ax2")
        if not c.duration_s > 0.0:
            errs.append(f"{src}: [controller] scenario = \"bus\" needs duration_s > 0 (the "
                        f"bus says where, not for how long)")
    elif mapped:
        errs.append(f"{src}: [signals] {', '.join(mapped)} mapped but [controller] scenario = "
                    f"{c.scenario!r}: set scenario = \"bus\" to follow it")
    if sm.reference and per_axis:
        errs.append(f"{src}: [signals] give reference (both axes) or reference_ax1 and "
                    f"reference_ax2 (one per axis), not both")
    elif len(per_axis) == 1:
        other = "reference_ax2" if per_axis[0] == "reference_ax1" else "reference_ax1"
        errs.append(f"{src}: [signals] {per_axis[0]} needs {other} too (or one reference "
                    f"for both axes)")


#: What the adaptive law's projection admits (controller.mradic.MRADICParams' bounds).
DZ_M_RANGE = (0.2, 5.0)
DZ_B_RANGE_V = (0.05, 10.0)


def _deadzone_start_ok(d: tuple[float, ...]) -> bool:
    if len(d) != 4 or not all(math.isfinite(x) for x in d):
        return False
    m_r, b_r, m_l, b_l = d
    lo, hi = DZ_M_RANGE
    blo, bhi = DZ_B_RANGE_V
    return lo <= m_r <= hi and lo <= m_l <= hi and blo <= b_r <= bhi and blo <= -b_l <= bhi


def validate(cfg: Config) -> None:
    """Cross-field checks and the signal map against the DBC: every mistake, one
    line each, in one :class:`ConfigError`."""
    errs: list[str] = []
    _validate(cfg, errs)
    if errs:
        raise ConfigError("\n".join(errs))


def _validate(cfg: Config, errs: list[str], process: str | None = None) -> None:
    src = cfg.source
    t = cfg.timing
    bad_period = period_error(t.period_s)
    if bad_period:
        errs.append(f"{src}: [timing] period_s {bad_period}")
    for key in ("ready_timeout_s", "lockstep_timeout_s", "max_sample_age_s", "trace_flush_s",
                "heartbeat_s"):
        if not getattr(t, key) > 0.0:
            errs.append(f"{src}: [timing] {key} must be > 0, got {getattr(t, key)}")
    if cfg.emulator.replay and cfg.emulator.clock != "lockstep":
        errs.append(f"{src}: [emulator] replay needs clock = \"lockstep\" (a recording "
                          f"answers tick by tick)")
    if not 0 <= t.rt_priority <= 99:
        errs.append(f"{src}: [timing] rt_priority must be within 0..99 (0: off), "
                          f"got {t.rt_priority}")
    e, c = cfg.emulator, cfg.controller
    bad_plant = plant_error(e.plant)
    if bad_plant:
        errs.append(f"{src}: [emulator] {bad_plant}")
    elif fmu_path(e.plant):
        errs.extend(line if line.startswith(f"{src}: ") else f"{src}: [emulator] plant: {line}"
                    for line in fmu_problems(fmu_path(e.plant) or "", cfg.fmu, src))
    if e.rig and not Path(e.rig).is_file():
        errs.append(f"{src}: [emulator] rig: rig parameters file {e.rig!r} not found")
    if not 0.0 <= e.start_mm <= 200.0:
        errs.append(f"{src}: [emulator] start_mm must be within 0..200, got {e.start_mm}")
    if not 0 <= e.seed < 2**32:
        errs.append(f"{src}: [emulator] seed must be within 0..2^32-1, got {e.seed}")
    if not e.io_timeout_s >= 0.0:
        errs.append(f"{src}: [emulator] io_timeout_s must be >= 0 (0: off), "
                          f"got {e.io_timeout_s}")
    if not e.command_timeout_s > 0.0:
        errs.append(f"{src}: [emulator] command_timeout_s must be > 0, "
                          f"got {e.command_timeout_s}")
    if c.hold_band_v != -1.0 and not 0.0 <= c.hold_band_v < 1.0:
        errs.append(f"{src}: [controller] hold_band_v must be within [0, 1) V, or -1 "
                          f"(the parameter set's), got {c.hold_band_v}")
    if c.duration_s < 0.0:
        errs.append(f"{src}: [controller] duration_s must be >= 0, got {c.duration_s}")
    _check_limits(cfg, errs)
    _check_reference(cfg, errs)
    for key in ("theta1", "theta2"):
        th = getattr(c, key)
        if th and len(th) != 8:
            errs.append(f"{src}: [controller] {key} needs 8 values (a1..a4, b1..b4), "
                              f"got {len(th)}")
    if c.start == "supervisor":
        if c.clock != "realtime":
            errs.append(f"{src}: [controller] start = \"supervisor\" needs "
                              f"clock = \"realtime\" (the supervisor runs on the wall clock)")
        if not cfg.signals.supervisor_heartbeat:
            errs.append(f"{src}: [controller] start = \"supervisor\" needs the "
                              f"[signals] supervisor_heartbeat")
        if not c.supervisor_timeout_s > 0.0:
            errs.append(f"{src}: [controller] supervisor_timeout_s must be > 0")
    if c.identify_axis not in (0, 1, 2):
        errs.append(f"{src}: [controller] identify_axis must be 0, 1 or 2, "
                          f"got {c.identify_axis}")
    if bool(c.theta1) != bool(c.theta2):
        errs.append(f"{src}: [controller] give both theta1 and theta2, or neither")
    if not bad_period:
        _check_period_follows(cfg, errs)
    _check_transport(src, "emulator", e.transport, errs)
    _check_transport(src, "controller", c.transport, errs)
    _check_canopen(cfg, errs)
    _check_signals(cfg, errs, process)


def _check_period_follows(cfg: Config, errs: list[str]) -> None:
    """What is counted in time against the period, and the models' period."""
    src, t, c = cfg.source, cfg.timing, cfg.controller
    ms = t.period_s * 1e3
    # (a command_timeout_s the file sets is taken as it is: shorter than a period,
    # the amplifiers centre the spools between two commands, what a test of the
    # watchdog may want)
    if 0.0 < t.max_sample_age_s <= t.period_s:
        errs.append(f"{src}: [timing] max_sample_age_s ({t.max_sample_age_s:g} s) must exceed "
                    f"[timing] period_s ({t.period_s:g} s): every sample would be stale")
    if not c.theta_period_s > 0.0:
        errs.append(f"{src}: [controller] theta_period_s must be > 0, got {c.theta_period_s}")
        return
    if not (c.theta1 and c.theta2) or same_period(c.theta_period_s, t.period_s):
        return
    mt = c.theta_period_s * 1e3
    if not c.resample_models:
        errs.append(f"{src}: [controller] theta1/theta2 were identified at {mt:g} ms "
                    f"(theta_period_s) but the control period is {ms:g} ms ([timing] "
                    f"period_s): identify the rig at {ms:g} ms, or set [controller] "
                    f"resample_models = true (zero-order-hold resampling)")
        return
    for key in ("theta1", "theta2"):
        th = getattr(c, key)
        if len(th) != 8:
            continue  # said above
        try:
            resample_arx(th, c.theta_period_s, t.period_s, name=key)
        except ValueError as exc:
            errs.append(f"{src}: [controller] resample_models: {exc}")


def same_period(a_s: float, b_s: float) -> bool:
    """Two periods are the same (to a nanosecond: a period written in ms or in s)."""
    return abs(a_s - b_s) < 1e-9


def _follow_period(cfg: Config, given: set[str]) -> Config:
    """The timeouts counted in periods that the file and the command line leave unset."""
    t = cfg.timing
    if same_period(t.period_s, PERIOD_S) or period_error(t.period_s):
        return cfg  # the defaults are the paper period's as written
    if "emulator.command_timeout_s" not in given:
        cfg = replace(cfg, emulator=replace(
            cfg.emulator, command_timeout_s=round(COMMAND_TIMEOUT_PERIODS * t.period_s, 9)))
    if "timing.max_sample_age_s" not in given:
        age = max(SAMPLE_AGE_FLOOR_S, round(SAMPLE_AGE_PERIODS * t.period_s, 9))
        cfg = replace(cfg, timing=replace(t, max_sample_age_s=age))
    return cfg


def _check_transport(src: str, section: str, url: str, errs: list[str]) -> None:

    try:
        parse_bus_url(url)
    except ValueError as exc:
        errs.append(f"{src}: [{section}] transport: {exc}")


def _check_signals(cfg: Config, errs: list[str], process: str | None = None) -> None:
    src = cfg.source
    try:
        codec = cfg.codec()
    except FileNotFoundError:
        errs.append(f"{src}: [bus] dbc {cfg.bus.dbc!r} not found")
        return
    except Exception as exc:  # cantools raises many types for a bad file
        errs.append(f"{src}: [bus] dbc {cfg.bus.dbc!r} does not load: "
                    f"{str(exc).splitlines()[0]}")
        return
    sm = cfg.signals
    names = set(codec.message_names)
    emulator = process == "emulator"
    if emulator:
        _check_emulator_side(cfg, codec, errs)
    elif cfg.controller.clock == "lockstep":  # (only once the DBC loads: its roles' defaults)
        missing = [r for r in ("tick", "position_tick_ax1", "position_tick_ax2")
                   if not getattr(sm, r)]
        if missing:
            errs.append(f"{src}: [controller] clock = \"lockstep\" needs the [signals] "
                        f"{', '.join(missing)} (the tick and its echo)")

    def message(role: str, msg: str) -> bool:
        if msg in names:
            return True
        why = codec.unsupported(msg)
        if why is not None:
            errs.append(f"{src}: [signals] {role}: {why}")
        else:
            errs.append(f"{src}: [signals] {role}: no message {msg!r} in the DBC")
        return False

    for role in _SIGNAL_ROLES:
        text = getattr(sm, role)
        if not text:
            if role in _REQUIRED_ROLES:
                errs.append(f"{src}: [signals] {role} is required")
            continue
        msg, dot, sig = text.partition(".")
        if not dot or not sig:
            errs.append(f"{src}: [signals] {role} must look like MESSAGE.SIGNAL, got {text!r}")
            continue
        if not message(role, msg):
            continue
        if sig not in codec.signal_names(msg):
            errs.append(f"{src}: [signals] {role}: message {msg} has no signal {sig!r} "
                        f"(has: {', '.join(codec.signal_names(msg))})")
    own_layout = {role for role, _ in sm.layouts}
    for role in _MESSAGE_ROLES:
        msg = getattr(sm, role)
        if role in own_layout and not msg:
            continue  # (signalplan: message is required)
        if msg and message(role, msg) and role not in own_layout:
            _check_fixed_layout(src, role, msg, codec, errs)
    for axis in (1, 2):
        pos = sm.split(f"position_ax{axis}")
        tick = sm.split(f"position_tick_ax{axis}")
        if pos and tick and pos[0] != tick[0] and pos[0] in names:
            errs.append(f"{src}: [signals] position_tick_ax{axis} must be in the same "
                        f"message as position_ax{axis} ({pos[0]})")
        cmd = sm.split(f"command_ax{axis}")
        if cmd is None or cmd[0] not in names:
            continue
        for key in ("command_seq", "command_tick"):
            sig = getattr(sm, key)
            if sig and sig not in codec.signal_names(cmd[0]):
                errs.append(f"{src}: [signals] {key}: message {cmd[0]} has no signal {sig!r}")
    if not sm.command_full_scale_v > 0.0:
        errs.append(f"{src}: [signals] command_full_scale_v must be > 0 V, "
                    f"got {sm.command_full_scale_v}")
    resolve(sm, codec, errs, src, emulator=emulator and vendor_dbc(cfg))


def _check_emulator_side(cfg: Config, codec: Codec, errs: list[str]) -> None:
    """`twinrig emulator`: its sample cycle; on a vendor DBC its clock and replay (the
    messages it sends there are checked by ``resolve``)."""
    src, e, sm = cfg.source, cfg.emulator, cfg.signals
    c = e.sample_cycle_s
    if c != 0.0 and not (0.001 - 1e-12 <= c <= 0.1 + 1e-12 and abs(c * 1e3 - round(c * 1e3))
                         < 1e-6):
        errs.append(f"{src}: [emulator] sample_cycle_s must be a whole number of ms within "
                    f"0.001..0.1 s (0: the DBC's cycle time, else 5 ms), got {c}")
    if not vendor_dbc(cfg):
        return
    if e.clock == "lockstep":
        missing = [r for r in ("tick", "position_tick_ax1", "position_tick_ax2")
                   if not getattr(sm, r)]
        if missing:
            errs.append(f"{src}: [emulator] clock = \"lockstep\" needs twinrig's TICK frames: "
                        f"a vendor DBC runs realtime only, unless [signals] "
                        f"{', '.join(missing)} are mapped")
    if e.replay:
        errs.append(f"{src}: [emulator] replay answers with twinrig's frames: it needs "
                    f"twinrig's DBC, not {cfg.bus.dbc}")


#: The signals the controller reads or writes in a message role (twinrig.dbc's layout).
_FIXED_LAYOUT: Mapping[str, tuple[str, ...]] = {
    "emulator_heartbeat": ("STATE", "FAULT_CODE"),
    "supervisor_heartbeat": ("STATE",),
    "controller_heartbeat": ("STATE", "ALIVE_CNT", "FAULT_CODE"),
    "status": ("MODE", "SYNC_ERR", "TICK_LO"),
    "deadzone_ax1": ("M_R", "M_R_B_R", "M_L", "M_L_B_L"),
    "deadzone_ax2": ("M_R", "M_R_B_R", "M_L", "M_L_B_L"),
}


_LAYOUT_HINT = ", or give the rig's layout: { message, state, ... } (runtime.signalplan)"


def _check_fixed_layout(src: str, role: str, msg: str, codec: Codec, errs: list[str]) -> None:
    """A message role is read or written with twinrig.dbc's signals: a message that
    lacks them (a vendor's own heartbeat) is refused here, not at the first frame."""
    have = codec.signal_names(msg)
    need = _FIXED_LAYOUT[role]
    missing = [s for s in need if s not in have]
    sends = role in ("controller_heartbeat", "status", "deadzone_ax1", "deadzone_ax2")
    extra = [s for s in have if s not in need] if sends else []
    if missing or extra:
        what = f"lacks {', '.join(missing)}" if missing else f"has {', '.join(extra)} besides"
        errs.append(f"{src}: [signals] {role}: message {msg} {what} (the role needs exactly "
                    f"twinrig.dbc's {', '.join(need)}); leave it \"\" on a rig without one"
                    f"{_LAYOUT_HINT if role in LAYOUT_ROLES else ''}")
