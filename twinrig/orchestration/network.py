"""An experiment's bus: fixed once per run, announced, attachable by any CAN tool.

A run's transport setting (``[bus] transport``, ``--transport``, ``--channel``,
``--listen``) is resolved once, before anything starts, into a URL with fixed
endpoints (:func:`fixed_transport`), so every child, restart and recorder of
the run, and every run of a suite that goes one at a time, is on the same bus:

* ``zenoh`` / ``zenoh:<channel>``: the emulator listens on a free loopback
  port (or the ``listen`` endpoint given), the controller and the supervisor
  connect to it, peer to peer; channel ``<[bus] channel>-<pid>`` unless one
  is given.
* ``zenoh:<channel>?mode=client&connect=<router>`` (or ``connect=`` in peer
  mode): every process connects to that router (``twinrig router``, zenohd).
* ``socketcan:<ifname>``: every process on that interface.

:func:`bus_kwargs` is how a third party attaches: python-can keyword
arguments (``can.Bus(**kwargs)``), written to ``<out>/bus.json`` and printed
once on stderr with the python-can logger's command line (:func:`announce`).
"""

from __future__ import annotations

import os
import socket
from dataclasses import replace
from pathlib import Path
from typing import Any, TextIO

from bus.transport import BusSpec, parse_bus_url
from runtime.config import Config
from runtime.output import UserError, write_json

BUS_FILE = "bus.json"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def transport_option(transport: str | None, channel: str | None, listen: str | None) -> str | None:
    """``--transport`` with ``--channel`` and ``--listen`` folded in (a zenoh URL);
    ``None`` when none is given (the config's value stays)."""
    if channel is None and listen is None:
        return transport
    base = (transport or "zenoh").strip()
    try:
        spec = parse_bus_url(base)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if spec.interface != "zenoh":
        raise UserError(f"--channel and --listen are zenoh settings; the transport is {base!r}")
    options = dict(spec.options)
    if listen is not None:
        if options.get("mode") == "client" or options.get("connect"):
            raise UserError(f"--listen {listen!r}: the transport {base!r} connects to a router "
                            "(its processes listen on nothing)")
        options["listen"] = [listen]
    name = channel if channel is not None else (base.partition("?")[0].partition(":")[2]
                                                or "")
    url = _zenoh_url(name, options)
    try:
        parse_bus_url(url)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    return url


def _zenoh_url(channel: str, options: dict[str, Any]) -> str:
    query = [f"{key}={','.join(options[key])}" for key in ("listen", "connect") if key in options]
    query += [f"{key}={options[key]}" for key in ("mode", "auth", "tls_ca", "tls_cert", "tls_key")
              if key in options]
    base = f"zenoh:{channel}" if channel else "zenoh"
    return f"{base}?{'&'.join(query)}" if query else base


def fixed_transport(cfg: Config, pid: int | None = None) -> Config:
    """``cfg`` with ``[bus] transport`` resolved to fixed endpoints (module
    docstring); idempotent. One-line :class:`UserError` for a transport an
    experiment cannot run on."""
    kind = cfg.bus.transport.strip()
    try:
        spec = parse_bus_url(kind)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if spec.interface == "virtual":
        raise UserError("transport 'virtual' is python-can's in-process bus and cannot connect "
                        "separate processes; use zenoh (default) or socketcan:vcan0")
    if spec.interface != "zenoh":
        return cfg
    options = dict(spec.options)
    channel = kind.partition("?")[0].partition(":")[2] or \
        f"{cfg.bus.channel}-{pid if pid is not None else os.getpid()}"
    if not options.get("listen") and not options.get("connect"):
        if options.get("mode") == "client":
            raise UserError(f"transport {kind!r}: a zenoh client needs connect=<router endpoint>")
        options["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    elif options.get("listen") and options.get("connect"):
        raise UserError(f"transport {kind!r}: give listen= (the emulator listens, the others "
                        "connect) or connect= (all connect to a router), not both")
    url = _zenoh_url(channel, options)
    return replace(cfg, bus=replace(cfg.bus, transport=url))


def _connectable(endpoint: str) -> str:
    """Where a peer connects to reach a listener on ``endpoint`` (a wildcard
    address is reached on loopback)."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if host in ("0.0.0.0", "[::]", "::"):
        host = "127.0.0.1" if host == "0.0.0.0" else "[::1]"
    return f"{proto}/{host}:{port}"


def urls(cfg: Config) -> tuple[str, str]:
    """(emulator URL, the others' URL) of a :func:`fixed_transport` config."""
    kind = cfg.bus.transport.strip()
    spec = parse_bus_url(kind)
    if spec.interface != "zenoh":
        return kind, kind
    if spec.options.get("listen"):
        channel = spec.channel
        others: dict[str, Any] = {"connect": [_connectable(e) for e in spec.options["listen"]],
                                  **{k: v for k, v in spec.options.items()
                                     if k in ("auth", "tls_ca", "tls_cert", "tls_key")}}
        return kind, _zenoh_url(channel, others)
    return kind, kind


def bus_kwargs(url: str) -> dict[str, Any]:
    """python-can keyword arguments that put a third party on the bus a
    process reaches through ``url`` (the others' URL of :func:`urls`)."""
    spec: BusSpec = parse_bus_url(url)
    return spec.kwargs()


def logger_command(kwargs: dict[str, Any]) -> str:
    """``python -m can.logger`` with ``kwargs`` as its options."""
    words = ["python", "-m", "can.logger", "-i", str(kwargs["interface"]),
             "-c", str(kwargs["channel"])]
    extra = [f"{k}={','.join(v) if isinstance(v, list) else v}" for k, v in kwargs.items()
             if k not in ("interface", "channel")]
    if extra:
        words += ["--bus-kwargs", *extra]
    return " ".join(words)


def describe(kwargs: dict[str, Any]) -> str:
    """One line: the bus and how to attach to it."""
    if kwargs["interface"] == "zenoh":
        where = ", ".join(kwargs.get("connect", []))
        how = "clients of the router at" if kwargs.get("mode") == "client" else "emulator at"
        head = f"zenoh channel {kwargs['channel']!r}, {how} {where}"
    else:
        head = f"{kwargs['interface']} {kwargs['channel']}"
    return f"{head}; attach: {logger_command(kwargs)}"


def announce(cfg: Config, out_dir: Path, log: TextIO | None) -> dict[str, Any]:
    """Write ``<out_dir>/bus.json`` (python-can keyword arguments) and, with
    ``log``, the one line of :func:`describe`; returns the keyword arguments."""
    kwargs = bus_kwargs(urls(cfg)[1])
    write_json(out_dir / BUS_FILE, kwargs)
    if log is not None:
        log.write(f"[bus] {describe(kwargs)} ({out_dir / BUS_FILE})\n")
        log.flush()
    return kwargs


def kind(url: str) -> str:
    """The transport's kind for metrics.json: ``zenoh``, ``socketcan:<ifname>``
    (the endpoints are in ``bus.json``)."""
    base = url.strip().split("?", 1)[0]
    return base if base.startswith("socketcan") else base.split(":", 1)[0]
