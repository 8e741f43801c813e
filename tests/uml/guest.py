"""Boot a User-Mode Linux guest, run one command inside it, collect the result.

The guest is Debian's ``user-mode-linux`` kernel (``/usr/bin/linux.uml``,
6.1, with ``vcan``, ``can-raw`` and ``can-gw`` as modules) booted with the
host's root file system read-only over hostfs, so the project and its
``.venv`` are visible at the same paths, and one writable host folder per run
(``run_dir``). :file:`guest_init.sh` is PID 1: it mounts what is needed,
loads the CAN modules, brings up loopback (no other network) and creates
the vcan interfaces, runs the command with
``HOME``/``TMPDIR``/``NUMBA_CACHE_DIR`` on a tmpfs, writes the command's output
and exit code into ``run_dir`` and powers the guest off.

``linux.uml`` always exits 0, so the verdict is the ``exit_code`` file; a
missing one means the guest failed before or while running the command
(:attr:`GuestResult.stage` says where). The guest runs in its own process
group, killed as a whole on timeout and checked empty afterwards.

Hosts whose XSAVE area is larger than the 2696 bytes UML 6.1 saves (CPUs with
AMX) refuse UML's short ``PTRACE_SETREGSET``; :file:`xstate_shim.c` is then
compiled once (gcc) and preloaded into ``linux.uml`` to pad those calls.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
INIT_SCRIPT = HERE / "guest_init.sh"
SHIM_SOURCE = HERE / "xstate_shim.c"

LINUX_UML = Path("/usr/bin/linux.uml")
UML_MODULES = Path("/usr/lib/uml/modules")
#: What the guest needs from the host's root (it sees the host's /usr).
REQUIRED_TOOLS = ("modprobe", "ip", "candump", "cangen", "cangw", "canplayer")
#: How to get them on Debian/Ubuntu.
INSTALL_HINT = "apt-get install user-mode-linux can-utils kmod"
#: Set inside the guest for the command: tests use it to know where they run.
GUEST_ENV = "TWINRIG_UML_GUEST"
#: Set inside the guest: the writable run folder (results, measurements).
RESULTS_ENV = "TWINRIG_GUEST_RESULTS"

DEFAULT_IFACES = ("vcan0", "vcan1")


class GuestError(AssertionError):
    """The guest did not boot, did not run the command, or the command failed.

    The message carries the guest's own output (console, init log, command
    output) so a failing host test shows what happened inside.
    """


@dataclass(frozen=True)
class GuestResult:
    """What one guest run left behind."""

    command: tuple[str, ...]
    run_dir: Path
    exit_code: int | None  # None: the command never finished
    stage: str  # last step the guest reached: boot, modules, vcan, command, done
    output: str  # the command's stdout + stderr
    console: str  # linux.uml's own stdout/stderr (kernel, early init)
    init_log: str
    failure: str  # guest_init's own failure message, if any
    timed_out: bool
    wall_s: float  # launch of linux.uml to its exit (host clock)
    boot_s: float | None  # launch to the command's start (host clock; UML shares it)
    command_s: float | None  # command start to the end of the run
    leftover_pids: tuple[int, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return self.exit_code == 0 and not self.timed_out and not self.leftover_pids

    def describe(self) -> str:
        """Everything the guest said, for an assertion message."""
        rc = "none (the command did not finish)" if self.exit_code is None else self.exit_code
        lines = [
            f"UML guest run in {self.run_dir}",
            f"  command:   {shlex.join(self.command)}",
            f"  exit code: {rc}; stage reached: {self.stage or 'none (guest did not start init)'}",
            f"  timed out: {self.timed_out}; wall {self.wall_s:.1f} s",
        ]
        if self.failure:
            lines.append(f"  guest init failure: {self.failure}")
        if self.leftover_pids:
            lines.append(f"  processes left behind (killed): {list(self.leftover_pids)}")
        if "ptrace set fp regs failed" in self.console:
            lines.append(
                "  hint: this host's XSAVE area is larger than UML 6.1 saves (AMX CPU);"
                " tests/uml/xstate_shim.c must be preloaded: is a C compiler (cc) installed?"
            )
        for title, text in (
            ("command output", self.output),
            ("guest init log", self.init_log),
            ("linux.uml console", self.console),
        ):
            lines.append(f"----- {title} -----")
            lines.append(_tail(text) if text.strip() else "(empty)")
        return "\n".join(lines)

    def check(self) -> GuestResult:
        """Raise :class:`GuestError` unless the command exited 0; return self."""
        if not self.ok:
            raise GuestError(self.describe())
        return self


def _tail(text: str, limit: int = 12000) -> str:
    return text if len(text) <= limit else "[... cut ...]\n" + text[-limit:]


def unavailable_reason() -> str | None:
    """Why a guest cannot be booted here, or ``None`` when it can."""
    if sys.platform != "linux":
        return "User-Mode Linux needs a Linux host"
    if not os.access(LINUX_UML, os.X_OK):
        return f"{LINUX_UML} not found: {INSTALL_HINT}"
    if not any(UML_MODULES.glob("*/kernel/drivers/net/can/vcan.ko*")):
        return f"no vcan module under {UML_MODULES}: {INSTALL_HINT}"
    missing = [tool for tool in REQUIRED_TOOLS if shutil.which(tool) is None]
    if missing:
        return f"missing {', '.join(missing)} for the guest: {INSTALL_HINT}"
    return None


#: The guest kernel's modules for network namespaces with delay (veth links, tc netem).
NETEM_MODULES = ("veth", "sch_netem")


def netem_unavailable_reason() -> str | None:
    """Why a guest cannot run namespaces with ``tc netem``, or ``None``."""
    why = unavailable_reason()
    if why is not None:
        return why
    for module in NETEM_MODULES:
        if not any(UML_MODULES.glob(f"*/kernel/**/{module}.ko*")):
            return f"the guest kernel has no {module} module under {UML_MODULES}"
    return None


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "twinrig" / "uml"


def numba_cache_dir() -> Path:
    """The guests' numba cache (mounted writable into each): the emulator's
    compiled kernels, filled on the host by :func:`warm_numba_cache`."""
    return cache_dir() / "numba"


#: What compiles every numba kernel the emulator uses: one tick of the
#: physics station (the same as the emulator process's own warm-up).
_WARM_KERNELS = (
    "from emulator.station import Station, StationParams\n"
    "Station(StationParams(), plant='physics', seed=0, start_pos_m=(0.0, 0.0)).tick()\n"
)


def warm_numba_cache(folder: Path, timeout_s: float = 300.0) -> float:
    """Compile the emulator's numba kernels on the host into ``folder`` (a
    no-op when it is already complete) and return the seconds it took.

    A cold compile inside a guest is an order of magnitude slower than on the
    host (UML pays for every page fault), long enough to outlast a process's
    readiness wait on a loaded machine. The guests see the host's files at
    the same paths and run on the same CPU, so what the host compiled loads
    in the guest as it is. Raises ``RuntimeError`` with the compiler's output
    when the compile fails."""
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-c", _WARM_KERNELS],
        cwd=ROOT,
        env={**os.environ, "NUMBA_CACHE_DIR": str(folder)},
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )
    if proc.returncode != 0:
        raise RuntimeError(
            f"compiling the emulator's numba kernels into {folder} failed "
            f"(exit {proc.returncode}):\n{_tail(proc.stdout + proc.stderr)}"
        )
    return time.monotonic() - t0


def cache_snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file below ``folder``: relative path -> (size, mtime in ns)."""
    out = {}
    for path in sorted(folder.rglob("*")):
        if path.is_file():
            st = path.stat()
            out[str(path.relative_to(folder))] = (st.st_size, st.st_mtime_ns)
    return out


