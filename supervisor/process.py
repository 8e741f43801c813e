"""`twinrig supervisor`: the supervisor on the bus, scanning every 10 ms, with its OPC UA server.

Frames in (decoded by the codec, typed by ``bus.messages``; unknown and
malformed frames are counted and skipped): PLC_DI (the DI image),
HB_EMULATOR and HB_CONTROLLER (heartbeat ages; the controller's STATE =
FAULT or a non-zero FAULT_CODE is the controller fault), CTRL_STATUS (sync
error), ADC_AXn (supply pressure for the interlocks; position for the
tags), ADC_P_AXn and CTRL_DZ_AXn (tags only).

Frames out: PLC_DO every ``do_every_scans`` scans (20 ms, the DBC's cycle)
and at once when the image changes; HB_SUPERVISOR every ``heartbeat_s`` with
STATE = the sequence state and FAULT_CODE = 1 + the index in
``supervisor.interlocks.ALARM_NAMES`` of the first latched alarm (0 = none).

Each scan drains the frames received since the last one, then steps the
state machine at ``time.monotonic()``: the input image is latched once per
scan, as a PLC does. Scans are paced by ``supervisor.scan_loop.ScanLoop``
(timerfd). Operators use the OPC UA server (``supervisor.opcua_server``).

Config: a TOML file whose ``[supervisor]`` table (other tables are ignored,
so it can live in the deployment's file)::

    [supervisor]
    transport = "zenoh:twinrig?connect=tcp/127.0.0.1:7450"
    dbc = "..."                 # default: the packaged DBC
    heartbeat_s = 0.1
    do_every_scans = 2
    opcua_enabled = true        # serve OPC UA
    scan_s = 0.01               # and any other SupervisorParams timeout
    [supervisor.interlocks]     # InterlockParams
    heartbeat_timeout_s = 0.3
    [supervisor.opcua]          # OpcUaConfig
    host = "127.0.0.1"
    port = 4840
    [[supervisor.opcua.users]]
    name = "operator"
    password_sha256 = "..."     # sha256 hex of the password (or password = "...")
    auto = "step:12"            # optional: operate a run unattended (below)
    events = "events.jsonl"     # optional: state changes and alarms, one JSON line each

``auto = "PROFILE[:SECONDS]"`` (``--auto``) is an operator script, what
`twinrig experiment` and `twinrig faults` use: select the profile (with its
duration replaced, if given), START through the sequence (pumps, pressure,
amplifiers, profile) as each stage completes, wait for the profile to end
(or for the controller to report STOPPING/STOPPED), STOP, and exit once OFF.
On FAULT or ESTOP it stops operating and keeps the safe outputs, alarms
latched, until SIGTERM (a person would look before pressing RESET).

``events``: every state change and every newly latched alarm as a JSON line
(``wall_s``, ``state``, ``tripped``, ``alarms``), flushed at once, so a test
or a fault scenario can time the safety chain against the wall clock.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import signal
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

from bus import DBC_PATH
from bus.codec import Codec, Decoded
from bus.messages import (
    AdcPressures,
    AdcSample,
    CtrlStatus,
    DeadZoneEstimate,
    Heartbeat,
    PlcInputs,
    PlcOutputs,
    Process,
    ProcessState,
    SupervisorState,
    from_decoded,
)
from runtime.output import UserError, read_toml
from supervisor.inputs import SupervisorInputs
from supervisor.interlocks import ALARM_NAMES, InterlockParams
from supervisor.opcua_server import OpcUaConfig, SupervisorOpcServer
from supervisor.scan_loop import ScanLoop
from supervisor.state_machine import (
    Command,
    Profile,
    SupervisorOutputs,
    SupervisorParams,
    SupervisorStateMachine,
)
from supervisor.telemetry import AxisTelemetry, Telemetry, TimingTelemetry

if TYPE_CHECKING:
    from supervisor.station_link import StationLink

log = logging.getLogger("twinrig.supervisor")


class SupervisorConfigError(UserError):
    """A bad [supervisor] setting; the message names the file and key."""


@dataclass(frozen=True)
class SupervisorProcessConfig:
    transport: str = "zenoh:twinrig?connect=tcp/127.0.0.1:7450"
    dbc: str = str(DBC_PATH)
    heartbeat_s: float = 0.1
    do_every_scans: int = 2
    opcua_enabled: bool = True
    sequence: SupervisorParams = field(default_factory=SupervisorParams)
    opcua: OpcUaConfig = field(default_factory=OpcUaConfig)
    auto: str = ""
    events: str = ""
    source: str = "defaults"
    rt_priority: int = 15
    """SCHED_FIFO priority of the scan loop where allowed (0: normal priority).
    ``[supervisor] rt_priority``, else 5 below the control loops' ``[timing]
    rt_priority`` of the same file (20: 15; 0 there: 0 here)."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.heartbeat_s) and self.heartbeat_s > 0.0):
            raise ValueError(f"heartbeat_s must be finite and > 0, got {self.heartbeat_s!r}")
        if not (isinstance(self.do_every_scans, int) and self.do_every_scans >= 1):
            raise ValueError(f"do_every_scans must be an int >= 1, got {self.do_every_scans!r}")


