"""The `twinrig` subcommands, one module each, all of the same shape::

    HELP = "one line for `twinrig --help`"

    def add_arguments(p: argparse.ArgumentParser) -> None: ...
    def run(args: argparse.Namespace) -> int: ...

:mod:`twinrig.cli` adds each module's parser and dispatches to its ``run``
(argparse ``set_defaults``). A module imports at its top only what its
arguments need; what ``run`` needs is imported inside it where that costs
start-up time (numba, matplotlib, asyncua, Zenoh: ``twinrig --help`` and every
child process's argument parsing would pay ~1 s more), and says so.
"""
