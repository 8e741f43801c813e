"""argparse value types shared by the `twinrig` subcommands (one-line errors, exit 2)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from paper.names import FMU_PLANT, MRADIC_UPDATES, PID_GAINS, PLANTS, fmu_path, plant_error
from runtime.config import period_error
from twinrig.orchestration.network import transport_option


def axis(text: str) -> int:
    if text not in ("1", "2"):
        raise argparse.ArgumentTypeError(f"axis must be 1 or 2, got {text!r}")
    return int(text)


def bounded(
    name: str, lo: float, hi: float, unit: str, lo_open: bool = False
) -> Callable[[str], float]:
    """An argparse type: a float within [lo, hi] (or (lo, hi] with lo_open)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not ((lo < v) if lo_open else (lo <= v)) or not v <= hi:
            span = f"({lo:g}, {hi:g}]" if lo_open else f"{lo:g}..{hi:g}"
            raise argparse.ArgumentTypeError(f"{name} must be within {span} {unit}, got {v:g}")
        return v

    return parse


def plant(text: str) -> str:
    """A plant: physics, arx, or fmu:PATH.fmu (the path made absolute: the processes of
    a run may start elsewhere; the file itself is checked with the config)."""
    why = plant_error(text)
    if why:
        raise argparse.ArgumentTypeError(why)
    path = fmu_path(text)
    return text if path is None else f"{FMU_PLANT}{Path(path).resolve()}"


PLANT_HELP = f"{', '.join(PLANTS)} or fmu:PATH.fmu (a co-simulation FMU, [plant.fmu] maps it)"


def period(text: str) -> float:
    """A control period in seconds: whole milliseconds within 1..20 ms (runtime.config)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    why = period_error(v)
    if why:
        raise argparse.ArgumentTypeError(f"the period {why}")
    return v


volts = bounded("volts", -10.0, 10.0, "V")
duration = bounded("duration", 0.0, 600.0, "s", lo_open=True)
start_mm = bounded("start position", 0.0, 200.0, "mm")


def integer(name: str, lo: int, hi: int, span: str | None = None) -> Callable[[str], int]:
    """An argparse type: an integer within lo..hi (``span`` says the range in the error)."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(
                f"{name} must be within {span or f'{lo}..{hi}'}, got {v}")
        return v

    return parse


seed = integer("seed", 0, 2**32 - 1, "0..2^32-1")
jobs = integer("jobs", 1, 64)
port = integer("port", 1, 65535)
port_or_any = integer("port", 0, 65535)  # 0: any free port


def number(lo: float, hi: float, what: str) -> Callable[[str], float]:
    """An argparse type: a float within lo..hi, named ``what`` in the error."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{what} must be within {lo:g}..{hi:g}, got {v:g}")
        return v

    return parse


def hold_band(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"hold band must be within [0, 1) V, got {v:g}")
    return v


def law_options(p: argparse.ArgumentParser) -> None:
    """The law's comparison variants (config [controller], paramsets.law_variant)."""
    p.add_argument("--pid-gains", choices=PID_GAINS, default=None,
                   help="PID-SC gains: the parameter set's (set) or the paper's kps = 80, "
                        "kis = 5 (paper)")
    p.add_argument("--mradic-update", choices=MRADIC_UPDATES, default=None,
                   help="adaptive law update: the set's, stepped or continuous")
    p.add_argument("--hold-band", type=hold_band, default=None, metavar="V",
                   help="hold band on the inverse's input, V in [0, 1) (default: the set's)")


def law_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """Config overrides of :func:`law_options` (None: keep the config's)."""
    return {"controller.pid_gains": args.pid_gains,
            "controller.mradic_update": args.mradic_update,
            "controller.hold_band_v": args.hold_band}


def endpoint(text: str) -> str:
    """A Zenoh endpoint such as ``tcp/127.0.0.1:7450``."""
    proto, slash, rest = text.partition("/")
    host, colon, port_text = rest.rpartition(":")
    if not slash or proto not in ("tcp", "udp", "tls", "quic") or not colon or not host:
        raise argparse.ArgumentTypeError(
            f"endpoint must look like tcp/127.0.0.1:7450, got {text!r}")
    port(port_text)
    return text


def bus_options(p: argparse.ArgumentParser) -> None:
    """``--channel`` and ``--listen``: fix the run's Zenoh bus (with ``--transport``)."""
    p.add_argument("--channel", default=None,
                   help="zenoh channel (key prefix) of the run's bus (default twinrig-<pid>)")
    p.add_argument("--listen", type=endpoint, default=None, metavar="ENDPOINT",
                   help="where the emulator listens, e.g. tcp/127.0.0.1:7460 (default: a free "
                        "loopback port); the bus is printed and written to <out>/bus.json")


def bus_transport(args: argparse.Namespace) -> str | None:
    """``--transport`` with ``--channel`` / ``--listen`` folded in."""
    return transport_option(args.transport, args.channel, args.listen)