def xstate_shim() -> Path | None:
    """The compiled LD_PRELOAD shim (built once per source version), or
    ``None`` when there is no C compiler (the guest may then fail to start
    on AMX hosts, and its console says ``ptrace set fp regs failed``)."""
    source = SHIM_SOURCE.read_bytes()
    digest = hashlib.sha256(source).hexdigest()[:16]
    target = cache_dir() / f"xstate_shim-{digest}.so"
    if target.exists():
        return target
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        return None
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        out = Path(tmp) / target.name
        subprocess.run(
            [cc, "-O2", "-shared", "-fPIC", "-o", str(out), str(SHIM_SOURCE), "-ldl"],
            check=True,
            capture_output=True,
            timeout=60,
        )
        os.replace(out, target)  # atomic: concurrent builders agree
    return target


def _group_pids(pgid: int) -> list[int]:
    """Live processes of a process group (from /proc)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        # fields[0] is the state, fields[2] the process group
        if int(fields[2]) == pgid and fields[0] != "Z":
            pids.append(int(entry.name))
    return pids


def _kill_group(pgid: int) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.killpg(pgid, signal.SIGKILL)


def run_in_guest(
    command: Sequence[str],
    *,
    run_dir: Path | None = None,
    cwd: Path = ROOT,
    env: Mapping[str, str] | None = None,
    ifaces: Sequence[str] = DEFAULT_IFACES,
    writable: Sequence[Path] = (),
    timeout_s: float = 120.0,
    mem: str = "512M",
    modules: Sequence[str] = (),
) -> GuestResult:
    """Boot a guest, run ``command`` in ``cwd`` with ``env`` added, power off.

    ``writable``: more host folders the guest may write to (besides
    ``run_dir``), e.g. a numba cache kept between runs. ``modules``: guest
    kernel modules to load besides the CAN ones (e.g. ``veth``, ``sch_netem``
    for network namespaces with delay).

    Never raises for a guest-side failure: look at the result (or call
    :meth:`GuestResult.check`). Raises ``RuntimeError`` when UML is not
    installed (see :func:`unavailable_reason`).
    """
    reason = unavailable_reason()
    if reason is not None:
        raise RuntimeError(reason)
    if run_dir is None:
        run_dir = Path(tempfile.mkdtemp(prefix="twinrig-uml-"))
    run_dir = run_dir.resolve()
    run_dir.mkdir(parents=True, exist_ok=True)
    for stale in ("stage", "exit_code", "output", "init.log", "failure", "command_started",
                  "modules"):
        (run_dir / stale).unlink(missing_ok=True)

    guest_env = {GUEST_ENV: "1", RESULTS_ENV: str(run_dir), **(env or {})}
    (run_dir / "env.sh").write_text(
        "".join(f"export {k}={shlex.quote(v)}\n" for k, v in guest_env.items())
    )
    (run_dir / "command.sh").write_text(
        f"cd {shlex.quote(str(cwd))} && exec {shlex.join(command)}\n"
    )
    (run_dir / "ifaces").write_text(" ".join(ifaces) + "\n")
    (run_dir / "modules").write_text(" ".join(modules) + "\n")
    extra = [Path(d).resolve() for d in writable]
    if any(c in str(d) for d in (run_dir, *extra) for c in " ,"):
        raise ValueError("guest folders must not contain spaces or commas (hostfs mount options)")
    for d in extra:
        d.mkdir(parents=True, exist_ok=True)
    (run_dir / "mounts").write_text(" ".join(map(str, extra)) + "\n")
    # Kernel arguments with a '.' are taken for module parameters and dropped,
    # so the run folder reaches init through this wrapper, not the command line.
    init = run_dir / "init"
    init.write_text(
        f"#!/bin/sh\nexec /bin/sh {shlex.quote(str(INIT_SCRIPT))} {shlex.quote(str(run_dir))}\n"
    )
    init.chmod(0o755)

    host_env = dict(os.environ)
    shim = xstate_shim()
    if shim is not None:
        host_env["LD_PRELOAD"] = str(shim)
    argv = [
        str(LINUX_UML),
        f"mem={mem}",
        "root=/dev/root",
        "rootfstype=hostfs",
        "rootflags=/",
        "ro",
        f"init={init}",
        "con0=null,fd:1",
        "con=null",
        "ssl=null",
        "quiet",
    ]
    console_path = run_dir / "console"
    t0 = time.time()
    timed_out = False
    with console_path.open("wb") as console:
        proc = subprocess.Popen(
            argv,
            stdin=subprocess.DEVNULL,
            stdout=console,
            stderr=subprocess.STDOUT,
            env=host_env,
            cwd=run_dir,
            start_new_session=True,  # its own process group: killed as a whole
        )
        pgid = proc.pid
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            timed_out = True
        finally:
            _kill_group(pgid)  # UML helpers (and a hung guest) go with it
            proc.wait()
    wall_s = time.time() - t0
    deadline = time.monotonic() + 5.0
    while (leftover := _group_pids(pgid)) and time.monotonic() < deadline:
        _kill_group(pgid)
        time.sleep(0.05)

    def read(name: str) -> str:
        path = run_dir / name
        return path.read_text(errors="replace") if path.exists() else ""

    rc_text = read("exit_code").strip()
    started = read("command_started").strip()
    boot_s = float(started) - t0 if started else None
    return GuestResult(
        command=tuple(command),
        run_dir=run_dir,
        exit_code=int(rc_text) if rc_text.lstrip("-").isdigit() else None,
        stage=read("stage").strip(),
        output=read("output"),
        console=read("console"),
        init_log=read("init.log"),
        failure=read("failure").strip(),
        timed_out=timed_out,
        wall_s=wall_s,
        boot_s=boot_s,
        command_s=(wall_s - boot_s) if boot_s is not None else None,
        leftover_pids=tuple(leftover),
    )


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tests.uml.guest [--timeout S] -- COMMAND ...``: run a command
    in a guest from the repository root and print what happened."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m tests.uml.guest", description=main.__doc__)
    parser.add_argument("--timeout", type=float, default=120.0)
    parser.add_argument("--run-dir", type=Path)
    parser.add_argument("command", nargs="+")
    args = parser.parse_args(argv)
    result = run_in_guest(args.command, run_dir=args.run_dir, timeout_s=args.timeout)
    sys.stdout.write(result.output)
    print(
        f"[guest: exit {result.exit_code}, stage {result.stage}, boot "
        f"{result.boot_s if result.boot_s is None else round(result.boot_s, 2)} s, "
        f"wall {result.wall_s:.2f} s, run dir {result.run_dir}]",
        file=sys.stderr,
    )
    if not result.ok:
        print(result.describe(), file=sys.stderr)
    return 0 if result.ok else 1


if __name__ == "__main__":
    sys.exit(main())
