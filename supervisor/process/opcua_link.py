"""The supervisor's end of its OPC UA server: a child process fed tag values through a pipe.

:class:`OpcUaLink` starts ``python -m supervisor.opcua_child`` (protocol
there) before the scan loop does, hands it the ``[supervisor.opcua]``
settings, the profiles and the sync error limit, and waits until it listens
(a taken port or a bad certificate: :class:`OpcUaError`, one line). From
the scan loop's ``on_scan`` it sends, as one JSON line, the tags
(:func:`supervisor.opcua_tags.tag_values`) that changed since the last line;
the driver decides when (at most every 100 ms, at once on a change of the
sequence, the alarms or a DI/DO bit). Sending never blocks a scan: a pipe the
child does not empty (more than ``MAX_BUFFER`` bytes waiting) drops that
publish, counted, and the next one sends what changed since the last line
sent. The child's method calls are submitted to the scan loop and answered
with the scan's result. This process never imports asyncua.

The child leaves the scan's SCHED_FIFO as it starts and ends when its stdin
closes (the supervisor stops or dies) or its parent process goes; it is
killed if it has not ended a few seconds after its stdin closed.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import sys
from collections.abc import Awaitable, Callable
from typing import Any

from supervisor.inputs import SupervisorInputs
from supervisor.opcua_config import OpcUaConfig, to_json
from supervisor.opcua_tags import changed, tag_values
from supervisor.state_machine import Command, CommandKind, CommandResult, SupervisorOutputs
from supervisor.telemetry import Telemetry

log = logging.getLogger("twinrig.supervisor")

MAX_BUFFER = 1 << 18
#: asyncua's import and its standard address space take a few seconds of CPU.
READY_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 5.0

Submit = Callable[[Command], Awaitable[CommandResult]]


class OpcUaError(Exception):
    """The OPC UA server could not start (port taken, bad certificate): one line."""


class OpcUaLink:
    def __init__(self, cfg: OpcUaConfig, submit: Submit, profiles: tuple[str, ...] = (),
                 sync_error_limit_m: float = float("nan"),
                 canopen_nodes: tuple[tuple[str, int], ...] = ()) -> None:
        self.config = cfg
        self._canopen = canopen_nodes
        self._submit = submit
        self._profiles = profiles
        self._sync_limit = sync_error_limit_m
        self._proc: asyncio.subprocess.Process | None = None
        self._reader: asyncio.Task[None] | None = None
        self._answering: set[asyncio.Task[None]] = set()
        self._sent: dict[str, object] = {}
        self._ready: dict[str, Any] = {}
        self.publishes = 0
        self.dropped = 0

    @property
    def endpoint(self) -> str:
        return self.config.endpoint

    @property
    def namespace_index(self) -> int:
        return int(self._ready.get("namespace_index", 0))

    @property
    def pid(self) -> int | None:
        """The OPC UA server's process."""
        return None if self._proc is None else self._proc.pid

    @property
    def certificate_path(self) -> str | None:
        return self._ready.get("certificate")

    def listening(self) -> list[tuple[str, int]]:
        """(host, port) of every socket the server listens on (as it said when ready)."""
        if self._proc is None:
            return []
        return [(str(h), int(p)) for h, p in self._ready.get("listening", ())]

    async def start(self) -> None:
        """Start the child and wait until it listens. OpcUaError if it cannot."""
        self._proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "supervisor.opcua_child",
            stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, limit=1 << 20)
        assert self._proc.stdout is not None
        self._write({"hello": {"config": to_json(self.config), "profiles": list(self._profiles),
                               "sync_error_limit_m": self._sync_limit,
                               "canopen_nodes": [list(n) for n in self._canopen],
                               "parent": os.getpid()}})
        try:
            line = await asyncio.wait_for(self._proc.stdout.readline(), READY_TIMEOUT_S)
        except TimeoutError:
            line = b""
        msg = json.loads(line) if line.startswith(b"{") else {}
        if "ready" not in msg:
            await self.stop()
            raise OpcUaError(msg.get("error", f"the OPC UA server on {self.endpoint} did "
                                              f"not start within {READY_TIMEOUT_S:g} s"))
        self._ready = dict(msg["ready"])
        self._reader = asyncio.create_task(self._commands())
        log.info("OPC UA server on %s (process %s)", self.endpoint, self._proc.pid)

    def publish(self, out: SupervisorOutputs, inputs: SupervisorInputs | None = None,
                telemetry: Telemetry | None = None) -> None:
        """Send the tags of this scan that changed since the last line sent."""
        if self._proc is None or self._proc.stdin is None:
            return
        transport = self._proc.stdin.transport
        if transport.is_closing() or transport.get_write_buffer_size() > MAX_BUFFER:
            self.dropped += 1
            return
        diff = changed(tag_values(out, inputs, telemetry, canopen=bool(self._canopen)),
                       self._sent)
        self.publishes += 1
        if diff:
            self._write({"t": diff})

    def _write(self, obj: dict[str, Any]) -> None:
        assert self._proc is not None and self._proc.stdin is not None
        with contextlib.suppress(ConnectionError):
            self._proc.stdin.write(json.dumps(obj).encode() + b"\n")

    async def _commands(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        while line := await self._proc.stdout.readline():
            try:
                msg = json.loads(line)
                cmd = Command(CommandKind(msg["kind"]),
                              None if msg.get("profile") is None else str(msg["profile"]))
                cid = int(msg["cmd"])
            except (ValueError, KeyError, TypeError):
                log.warning("supervisor: the OPC UA server sent something that is not a "
                            "command: %r", line[:80])
                continue
            task = asyncio.create_task(self._answer(cid, cmd))
            self._answering.add(task)
            task.add_done_callback(self._answering.discard)
        log.warning("supervisor: the OPC UA server exited (code %s); scanning goes on "
                    "without it", self._proc.returncode if self._proc is not None else None)

    async def _answer(self, cid: int, cmd: Command) -> None:
        # one task per call: sessions calling at once are applied at the same scan
        try:
            res = await self._submit(cmd)
        except asyncio.CancelledError:
            return  # the scan loop stopped: the child's call times out
        if self._proc is not None:
            self._write({"reply": cid, "accepted": res.accepted, "reason": res.reason,
                         "state": res.state.name})

    async def stop(self) -> None:
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader
            self._reader = None
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if proc.stdin is not None:
            proc.stdin.close()
        try:
            await asyncio.wait_for(proc.wait(), STOP_TIMEOUT_S)
        except TimeoutError:
            log.warning("supervisor: the OPC UA server did not stop within %g s: killed",
                        STOP_TIMEOUT_S)
            proc.kill()
            await proc.wait()
