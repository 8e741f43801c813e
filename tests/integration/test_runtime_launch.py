"""twinrig.orchestration.launch: a child forked from the warm fork server is the same
child as an exec'd one (output, exit code, session, signals), through the same
``subprocess.Popen``-like handle."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests.integration.runtime_helpers import free_port
from twinrig.orchestration import launch
from twinrig.orchestration.launch import ForkedChild

pytestmark = pytest.mark.timeout(120)
CLI = [sys.executable, "-m", "twinrig.cli"]


def _start(tmp_path: Path, launcher: str, *args: str) -> tuple[subprocess.Popen[str] | ForkedChild,
                                                               Path]:
    log_path = tmp_path / f"{launcher}.log"
    with log_path.open("w") as log:
        p = launch.start([*CLI, *args], log, dict(os.environ), launcher)
    assert isinstance(p, ForkedChild) == (launcher == "fork")
    return p, log_path


@pytest.mark.parametrize("launcher", ["exec", "fork"])
def test_a_user_mistake_is_one_line_and_exit_2(tmp_path: Path, launcher: str) -> None:
    p, log = _start(tmp_path, launcher, "experiment", "step", "--transport", "virtual",
                    "--out", str(tmp_path / "out"))
    assert p.stdout is not None
    assert p.stdout.read() == ""
    assert p.wait(60) == 2 and p.returncode == 2 and p.poll() == 2
    err = log.read_text()
    assert err.count("\n") == 1 and "cannot connect separate processes" in err, err


def test_identify_prints_the_same_json_either_way(tmp_path: Path) -> None:
    got = {}
    for launcher in ("exec", "fork"):
        p, log = _start(tmp_path, launcher, "identify", "--json", "--seed", "3")
        assert p.stdout is not None
        out = p.stdout.read()
        assert p.wait(60) == 0, log.read_text()
        got[launcher] = json.loads(out)
    assert got["fork"] == got["exec"] and got["fork"]


@pytest.mark.parametrize("launcher", ["exec", "fork"])
def test_own_session_wait_timeout_and_signals(tmp_path: Path, launcher: str) -> None:
    # a lockstep emulator waits for ticks until it is stopped
    p, log = _start(tmp_path, launcher, "emulator", "--transport",
                    f"zenoh:launch-{launcher}?listen=tcp/127.0.0.1:{free_port()}",
                    "--clock", "lockstep")
    try:
        assert p.stdout is not None
        assert p.stdout.readline().startswith("READY emulator"), log.read_text()
        assert os.getsid(p.pid) == p.pid and os.getpgid(p.pid) == p.pid  # Ctrl-C-proof
        with pytest.raises(subprocess.TimeoutExpired):
            p.wait(0.2)
        assert p.poll() is None and p.returncode is None
        p.send_signal(signal.SIGTERM)  # a clean stop: its STOPPED line, exit 0
        assert p.wait(30) == 0, log.read_text()
        assert p.stdout.readline().startswith("STOPPED")
        p.kill()  # after the exit: nothing to signal, no error
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)


def test_sigkill_reads_as_minus_nine(tmp_path: Path) -> None:
    p, _ = _start(tmp_path, "fork", "emulator", "--transport",
                  f"zenoh:launch-kill?listen=tcp/127.0.0.1:{free_port()}", "--clock", "lockstep")
    assert p.stdout is not None and p.stdout.readline().startswith("READY")
    p.kill()
    assert p.wait(10) == -signal.SIGKILL


def test_only_twinrig_cli_is_forked(tmp_path: Path) -> None:
    with (tmp_path / "log").open("w") as log:
        p = launch.start(["/bin/sh", "-c", "echo hi"], log, dict(os.environ), "fork")
        assert isinstance(p, subprocess.Popen)
        assert p.communicate(timeout=10)[0] == "hi\n"
        with pytest.raises(ValueError, match="launcher"):
            launch.start(["/bin/true"], log, {}, "spawn")


def test_without_a_fork_server_the_child_is_execd(tmp_path: Path, monkeypatch,
                                                   caplog) -> None:
    def broken() -> None:
        raise RuntimeError("no fork server on this platform")

    monkeypatch.setattr(launch, "_fork_context", broken)
    with (tmp_path / "f.log").open("w") as err:
        q = launch.start([*CLI, "identify", "--json"], err, dict(os.environ), "fork")
    assert isinstance(q, subprocess.Popen) and q.wait(60) == 0
    assert "cannot fork identify" in caplog.text and "fresh interpreter" in caplog.text
