"""Fault scenario files: the run, timed fault events, expected outcomes.

A scenario is one TOML file, in the spirit of the stimulus/fault profiles of
commercial HIL tools::

    name = "delay-commands"                  # default: the file's stem
    description = "commands late by 2 +- 1 ms for 2 s"
    category = "bus"                         # bus | plant | process (for the matrix)

    [run]                                    # the experiment the faults hit
    scenario = "step"                        # sine | step | slope
    sync = "ladrc"                           # none | pid | ladrc
    clock = "realtime"                       # lockstep | realtime
    duration_s = 6.0                         # default: the scenario's own
    seed = 0                                 # plant noise and the fault draws
    supervisor = false                       # run the supervisor's sequence (realtime)
    command_timeout_s = 0.015                # the amplifiers' watchdog
    checks_off = []                          # controller checks off (mutants): finite,
                                             # own_ids, stale_latch, sample_age, device
    io_timeout_s = 0.1                       # the PLC I/O modules' watchdog (0: off)
    crc_check = true                         # every process's codec verifies CRC8
                                             # (false: a mutant's; logged loudly)
    counter_check = true                     # the receivers of PLC_DO, PLC_DI,
                                             # HB_CONTROLLER, CTRL_STATUS check their
                                             # counters (false: a mutant's)
    canopen = false                          # the rig as CANopen devices, the controller
                                             # their master; bus fault ids: COB-IDs

    [[fault]]                                # bus: a rule around one process's bus
    kind = "delay"
    process = "controller"                   # controller | emulator | supervisor
    direction = "send"                       # recv | send | both
    ids = ["DAC_CMD_AX1", "DAC_CMD_AX2"]     # DBC message names (or ids); default all
    start_s = 2.0                            # run time, s (0 = the scenario's start)
    end_s = 4.0                              # default: to the end
    delay_ms = 2.0
    jitter_ms = 1.0

    [[fault]]                                # plant: emulator.plant_faults
    kind = "sensor_bias"
    axis = 1
    start_s = 3.0
    bias_m = 0.002

    [[fault]]                                # process
    kind = "kill"                            # kill | stall | restart | duplicate_node |
                                             # command_stuck | law_nan (these two: axis)
    process = "controller"
    at_s = 3.0

    [[expect]]
    measure = "valves_centred_ms"            # see twinrig.faults.measure.MEASURES
    max = 30.0
    [[expect]]
    measure = "alarm_ms"
    alarm = "HEARTBEAT_CONTROLLER"
    max = 500.0
    [[expect]]
    measure = "supply_vented_ms"             # keys: axis (default both), bar (default 10)
    bar = 10.0
    max = 300.0
    [[expect]]
    measure = "plant_faults_applied"
    equals = 1
    precondition = true                      # the run as intended, not a pass criterion:
                                             # unmet, the scenario is INVALID

    [mutant]                                 # the same run with its protection off
    link = "the amplifiers' watchdog"        # what is switched off (for the matrix)
    command_timeout_s = 10.0                 # any [run] key: sync, command_timeout_s, ...
    bypass = ["HEARTBEAT_CONTROLLER"]        # supervisor interlocks switched off

A mutant shows that the expectations can fail: ``twinrig faults --mutants``
runs it after the scenario, and it must FAIL (it is "caught"); a mutant that
passes marks the scenario weak: its expectations do not depend on the link.

Bus kinds and their keys (all with process, direction, ids, start_s, end_s):
``drop`` (p), ``burst`` (Gilbert-Elliott: p_good_to_bad, p_bad_to_good,
loss_good, loss_bad), ``delay`` (delay_ms, jitter_ms), ``duplicate`` (p),
``reorder`` (p), ``corrupt`` (p: one bit flipped), ``freeze`` (repeat the
last frame of each id), ``silence`` (bus-off), ``garbage`` (p: a random frame
before a received one), ``forge`` (one frame of each id of ``ids``, default every
message of the DBC, of the id's own length and random data, one every
``spacing_ms`` (100) from ``start_s``; ``valid_crc = true``: its CRC-8 made right;
the same frames, seeded by the scenario's seed, on every process given the rule:
:class:`bus.faults.Forge`), ``babble`` (a babbling node: ``babble_id``, default
0; ``load`` of the bus, default 1; ``queue``, the sender's transmit queue,
default 10 frames: frames with a higher id wait for the bus or are lost,
:class:`bus.faults.Babble`; realtime only; put it on the ``send`` side of
every process, where the frames wait). Process kinds: ``kill`` (SIGKILL at ``at_s``),
``stall`` (the controller's loop blocked for ``ms`` at ``at_s``), ``restart``
(SIGKILL at ``at_s``, a fresh process ``down_s`` later: the controller, in
``<out>/restarted/``, or the emulator, its logs, trace and plant log in
``<out>/restarted_emulator/``), ``duplicate_node`` (a second controller started
at ``at_s`` on the same bus, in ``<out>/duplicate/``, killed at the end: a
node left over), and inside the controller's loop (``axis``, ``at_s``; the
frames stay valid, the amplifiers' watchdog fed): ``command_stuck`` (the
axis' command frozen at its value at ``at_s``) and ``law_nan`` (the law's
output for the axis NaN from ``at_s`` on). Every other kind is a plant fault,
checked by :mod:`emulator.plant_faults`.

``[run] checks_off`` (a mutant's key) switches controller checks off, read
from the fault spec, never from a deployment's config: ``finite`` (a
non-finite law output is ``FAULT_LAW``), ``own_ids`` (frames of its own ids
from the bus are ``FAULT_OWN_IDS``), ``stale_latch`` (``FAULT_STALE`` holds
for the rest of the run).

Times are run times: 0 is the controller's period 0 (after the supervisor's
sequence, if any); the emulator and the controller both count it from the
scenario's first command, so a fault lands on the same period in both
clocks; the supervisor from the controller's first status frame (its period
counter), so its bus faults are in run time too (nothing before: its start
sequence runs fault-free). Lockstep runs are deterministic (seeded draws on virtual time);
delays, stalls and kills need the wall clock and so ``clock = "realtime"``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from bus.codec import Codec
from emulator.plant_faults import PlantFaultError, parse_fault
from paper.names import PLANTS
from runtime.faults import CONTROLLER_CHECKS
from runtime.output import read_toml
from supervisor.interlocks import BY_NAME
from twinrig.faults.expectation import Expectation, ScenarioError
from twinrig.faults.measure import check_expectation

BUS_KINDS: Mapping[str, tuple[str, ...]] = {
    "drop": ("p",),
    "burst": ("p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad"),
    "delay": ("delay_ms", "jitter_ms"),
    "duplicate": ("p",),
    "reorder": ("p",),
    "corrupt": ("p",),
    "freeze": (),
    "silence": (),
    "garbage": ("p",),
    "forge": ("spacing_ms", "valid_crc"),
    "babble": ("babble_id", "load", "queue"),
}
PROCESS_KINDS: Mapping[str, tuple[str, ...]] = {
    "kill": ("at_s",),
    "stall": ("at_s", "ms"),
    "restart": ("at_s", "down_s"),
    "command_stuck": ("at_s", "axis"),
    "law_nan": ("at_s", "axis"),
    "duplicate_node": ("at_s",),
}
#: Process kinds injected inside the controller's loop (runtime.faults.CommandFault).
COMMAND_KINDS = ("command_stuck", "law_nan")
INTERLOCK_NAMES = tuple(BY_NAME)
BUS_COMMON = ("kind", "process", "direction", "ids", "start_s", "end_s")
PROCESSES = ("controller", "emulator", "supervisor")
DIRECTIONS = ("recv", "send", "both")
CATEGORIES = ("bus", "plant", "process")
SCENARIOS = ("sine", "step", "slope")
SYNCS = ("none", "pid", "ladrc")
CLOCKS = ("lockstep", "realtime")
#: Measures of the supervisor's event log (absent, so missing, without the supervisor).
SUPERVISOR_MEASURES = ("alarm_ms", "supervisor_state", "supervisor_alarms")
#: Kinds that only make sense on the wall clock.
REALTIME_ONLY = ("delay", "babble", "kill", "stall", "restart", "duplicate_node")


@dataclass(frozen=True)
class RunSpec:
    scenario: str = "step"
    sync: str = "ladrc"
    params: str = "tuned"
    clock: str = "lockstep"
    duration_s: float = 0.0
    seed: int = 0
    supervisor: bool = False
    command_timeout_s: float = 0.015
    plant: str = "physics"
    #: The controller's checks switched off (a mutant's: runtime.faults.CONTROLLER_CHECKS).
    checks_off: tuple[str, ...] = ()
    crc_check: bool = True
    counter_check: bool = True
    io_timeout_s: float = 0.1
    canopen: bool = False
    """The rig as CANopen devices, the controller their master (``[canopen] enabled``)."""


@dataclass(frozen=True)
class BusFault:
    kind: str
    process: str
    direction: str
    ids: tuple[str | int, ...] | None
    start_s: float
    end_s: float
    params: Mapping[str, float]


@dataclass(frozen=True)
class ProcessFault:
    kind: str
    process: str
    at_s: float
    ms: float = 0.0
    down_s: float = 0.0
    axis: int = 0


@dataclass(frozen=True)
class Mutant:
    """The scenario's run with its protecting link switched off."""

    link: str
    run: RunSpec
    bypass: tuple[str, ...] = ()


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    category: str
    source: str
    run: RunSpec
    bus: tuple[BusFault, ...] = ()
    plant: tuple[Mapping[str, Any], ...] = ()
    process: tuple[ProcessFault, ...] = ()
    expect: tuple[Expectation, ...] = ()
    mutant: Mutant | None = None
    #: Supervisor interlocks switched off in this run (a mutant's).
    bypass: tuple[str, ...] = ()

    def mutated(self) -> Scenario:
        """This scenario as its mutant runs it (ValueError without a [mutant])."""
        if self.mutant is None:
            raise ValueError(f"{self.name} has no [mutant]")
        return replace(self, name=f"{self.name} (mutant)", run=self.mutant.run,
                       bypass=self.mutant.bypass, mutant=None)

    @property
    def first_fault_s(self) -> float:
        """The run time of the first fault event (the origin of ``*_ms`` measures)."""
        times = [b.start_s for b in self.bus] + [p.at_s for p in self.process] + [
            float(p.get("start_s", 0.0)) for p in self.plant]
        return min(times) if times else 0.0

    def fault_text(self) -> str:
        """The faults in a few words, for the matrix."""
        out = []
        for b in self.bus:
            end = "" if math.isinf(b.end_s) else f"-{b.end_s:g}"
            out.append(f"{b.kind} {b.process} {b.direction} {b.start_s:g}{end} s")
        for p in self.plant:
            axis = f" ax{p['axis']}" if "axis" in p else ""
            out.append(f"{p['kind']}{axis} {float(p.get('start_s', 0.0)):g} s")
        for q in self.process:
            axis = f" ax{q.axis}" if q.axis else ""
            out.append(f"{q.kind} {q.process}{axis} {q.at_s:g} s")
        return "; ".join(out)

    def to_process_spec(self) -> dict[str, Any]:
        """What the processes read (JSON): their bus rules, the plant faults, stalls."""
        return {
            "seed": self.run.seed,
            "bus": [
                {"kind": b.kind, "process": b.process, "direction": b.direction,
                 "ids": None if b.ids is None else list(b.ids), "start_s": b.start_s,
                 "end_s": None if math.isinf(b.end_s) else b.end_s, **b.params}
                for b in self.bus],
            "plant": [dict(p) for p in self.plant],
            "stall": [{"at_s": q.at_s, "ms": q.ms} for q in self.process if q.kind == "stall"],
            "command": [{"kind": q.kind, "axis": q.axis, "at_s": q.at_s} for q in self.process
                        if q.kind in COMMAND_KINDS],
            "checks_off": list(self.run.checks_off),
        }


