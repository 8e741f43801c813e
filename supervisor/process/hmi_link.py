"""The supervisor's end of the web HMI: a child process fed samples through a pipe.

:class:`HmiLink` starts ``python -m supervisor.hmi.server`` with pipes on its
stdin and stdout (protocol: :mod:`supervisor.hmi.server`), waits for its
URL, then, from the scan loop's ``on_scan``, writes one sample every
``[supervisor.hmi] sample_s`` (and at once when the state or the alarms
change). Writing never blocks a scan: a pipe that the child does not empty
(more than ``MAX_BUFFER`` bytes waiting) drops samples, counted. The child's
commands are submitted to the scan loop like OPC UA's and answered with the
scan's result. The child runs at normal priority, niced (not at the scan's
SCHED_FIFO, which a fork would pass on). It ends when its stdin closes (the
supervisor stops or dies), and is killed if it does not within a second.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import sys
import time
from collections.abc import Awaitable, Callable
from typing import Any

from supervisor.hmi import feed
from supervisor.hmi.config import HmiConfig
from supervisor.opcua_config import OpcUser
from supervisor.state_machine import Command, CommandResult, SupervisorOutputs

log = logging.getLogger("twinrig.supervisor")

MAX_BUFFER = 1 << 18
READY_TIMEOUT_S = 20.0

Submit = Callable[[Command], Awaitable[CommandResult]]
#: (profile, seconds into it) -> the reference position in m, or None if unknown.
Reference = Callable[[str, float], float | None]
#: The rest of a sample: inputs and telemetry at this scan (see :func:`feed.sample`).
SampleFn = Callable[[SupervisorOutputs], dict[str, Any]]


class HmiError(Exception):
    """The HMI could not start (port taken, bad certificate): one line."""


class HmiLink:
    def __init__(self, cfg: HmiConfig, users: tuple[OpcUser, ...], profiles: tuple[str, ...],
                 submit: Submit, make_sample: SampleFn, title: str = "") -> None:
        self.cfg = cfg
        self._users = users
        self._profiles = profiles
        self._submit = submit
        self._make_sample = make_sample
        self._title = title
        self._proc: asyncio.subprocess.Process | None = None
        self._reader: asyncio.Task[None] | None = None
        self.url = ""
        self.sent = 0
        self.dropped = 0
        self._next_t = -math.inf
        self._last_key: tuple[object, ...] | None = None

    async def start(self) -> str:
        """Start the child and wait until it listens; its URL. HmiError if it cannot."""
        self._proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "supervisor.hmi.server",
            stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE, limit=1 << 20,
            preexec_fn=_normal_priority)
        assert self._proc.stdin is not None and self._proc.stdout is not None
        c = self.cfg
        self._write({"hello": {
            "host": c.host, "port": c.port, "port_given": c.port_given,
            "tls_cert": c.tls_cert, "tls_key": c.tls_key, "title": self._title,
            "users": [[u.name, u.password_sha256.lower()] for u in self._users],
            "profiles": list(self._profiles)}})
        try:
            line = await asyncio.wait_for(self._proc.stdout.readline(), READY_TIMEOUT_S)
        except TimeoutError:
            line = b""
        msg = json.loads(line) if line.startswith(b"{") else {}
        if "ready" not in msg:
            await self.stop()
            raise HmiError(msg.get("error", "the HMI server did not start"))
        self.url = str(msg["ready"])
        self._reader = asyncio.create_task(self._commands())
        return self.url

    def on_scan(self, out: SupervisorOutputs) -> None:
        """Called every scan: a sample when one is due or the state/alarms changed."""
        if self._proc is None or self._proc.stdin is None:
            return
        now = time.monotonic()
        key = (out.state, out.alarm_names, out.phase, out.profile)
        if now < self._next_t and key == self._last_key:
            return
        self._next_t = now + self.cfg.sample_s
        self._last_key = key
        transport = self._proc.stdin.transport
        if transport.is_closing() or transport.get_write_buffer_size() > MAX_BUFFER:
            self.dropped += 1
            return
        self._write({"s": self._make_sample(out)})
        self.sent += 1

    def _write(self, obj: dict[str, Any]) -> None:
        assert self._proc is not None and self._proc.stdin is not None
        with contextlib.suppress(ConnectionError):
            self._proc.stdin.write(json.dumps(obj, allow_nan=False).encode() + b"\n")

    async def _commands(self) -> None:
        assert self._proc is not None and self._proc.stdout is not None
        while line := await self._proc.stdout.readline():
            try:
                msg = json.loads(line)
                cmd = _command(msg)
            except (ValueError, KeyError, TypeError):
                log.warning("supervisor: HMI sent something that is not a command: %r",
                            line[:80])
                continue
            log.info("supervisor: HMI %s: %s", msg.get("user"), cmd.kind.value
                     + (f" {cmd.profile}" if cmd.profile else ""))
            try:
                res = await self._submit(cmd)
                reply = {"reply": msg["cmd"], "accepted": res.accepted, "reason": res.reason,
                         "state": res.state.name}
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # the scan loop stopping: the page is told
                reply = {"reply": msg["cmd"], "accepted": False, "reason": str(exc),
                         "state": None}
            self._write(reply)
        log.warning("supervisor: the HMI server exited (code %s); scanning goes on without it",
                    self._proc.returncode if self._proc is not None else None)

    async def stop(self) -> None:
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if proc.stdin is not None:
            proc.stdin.close()
        try:
            await asyncio.wait_for(proc.wait(), 1.0)
        except TimeoutError:
            proc.kill()
            await proc.wait()


def _normal_priority() -> None:
    """In the child, before it runs Python: the scan's SCHED_FIFO (inherited over fork)
    off, and niced, so that the web server never competes with the realtime loops."""
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(OSError):
        os.nice(5)


def _command(msg: dict[str, Any]) -> Command:
    kind = msg["kind"]
    if kind == "profile":
        return Command.select_profile(str(msg["profile"]))
    return {"start": Command.start, "stop": Command.stop, "reset": Command.reset,
            "estop": Command.estop}[kind]()


def sampler(target: Any, timing: Callable[[], Any],
            reference: Reference | None = None) -> SampleFn:
    """The sample function for a scan target (bus side or in-process station)."""

    def make(out: SupervisorOutputs) -> dict[str, Any]:
        watch = getattr(target, "bus_watch", None)
        ref = None
        if reference is not None and out.profile and out.profile_t_s is not None:
            ref = reference(out.profile, out.profile_t_s)
        return feed.sample(out, target.inputs, target.telemetry(timing()),
                           wall_s=time.time(), mono_s=out.t_s,
                           valve_v=getattr(target, "valve_v", None),
                           bus=None if watch is None else watch.summary(time.time()),
                           reference_m=ref)

    return make
