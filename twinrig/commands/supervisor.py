"""`twinrig supervisor`: the PLC sequence and interlocks, serving OPC UA and the web HMI
(each from a child process of its own)."""

from __future__ import annotations

import argparse

from twinrig.argtypes import port, port_or_any

HELP = "PLC sequence, interlocks, OPC UA server and web HMI"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None, help="TOML with a [supervisor] table")
    p.add_argument("--transport", default=None,
                   help="bus URL (default zenoh:twinrig?connect=tcp/127.0.0.1:7450)")
    p.add_argument("--opcua-host", default=None, help="OPC UA bind address (default 127.0.0.1)")
    p.add_argument("--opcua-port", type=port, default=None, help="OPC UA port (default 4840)")
    p.add_argument("--no-opcua", action="store_true", help="scan without the OPC UA server")
    p.add_argument("--hmi-port", type=port_or_any, default=None,
                   help="web HMI port (default 8080, or a free one if taken; 0: any free port)")
    p.add_argument("--no-hmi", action="store_true", help="scan without the web HMI")
    p.add_argument("--station", action="store_true",
                   help="no bus: supervise an in-process emulated station (a demo for OPC "
                        "clients; emulator and controller heartbeats are simulated)")
    p.add_argument("--auto", default=None, metavar="PROFILE[:SECONDS]",
                   help="operate one run unattended: sequence up, run the profile (for "
                        "SECONDS if given), stop, exit; on FAULT/ESTOP stay safe until SIGTERM")
    p.add_argument("--events", default=None, metavar="FILE",
                   help="append state changes and latched alarms to FILE (JSON lines)")


def run(args: argparse.Namespace) -> int:
    # imported here: the supervisor's modules are not every command's start-up
    from controller.trajectories import by_name
    from supervisor.process import config, driver
    from twinrig.station_link import station_target

    def reference(profile: str, t_s: float) -> float | None:
        """The profile's reference position at ``t_s`` (Section 5's trajectories)."""
        try:
            return by_name(profile)(t_s)
        except ValueError:  # a profile of the deployment's own, not one of Section 5
            return None

    cfg = config.load_process_config(args.config, {
        "transport": args.transport, "opcua_host": args.opcua_host,
        "opcua_port": args.opcua_port, "opcua_enabled": False if args.no_opcua else None,
        "auto": args.auto, "events": args.events,
        "hmi_port": args.hmi_port, "hmi_enabled": False if args.no_hmi else None,
    })
    return driver.main(cfg, station=station_target if args.station else None,
                       reference=reference)