# --------------------------------------------------------------------------- loading


def load_scenario(path: str | Path) -> Scenario:
    p = Path(path)
    raw = read_toml(p, "scenario file", ScenarioError)
    return parse_scenario(raw, str(p), default_name=p.stem)


def parse_scenario(raw: Mapping[str, Any], src: str = "<scenario>",
                   default_name: str = "scenario") -> Scenario:
    _keys(src, "the file", raw, ("name", "description", "category", "run", "fault", "expect",
                                 "mutant"))
    run_table = _table(src, raw, "run")
    run = _run(src, run_table)
    mutant = _mutant(src, raw["mutant"], run_table, run) if "mutant" in raw else None
    faults = raw.get("fault", [])
    if not isinstance(faults, list):
        raise ScenarioError(f"{src}: 'fault' must be an array of tables ([[fault]])")
    bus: list[BusFault] = []
    plant: list[Mapping[str, Any]] = []
    process: list[ProcessFault] = []
    for i, f in enumerate(faults, 1):
        where = f"{src}: fault {i}"
        if not isinstance(f, dict) or "kind" not in f:
            raise ScenarioError(f"{where}: each [[fault]] needs a kind")
        kind = f["kind"]
        if kind in REALTIME_ONLY and run.clock != "realtime":
            raise ScenarioError(f"{where}: kind {kind!r} needs [run] clock = \"realtime\" "
                                f"(it acts on the wall clock)")
        if kind in BUS_KINDS:
            bus.append(_bus(where, f))
            start = bus[-1].start_s
        elif kind in PROCESS_KINDS:
            process.append(_process(where, f, run))
            start = process[-1].at_s
        else:
            _check_plant(where, f)
            plant.append(dict(f))
            start = float(f.get("start_s", 0.0))
        if run.duration_s and start >= run.duration_s:
            raise ScenarioError(f"{where}: it starts at {start:g} s, after the run's end "
                                f"({run.duration_s:g} s)")
        if kind not in BUS_KINDS and kind not in PROCESS_KINDS:
            continue
        who = bus[-1].process if kind in BUS_KINDS else process[-1].process
        if who == "supervisor" and not run.supervisor:
            raise ScenarioError(f"{where}: a fault of the supervisor (process = \"supervisor\") "
                                f"needs [run] supervisor = true")
    if run.supervisor and run.clock != "realtime":
        raise ScenarioError(f"{src}: [run] supervisor = true needs clock = \"realtime\" "
                            f"(the supervisor scans on the wall clock)")
    expects = raw.get("expect", [])
    if not isinstance(expects, list) or not expects:
        raise ScenarioError(f"{src}: a scenario needs at least one [[expect]]")
    parsed = []
    for i, e in enumerate(expects, 1):
        exp = _expect(f"{src}: expect {i}", e)
        check_expectation(f"{src}: expect {i}", exp)
        if exp.measure in SUPERVISOR_MEASURES and not run.supervisor:
            raise ScenarioError(f"{src}: expect {i}: {exp.measure} is measured from the "
                                f"supervisor's log: it needs [run] supervisor = true")
        parsed.append(exp)
    category = raw.get("category", "process" if process else "plant" if plant else "bus")
    if category not in CATEGORIES:
        raise ScenarioError(f"{src}: category must be one of {', '.join(CATEGORIES)}, "
                            f"got {category!r}")
    return Scenario(name=str(raw.get("name", default_name)),
                    description=str(raw.get("description", "")), category=category, source=src,
                    run=run, bus=tuple(bus), plant=tuple(plant), process=tuple(process),
                    expect=tuple(parsed), mutant=mutant)


