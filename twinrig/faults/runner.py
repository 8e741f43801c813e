"""Run one fault scenario across the processes and check its expectations.

1. The run's config (``<out>/run.toml``): the scenario's ``[run]`` on top of
   the defaults (or ``--config``), the identified models (``--ident``; by
   default the paper's Table 1 models, which the emulated rig is calibrated
   to), and a ``[faults]`` table pointing at ``<out>/faults.json`` (the
   processes' part: bus rules, plant faults, stalls) and the event logs.
2. ``twinrig.orchestration.experiment.run_processes``: emulator, controller (and
   the supervisor's sequence when ``supervisor = true``); kills and restarts
   at their run times.
3. The record (:class:`twinrig.faults.measure.RunRecord`) from what the run
   left; ``metrics.json`` completed by the orchestrator's ``collect`` or, when
   the controller was killed, written here from its trace as far as it got,
   with ``cut_short`` and the reason.
4. Each expectation measured, ``fault_report.json`` written, a result returned:
   pass, FAIL, or INVALID when a precondition (the fault applied) is unmet.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from paper.arx import TABLE1_G1, TABLE1_G2
from runtime.common import RuntimeFailure
from runtime.config import Config, load_config
from runtime.faults import read_events
from runtime.output import prepare_dir, read_csv, write_json
from twinrig.faults.measure import Outcome, RunRecord, evaluate
from twinrig.faults.spec import Scenario
from twinrig.orchestration import network
from twinrig.orchestration.children import transports
from twinrig.orchestration.experiment import Action, run_processes, supervised_config
from twinrig.orchestration.results import collect, partial_metrics
from twinrig.orchestration.runconfig import write_run_config

STALE = ("metrics.json", "trace.csv", "emulator_trace.csv", "plant_log.csv", "run.png",
         "deadzone.png",
         "fault_report.json", "events_emulator.jsonl", "events_controller.jsonl",
         "events_supervisor.jsonl")


@dataclass
class ScenarioResult:
    scenario: Scenario
    out_dir: Path
    outcomes: list[Outcome] = field(default_factory=list)
    wall_s: float = 0.0
    error: str = ""
    #: The mutant's result (``run_mutant``), if it ran.
    mutant: ScenarioResult | None = None

    @property
    def mutant_verdict(self) -> str:
        """``caught``: the mutant FAILS, as it must; ``WEAK``: it passes, so the
        expectations do not depend on the link; ``INVALID``: it did not run as
        intended; ``-``: no mutant ran."""
        m = self.mutant
        if m is None:
            return "-"
        if m.error or m.invalid:
            return "INVALID"
        return "WEAK" if m.passed else "caught"

    @property
    def passed(self) -> bool:
        return not self.error and all(o.passed for o in self.outcomes)

    @property
    def invalid(self) -> bool:
        """A precondition unmet: the scenario did not run as intended (not a pass)."""
        return not self.error and any(o.expectation.precondition and not o.passed
                                      for o in self.outcomes)

    @property
    def verdict(self) -> str:
        return "INVALID" if self.invalid else "pass" if self.passed else "FAIL"

    def as_json(self) -> dict[str, Any]:
        sc = self.scenario
        return {
            "scenario": sc.name, "description": sc.description, "category": sc.category,
            "source": sc.source, "faults": sc.fault_text(), "passed": self.passed,
            "invalid": self.invalid, "verdict": self.verdict,
            "error": self.error, "wall_s": round(self.wall_s, 2),
            "expectations": [{"expected": o.expectation.text(), "measured": o.measured,
                              "precondition": o.expectation.precondition,
                              "passed": o.passed} for o in self.outcomes],
            "mutant_verdict": self.mutant_verdict,
            **({"mutant": {**self.mutant.as_json(),
                           "link": sc.mutant.link if sc.mutant else ""}}
               if self.mutant is not None else {}),
        }


def base_config(sc: Scenario, transport: str, config: str | None,
                thetas: tuple[tuple[float, ...], tuple[float, ...]]) -> Config:
    r = sc.run
    overrides: dict[str, Any] = {
        "bus.transport": transport, "controller.scenario": r.scenario,
        "controller.sync": r.sync, "controller.params": r.params,
        "controller.clock": r.clock, "emulator.clock": r.clock,
        "controller.duration_s": r.duration_s, "emulator.plant": r.plant,
        "emulator.seed": r.seed, "emulator.command_timeout_s": r.command_timeout_s,
        "bus.crc_check": r.crc_check, "bus.counter_check": r.counter_check,
        "emulator.io_timeout_s": r.io_timeout_s,
        "controller.theta1": list(thetas[0]), "controller.theta2": list(thetas[1]),
        "controller.plots": False, "canopen.enabled": r.canopen,
    }
    return load_config(config, overrides)


def default_thetas() -> tuple[tuple[float, ...], tuple[float, ...]]:
    return tuple(TABLE1_G1), tuple(TABLE1_G2)


def run_scenario(sc: Scenario, out_dir: Path, *, transport: str = "zenoh",
                 config: str | None = None,
                 thetas: tuple[tuple[float, ...], tuple[float, ...]] | None = None,
                 log: TextIO = sys.stderr) -> ScenarioResult:
    """Run ``sc`` into ``out_dir``; a failed run is a result with ``error``, not an
    exception (the matrix goes on), except for bad settings and Ctrl-C."""

    t0 = time.monotonic()
    out_dir = prepare_dir(out_dir)
    for name in STALE:
        with contextlib.suppress(FileNotFoundError):
            (out_dir / name).unlink()
    thetas = thetas or default_thetas()
    cfg = base_config(sc, transport, config, thetas)
    # the plant's own log, every advance, whatever the bus and the processes do
    cfg = dataclasses.replace(cfg, emulator=dataclasses.replace(
        cfg.emulator, plant_log=str((out_dir / "plant_log.csv").resolve())))
    cfg = network.fixed_transport(cfg)  # one bus for the run (a restart finds it again)
    transports(cfg)  # a bad transport: one line, before anything starts
    network.announce(cfg, out_dir, log)
    spec_path = out_dir / "faults.json"
    write_json(spec_path, sc.to_process_spec())
    ident_path = out_dir / "identify.json"
    write_json(ident_path, {"theta1": list(thetas[0]), "theta2": list(thetas[1])})
    tables: dict[str, dict[str, Any]] = {
        "faults": {"spec": str(spec_path.resolve()), "events_dir": str(out_dir.resolve())}}
    if sc.run.supervisor:
        # unattended: no web HMI (its process would share the CPU the timing is judged on)
        tables["supervisor"] = {"hmi": {"enabled": False}}
        if sc.bypass:  # a mutant: these interlocks off
            tables["supervisor"]["bypass"] = list(sc.bypass)
        cfg = supervised_config(cfg, out_dir, tables)
    else:
        cfg = write_run_config(cfg, out_dir / "run.toml", tables)
    actions = [Action(q.kind, q.process, q.at_s, q.down_s) for q in sc.process
               if q.kind in ("kill", "restart", "duplicate_node")]
    result = ScenarioResult(sc, out_dir)
    log.write(f"[faults] {sc.name}: {sc.fault_text()}\n")
    log.flush()
    try:
        outcome = run_processes(cfg, out_dir, ident_path, log, supervisor=sc.run.supervisor,
                                actions=actions)
    except RuntimeFailure as exc:
        result.error = str(exc)
    except Exception as exc:  # a bug of ours: recorded, the matrix goes on
        import traceback

        log.write(traceback.format_exc())
        result.error = f"{type(exc).__name__}: {exc} (traceback in the scenario's faults.log)"
    if result.error:
        result.wall_s = time.monotonic() - t0
        write_json(out_dir / "fault_report.json", result.as_json())
        return result
    record = RunRecord(period_s=cfg.timing.period_s, emulator=outcome.emulator_stats,
                       actions=outcome.performed, run0_wall_s=outcome.run0_wall_s,
                       first_fault_s=sc.first_fault_s)
    killed = [a for a in outcome.performed if a["action"] == "kill"]
    metrics_path = out_dir / "metrics.json"
    if metrics_path.exists():
        try:
            record.metrics = collect(cfg, out_dir, None, outcome.emulator_stats)
        except RuntimeFailure as exc:
            result.error = str(exc)
    else:
        record.metrics = cut_short_metrics(cfg, out_dir, outcome.emulator_stats, killed,
                                           outcome.codes)
        record.cut_short = True
    if record.metrics is not None and killed and not record.metrics.get("cut_short"):
        record.metrics = {**record.metrics, "cut_short": True,
                          "cut_short_reason": _reason(killed)}
        write_json(metrics_path, record.metrics)
        record.cut_short = True
    if outcome.restarted_out is not None:
        with contextlib.suppress(OSError, json.JSONDecodeError):
            record.restarted_metrics = json.loads(
                (outcome.restarted_out / "metrics.json").read_text())
    with contextlib.suppress(OSError, ValueError):
        record.trace = read_csv(out_dir / "trace.csv")
    with contextlib.suppress(OSError, ValueError):
        record.truth = read_csv(out_dir / "emulator_trace.csv")
    with contextlib.suppress(OSError, ValueError):
        record.plant = read_csv(out_dir / "plant_log.csv")
    if outcome.restarted_emulator_out is not None:
        with contextlib.suppress(OSError, ValueError):
            record.restarted_plant = read_csv(outcome.restarted_emulator_out / "plant_log.csv")
    record.events = read_logs(out_dir)
    result.outcomes = [evaluate(record, e) for e in sc.expect]
    result.wall_s = time.monotonic() - t0
    write_json(out_dir / "fault_report.json", result.as_json())
    return result


def read_logs(out_dir: Path) -> dict[str, list[dict[str, Any]]]:
    """Each process's event log, by process; a log that is not there has no key (its
    measures are missing), an empty one is an empty list (nothing happened)."""
    return {p: read_events(path) for p in ("emulator", "controller", "supervisor")
            if (path := out_dir / f"events_{p}.jsonl").exists()}


def _reason(killed: list[dict[str, Any]]) -> str:
    return "; ".join(f"{a['process']} killed (SIGKILL) at {a['t_run_s']:.3f} s" for a in killed)


def cut_short_metrics(cfg: Config, out_dir: Path, emulator_stats: dict[str, int],
                      killed: list[dict[str, Any]], codes: dict[str, int | None]
                      ) -> dict[str, Any]:
    """metrics.json of a run whose controller left none
    (:func:`twinrig.orchestration.results.partial_metrics`), the kill as its reason."""

    reason = _reason(killed) if killed else f"controller exited with code {codes.get('controller')}"
    return partial_metrics(cfg, out_dir, emulator_stats, reason)


def run_mutant(res: ScenarioResult, *, transport: str = "zenoh", config: str | None = None,
               thetas: tuple[tuple[float, ...], tuple[float, ...]] | None = None,
               log: TextIO = sys.stderr) -> ScenarioResult:
    """Run ``res``'s scenario once more with its protecting link off (its
    ``[mutant]``) into ``<out>/mutant``; the mutant's result is ``res.mutant``."""
    sc = res.scenario
    res.mutant = run_scenario(sc.mutated(), res.out_dir / "mutant", transport=transport,
                              config=config, thetas=thetas, log=log)
    write_json(res.out_dir / "fault_report.json", res.as_json())
    return res
