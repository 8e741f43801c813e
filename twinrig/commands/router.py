"""`twinrig router`: a Zenoh router for the rig's processes on hosts apart.

The Python binding's router mode (what ``zenohd`` runs), so a deployment
across hosts needs no other binary. Loopback by default; multicast scouting
off. Each process reaches it by its transport URL, e.g.
``zenoh:twinrig?mode=client&connect=tcp/HOST:7447`` (``[emulator]`` /
``[controller]`` / ``[supervisor]`` ``transport``, or ``--transport``).

``--auth FILE`` admits only sessions with a ``user:password`` of that file
(each process: ``auth=FILE`` in its URL, the file's first line its own).
``--tls-cert FILE --tls-key FILE`` with ``--listen tls/HOST:PORT``: Zenoh's
TLS, the links encrypted; each process connects to ``tls/HOST:PORT`` with
``tls_ca=FILE`` in its URL (the CA that signed the certificate);
``--tls-client-ca FILE``: mutual TLS, each process gives its own certificate
with ``tls_cert=FILE&tls_key=FILE``.

Prints ``READY router zid=<id> listen=<endpoints>`` once it listens; on
SIGTERM or Ctrl-C it closes and prints ``STOPPED router``, exit 0."""

from __future__ import annotations

import argparse
import signal
import threading
from types import FrameType

from twinrig.argtypes import endpoint, port

HELP = "a Zenoh router for processes on hosts apart (loopback by default)"

DEFAULT_PORT = 7447


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", type=port, default=None,
                   help=f"listen on tcp/127.0.0.1:PORT (default {DEFAULT_PORT})")
    p.add_argument("--listen", type=endpoint, action="append", default=None,
                   metavar="ENDPOINT",
                   help="listen on this endpoint instead, e.g. tcp/10.0.0.1:7447 (repeatable; "
                        "an address other hosts reach: keep it on a private network)")
    p.add_argument("--auth", default=None, metavar="FILE",
                   help="accept only sessions with a user:password of this file (one per "
                        "line; Zenoh's usrpwd authentication); clients give theirs with "
                        "auth=FILE in their transport URL")
    p.add_argument("--tls-cert", default=None, metavar="FILE",
                   help="the router's certificate (PEM) for its tls/ endpoints (--listen "
                        "tls/HOST:PORT); clients give the CA that signed it with tls_ca=FILE "
                        "in their transport URL")
    p.add_argument("--tls-key", default=None, metavar="FILE",
                   help="the private key (PEM) of --tls-cert")
    p.add_argument("--tls-client-ca", default=None, metavar="FILE",
                   help="mutual TLS: admit only clients with a certificate signed by this CA "
                        "(theirs: tls_cert=FILE&tls_key=FILE in their transport URL)")


def endpoints(args: argparse.Namespace) -> list[str]:
    eps = list(args.listen or [])
    if args.port is not None or not eps:
        eps.insert(0, f"tcp/127.0.0.1:{args.port or DEFAULT_PORT}")
    return eps


def run(args: argparse.Namespace) -> int:
    # imported here: Zenoh's binding (start-up cost for every other subcommand)
    from bus.zenoh_bus import open_router

    listen = endpoints(args)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        session = open_router(listen, args.auth, args.tls_cert, args.tls_key,
                              args.tls_client_ca)
        try:
            print(f"READY router zid={session.zid()} listen={','.join(listen)}", flush=True)
            while not stop.wait(0.2):  # the handler runs between waits
                pass
        finally:
            session.close()  # type: ignore[no-untyped-call]
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    print("STOPPED router", flush=True)
    return 0