def _mutant(src: str, m: Any, run_table: Mapping[str, Any], run: RunSpec) -> Mutant:
    where = f"{src}: [mutant]"
    if not isinstance(m, dict):
        raise ScenarioError(f"{where} must be a table")
    link = m.get("link")
    if not isinstance(link, str) or not link:
        raise ScenarioError(f"{where}: link = \"<what is switched off>\" is required")
    bypass = m.get("bypass", [])
    if not (isinstance(bypass, list) and all(isinstance(n, str) for n in bypass)):
        raise ScenarioError(f"{where}: bypass must be a list of interlock names")
    bad = [n for n in bypass if n not in INTERLOCK_NAMES]
    if bad:
        raise ScenarioError(f"{where}: unknown interlocks {bad} (valid: "
                            f"{', '.join(INTERLOCK_NAMES)})")
    if bypass and not run.supervisor:
        raise ScenarioError(f"{where}: bypass needs [run] supervisor = true")
    changes = {k: v for k, v in m.items() if k not in ("link", "bypass")}
    for key in ("clock", "supervisor", "scenario", "duration_s", "seed", "plant"):
        if key in changes:  # the same run, one link less: not another experiment
            raise ScenarioError(f"{where}: {key} cannot change in a mutant")
    mutated = _run(where.replace(": [mutant]", ""), {**run_table, **changes})
    if mutated == run and not bypass:
        raise ScenarioError(f"{where}: it changes nothing")
    return Mutant(link=link, run=mutated, bypass=tuple(bypass))