_TOP_KEYS = {"transport", "dbc", "heartbeat_s", "do_every_scans", "opcua_enabled", "opcua",
             "interlocks", "auto", "events", "rt_priority"}
_SEQ_KEYS = {f.name for f in dataclasses.fields(SupervisorParams)} - {"interlocks", "profiles"}


def load_process_config(path: str | Path | None = None,
                        overrides: Mapping[str, Any] | None = None) -> SupervisorProcessConfig:
    """The ``[supervisor]`` table of ``path`` (if given) with ``overrides`` (``None`` = not
    given) on top: ``transport``, ``opcua_port``, ``opcua_host``, ``opcua_enabled``,
    ``auto``, ``events``."""
    source = "defaults"
    table: dict[str, Any] = {}
    timing: dict[str, Any] = {}
    base = Path.cwd()
    if path is not None:
        source = str(path)
        doc = read_toml(path, "config file", SupervisorConfigError)
        table = dict(doc.get("supervisor", {}))
        timing = dict(doc.get("timing", {})) if isinstance(doc.get("timing"), dict) else {}
        base = Path(path).resolve().parent
    try:
        unknown = set(table) - _TOP_KEYS - _SEQ_KEYS
        if unknown:
            raise ValueError(f"unknown keys in [supervisor]: {sorted(unknown)}")
        opcua_table = dict(table.get("opcua", {}))
        opcua_enabled = table.get("opcua_enabled", True)
        ov = {k: v for k, v in (overrides or {}).items() if v is not None}
        if "opcua_port" in ov:
            opcua_table["port"] = ov["opcua_port"]
        if "opcua_host" in ov:
            opcua_table["host"] = ov["opcua_host"]
        if "opcua_enabled" in ov:
            opcua_enabled = ov["opcua_enabled"]
        if not isinstance(opcua_enabled, bool):
            raise ValueError(f"opcua_enabled must be true or false, got {opcua_enabled!r}")
        interlocks = InterlockParams(**table.get("interlocks", {}))
        seq = SupervisorParams(interlocks=interlocks,
                               **{k: table[k] for k in _SEQ_KEYS if k in table})
        auto = str(ov.get("auto", table.get("auto", "")))
        if auto:
            seq = _with_auto_profile(seq, auto)
        if "rt_priority" in table:
            rt = _scan_priority(table["rt_priority"], "[supervisor]")
        else:  # just below the control loops of the same deployment
            loops = _scan_priority(timing.get("rt_priority", 20), "[timing]")
            rt = 0 if loops == 0 else max(1, loops - 5)
        events = str(ov.get("events", table.get("events", "")))
        if events and not Path(events).is_absolute():
            events = str((base if "events" not in ov else Path.cwd()) / events)
        dbc = str(table.get("dbc", DBC_PATH))
        if "dbc" in table and not Path(dbc).is_absolute():
            dbc = str(base / dbc)
        return SupervisorProcessConfig(
            transport=str(ov.get("transport", table.get("transport",
                                                         SupervisorProcessConfig.transport))),
            dbc=dbc,
            heartbeat_s=float(table.get("heartbeat_s", 0.1)),
            do_every_scans=int(table.get("do_every_scans", 2)),
            opcua_enabled=opcua_enabled,
            sequence=seq,
            opcua=OpcUaConfig.from_mapping(opcua_table),
            auto=auto.partition(":")[0], events=events, source=source,
            rt_priority=rt,
        )
    except (TypeError, ValueError) as exc:
        raise SupervisorConfigError(f"{source}: [supervisor]: {exc}") from None


