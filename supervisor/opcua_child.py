"""The OPC UA server's process: ``python -m supervisor.opcua_child``, started by the supervisor.

Started by :class:`supervisor.process.opcua_link.OpcUaLink` with pipes on its
stdin and stdout, as the web HMI's server is: asyncua's sessions, monitored
items, requests and garbage collections never run in the supervisor's 10 ms
scan. JSON lines (NaN as ``NaN``, Python's ``json``):

* supervisor -> here: first ``{"hello": {"config": supervisor.opcua_config.to_json(cfg),
  "profiles": [...], "sync_error_limit_m": x, "canopen_nodes": [[role,
  node id], ...], "parent": pid}}``; then
  ``{"t": {path: value}}`` (the tags that changed, written as they come) and
  ``{"reply": id, "accepted": bool, "reason": str}`` (a command's result);
* here -> supervisor: ``{"ready": {"endpoint", "namespace_index",
  "listening", "certificate", "pid"}}`` once listening, or ``{"error": "one
  line"}`` (a taken port, a bad certificate) and exit 2; then ``{"cmd": id,
  "kind": START|STOP|RESET|ESTOP|SELECT_PROFILE, "profile": name}`` for each method
  call, which returns the supervisor's reply (or BadTimeout after
  ``command_timeout_s``).

It ends when its stdin closes (the supervisor stops or dies), and, on Linux,
when the supervisor's process goes (``PR_SET_PDEATHSIG``), even while it is
still starting.
"""

from __future__ import annotations

import contextlib
import os
import sys


def _leave_realtime() -> None:
    """Before anything else: the scan's SCHED_FIFO, inherited over fork and exec, off
    (not Linux, or not allowed: nothing was inherited)."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


_leave_realtime()

# imported after the scheduling change: asyncua's import (~1 s of CPU) is the first work
import asyncio  # noqa: E402
import ctypes  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import signal  # noqa: E402
from collections.abc import Mapping  # noqa: E402
from typing import Any  # noqa: E402

from bus.messages import SupervisorState  # noqa: E402
from supervisor.opcua_config import from_json  # noqa: E402
from supervisor.opcua_server import SupervisorOpcServer  # noqa: E402
from supervisor.state_machine import Command, CommandResult  # noqa: E402

log = logging.getLogger("twinrig.opcua")

PR_SET_PDEATHSIG = 1


def _die_with(parent: int) -> None:
    """SIGTERM when the supervisor's process goes; if it has already gone, exit now."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    if parent and os.getppid() != parent:
        sys.exit(0)


def _write(obj: Mapping[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


class _Commands:
    """Method calls -> ``{"cmd": ...}`` lines; the supervisor's replies resolve them."""

    def __init__(self) -> None:
        self._pending: dict[int, tuple[Command, asyncio.Future[CommandResult]]] = {}
        self._next = 1

    async def __call__(self, cmd: Command) -> CommandResult:
        cid, self._next = self._next, self._next + 1
        fut: asyncio.Future[CommandResult] = asyncio.get_running_loop().create_future()
        self._pending[cid] = (cmd, fut)
        _write({"cmd": cid, "kind": cmd.kind.value, "profile": cmd.profile})
        try:
            return await fut  # the server's wait_for bounds it (command_timeout_s)
        finally:
            self._pending.pop(cid, None)

    def reply(self, msg: Mapping[str, Any]) -> None:
        cmd, fut = self._pending.get(int(msg["reply"]), (None, None))
        if cmd is None or fut is None or fut.done():
            return  # answered after the method call timed out
        fut.set_result(CommandResult(cmd, bool(msg["accepted"]), str(msg["reason"]),
                                     SupervisorState[str(msg["state"])]))


async def _serve() -> int:
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(limit=1 << 22)
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    first = await reader.readline()
    if not first:
        return 0
    hello = json.loads(first)["hello"]
    _die_with(int(hello.get("parent", 0)))
    cfg = from_json(hello["config"])
    commands = _Commands()
    server = SupervisorOpcServer(cfg, commands, profiles=tuple(hello.get("profiles", ())),
                                 sync_error_limit_m=float(hello.get("sync_error_limit_m",
                                                                    float("nan"))),
                                 canopen_nodes=tuple((str(r), int(n)) for r, n
                                                     in hello.get("canopen_nodes", ())))
    starting = logging.getLogger("asyncua.server.server")
    level = starting.level
    starting.setLevel(logging.CRITICAL)  # its traceback of a taken port: said in one line
    try:
        await server.start()
    except OSError as exc:
        why = os.strerror(exc.errno) if exc.errno else str(exc)
        _write({"error": f"cannot serve OPC UA on {cfg.endpoint}: {why}"})
        return 2
    except ValueError as exc:  # a certificate or key asyncua cannot load
        _write({"error": f"OPC UA on {cfg.endpoint}: {exc}"})
        return 2
    finally:
        starting.setLevel(level)
    cert = server.certificate_path
    _write({"ready": {"endpoint": cfg.endpoint, "namespace_index": server.namespace_index,
                      "listening": server.listening(), "pid": os.getpid(),
                      "certificate": None if cert is None else str(cert)}})
    try:
        while line := await reader.readline():  # EOF: the supervisor has gone
            msg = json.loads(line)
            if "t" in msg:
                await server.write_tags(msg["t"])
            elif "reply" in msg:
                commands.reply(msg)
    finally:
        await server.stop()
    return 0


def main() -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    logging.getLogger("asyncua").setLevel(logging.ERROR)
    # the supervisor says where the server listens (and its process): said once
    logging.getLogger("supervisor.opcua_server").setLevel(logging.WARNING)
    with contextlib.suppress(KeyboardInterrupt, BrokenPipeError):
        return asyncio.run(_serve())
    return 0


if __name__ == "__main__":
    sys.exit(main())

