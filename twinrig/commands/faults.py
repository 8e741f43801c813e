"""`twinrig faults`: run one fault scenario, a list of them, or the shipped matrix."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from runtime.config import load_config
from runtime.output import UserError
from twinrig.argtypes import bus_options, bus_transport
from twinrig.orchestration import network

HELP = ("fault and latency injection scenarios (bus, plant, process) with "
        "expected outcomes; --matrix runs the shipped set")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="*",
                   help="scenario name (see --list) or .toml file; several run one by one")
    p.add_argument("--matrix", action="store_true",
                   help="run every shipped scenario and print the matrix")
    p.add_argument("--category", choices=("bus", "plant", "process"), default=None,
                   help="with --matrix: only this category")
    p.add_argument("--list", action="store_true", help="list the shipped scenarios")
    p.add_argument("--transport", default="zenoh",
                   help="zenoh (default) or socketcan:<interface>")
    bus_options(p)
    p.add_argument("--config", default=None, help="deployment TOML under the scenarios' [run]")
    p.add_argument("--ident", default=None,
                   help="identified models JSON (default: the paper's Table 1 models)")
    p.add_argument("--out", default="out/faults", help="output folder (one per scenario)")
    p.add_argument("--mutants", action="store_true",
                   help="also run each scenario's [mutant] (its protecting link off): it must "
                        "fail; one that passes marks the scenario weak (exit 1)")


def run(args: argparse.Namespace) -> int:
    # imported here: the runner loads the experiments (numba, matplotlib; start-up cost)
    from controller.process.driver import load_thetas
    from twinrig.faults.matrix import (
        mutant_row,
        mutants_ok,
        print_row,
        print_summary,
        table_header,
        write_matrix,
    )
    from twinrig.faults.runner import run_mutant, run_scenario
    from twinrig.faults.spec import ScenarioSet, load_scenario

    shipped = ScenarioSet()
    if args.list:
        try:
            for path in shipped.paths():
                sc = load_scenario(path)
                print(f"{sc.name:30s} {sc.category:8s} {sc.run.clock:9s} {sc.description}")
            sys.stdout.flush()
        except BrokenPipeError:  # `twinrig faults --list | head`
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    if args.matrix and args.scenario:
        raise UserError("give scenarios or --matrix, not both")
    if not args.matrix and not args.scenario:
        raise UserError("name a scenario (twinrig faults --list) or run --matrix")
    if args.category and not args.matrix:
        raise UserError("--category goes with --matrix")
    paths = shipped.paths() if args.matrix else [shipped.find(s) for s in args.scenario]
    scenarios = [load_scenario(p) for p in paths]  # every file checked before anything runs
    if args.category:
        scenarios = [s for s in scenarios if s.category == args.category]
    thetas = None
    if args.ident:
        thetas = load_thetas(args.ident)
    out = Path(args.out)
    transport = fixed_bus(bus_transport(args) or "zenoh", args.config)
    results = []
    t0 = time.monotonic()
    print(table_header(), flush=True)
    for i, sc in enumerate(scenarios, 1):
        sys.stderr.write(f"[faults] {i}/{len(scenarios)} {sc.name} ({sc.run.clock}, "
                         f"{sc.run.duration_s or 'scenario'} s)\n")
        sys.stderr.flush()
        log_path = out / sc.name / "faults.log"
        log_path.parent.mkdir(parents=True, exist_ok=True)
        with log_path.open("w") as log:
            res = run_scenario(sc, out / sc.name, transport=transport,
                               config=args.config, thetas=thetas, log=log)
        results.append(res)
        print_row(res)
        if args.mutants and sc.mutant is not None:
            with (out / sc.name / "mutant.log").open("w") as log:
                run_mutant(res, transport=transport, config=args.config, thetas=thetas,
                           log=log)
            print(mutant_row(res), flush=True)
        if len(scenarios) > 1:
            write_matrix(out, results)  # after each: a cut-short matrix keeps what ran
    if len(scenarios) > 1 or args.matrix:
        write_matrix(out, results)
    print_summary(results, time.monotonic() - t0, out)
    return 0 if all(r.passed for r in results) and mutants_ok(results) else 1


def fixed_bus(transport: str, config: str | None) -> str:
    """The transport with its endpoints fixed once for every scenario of this run,
    announced once on stderr (and in each scenario's ``bus.json``)."""
    cfg = network.fixed_transport(load_config(config, {"bus.transport": transport}))
    kwargs = network.bus_kwargs(network.urls(cfg)[1])
    sys.stderr.write(f"[bus] {network.describe(kwargs)}\n")
    sys.stderr.flush()
    return cfg.bus.transport