def _scan_priority(value: Any, table: str) -> int:
    """A checked SCHED_FIFO priority (0 = normal priority)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 99:
        raise ValueError(f"{table} rt_priority must be an integer 0..99, got {value!r}")
    return int(value)


def _with_auto_profile(seq: SupervisorParams, auto: str) -> SupervisorParams:
    """``PROFILE[:SECONDS]``: the profile must exist; a duration replaces its own."""
    name, _, secs = auto.partition(":")
    prof = seq.profile(name)
    if prof is None:
        raise ValueError(f"auto: no profile {name!r} (profiles: "
                         f"{', '.join(p.name for p in seq.profiles)})")
    if not secs:
        return seq
    try:
        duration = float(secs)
    except ValueError:
        raise ValueError(f"auto: {auto!r}: the duration must be seconds, e.g. step:12") from None
    profiles = tuple(Profile(p.name, duration) if p.name == name else p for p in seq.profiles)
    return dataclasses.replace(seq, profiles=profiles)


# ---------------------------------------------------------------------------- the operator


class EventWriter:
    """State changes and newly latched alarms as JSON lines, flushed per line
    (:class:`runtime.faults.EventLog`, the processes' event log)."""

    def __init__(self, path: str) -> None:
        from runtime.faults import EventLog

        self._log = EventLog(Path(path), "supervisor")
        self._state: SupervisorState | None = None

    def on_scan(self, out: SupervisorOutputs) -> None:
        if out.state == self._state and not out.tripped:
            return
        self._state = out.state
        self._log.write("scan", state=out.state.name, tripped=list(out.tripped),
                        alarms=list(out.alarm_names), phase=out.phase)

    def close(self) -> None:
        self._log.close()


async def operate(loop: ScanLoop, profile: str, stop: asyncio.Event,
                  controller_done: Callable[[], bool] = lambda: False) -> str:
    """The ``auto`` operator script (module docstring); returns how it ended."""
    S = SupervisorState
    await loop.submit(Command.select_profile(profile))
    ran = False
    while not stop.is_set():
        await asyncio.sleep(loop.scan_s)
        last = loop.last
        if last is None:
            continue
        state = last.state
        if state in (S.FAULT, S.ESTOP):
            log.warning("supervisor: %s (%s): operator stops; alarms latched until reset",
                        state.name, ", ".join(last.alarm_names) or "no alarm")
            return state.name
        if state is S.RUNNING:
            ran = True
            if controller_done():
                await loop.submit(Command.stop())
        elif state is S.READY and ran:
            await loop.submit(Command.stop())
        elif state in (S.OFF,) and ran:
            stop.set()
            return "done"
        elif state in (S.OFF, S.PRESSURISED, S.READY) and last.phase != "enabling amplifiers":
            res = await loop.submit(Command.start())
            if not res.accepted and state is S.OFF:
                log.warning("supervisor: START refused: %s", res.reason)
                await asyncio.sleep(0.2)
    return "stopped"


# ---------------------------------------------------------------------------- the node


@dataclass
class _Seen:
    t_s: float = -math.inf


#: Messages whose handling only sets a latest value: read once a scan, the newest.
_LATEST = ("PLC_DI", "ADC_AX1", "ADC_AX2", "ADC_P_AX1", "ADC_P_AX2", "CTRL_STATUS",
           "CTRL_DZ_AX1", "CTRL_DZ_AX2")
#: Messages the supervisor does not read (the controller's commands and ticks, its own).
_IGNORED = ("TICK", "DAC_CMD_AX1", "DAC_CMD_AX2", "PLC_DO", "HB_SUPERVISOR")


class BusSupervisor:
    """Frames in, one scan, frames out; no sockets of its own (``recv``/``send`` are given)."""

    def __init__(self, cfg: SupervisorProcessConfig, codec: Codec,
                 recv: Callable[[], can.Message | None], send: Callable[[can.Message], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.cfg = cfg
        self.codec = codec
        self.machine = SupervisorStateMachine(cfg.sequence)
        self._recv = recv
        self._send = send
        self._clock = clock
        self.di = PlcInputs()
        self._hb = {Process.EMULATOR: _Seen(), Process.CONTROLLER: _Seen()}
        self.controller_state: ProcessState | None = None
        self.controller_fault_code = 0
        self._fault_in_scan = False
        self.sync_error_m: float | None = None
        self._axis = {1: AxisTelemetry(), 2: AxisTelemetry()}
        self.frames_in = 0
        self.rejected = 0  # unknown or malformed (the codec's stats say which)
        self.superseded = 0  # a newer valid frame of the same id came in the same scan
        self.ignored = 0  # frames the supervisor does not read (commands, ticks)
        self.frames_out = 0
        ids = {n: codec.frame_id(n) for n in codec.message_names}
        # read once a scan, the newest valid frame: each only sets the latest value
        self._latest_ids = {ids[n] for n in _LATEST if n in ids}
        self._ignored_ids = {ids[n] for n in _IGNORED if n in ids}
        self.inputs = SupervisorInputs()
        self._last_do: PlcOutputs | None = None
        self._t_hb = -math.inf
        self._alive = 0

    # ---- in ----
    def drain(self) -> None:
        """Everything received since the last scan. Per id of ``_LATEST`` only the
        newest frame the codec accepts is decoded (older ones are ``superseded``; a
        refused newer one does not hide a valid older one); the commands and ticks
        are not read (``ignored``); heartbeats and the rest in arrival order."""
        frames: list[can.Message] = []
        while (msg := self._recv()) is not None:
            frames.append(msg)
        if not frames:
            return
        chosen: dict[int, tuple[int, Decoded]] = {}  # id -> (index, its decoding)
        skip: set[int] = set()
        for i in range(len(frames) - 1, -1, -1):
            msg = frames[i]
            fid = msg.arbitration_id
            if msg.is_extended_id:
                continue
            if fid in self._ignored_ids:
                self.ignored += 1
                skip.add(i)
            elif fid in self._latest_ids:
                skip.add(i)
                if fid in chosen:
                    self.superseded += 1
                    continue
                d = self.codec.try_decode(msg)
                if d is None:
                    self.rejected += 1
                else:
                    chosen[fid] = (i, d)
        newest = {i: d for i, d in chosen.values()}
        for i, msg in enumerate(frames):
            if i in newest:
                self._apply(newest[i], self._clock())
            elif i not in skip:
                self.handle(msg, self._clock())

    def handle(self, msg: can.Message, t_s: float) -> None:
        d = self.codec.try_decode(msg)
        if d is None:
            self.rejected += 1
            return
        self._apply(d, t_s)

    def _apply(self, d: Decoded, t_s: float) -> None:
        self.frames_in += 1
        try:
            rec = from_decoded(d)
        except (KeyError, ValueError):  # a frame of the DBC without a record, or a bad enum
            self.rejected += 1
            return
        if isinstance(rec, PlcInputs):
            self.di = rec
        elif isinstance(rec, Heartbeat) and rec.process in self._hb:
            self._hb[rec.process].t_s = t_s
            if rec.process is Process.CONTROLLER:
                assert isinstance(rec.state, ProcessState)
                self.controller_state = rec.state
                self.controller_fault_code = rec.fault_code
                # a FAULT heartbeat followed by a cleared one within one scan still counts
                self._fault_in_scan |= rec.state is ProcessState.FAULT or rec.fault_code != 0
        elif isinstance(rec, CtrlStatus):
            self.sync_error_m = rec.sync_err_m
        elif isinstance(rec, AdcSample):
            ax = self._axis[rec.axis]
            self._axis[rec.axis] = dataclasses.replace(
                ax, pos_m=float(d.values["POS_COUNTS"]), supply_pa=float(d.values["PS_COUNTS"]))
        elif isinstance(rec, AdcPressures):
            ax = self._axis[rec.axis]
            self._axis[rec.axis] = dataclasses.replace(
                ax, p1_pa=float(d.values["P1_COUNTS"]), p2_pa=float(d.values["P2_COUNTS"]))
        elif isinstance(rec, DeadZoneEstimate):
            self._axis[rec.axis] = dataclasses.replace(self._axis[rec.axis], deadzone=rec.theta)

    def controller_done(self) -> bool:
        """The controller said it is stopping or stopped (its run is over)."""
        return self.controller_state in (ProcessState.STOPPING, ProcessState.STOPPED)

    def latch_inputs(self, t_s: float) -> SupervisorInputs:
        ps = tuple(None if math.isnan(self._axis[a].supply_pa) else self._axis[a].supply_pa
                   for a in (1, 2))
        return SupervisorInputs(
            di=self.di,
            supply_pa=(ps[0], ps[1]),
            hb_age_emulator_s=max(0.0, t_s - self._hb[Process.EMULATOR].t_s),
            hb_age_controller_s=max(0.0, t_s - self._hb[Process.CONTROLLER].t_s),
            controller_fault=(self.controller_state is ProcessState.FAULT
                              or self.controller_fault_code != 0 or self._fault_in_scan),
            sync_error_m=self.sync_error_m,
        )

    # ---- one scan ----
    def scan(self, commands: Sequence[Command] = ()) -> SupervisorOutputs:
        self.drain()
        t = self._clock()
        self.inputs = self.latch_inputs(t)
        self._fault_in_scan = False
        out = self.machine.step(t, self.inputs, commands)
        bits = dataclasses.replace(out.do, scan_cnt=0)
        if bits != self._last_do or out.scan_cnt % self.cfg.do_every_scans == 0:
            self._emit(out.do.to_message(self.codec))
            self._last_do = bits
        if t - self._t_hb >= self.cfg.heartbeat_s - 1e-6:
            self._t_hb = t
            self._alive = (self._alive + 1) & 0xFF
            self._emit(Heartbeat(Process.SUPERVISOR, SupervisorState(out.state), self._alive,
                                 fault_code(out)).to_message(self.codec))
        return out

    def _emit(self, msg: can.Message) -> None:
        try:
            self._send(msg)
            self.frames_out += 1
        except can.CanError as exc:  # a full queue or a lost link: the next scan retries
            log.warning("supervisor: send failed: %s", exc)

    def telemetry(self, timing: TimingTelemetry | None = None) -> Telemetry:
        return Telemetry(axis1=self._axis[1], axis2=self._axis[2],
                         sync_error_m=NAN if self.sync_error_m is None else self.sync_error_m,
                         timing=timing or TimingTelemetry())


NAN = math.nan


def fault_code(out: SupervisorOutputs) -> int:
    """HB_SUPERVISOR FAULT_CODE: 1 + index of the first latched alarm in ALARM_NAMES; 0 = none."""
    if not out.alarms:
        return 0
    return 1 + ALARM_NAMES.index(out.alarms[0].name)


# ---------------------------------------------------------------------------- the process


async def _serve_scans(cfg: SupervisorProcessConfig, target: BusSupervisor | StationLink,
                       stop: asyncio.Event, ready: Callable[..., None] | None) -> None:
    """Scan ``target`` (and serve OPC UA if enabled) until ``stop`` is set; ``ready`` is
    called once scanning has begun (``ScanLoop.submit`` takes commands)."""
    server: SupervisorOpcServer | None = None
    loop: ScanLoop

    async def publish(out: SupervisorOutputs) -> None:
        if server is not None:
            await server.publish(out, target.inputs, target.telemetry(loop.timing()))

    events = EventWriter(cfg.events) if cfg.events else None

    async def publish_and_log(out: SupervisorOutputs) -> None:
        if events is not None:
            events.on_scan(out)
        await publish(out)

    loop = ScanLoop(target.scan, cfg.sequence.scan_s, speed=1.0, on_scan=publish_and_log)
    if cfg.opcua_enabled:
        server = SupervisorOpcServer(
            cfg.opcua, loop.submit, profiles=tuple(p.name for p in cfg.sequence.profiles),
            sync_error_limit_m=cfg.sequence.interlocks.sync_error_limit_m)
        await server.start()
    operator: asyncio.Task[str] | None = None
    try:
        task = asyncio.create_task(loop.run(stop))
        if ready is not None:
            ready(target, loop, server)
        if cfg.auto:
            done = getattr(target, "controller_done", lambda: False)
            operator = asyncio.create_task(operate(loop, cfg.auto, stop, done))
        await task
    finally:
        if operator is not None:
            operator.cancel()
        if server is not None:
            await server.stop()
        if events is not None:
            events.close()


async def serve(cfg: SupervisorProcessConfig, bus: can.BusABC, stop: asyncio.Event,
                ready: Callable[[BusSupervisor, ScanLoop, SupervisorOpcServer | None], None]
                | None = None) -> BusSupervisor:
    """Scan on ``bus`` (and serve OPC UA if enabled) until ``stop`` is set; ``ready`` is
    called once scanning has begun (``ScanLoop.submit`` takes commands)."""
    node = BusSupervisor(cfg, Codec(cfg.dbc), lambda: bus.recv(timeout=0), bus.send)
    try:
        await _serve_scans(cfg, node, stop, ready)
    finally:
        # leave the rig safe: one last image with everything off
        node._emit(PlcOutputs(scan_cnt=(node.machine.scan_cnt + 1) & 0xFF)
                   .to_message(node.codec))
    return node


async def serve_station(cfg: SupervisorProcessConfig, stop: asyncio.Event,
                        ready: Callable[[StationLink, ScanLoop, SupervisorOpcServer | None],
                                        None] | None = None) -> StationLink:
    """No bus: the sequence around an in-process Station in real time (``--station``)."""
    from emulator.station import Station
    from supervisor.station_link import StationLink

    link = StationLink(Station(pressurised=False),
                       SupervisorStateMachine(cfg.sequence))
    await _serve_scans(cfg, link, stop, ready)
    return link


def main(cfg: SupervisorProcessConfig, *, station: bool = False) -> int:
    """Run until SIGINT/SIGTERM. Setup errors (bus, OPC UA port) -> UserError."""
    from bus.transport import open_bus

    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    logging.getLogger("asyncua").setLevel(logging.ERROR)

    async def run(bus: can.BusABC | None) -> str:
        stop = asyncio.Event()
        aloop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            aloop.add_signal_handler(sig, stop.set)

        def ready(node: object, loop: ScanLoop, server: SupervisorOpcServer | None) -> None:
            where = f"OPC UA on {server.endpoint}" if server is not None else "no OPC UA"
            on = "an in-process station" if bus is None else cfg.transport
            print(f"READY supervisor scan={cfg.sequence.scan_s * 1e3:.0f}ms on={on} {where}",
                  flush=True)

        try:
            if bus is None:
                link = await serve_station(cfg, stop, ready)
                return f"state={link.machine.state.name}"
            node = await serve(cfg, bus, stop, ready)
        except OSError as exc:
            raise UserError(f"cannot serve OPC UA on {cfg.opcua.endpoint}: "
                            f"{exc.strerror or exc}") from None
        return (f"state={node.machine.state.name} frames_in={node.frames_in} "
                f"rejected={node.rejected} superseded={node.superseded} "
                f"ignored={node.ignored} frames_out={node.frames_out}")

    if station:
        summary = asyncio.run(run(None))
    else:
        from runtime.clock import (
            GcWatch,
            Stopwatch,
            bus_thread_priority,
            realtime_priority,
        )
        from runtime.faults import load_for

        # the PLC scan is a realtime loop too: next to SCHED_FIFO control loops a
        # normal-priority supervisor can go silent for seconds on a busy CPU
        bus_thread_priority(cfg.rt_priority)
        faults = load_for("supervisor", cfg.source, cfg.dbc)
        if faults is not None:  # the run clock: the supervisor's own start (it leads the sequence)
            faults.clock.anchor(0.0)
        try:
            bus = open_bus(cfg.transport, faults=None if faults is None else faults.bus_config,
                           fault_clock=None if faults is None else faults.clock)
        except (can.CanError, ValueError) as exc:
            where = "" if cfg.transport in str(exc) else f" {cfg.transport!r}"  # said once
            raise UserError(f"cannot open the bus{where}: {exc}") from None
        log.info("supervisor: scan loop under %s", realtime_priority(cfg.rt_priority))
        gc_watch = GcWatch().start()  # no start-up heap scans inside a scan
        watch = Stopwatch()
        try:
            summary = asyncio.run(run(bus))
        finally:
            gc_watch.stop()
            bus.shutdown()
        wall_s, cpu_s = watch.elapsed()
        summary += (f" gc_max_pause_us={round(gc_watch.max_pause_s * 1e6)}"
                    f" wall_ms={round(wall_s * 1e3)} cpu_ms={round(cpu_s * 1e3)}"
                    f" loop_cpu_ms={round(watch.thread_cpu_s() * 1e3)}")
    print(f"STOPPED supervisor {summary}", flush=True)
    return 0
