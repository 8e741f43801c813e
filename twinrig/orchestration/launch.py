"""How the orchestrator starts a child: ``exec`` (a fresh interpreter) or ``fork``.

A fresh ``python -m twinrig.cli emulator ...`` spends ~1.5 s of CPU before it
is ready: imports (numpy, python-can, cantools, zenoh) and loading the
physics' numba kernels from their cache. One experiment pays that once; a
suite of them (``twinrig paper`` over the bus, 13-26 runs, CPU-bound on a
small machine) pays it twice per run. With ``fork`` the children are forked
from a fork server that did all of it once (:mod:`multiprocessing`'s
``forkserver``, preloading :mod:`twinrig.orchestration.warm`), so a child starts in
milliseconds; it then runs the very same ``twinrig.cli.main(argv)``.

Both give the orchestrator the same handle (``subprocess.Popen``'s ``pid``,
``stdout``, ``poll``, ``wait``, ``send_signal``, ``kill``, ``returncode``)
and the same child: its own session (Ctrl-C in a terminal reaches only the
orchestrator), stdout a pipe to the orchestrator, stderr its log file, stdin
``/dev/null``, the orchestrator's environment, and it stops (SIGTERM) when
the orchestrator dies. An exec'd child gets that from ``PR_SET_PDEATHSIG``;
a forked one is the fork server's child, so it watches the orchestrator's
``pidfd`` instead (Linux >= 5.3; the fork server is never killed on its own,
and it exits when its last client does).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import importlib
import logging
import multiprocessing as mp
import multiprocessing.reduction
import os
import select
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from typing import IO, Any

from runtime.common import LAUNCHERS

log = logging.getLogger(__name__)
PR_SET_PDEATHSIG = 1
#: Imported by the fork server before it forks anything.
WARM_MODULE = "twinrig.orchestration.warm"
_CLI_PREFIX = ("-m", "twinrig.cli")


def die_with_parent() -> None:
    """``PR_SET_PDEATHSIG`` = SIGTERM (runs in an exec'd child between fork and exec)."""
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def forkable(argv: Sequence[str]) -> bool:
    """Only ``python -m twinrig.cli ...`` of this interpreter can be forked instead."""
    return len(argv) > 3 and argv[0] == sys.executable and tuple(argv[1:3]) == _CLI_PREFIX


def start(argv: list[str], stderr: IO[str], env: dict[str, str],
          launcher: str = "exec") -> subprocess.Popen[str] | ForkedChild:
    """Start ``argv`` as described in the module docstring."""
    if launcher == "fork" and forkable(argv):
        try:
            return ForkedChild(argv, stderr, env)
        except (OSError, RuntimeError, ValueError, EOFError) as exc:  # no fork server here
            log.warning("cannot fork %s from the fork server (%s); starting it as a fresh "
                        "interpreter", argv[3], exc)
    if launcher not in LAUNCHERS:
        raise ValueError(f"launcher must be one of {LAUNCHERS}, got {launcher!r}")
    return subprocess.Popen(
        argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=stderr,
        text=True, bufsize=1, start_new_session=True, preexec_fn=die_with_parent, env=env)


# --------------------------------------------------------------------------- fork


_context_lock = threading.Lock()
_context: Any = None


def _fork_context() -> Any:
    """This process's fork server (started on first use, preloading the warm module)."""
    global _context
    with _context_lock:
        if _context is None:
            ctx = mp.get_context("forkserver")
            ctx.set_forkserver_preload([WARM_MODULE])
            _context = ctx
        return _context


class _PassFd:
    """An fd handed to the forked child (duplicated through the fork server's
    socket, as multiprocessing does for its own pipes)."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        return (_PassFd._rebuild, (multiprocessing.reduction.DupFd(self.fd),))

    @staticmethod
    def _rebuild(dup: Any) -> int:
        return int(dup.detach())


class ForkedChild:
    """``subprocess.Popen``'s API over a process forked from the fork server."""

    def __init__(self, argv: list[str], stderr: IO[str], env: dict[str, str]) -> None:
        self.args = argv
        self.returncode: int | None = None
        r, w = os.pipe()
        try:
            self._proc = _fork_context().Process(
                target=_child_main,
                args=(argv[3:], env, _PassFd(w), _PassFd(stderr.fileno()), os.getpid()),
                name=f"twinrig-{argv[3]}")
            self._proc.start()
        except BaseException:
            os.close(r)
            raise
        finally:
            os.close(w)
        self.pid: int = self._proc.pid
        self.stdout: IO[str] = open(r, encoding="utf-8", errors="replace")  # noqa: SIM115

    def poll(self) -> int | None:
        if self.returncode is None:
            code = self._proc.exitcode
            if code is not None:
                self.returncode = code
                self._proc.close()  # its status pipe
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self.returncode is None:
            self._proc.join(timeout)
        code = self.poll()
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return code

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _child_main(argv: list[str], env: dict[str, str], out_fd: int, err_fd: int,
                orchestrator: int) -> None:
    """The forked child: the same process an exec'd ``twinrig.cli`` child is."""
    os.setsid()
    devnull = os.open(os.devnull, os.O_RDONLY)
    for fd, target in ((devnull, 0), (out_fd, 1), (err_fd, 2)):
        os.dup2(fd, target)
        os.close(fd)
    sys.stdin = open(0, encoding="utf-8", closefd=False)  # noqa: SIM115
    sys.stdout = open(1, "w", buffering=1, encoding="utf-8", closefd=False)  # noqa: SIM115
    sys.stderr = open(2, "w", buffering=1, encoding="utf-8", closefd=False)  # noqa: SIM115
    os.environ.clear()
    os.environ.update(env)
    _watch(orchestrator)
    # The command an exec'd child runs (``python -m twinrig.cli``), found by the
    # same module name: the launcher knows the command line, not the CLI module.
    cli = importlib.import_module(_CLI_PREFIX[1])
    raise SystemExit(cli.main(argv))


def _watch(pid: int) -> None:
    """SIGTERM to this process when ``pid`` exits (a daemon thread on its pidfd)."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:  # gone already
        os.kill(os.getpid(), signal.SIGTERM)
        return
    except (AttributeError, OSError):  # pragma: no cover - no pidfd (old kernel, not Linux)
        return

    def wait() -> None:
        with contextlib.suppress(OSError, ValueError):
            select.select([fd], [], [])
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=wait, name="orchestrator-watch", daemon=True).start()
