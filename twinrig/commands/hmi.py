"""`twinrig hmi --run OUT_DIR`: the operator station's page as a viewer of a finished run."""

from __future__ import annotations

import argparse
import asyncio
import signal

from runtime.output import UserError
from twinrig.argtypes import port_or_any

HELP = "the web HMI's page over a finished run's output folder (read-only)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run", dest="run_dir", required=True, metavar="OUT_DIR",
                   help="a run's output folder (metrics.json, trace.csv, events)")
    p.add_argument("--host", default="127.0.0.1",
                   help="bind address (default 127.0.0.1; others need --tls-cert/--tls-key)")
    p.add_argument("--port", type=port_or_any, default=None,
                   help="port (default 8080, or a free one if taken; 0: any free port)")
    p.add_argument("--tls-cert", default="", help="PEM certificate (HTTPS)")
    p.add_argument("--tls-key", default="", help="PEM private key (HTTPS)")


def run(args: argparse.Namespace) -> int:
    # imported here: aiohttp (the server's) is only needed by this command
    from supervisor.hmi import runview, server
    from supervisor.hmi.config import DEFAULT_PORT, HmiConfig  # with the server

    try:
        cfg = HmiConfig(enabled=True, host=args.host,
                        port=DEFAULT_PORT if args.port is None else args.port,
                        port_given=args.port is not None,
                        tls_cert=args.tls_cert, tls_key=args.tls_key)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    data = runview.load(args.run_dir)

    async def serve() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)

        def ready(url: str) -> None:
            print(f"READY hmi run={args.run_dir} url={url}", flush=True)

        try:
            await server.serve_run(data, cfg.host, cfg.port, port_given=cfg.port_given,
                                   tls=server.ssl_context(cfg.tls_cert, cfg.tls_key),
                                   stop=stop, ready=ready)
        except OSError as exc:
            raise UserError(f"cannot serve the HMI on {cfg.host}:{cfg.port}: "
                            f"{exc.strerror or exc}") from None

    asyncio.run(serve())
    return 0
