"""Command-line side of `twinrig supervisor` (kept light: no asyncua import until it runs)."""

from __future__ import annotations

import argparse
from typing import Any


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port must be an integer, got {text!r}") from None
    if not 1 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"port must be within 1..65535, got {v}")
    return v


def add_command(sub: Any) -> None:
    su = sub.add_parser("supervisor",
                        help="PLC sequence, interlocks and OPC UA server (one process)")
    su.add_argument("--config", default=None, help="TOML with a [supervisor] table")
    su.add_argument("--transport", default=None,
                    help="bus URL (default zenoh:twinrig?connect=tcp/127.0.0.1:7450)")
    su.add_argument("--opcua-host", default=None, help="OPC UA bind address (default 127.0.0.1)")
    su.add_argument("--opcua-port", type=_port, default=None, help="OPC UA port (default 4840)")
    su.add_argument("--no-opcua", action="store_true", help="scan without the OPC UA server")
    su.add_argument("--station", action="store_true",
                    help="no bus: supervise an in-process emulated station (a demo for OPC "
                         "clients; emulator and controller heartbeats are simulated)")
    su.add_argument("--auto", default=None, metavar="PROFILE[:SECONDS]",
                    help="operate one run unattended: sequence up, run the profile (for "
                         "SECONDS if given), stop, exit; on FAULT/ESTOP stay safe until SIGTERM")
    su.add_argument("--events", default=None, metavar="FILE",
                    help="append state changes and latched alarms to FILE (JSON lines)")


def run(args: argparse.Namespace) -> int:
    from supervisor import process

    cfg = process.load_process_config(args.config, {
        "transport": args.transport, "opcua_host": args.opcua_host,
        "opcua_port": args.opcua_port, "opcua_enabled": False if args.no_opcua else None,
        "auto": args.auto, "events": args.events,
    })
    return process.main(cfg, station=args.station)
