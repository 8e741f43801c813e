"""The `twinrig` command. User mistakes give one line on stderr and exit code 2;
a run that cannot go on (a lost peer, a crashed child), one line and exit 1.

Each subcommand is a module of :mod:`twinrig.commands` with the same three
names (``HELP``, ``add_arguments``, ``run``); this module only puts them
together."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from types import ModuleType

import can

from runtime.common import RuntimeFailure
from runtime.output import UserError
from twinrig.commands import (
    controller,
    emulator,
    excite,
    experiment,
    export_fmu,
    faults,
    fit,
    hmi,
    identify,
    paper,
    plant,
    router,
    simulate,
    study,
    supervisor,
)

#: The subcommands, in the order `twinrig --help` lists them.
COMMANDS: dict[str, ModuleType] = {
    "plant": plant,
    "identify": identify,
    "excite": excite,
    "fit": fit,
    "simulate": simulate,
    "paper": paper,
    "emulator": emulator,
    "controller": controller,
    "experiment": experiment,
    "supervisor": supervisor,
    "hmi": hmi,
    "faults": faults,
    "router": router,
    "study": study,
    "export-fmu": export_fmu,
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="twinrig", description=__doc__.split("\n", 1)[0])
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, module in COMMANDS.items():
        cmd = sub.add_parser(name, help=module.HELP)
        module.add_arguments(cmd)
        cmd.set_defaults(run=module.run)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        code: int = args.run(args)
        return code
    except UserError as exc:  # a config error may hold several mistakes, one per line
        sys.stderr.write("".join(f"twinrig: error: {line}\n"
                                 for line in str(exc).splitlines() or [""]))
        return 2
    except can.CanInitializationError as exc:
        sys.stderr.write(f"twinrig: error: cannot open the bus: {exc}\n")
        return 2
    except RuntimeFailure as exc:
        sys.stderr.write(f"twinrig {args.command}: error: {exc}\n")
        return 1
    except KeyboardInterrupt:
        sys.stderr.write("twinrig: interrupted\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
