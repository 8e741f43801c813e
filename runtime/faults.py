"""A process's part of a fault scenario: wrapped bus, plant faults, stalls, event log.

The runner (:mod:`twinrig.faults.runner`) writes the run's deployment config
with a ``[faults]`` table::

    [faults]
    spec = "faults.json"        # Scenario.to_process_spec(), relative to the config
    events_dir = "."            # where events_<process>.jsonl go

and every process that reads that config (``twinrig emulator``, ``twinrig
controller``, ``twinrig supervisor``) calls :func:`load_for` with its name:

- ``bus_config``: its rules as a :class:`bus.faults.FaultConfig` (DBC message
  names resolved to ids), for ``open_bus(url, faults=..., fault_clock=clock)``;
- ``clock``: a :class:`RunClock`, -inf until the process knows where the run's
  period 0 is (:meth:`RunClock.anchor`), then run seconds;
- ``plant``: the emulator's plant faults, built by the ``plant`` factory the
  emulator passes (:meth:`emulator.fault_schedule.PlantFaultSchedule.from_mapping`:
  this package knows no plant);
- ``stalls``: the controller's blocked-loop events;
- ``commands``: faults inside the controller's loop (:class:`CommandFault`:
  a command stuck at its value, the law's output NaN);
- ``checks_off``: the controller's checks a mutant switches off
  (``CONTROLLER_CHECKS``; only a fault run can, never a deployment's config);
- ``events``: an :class:`EventLog`; every process ends it with a ``stop``
  event carrying :func:`bus_report` (its codec's counters, what the injectors
  did to the frames it received), so a scenario can set the rejects beside
  the corruptions.

Without a ``[faults]`` table nothing changes: no wrapper, no log.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from bus.codec import Codec
from bus.faults import (
    Babble,
    BurstLoss,
    Corrupt,
    Delay,
    Duplicate,
    FaultConfig,
    FaultRule,
    FaultyBus,
    Forge,
    Freeze,
    Garbage,
    Reorder,
    Silence,
    counts_dict,
)

PROCESS_SEED = {"controller": 1, "emulator": 2, "supervisor": 3}


class RunClock:
    """Seconds of run time on ``source``: -inf until :meth:`anchor`."""

    def __init__(self, source: Callable[[], float] = time.monotonic) -> None:
        self.source = source
        self.offset: float | None = None

    def anchor(self, run_t_now: float) -> bool:
        """Run time is ``run_t_now`` now (once; later calls do nothing); True if anchored now."""
        if self.offset is not None:
            return False
        self.offset = self.source() - run_t_now
        return True

    @property
    def anchored(self) -> bool:
        return self.offset is not None

    def __call__(self) -> float:
        return -math.inf if self.offset is None else self.source() - self.offset


class EventLog:
    """JSON lines, one per event, flushed at once (a kill -9 loses none written)."""

    def __init__(self, path: Path, process: str, clock: RunClock | None = None) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.process = process
        self.clock = clock
        self._fh: IO[str] = path.open("a", buffering=1)

    def write(self, event: str, **fields: Any) -> None:
        if self._fh.closed:
            return
        rec: dict[str, Any] = {"wall_s": time.time(), "process": self.process, "event": event}
        if self.clock is not None and self.clock.anchored:
            rec["t_run_s"] = round(self.clock(), 6)
        rec.update(fields)
        self._fh.write(json.dumps(rec) + "\n")
        self._fh.flush()  # in the kernel's page cache: a kill -9 of this process loses nothing

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def read_events(path: Path) -> list[dict[str, Any]]:
    """The events of a log; a torn last line (killed mid-write) is skipped."""
    out: list[dict[str, Any]] = []
    try:
        text = path.read_text()
    except FileNotFoundError:
        return out
    for line in text.splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


@dataclass
class Stall:
    at_s: float
    ms: float
    done: bool = False


#: The controller's checks a fault scenario's mutant may switch off (``checks_off``):
#: the finite check of the law's output, the check for another node sending the
#: controller's ids, the latch of the stale-samples fault, the samples' age
#: limit (late or frozen samples then count as fresh).
CONTROLLER_CHECKS = ("finite", "own_ids", "stale_latch", "sample_age", "device")
COMMAND_KINDS = ("command_stuck", "law_nan")


@dataclass
class CommandFault:
    """A fault inside the controller's loop on ``axis`` from run time ``at_s`` on:

    - ``command_stuck``: the axis' command frozen at its value of the first period
      at or after ``at_s`` (a stale output variable, a stuck DAC code); the frames
      stay valid (sequence counter, CRC), so the amplifier's watchdog stays fed;
    - ``law_nan``: the law's output for the axis NaN (a numeric blow-up).

    Pure: :meth:`apply` maps one period's (v1, v2) at run time ``t_s``."""

    kind: str
    axis: int
    at_s: float
    held_v: float | None = None
    _on: bool = False

    def __post_init__(self) -> None:
        if self.kind not in COMMAND_KINDS:
            raise ValueError(f"CommandFault.kind must be one of {', '.join(COMMAND_KINDS)}, "
                             f"got {self.kind!r}")
        if self.axis not in (1, 2):
            raise ValueError(f"CommandFault.axis must be 1 or 2, got {self.axis!r}")

    @property
    def on(self) -> bool:
        return self._on

    def apply(self, t_s: float, v1: float, v2: float) -> tuple[float, float]:
        if t_s < self.at_s:
            return v1, v2
        self._on = True
        v = [v1, v2]
        if self.kind == "law_nan":
            v[self.axis - 1] = math.nan
        else:
            if self.held_v is None:
                self.held_v = v[self.axis - 1]
            v[self.axis - 1] = self.held_v
        return v[0], v[1]


