"""`twinrig supervisor`: the supervisor on the bus, scanning every 10 ms, with its OPC UA server
and its web HMI, each in a child process of its own.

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
scan, as a PLC does. Scans are paced by ``supervisor.process.scan_loop.ScanLoop``
(timerfd). Operators use the OPC UA server (``supervisor.opcua_server``, in a
child process fed by ``supervisor.process.opcua_link``) and the web HMI
(``supervisor.hmi``, fed by ``supervisor.process.hmi_link``).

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
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Protocol

import can

from bus.codec import CRC_OFF_WARNING, Codec
from bus.counter import COUNTER_OFF_WARNING
from bus.messages import (
    PlcOutputs,
    SupervisorState,
)
from bus.transport import open_bus
from runtime.clock import (
    GcWatch,
    Stopwatch,
    bus_thread_priority,
    realtime_priority,
)
from runtime.faults import EventLog, RunClock, bus_report, load_for
from runtime.output import UserError
from supervisor.inputs import SupervisorInputs
from supervisor.process.bus_side import BusSupervisor
from supervisor.process.config import SupervisorProcessConfig
from supervisor.process.hmi_link import HmiError, HmiLink, Reference, sampler
from supervisor.process.opcua_link import OpcUaError, OpcUaLink
from supervisor.process.scan_loop import ScanLoop
from supervisor.state_machine import (
    Command,
    SupervisorOutputs,
    SupervisorStateMachine,
)
from supervisor.telemetry import Telemetry, TimingTelemetry

log = logging.getLogger("twinrig.supervisor")

#: The OPC UA tags are written at most this often (and at once when the sequence, the
#: alarms or a DI/DO bit change): the 100 ms a subscription's publishing interval is.
OPCUA_PUBLISH_S = 0.1


# ---------------------------------------------------------------------------- the operator


class EventWriter:
    """State changes and newly latched alarms as JSON lines, flushed per line
    (:class:`runtime.faults.EventLog`, the processes' event log)."""

    def __init__(self, path: str) -> None:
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


# ---------------------------------------------------------------------------- the process


class ScanTarget(Protocol):
    """What the scan loop scans: the bus side (:class:`BusSupervisor`) or, with no
    bus, an in-process station (``twinrig.station_link.StationLink``)."""

    machine: SupervisorStateMachine

    @property
    def inputs(self) -> SupervisorInputs: ...

    def scan(self, commands: Sequence[Command] = ()) -> SupervisorOutputs: ...

    def telemetry(self, timing: TimingTelemetry | None = None) -> Telemetry: ...


async def _serve_scans(cfg: SupervisorProcessConfig, target: ScanTarget,
                       stop: asyncio.Event, ready: Callable[..., None] | None,
                       reference: Reference | None = None,
                       hmi_ready: Callable[[str], None] | None = None,
                       gc_watch: GcWatch | None = None) -> None:
    """Scan ``target`` (and serve OPC UA and the HMI if enabled) until ``stop`` is set;
    ``ready`` is called once scanning has begun (``ScanLoop.submit`` takes commands),
    ``hmi_ready`` before it with the HMI's URL; ``reference`` gives the HMI the
    profiles' reference positions. ``gc_watch`` watches the scanning: it starts
    (a collection, then ``gc.freeze``) once the servers are up and before the
    first scan, and stops when the last scan is done. The OPC UA server and the
    HMI run in child processes started before the first scan: their sessions,
    requests and collections are not this process's."""
    server: OpcUaLink | None = None
    hmi: HmiLink | None = None
    loop: ScanLoop

    next_publish = [-math.inf]
    last_key: list[tuple[object, ...]] = [()]

    async def publish(out: SupervisorOutputs) -> None:
        # every tag at most every OPCUA_PUBLISH_S, at once when the sequence, the alarms
        # or a DI/DO bit changed: each written value is a notification for every session
        # subscribed to it (8 sessions on every tag, written every scan: 80 % of a core)
        if server is None:
            return
        inputs = target.inputs
        key = (out.state, out.phase, out.profile, out.alarm_names,
               dataclasses.replace(out.do, scan_cnt=0),
               dataclasses.replace(inputs.di, scan_cnt=0))
        now = time.monotonic()
        if now < next_publish[0] and key == last_key[0]:
            return
        next_publish[0], last_key[0] = now + OPCUA_PUBLISH_S, key
        server.publish(out, inputs, target.telemetry(loop.timing()))

    events = EventWriter(cfg.events) if cfg.events else None

    async def publish_and_log(out: SupervisorOutputs) -> None:
        if events is not None:
            events.on_scan(out)
        if hmi is not None:
            hmi.on_scan(out)
        await publish(out)

    loop = ScanLoop(target.scan, cfg.sequence.scan_s, speed=1.0, on_scan=publish_and_log)
    if cfg.opcua_enabled:
        server = OpcUaLink(
            cfg.opcua, loop.submit, profiles=tuple(p.name for p in cfg.sequence.profiles),
            sync_error_limit_m=cfg.sequence.interlocks.sync_error_limit_m,
            canopen_nodes=cfg.canopen_nodes)
        try:
            await server.start()
        except (OpcUaError, OSError) as exc:
            raise UserError(str(exc)) from None
    if cfg.hmi.enabled:
        profiles = tuple(p.name for p in cfg.sequence.profiles)
        hmi = HmiLink(cfg.hmi, cfg.opcua.users, profiles, loop.submit,
                      sampler(target, loop.timing, reference), title=cfg.source)
        try:
            url = await hmi.start()
        except (HmiError, OSError) as exc:
            if server is not None:
                await server.stop()
            raise UserError(f"supervisor: HMI: {exc}") from None
        log.info("supervisor: operator station (HMI) on %s", url)
        if hmi_ready is not None:
            hmi_ready(url)
    operator: asyncio.Task[str] | None = None
    try:
        task = asyncio.create_task(loop.run(stop))
        if gc_watch is not None:
            gc_watch.start()
        if ready is not None:
            ready(target, loop, server)
        if cfg.auto:
            done = getattr(target, "controller_done", lambda: False)
            operator = asyncio.create_task(operate(loop, cfg.auto, stop, done))
        await task
    finally:
        if gc_watch is not None:
            gc_watch.stop()  # the servers' shutdown is no scan's
        if operator is not None:
            operator.cancel()
        if hmi is not None:
            await hmi.stop()
        if server is not None:
            await server.stop()
        if events is not None:
            events.close()


async def serve(cfg: SupervisorProcessConfig, bus: can.BusABC, stop: asyncio.Event,
                ready: Callable[[BusSupervisor, ScanLoop, OpcUaLink | None], None]
                | None = None, run_clock: RunClock | None = None,
                reference: Reference | None = None,
                hmi_ready: Callable[[str], None] | None = None,
                gc_watch: GcWatch | None = None) -> BusSupervisor:
    """Scan on ``bus`` (and serve OPC UA if enabled) until ``stop`` is set; ``ready`` is
    called once scanning has begun (``ScanLoop.submit`` takes commands). ``run_clock``
    (a fault run's) anchors on the controller's first status: run time 0 is the
    controller's period 0, as in the emulator and the controller."""
    if not cfg.crc_check:
        log.warning("supervisor: %s", CRC_OFF_WARNING)
    if not cfg.counter_check:
        log.warning("supervisor: %s", COUNTER_OFF_WARNING)
    node = BusSupervisor(cfg, Codec(cfg.dbc, check_crc=cfg.crc_check),
                         lambda: bus.recv(timeout=0), bus.send)
    if run_clock is not None:
        clock = run_clock

        def anchor(tick_lo: int) -> None:
            clock.anchor(tick_lo * cfg.controller_period_s)

        node.on_run_tick = anchor
    try:
        await _serve_scans(cfg, node, stop, ready, reference, hmi_ready, gc_watch)
    finally:
        # leave the rig safe: one last image with everything off
        node._emit(PlcOutputs(scan_cnt=(node.machine.scan_cnt + 1) & 0xFF)
                   .to_message(node.codec))
    return node


def main(cfg: SupervisorProcessConfig, *,
         station: Callable[[SupervisorStateMachine], ScanTarget] | None = None,
         reference: Reference | None = None) -> int:
    """Run until SIGINT/SIGTERM. Setup errors (bus, OPC UA port, HMI) -> UserError.
    ``station``: no bus, the sequence scans what it builds around the machine
    (an in-process station), in real time. ``reference``: the profiles' reference
    positions, for the HMI's trend."""

    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    logging.getLogger("asyncua").setLevel(logging.ERROR)

    async def run(bus: can.BusABC | None) -> str:
        stop = asyncio.Event()
        aloop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            aloop.add_signal_handler(sig, stop.set)

        def ready(node: object, loop: ScanLoop, server: OpcUaLink | None) -> None:
            loops.append(loop)
            if cfg.sequence.bypass:
                log.warning("supervisor: INTERLOCKS BYPASSED: %s (a test's mutant: never on a "
                            "rig with people near it)", ", ".join(cfg.sequence.bypass))
            where = f"OPC UA on {server.endpoint}" if server is not None else "no OPC UA"
            on = "an in-process station" if bus is None else cfg.transport
            station_url = f" hmi={hmi_url[0]}" if hmi_url else ""
            print(f"READY supervisor scan={cfg.sequence.scan_s * 1e3:.0f}ms on={on} {where}"
                  f"{station_url}", flush=True)

        hmi_url: list[str] = []

        try:
            if station is not None:
                target = station(SupervisorStateMachine(cfg.sequence))
                await _serve_scans(cfg, target, stop, ready, reference, hmi_url.append)
                return f"state={target.machine.state.name}"
            assert bus is not None
            node = await serve(cfg, bus, stop, ready,
                               run_clock=None if faults is None else faults.clock,
                               reference=reference, hmi_ready=hmi_url.append,
                               gc_watch=gc_watch)
            if faults is not None:
                faults.event("stop", **bus_report(node.codec, bus), rejected=node.rejected,
                             refused_counter=node.refused_counter)
        except OSError as exc:
            raise UserError(f"cannot serve OPC UA on {cfg.opcua.endpoint}: "
                            f"{exc.strerror or exc}") from None
        return (f"state={node.machine.state.name} frames_in={node.frames_in} "
                f"rejected={node.rejected} refused_counter={node.refused_counter} "
                f"superseded={node.superseded} "
                f"ignored={node.ignored} frames_out={node.frames_out}")

    loops: list[ScanLoop] = []  # the scan loop, for its lateness in the STOPPED line
    if station is not None:
        summary = asyncio.run(run(None))
    else:

        # the PLC scan is a realtime loop too: next to SCHED_FIFO control loops a
        # normal-priority supervisor can go silent for seconds on a busy CPU
        bus_thread_priority(cfg.rt_priority)
        faults = load_for("supervisor", cfg.source, cfg.dbc)
        try:
            bus = open_bus(cfg.transport, faults=None if faults is None else faults.bus_config,
                           fault_clock=None if faults is None else faults.clock)
        except (can.CanError, ValueError) as exc:
            where = "" if cfg.transport in str(exc) else f" {cfg.transport!r}"  # said once
            raise UserError(f"cannot open the bus{where}: {exc}") from None
        log.info("supervisor: scan loop under %s", realtime_priority(cfg.rt_priority))
        gc_watch = GcWatch()  # started by the scanning (_serve_scans)
        watch = Stopwatch()
        try:
            summary = asyncio.run(run(bus))
        finally:
            gc_watch.stop()
            bus.shutdown()
            if faults is not None:
                faults.close()
        wall_s, cpu_s = watch.elapsed()
        for pause in gc_watch.long_pauses:  # which phase of the run allocated
            log.warning("supervisor: GC pause %.1f ms at %.2f s (generation %s, %s collected, "
                        "thread %s)", float(pause["pause_s"]) * 1e3, pause["at_s"],
                        pause["generation"], pause["collected"], pause["thread"])
        if loops:  # the last 2000 scans (20 s)
            tm = loops[0].timing()
            summary += "".join(f" scan_{k}_us={round(v * 1e6)}" for k, v in (
                ("p50", tm.scan_lateness_p50_s), ("p99", tm.scan_lateness_p99_s),
                ("max", tm.scan_lateness_max_s)) if math.isfinite(v))
            summary += f" missed_scans={tm.missed_scans}"
        summary += (f" gc_max_pause_us={round(gc_watch.max_pause_s * 1e6)}"
                    f" wall_ms={round(wall_s * 1e3)} cpu_ms={round(cpu_s * 1e3)}"
                    f" loop_cpu_ms={round(watch.thread_cpu_s() * 1e3)}")
    print(f"STOPPED supervisor {summary}", flush=True)
    return 0
