"""`twinrig supervisor`: the PLC sequence, interlocks and OPC UA server, one process."""

from __future__ import annotations

import argparse

from twinrig.argtypes import port

HELP = "PLC sequence, interlocks and OPC UA server (one process)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="TOML with a [supervisor] table")
    p.add_argument("--transport", default=None,
                   help="bus URL (default zenoh:twinrig?connect=tcp/127.0.0.1:7450)")
    p.add_argument("--opcua-host", default=None, help="OPC UA bind address (default 127.0.0.1)")
    p.add_argument("--opcua-port", type=port, default=None, help="OPC UA port (default 4840)")
    p.add_argument("--no-opcua", action="store_true", help="scan without the OPC UA server")
    p.add_argument("--station", action="store_true",
                   help="no bus: supervise an in-process emulated station (a demo for OPC "
                        "clients; emulator and controller heartbeats are simulated)")
    p.add_argument("--auto", default=None, metavar="PROFILE[:SECONDS]",
                   help="operate one run unattended: sequence up, run the profile (for "
                        "SECONDS if given), stop, exit; on FAULT/ESTOP stay safe until SIGTERM")
    p.add_argument("--events", default=None, metavar="FILE",
                   help="append state changes and latched alarms to FILE (JSON lines)")


def run(args: argparse.Namespace) -> int:
    # imported here: the supervisor loads asyncua (~0.9 s of start-up)
    from supervisor.process import config, driver
    from twinrig.station_link import station_target

    cfg = config.load_process_config(args.config, {
        "transport": args.transport, "opcua_host": args.opcua_host,
        "opcua_port": args.opcua_port, "opcua_enabled": False if args.no_opcua else None,
        "auto": args.auto, "events": args.events,
    })
    return driver.main(cfg, station=station_target if args.station else None)
