"""Periodic deadlines from a Linux ``timerfd`` (CLOCK_MONOTONIC, absolute).

Python 3.11 has no ``os.timerfd_create`` (it came in 3.13), so the three
syscalls are called through ctypes on libc: ``timerfd_create``,
``timerfd_settime`` with ``TFD_TIMER_ABSTIME`` and ``timerfd_gettime`` is not
needed. The timer is armed once with an absolute first deadline ``t0`` and an
interval ``period``: the kernel then expires it on the grid ``t0 + n period``
by itself, so deadlines never drift with the time the work takes (there is
no "sleep for a period after the work").

Reading the fd gives the number of expirations since the last read (8-byte
native unsigned integer). More than one means periods were missed while the
caller was busy or descheduled: :class:`Expiry` reports them, and the caller
runs its work once for the newest deadline; it never replays the missed ones
in a burst.

Two ways to wait, the same timer:

- blocking: :meth:`PeriodicTimer.wait` (the emulator's 1 ms loop);
- asyncio: :meth:`PeriodicTimer.attach` registers the fd with
  ``loop.add_reader``; the callback runs on the loop as soon as the kernel
  marks the fd readable (the controller's 5 ms loop). ``asyncio.sleep`` is
  not used for periods: epoll timeouts are rounded to whole milliseconds.

``time.monotonic()`` is CLOCK_MONOTONIC on Linux, so deadlines and
``time.monotonic()`` readings compare directly.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import ctypes.util
import errno
import gc
import math
import os
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from paper.checks import require_positive

CLOCK_MONOTONIC = 1
TFD_TIMER_ABSTIME = 1
TFD_NONBLOCK = os.O_NONBLOCK
TFD_CLOEXEC = os.O_CLOEXEC
_U64 = struct.Struct("=Q")


class _Timespec(ctypes.Structure):
    _fields_ = (("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long))


class _Itimerspec(ctypes.Structure):
    _fields_ = (("it_interval", _Timespec), ("it_value", _Timespec))


_libc: ctypes.CDLL | None = None


def _lib() -> ctypes.CDLL:
    global _libc
    if _libc is None:
        lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        lib.timerfd_create.argtypes = (ctypes.c_int, ctypes.c_int)
        lib.timerfd_create.restype = ctypes.c_int
        lib.timerfd_settime.argtypes = (ctypes.c_int, ctypes.c_int,
                                        ctypes.POINTER(_Itimerspec), ctypes.POINTER(_Itimerspec))
        lib.timerfd_settime.restype = ctypes.c_int
        _libc = lib
    return _libc


def _timespec(seconds: float) -> _Timespec:
    ns = round(seconds * 1e9)
    return _Timespec(ns // 1_000_000_000, ns % 1_000_000_000)


def timerfd_available() -> bool:
    """True where the timerfd syscalls exist (Linux)."""
    try:
        fd = _lib().timerfd_create(CLOCK_MONOTONIC, TFD_CLOEXEC)
    except (OSError, AttributeError):
        return False
    if fd < 0:
        return False
    os.close(fd)
    return True


@dataclass(frozen=True)
class Expiry:
    """One wake-up of the timer.

    ``index``: grid index of the newest deadline that has passed (0 = first);
    ``deadline``: that deadline (``time.monotonic()`` seconds);
    ``woke``: ``time.monotonic()`` when the caller read the timer;
    ``missed``: deadlines that passed unserved since the previous wake-up.
    """

    index: int
    deadline: float
    woke: float
    missed: int

    @property
    def lateness_s(self) -> float:
        return self.woke - self.deadline


class PeriodicTimer:
    """Absolute-deadline periodic timer on CLOCK_MONOTONIC (see module docstring)."""

    def __init__(self, period_s: float, *, nonblocking: bool = False) -> None:
        require_positive("period_s", period_s)
        self.period_s = float(period_s)
        flags = TFD_CLOEXEC | (TFD_NONBLOCK if nonblocking else 0)
        fd = _lib().timerfd_create(CLOCK_MONOTONIC, flags)
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_create: {os.strerror(err)}")
        self.fd: int = fd
        self.t0: float | None = None
        self._served = -1  # grid index of the last deadline handed out
        self._loop: asyncio.AbstractEventLoop | None = None

    # ------------------------------------------------------------------ arming

    def start(self, t0: float | None = None) -> float:
        """Arm the timer: first deadline ``t0`` (default: the next whole period
        from now plus one), then every ``period_s``. Returns ``t0``."""
        if t0 is None:
            now = time.monotonic()
            t0 = (math.floor(now / self.period_s) + 2) * self.period_s
        spec = _Itimerspec(_timespec(self.period_s), _timespec(t0))
        if _lib().timerfd_settime(self.fd, TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")
        self.t0 = t0
        self._served = -1
        return t0

    def next_deadline(self) -> float:
        """The deadline the next :meth:`read` hands out (unless it is missed)."""
        return self.deadline(self._served + 1)

    def deadline(self, index: int) -> float:
        if self.t0 is None:
            raise RuntimeError("timer not started")
        return self.t0 + index * self.period_s

    # ------------------------------------------------------------------ reading

    def read(self) -> Expiry | None:
        """Read the expiration count (blocks unless non-blocking); ``None`` if
        a non-blocking read found nothing."""
        try:
            data = os.read(self.fd, 8)
        except BlockingIOError:
            return None
        except OSError as exc:  # pragma: no cover - EINTR is retried by Python
            if exc.errno == errno.EAGAIN:
                return None
            raise
        woke = time.monotonic()
        (count,) = _U64.unpack(data)
        index = self._served + count
        missed = count - 1
        self._served = index
        return Expiry(index, self.deadline(index), woke, missed)

    wait = read  # blocking form reads naturally as "wait for the next deadline"

    # ------------------------------------------------------------------ asyncio

    def attach(self, loop: asyncio.AbstractEventLoop, callback: Callable[[Expiry], None]) -> None:
        """Call ``callback(expiry)`` on ``loop`` at every expiry (non-blocking fd)."""
        os.set_blocking(self.fd, False)

        def ready() -> None:
            exp = self.read()
            if exp is not None:
                callback(exp)

        loop.add_reader(self.fd, ready)
        self._loop = loop

    def detach(self) -> None:
        if self._loop is not None:
            self._loop.remove_reader(self.fd)
            self._loop = None

    def close(self) -> None:
        self.detach()
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> PeriodicTimer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Stopwatch:
    """Wall time and this process's CPU (every thread: ``time.process_time``)
    since it was made: what a run loop took, and of how much of a core; and the
    CPU of the thread that made it (the loop's own, ``time.thread_time``), so a
    report can tell the loop from the threads of the bus (Zenoh's network
    threads, python-can's)."""

    def __init__(self) -> None:
        self._wall, self._cpu = time.monotonic(), time.process_time()
        self._thread_cpu = time.thread_time()

    def elapsed(self) -> tuple[float, float]:
        """``(wall_s, cpu_s)`` since construction."""
        return time.monotonic() - self._wall, time.process_time() - self._cpu

    def thread_cpu_s(self) -> float:
        """CPU of the calling thread since construction (call it from the thread
        that made the stopwatch)."""
        return time.thread_time() - self._thread_cpu


class GcWatch:
    """Python's cyclic garbage collector during a run.

    :meth:`start` collects once and freezes what exists (``gc.freeze``: the
    modules, the DBC, the law, the station, some 70 000 objects), so a full
    collection during the run scans only what the run allocated: a full
    collection of the start-up heap takes ~16 ms on the reference machine,
    three control periods. Every collection from then on is timed (the
    report's ``gc`` block: count, full collections, longest pause); each one
    longer than ``long_s`` is kept with when it came (seconds since
    :meth:`start`), its generation, what it collected and the thread it ran
    in (``long_pauses``, the first ``keep``), so a report can tell which
    phase of a run allocates."""

    def __init__(self, long_s: float = 0.002, keep: int = 20) -> None:
        self.collections = 0
        self.full = 0
        self.max_pause_s = 0.0
        self.total_s = 0.0
        self.long_s = long_s
        self.keep = keep
        self.long_pauses: list[dict[str, float | int | str]] = []
        self.long_count = 0
        self._t0 = 0.0
        self._t_start = 0.0
        self._on = False

    def start(self) -> GcWatch:
        gc.collect()
        gc.freeze()
        self._t_start = time.perf_counter()
        if not self._on:
            gc.callbacks.append(self._callback)
            self._on = True
        return self

    def stop(self) -> None:
        if self._on:
            gc.callbacks.remove(self._callback)
            self._on = False
            gc.unfreeze()  # a later run in this process freezes its own heap

    def _callback(self, phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        now = time.perf_counter()
        pause = now - self._t0
        self.collections += 1
        self.full += info.get("generation") == 2
        self.total_s += pause
        self.max_pause_s = max(self.max_pause_s, pause)
        if pause > self.long_s:
            self.long_count += 1
            if len(self.long_pauses) < self.keep:
                self.long_pauses.append({
                    "at_s": round(self._t0 - self._t_start, 3), "pause_s": round(pause, 6),
                    "generation": info.get("generation", -1),
                    "collected": info.get("collected", 0),
                    "thread": threading.current_thread().name})

    def summary(self) -> dict[str, float | int]:
        return {"collections": self.collections, "full": self.full,
                "max_pause_s": self.max_pause_s, "total_s": self.total_s,
                "long": self.long_count}


def bus_thread_priority(priority: int) -> None:
    """Before a bus is opened: its library's receive/send threads (which inherit
    the opening thread's policy) run SCHED_FIFO at ``priority // 2`` (above a
    loaded host's normal processes, below the control loops); no-op if refused."""

    if priority <= 1:
        return
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority // 2))


def realtime_priority(priority: int) -> str:
    """Put this process (and threads it starts from now on) under SCHED_FIFO at
    ``priority`` if the OS lets it; returns what it runs under, for the run's timing
    report (e.g. ``"SCHED_FIFO 20"`` or ``"SCHED_OTHER (SCHED_FIFO refused: ...)"``).
    A loop that sleeps on a timerfd between periods yields the CPU at every period,
    and the kernel's RT throttling (``sched_rt_runtime_us``) bounds it anyway."""

    if priority <= 0:
        return "SCHED_OTHER"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        return f"SCHED_OTHER (SCHED_FIFO {priority} refused: {why})"
    return f"SCHED_FIFO {priority}"
