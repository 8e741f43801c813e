"""Helpers for the runtime integration tests: free ports, children that never outlive a test,
an emulator and a controller node served in this process."""

from __future__ import annotations

import contextlib
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from controller.process import driver as controller_driver
from emulator.process import driver as emulator_driver

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie of ours is not running any more
    with contextlib.suppress(OSError):
        if Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1].startswith("Z"):
            return False
    return True


def twinrig(*args: str, stderr: int | None = subprocess.PIPE) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "twinrig.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=stderr, text=True,
                            start_new_session=True)


_pending: dict[tuple[int, str], bytes] = {}


def read_until(proc: subprocess.Popen[str], prefix: str, timeout: float,
               stream: str = "stdout") -> str:
    """The first line starting with ``prefix`` (other lines are skipped).

    Reads the pipe's fd directly (``select`` + ``os.read``) with a buffer of
    our own: a buffered ``readline`` may hold lines that ``select`` no
    longer sees."""
    fh = proc.stdout if stream == "stdout" else proc.stderr
    assert fh is not None
    fd = fh.fileno()
    key = (proc.pid, stream)
    deadline = time.monotonic() + timeout
    while True:
        buf = _pending.get(key, b"")
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            _pending[key] = buf
            text = line.decode(errors="replace")
            if text.startswith(prefix):
                return text.strip()
        left = deadline - time.monotonic()
        if left <= 0:
            break
        ready, _, _ = select.select([fd], [], [], left)
        if not ready:
            break
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        _pending[key] = buf + chunk
    raise TimeoutError(f"no line starting with {prefix!r} on {stream} within {timeout} s")


@contextlib.contextmanager
def reaped(*procs: subprocess.Popen[str]) -> Iterator[None]:
    """Kill (the process groups of) whatever is still running at the end."""
    try:
        yield
    finally:
        for p in procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(5)
            for fh in (p.stdout, p.stderr):
                if fh is not None:
                    fh.close()


def serve_pair(cfg: Any, log_path: Path) -> dict[str, Any]:
    """Emulator node in a thread, controller node in this one, on the config's bus; the
    controller's metrics."""
    stop, ready = threading.Event(), threading.Event()
    with open(log_path, "w") as sink:
        emu = threading.Thread(target=emulator_driver.serve, args=(cfg, stop),
                               kwargs={"ready": ready, "out": sink, "log": sink}, daemon=True)
        emu.start()
        try:
            assert ready.wait(30)
            m: dict[str, Any] = controller_driver.serve(cfg, out=sink, log=sink)
        finally:
            stop.set()
            emu.join(10)
    assert not emu.is_alive()
    return m