@dataclass
class ProcessFaults:
    process: str
    clock: RunClock
    bus_config: FaultConfig | None = None
    plant: Any = None  # emulator.fault_schedule.PlantFaultSchedule
    stalls: list[Stall] = field(default_factory=list)
    commands: list[CommandFault] = field(default_factory=list)
    checks_off: frozenset[str] = frozenset()
    events: EventLog | None = None

    def event(self, name: str, **fields: Any) -> None:
        if self.events is not None:
            self.events.write(name, **fields)

    def due_stall(self) -> Stall | None:
        """The first stall due now (marked done)."""
        t = self.clock()
        for s in self.stalls:
            if not s.done and t >= s.at_s:
                s.done = True
                return s
        return None

    def law_output(self, t_s: float, v1: float, v2: float) -> tuple[float, float]:
        """The law's output through the ``law_nan`` faults."""
        return self._through("law_nan", t_s, v1, v2)

    def command_output(self, t_s: float, v1: float, v2: float) -> tuple[float, float]:
        """The period's command through the ``command_stuck`` faults."""
        return self._through("command_stuck", t_s, v1, v2)

    def _through(self, kind: str, t_s: float, v1: float, v2: float) -> tuple[float, float]:
        for f in self.commands:
            if f.kind == kind:
                was_on = f.on
                v1, v2 = f.apply(t_s, v1, v2)
                if f.on and not was_on:  # the fault applied: the run as intended
                    self.event("command_fault_on", kind=kind, axis=f.axis,
                               v=[v1, v2] if kind == "command_stuck" else None)
        return v1, v2

    def close(self) -> None:
        if self.events is not None:
            self.events.close()


def faults_table(source: str) -> Mapping[str, Any] | None:
    """The ``[faults]`` table of a config file (None: no file or no table)."""
    if source in ("", "defaults"):
        return None
    try:
        with Path(source).open("rb") as fh:
            table = tomllib.load(fh).get("faults")
    except (OSError, tomllib.TOMLDecodeError):
        return None  # the config loader has reported it already
    return table if isinstance(table, dict) else None


