"""The supervisor's PLC scan on asyncio: absolute deadlines, queued commands, publishing.

``ScanLoop`` calls ``scan(commands)`` (a ``StationLink.scan`` or the bus
process's scan) once per period and hands its outputs to ``on_scan`` (the
OPC UA server's ``publish``). Operator commands from any coroutine go
through ``submit``: they are queued and applied at the next scan, as a PLC
reads its command bits once per cycle, and ``submit`` returns that scan's
``CommandResult``.

Periods come from a ``runtime.clock.PeriodicTimer`` (timerfd,
absolute CLOCK_MONOTONIC deadlines) registered with the loop; missed
periods are counted from the expiration count and never caught up in a
burst. ``speed`` scales the period for simulated plants: with a
StationLink, ``speed=10`` runs station time ten times faster than the wall
clock; ``speed=None`` scans back to back (yielding to the loop between
scans), for tests.
"""

from __future__ import annotations

import asyncio
import math
from collections import deque
from collections.abc import Awaitable, Callable, Sequence

from runtime.clock import Expiry, PeriodicTimer
from supervisor.state_machine import Command, CommandResult, SupervisorOutputs
from supervisor.telemetry import TimingTelemetry

ScanFn = Callable[[Sequence[Command]], SupervisorOutputs]
OnScan = Callable[[SupervisorOutputs], Awaitable[None]]


class ScanLoop:
    def __init__(self, scan: ScanFn, scan_s: float, *, speed: float | None = 1.0,
                 on_scan: OnScan | None = None, window: int = 2000) -> None:
        if not (math.isfinite(scan_s) and scan_s > 0.0):
            raise ValueError(f"scan_s must be finite and > 0, got {scan_s!r}")
        if speed is not None and not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(f"speed must be finite and > 0 or None, got {speed!r}")
        self._scan = scan
        self.scan_s = scan_s
        self.speed = speed
        self.on_scan = on_scan
        self.scans = 0
        self.missed = 0
        self._lateness: deque[float] = deque(maxlen=window)
        self._queue: list[tuple[Command, asyncio.Future[CommandResult]]] = []
        self.last: SupervisorOutputs | None = None

    async def submit(self, cmd: Command) -> CommandResult:
        """Queue ``cmd`` for the next scan and wait for its result."""
        fut: asyncio.Future[CommandResult] = asyncio.get_running_loop().create_future()
        self._queue.append((cmd, fut))
        return await fut

    def timing(self) -> TimingTelemetry:
        lat = sorted(self._lateness)
        if not lat:
            return TimingTelemetry(scan_period_s=self.scan_s, missed_scans=self.missed)
        n = len(lat)
        return TimingTelemetry(
            scan_period_s=self.scan_s,
            scan_lateness_p50_s=lat[(n - 1) // 2],
            scan_lateness_p99_s=lat[min(n - 1, math.ceil(0.99 * n) - 1)],
            scan_lateness_max_s=lat[-1],
            missed_scans=self.missed,
        )

    async def _one(self) -> None:
        pending, self._queue = self._queue, []
        out = self._scan([c for c, _ in pending])
        for (_, fut), res in zip(pending, out.results, strict=True):
            if not fut.done():
                fut.set_result(res)
        self.scans += 1
        self.last = out
        if self.on_scan is not None:
            await self.on_scan(out)

    async def run(self, stop: asyncio.Event) -> None:
        """Scan until ``stop`` is set; pending commands then fail with CancelledError."""
        try:
            if self.speed is None:
                while not stop.is_set():
                    await self._one()
                    await asyncio.sleep(0)
                return
            await self._run_timed(stop)
        finally:
            for _, fut in self._queue:
                fut.cancel()
            self._queue = []

    async def _run_timed(self, stop: asyncio.Event) -> None:
        assert self.speed is not None
        expiries: asyncio.Queue[Expiry] = asyncio.Queue()
        stopped = asyncio.ensure_future(stop.wait())
        with PeriodicTimer(self.scan_s / self.speed) as timer:
            timer.attach(asyncio.get_running_loop(), expiries.put_nowait)
            timer.start()
            try:
                while not stop.is_set():
                    got = asyncio.ensure_future(expiries.get())
                    await asyncio.wait({got, stopped}, return_when=asyncio.FIRST_COMPLETED)
                    if not got.done():
                        got.cancel()
                        break
                    exp = got.result()
                    while not expiries.empty():  # serve the newest deadline only
                        later = expiries.get_nowait()
                        exp = Expiry(later.index, later.deadline, later.woke,
                                     exp.missed + later.missed + 1)
                    self.missed += exp.missed
                    self._lateness.append(exp.lateness_s)  # wall-clock seconds
                    await self._one()
            finally:
                stopped.cancel()