def _keys(src: str, where: str, table: Mapping[str, Any], allowed: tuple[str, ...]) -> None:
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ScenarioError(f"{src}: unknown key{'s' if len(unknown) > 1 else ''} in {where}: "
                            f"{', '.join(unknown)} (valid: {', '.join(allowed)})")


def _table(src: str, raw: Mapping[str, Any], name: str) -> Mapping[str, Any]:
    t = raw.get(name, {})
    if not isinstance(t, dict):
        raise ScenarioError(f"{src}: [{name}] must be a table")
    return t


def _number(where: str, key: str, v: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{where}: {key} must be a number, got {v!r}")
    if not lo <= v <= hi:
        raise ScenarioError(f"{where}: {key} must be within [{lo:g}, {hi:g}], got {v!r}")
    return float(v)


def _integer(where: str, key: str, v: Any, lo: int, hi: int) -> float:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ScenarioError(f"{where}: {key} must be an integer, got {v!r}")
    if not lo <= v <= hi:
        raise ScenarioError(f"{where}: {key} must be within [{lo}, {hi}], got {v!r}")
    return float(v)


def _choice(where: str, key: str, v: Any, choices: tuple[str, ...]) -> str:
    if v not in choices:
        raise ScenarioError(f"{where}: {key} must be one of {', '.join(choices)}, got {v!r}")
    return str(v)


def _run(src: str, t: Mapping[str, Any]) -> RunSpec:
    where = f"{src}: [run]"
    _keys(src, "[run]", t, ("scenario", "sync", "params", "clock", "duration_s", "seed",
                            "supervisor", "command_timeout_s", "plant", "checks_off",
                            "crc_check", "counter_check", "io_timeout_s", "canopen"))
    d = RunSpec()
    seed = t.get("seed", d.seed)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{where}: seed must be an integer >= 0, got {seed!r}")
    off = t.get("checks_off", list(d.checks_off))
    if not (isinstance(off, list) and all(isinstance(c, str) for c in off)):
        raise ScenarioError(f"{where}: checks_off must be a list of the controller's checks "
                            f"({', '.join(CONTROLLER_CHECKS)})")
    bad = [c for c in off if c not in CONTROLLER_CHECKS]
    if bad:
        raise ScenarioError(f"{where}: checks_off: unknown checks {bad} (valid: "
                            f"{', '.join(CONTROLLER_CHECKS)})")
    sup = t.get("supervisor", d.supervisor)
    if not isinstance(sup, bool):
        raise ScenarioError(f"{where}: supervisor must be true or false, got {sup!r}")
    crc_check = t.get("crc_check", d.crc_check)
    if not isinstance(crc_check, bool):
        raise ScenarioError(f"{where}: crc_check must be true or false, got {crc_check!r}")
    counter_check = t.get("counter_check", d.counter_check)
    if not isinstance(counter_check, bool):
        raise ScenarioError(f"{where}: counter_check must be true or false, "
                            f"got {counter_check!r}")
    canopen = t.get("canopen", d.canopen)
    if not isinstance(canopen, bool):
        raise ScenarioError(f"{where}: canopen must be true or false, got {canopen!r}")
    return RunSpec(
        scenario=_choice(where, "scenario", t.get("scenario", d.scenario), SCENARIOS),
        sync=_choice(where, "sync", t.get("sync", d.sync), SYNCS),
        params=_choice(where, "params", t.get("params", d.params), ("paper", "tuned")),
        clock=_choice(where, "clock", t.get("clock", d.clock), CLOCKS),
        duration_s=_number(where, "duration_s", t.get("duration_s", d.duration_s), 0.0, 600.0),
        seed=seed, supervisor=sup,
        command_timeout_s=_number(where, "command_timeout_s",
                                  t.get("command_timeout_s", d.command_timeout_s), 0.001, 10.0),
        plant=_choice(where, "plant", t.get("plant", d.plant), PLANTS),
        checks_off=tuple(off),
        crc_check=crc_check,
        counter_check=counter_check,
        io_timeout_s=_number(where, "io_timeout_s", t.get("io_timeout_s", d.io_timeout_s),
                             0.0, 10.0),
        canopen=canopen,
    )


def _bus(where: str, f: Mapping[str, Any]) -> BusFault:
    kind = f["kind"]
    allowed = BUS_COMMON + BUS_KINDS[kind]
    _keys(where.split(": ")[0], where.split(": ", 1)[1] + f" ({kind})", f, allowed)
    if "process" not in f:
        raise ScenarioError(f"{where}: a bus fault needs process (whose bus: "
                            f"{', '.join(PROCESSES)})")
    process = _choice(where, "process", f["process"], PROCESSES)
    direction = _choice(where, "direction", f.get("direction", "recv"), DIRECTIONS)
    ids = f.get("ids")
    if ids is not None:
        if not isinstance(ids, list) or not ids or not all(
                isinstance(i, (str, int)) and not isinstance(i, bool) for i in ids):
            raise ScenarioError(f"{where}: ids must be a non-empty list of DBC message names "
                                f"or frame ids")

        codec = Codec()
        for i in ids:
            if isinstance(i, str):
                try:
                    codec.frame_id(i)
                except KeyError:
                    raise ScenarioError(f"{where}: ids: {i!r} is not a message of the "
                                        f"DBC") from None
            elif not 0 <= i < 1 << 29:
                raise ScenarioError(f"{where}: ids: {i!r} is not a CAN id")
        ids = tuple(ids)
    start = _number(where, "start_s", f.get("start_s", 0.0), 0.0)
    end = _number(where, "end_s", f["end_s"], 0.0) if "end_s" in f else math.inf
    if not start < end:
        raise ScenarioError(f"{where}: end_s must be after start_s")
    params: dict[str, float] = {}
    for key in BUS_KINDS[kind]:
        if key in ("delay_ms", "jitter_ms"):
            params[key] = _number(where, key, f.get(key, 0.0), 0.0, 10_000.0)
        elif key == "spacing_ms":
            params[key] = _number(where, key, f.get(key, 100.0), 0.0, 10_000.0)
        elif key == "valid_crc":
            v = f.get(key, False)
            if not isinstance(v, bool):
                raise ScenarioError(f"{where}: valid_crc must be true or false, got {v!r}")
            params[key] = float(v)
        elif key == "babble_id":
            params[key] = _integer(where, key, f.get(key, 0), 0, (1 << 11) - 1)
        elif key == "queue":
            params[key] = _integer(where, key, f.get(key, 10), 1, 10_000)
        elif key == "load":
            params[key] = _number(where, key, f.get(key, 1.0), 0.0, 1.0)
            if params[key] == 0.0:
                raise ScenarioError(f"{where}: load must be in (0, 1]")
        elif key in f or key == "p":
            params[key] = _number(where, key, f.get(key, 1.0), 0.0, 1.0)
    if kind == "delay" and params["delay_ms"] == 0.0 and params["jitter_ms"] == 0.0:
        raise ScenarioError(f"{where}: a delay needs delay_ms or jitter_ms > 0")
    if kind == "burst" and "p_good_to_bad" not in f:
        raise ScenarioError(f"{where}: burst needs p_good_to_bad (and p_bad_to_good)")
    return BusFault(kind, process, direction, ids, start, end, params)


def _process(where: str, f: Mapping[str, Any], run: RunSpec) -> ProcessFault:
    kind = f["kind"]
    _keys(where.split(": ")[0], where.split(": ", 1)[1] + f" ({kind})", f,
          ("kind", "process", *PROCESS_KINDS[kind]))
    process = _choice(where, "process", f.get("process", "controller"), PROCESSES)
    if kind in ("stall", *COMMAND_KINDS, "duplicate_node") and process != "controller":
        raise ScenarioError(f"{where}: process: {kind} is of the controller, got {process!r}")
    if kind == "restart" and process not in ("controller", "emulator"):
        raise ScenarioError(f"{where}: restart is supported for the controller and the emulator")
    axis = 0
    if kind in COMMAND_KINDS:
        if f.get("axis") not in (1, 2):
            raise ScenarioError(f"{where}: {kind} needs axis = 1 or 2, got {f.get('axis')!r}")
        axis = int(f["axis"])
    if "at_s" not in f:
        raise ScenarioError(f"{where}: {kind} needs at_s")
    at = _number(where, "at_s", f["at_s"], 0.0)
    ms = _number(where, "ms", f.get("ms", 0.0), 0.0, 10_000.0)
    if kind == "stall" and ms <= 0.0:
        raise ScenarioError(f"{where}: stall needs ms > 0")
    down = _number(where, "down_s", f.get("down_s", 0.5), 0.0, 60.0)
    if run.duration_s and at >= run.duration_s:
        raise ScenarioError(f"{where}: at_s {at:g} is after the run's end "
                            f"({run.duration_s:g} s)")
    return ProcessFault(kind, process, at, ms, down, axis)


def _check_plant(where: str, entry: Mapping[str, Any]) -> None:
    """One plant fault, checked by emulator.plant_faults (its message names the key)."""

    try:
        parse_fault(dict(entry), where)
    except PlantFaultError as exc:
        kinds = ", ".join([*BUS_KINDS, *PROCESS_KINDS])
        raise ScenarioError(f"{exc} (bus and process kinds: {kinds})") from None


def _expect(where: str, e: Any) -> Expectation:
    if not isinstance(e, dict) or "measure" not in e:
        raise ScenarioError(f"{where}: each [[expect]] needs a measure")
    _keys(where.split(": ")[0], where.split(": ", 1)[1], e,
          ("measure", "max", "min", "equals", "window_s", "alarm", "axis", "bar",
           "precondition"))
    window = e.get("window_s")
    if window is not None:
        if (not isinstance(window, list) or len(window) != 2
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                           for v in window)
                or not window[0] < window[1]):
            raise ScenarioError(f"{where}: window_s must be [from_s, to_s] with from < to")
        window = (float(window[0]), float(window[1]))
    lo = _number(where, "min", e["min"]) if "min" in e else None
    hi = _number(where, "max", e["max"]) if "max" in e else None
    if lo is None and hi is None and "equals" not in e:
        raise ScenarioError(f"{where}: give max, min or equals")
    axis = e.get("axis")
    if axis is not None and axis not in (1, 2):
        raise ScenarioError(f"{where}: axis must be 1 or 2, got {axis!r}")
    alarm = e.get("alarm")
    if isinstance(alarm, list) and alarm and all(isinstance(a, str) for a in alarm):
        alarm = " or ".join(alarm)   # the first of these latched (alarms that race)
    elif alarm is not None and not isinstance(alarm, str):
        raise ScenarioError(f"{where}: alarm must be an alarm name or a list of them")
    bar = _number(where, "bar", e["bar"], 0.0, 1000.0) if "bar" in e else None
    if bar is not None and bar <= 0.0:
        raise ScenarioError(f"{where}: bar must be > 0, got {bar!r}")
    pre = e.get("precondition", False)
    if not isinstance(pre, bool):
        raise ScenarioError(f"{where}: precondition must be true or false, got {pre!r}")
    return Expectation(measure=str(e["measure"]), max=hi, min=lo, equals=e.get("equals"),
                       window_s=window, alarm=alarm, axis=axis, bar=bar, precondition=pre)


@dataclass
class ScenarioSet:
    """The shipped scenarios (``twinrig/faults/scenarios/*.toml``), by name."""

    folder: Path = field(default_factory=lambda: Path(__file__).parent / "scenarios")

    def paths(self) -> list[Path]:
        return sorted(self.folder.glob("*.toml"))

    def names(self) -> list[str]:
        return [p.stem for p in self.paths()]

    def find(self, name_or_path: str) -> Path:
        p = Path(name_or_path)
        if p.suffix == ".toml" or p.exists():
            return p
        cand = self.folder / f"{name_or_path}.toml"
        if cand.exists():
            return cand
        raise ScenarioError(f"no scenario {name_or_path!r}: give a .toml file or one of "
                            f"{', '.join(self.names())}")