def load_for(process: str, source: str, dbc: str | None = None,
             clock_source: Callable[[], float] = time.monotonic,
             plant: Callable[[list[Any], int], Any] | None = None) -> ProcessFaults | None:
    """``process``'s part of the run's faults, from the config file ``source``;
    ``plant(entries, seed)`` builds the plant faults (the emulator's)."""
    table = faults_table(source)
    if table is None:
        return None
    base = Path(source).resolve().parent
    spec_path = base / str(table.get("spec", "faults.json"))
    spec: dict[str, Any] = json.loads(spec_path.read_text())
    clock = RunClock(clock_source)
    seed = int(spec.get("seed", 0)) * 10 + PROCESS_SEED[process]
    rules = [rule_for(b, dbc, int(spec.get("seed", 0)))
             for b in spec.get("bus", []) if b["process"] == process]
    pf = ProcessFaults(process, clock,
                       bus_config=FaultConfig(seed=seed, rules=tuple(rules)) if rules else None)
    if plant is not None and spec.get("plant"):
        pf.plant = plant(spec["plant"], seed)
    if process == "controller":
        pf.stalls = [Stall(float(s["at_s"]), float(s["ms"])) for s in spec.get("stall", [])]
        pf.commands = [CommandFault(str(c["kind"]), int(c["axis"]), float(c["at_s"]))
                       for c in spec.get("command", [])]
        pf.checks_off = frozenset(str(c) for c in spec.get("checks_off", []))
    events_dir = base / str(table.get("events_dir", "."))
    pf.events = EventLog(events_dir / f"events_{process}.jsonl", process, clock)
    pf.event("start", pid=os.getpid(), rules=len(rules))
    return pf


def bus_report(codec: Codec, bus: object) -> dict[str, Any]:
    """A ``stop`` event's account of one process's bus: its codec's non-zero
    counters (``bad_checksum``: frames rejected for their CRC) and what the
    fault injectors did to the frames it received (``faults_rx``; {} on a bus
    without injectors)."""
    stats = {k: v for k, v in dataclasses.asdict(codec.stats).items() if v}
    rx = counts_dict(bus.counts_rx) if isinstance(bus, FaultyBus) else {}
    return {"codec": stats, "faults_rx": rx}


def rule_for(b: Mapping[str, Any], dbc: str | None = None, seed: int = 0) -> FaultRule:
    """One bus fault of the spec as a :mod:`bus.faults` rule (``seed``: the scenario's,
    the same for every process: what a ``forge`` rule's frames are drawn from)."""

    ids: frozenset[int] | None = None
    if b.get("ids"):
        codec = Codec(dbc) if dbc else Codec()
        ids = frozenset(codec.frame_id(i) if isinstance(i, str) else int(i) for i in b["ids"])
    end = math.inf if b.get("end_s") is None else float(b["end_s"])
    common: dict[str, Any] = {"direction": b["direction"], "ids": ids,
                              "t0_s": float(b["start_s"]), "t1_s": end}
    kind = b["kind"]
    p = float(b.get("p", 1.0))
    if kind == "drop":
        return BurstLoss(**common, p_good_to_bad=0.0, loss_good=p)
    if kind == "burst":
        return BurstLoss(**common, p_good_to_bad=float(b["p_good_to_bad"]),
                         p_bad_to_good=float(b.get("p_bad_to_good", 1.0)),
                         loss_good=float(b.get("loss_good", 0.0)),
                         loss_bad=float(b.get("loss_bad", 1.0)))
    if kind == "delay":
        return Delay(**common, delay_s=float(b.get("delay_ms", 0.0)) / 1e3,
                     jitter_s=float(b.get("jitter_ms", 0.0)) / 1e3)
    simple: dict[str, type] = {"duplicate": Duplicate, "reorder": Reorder, "corrupt": Corrupt,
                               "garbage": Garbage}
    if kind in simple:
        return simple[kind](**common, p=p)  # type: ignore[no-any-return]
    if kind == "freeze":
        return Freeze(**common)
    if kind == "silence":
        return Silence(**common)
    if kind == "forge":
        codec = Codec(dbc) if dbc else Codec()
        names = [codec.name_of(i) if isinstance(i, int) else i for i in (b.get("ids") or ())] \
            or list(codec.message_names)
        frames = []
        for name in names:
            if name is None:
                continue
            msg = codec.database.get_message_by_name(name)
            crc = msg.get_signal_by_name("CRC8").start // 8 if codec.has_checksum(name) else -1
            frames.append((msg.frame_id, msg.length, crc))
        return Forge(direction=b["direction"], t0_s=float(b["start_s"]), t1_s=end,
                     frames=tuple(frames), spacing_s=float(b.get("spacing_ms", 100.0)) / 1e3,
                     valid_crc=bool(b.get("valid_crc", 0.0)), seed=seed)
    if kind == "babble":
        return Babble(**common, babble_id=int(b.get("babble_id", 0)),
                      load=float(b.get("load", 1.0)), queue=int(b.get("queue", 10)))
    raise ValueError(f"not a bus fault kind: {kind!r}")
