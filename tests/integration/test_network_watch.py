"""Watch the bus: an experiment announces its bus (stderr, ``bus.json``), and
python-can's own tools attach to it: ``can.logger`` records a running
experiment, cantools decodes what it logged (the DBC, independently of
twinrig's codec), ``can.player`` replays the log into another bus."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import pytest

from bus import DBC_PATH
from tests.integration.runtime_helpers import ROOT, free_port, reaped, twinrig

pytestmark = pytest.mark.timeout(180)



def _wait_file(path: Path, proc: subprocess.Popen[str], timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert proc.poll() is None, f"exited with {proc.returncode} before writing {path}"
        assert time.monotonic() < deadline, f"no {path} within {timeout_s} s"
        time.sleep(0.05)


def _can_tool(tool: str, kwargs: dict[str, object], *args: str) -> subprocess.Popen[str]:
    """``python -m can.<tool>`` on the bus ``kwargs`` names (as bus.json has it)."""
    extra = [f"{k}={','.join(v) if isinstance(v, list) else v}"  # type: ignore[arg-type]
             for k, v in kwargs.items() if k not in ("interface", "channel")]
    argv = [sys.executable, "-m", f"can.{tool}", "-i", str(kwargs["interface"]),
            "-c", str(kwargs["channel"])]
    if extra:
        argv += ["--bus-kwargs", *extra]
    argv += args  # after the bus: can.player takes what follows its file as extra options
    return subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def test_can_logger_attaches_to_an_experiment_and_cantools_decodes_it(tmp_path: Path) -> None:
    out = tmp_path / "exp"
    log_path = tmp_path / "watched.log"
    exp = twinrig("experiment", "step", "--duration", "2", "--out", str(out))
    logger: subprocess.Popen[str] | None = None
    with reaped(exp):
        _wait_file(out / "bus.json", exp, 60)
        kwargs = json.loads((out / "bus.json").read_text())
        assert kwargs["interface"] == "zenoh" and kwargs["channel"].startswith("twinrig-")
        assert [e.rsplit(":", 1)[0] for e in kwargs["connect"]] == ["tcp/127.0.0.1"]
        logger = _can_tool("logger", kwargs, "-f", str(log_path))
        with reaped(logger):
            _, err = exp.communicate(timeout=150)
            assert exp.returncode == 0, err
            time.sleep(0.3)
            os.kill(logger.pid, signal.SIGINT)  # can.logger closes its file on Ctrl-C
            logger.wait(10)
    # the experiment said where its bus is, once, on stderr
    announced = [ln for ln in err.splitlines() if ln.startswith("[bus] ")]
    assert len(announced) == 1 and kwargs["channel"] in announced[0], err
    assert f"--bus-kwargs connect={kwargs['connect'][0]}" in announced[0]

    db = cantools.database.load_file(str(DBC_PATH))
    with can.LogReader(log_path) as reader:
        frames = list(reader)
    decoded = [(db.get_message_by_frame_id(f.arbitration_id).name,
                db.decode_message(f.arbitration_id, f.data)) for f in frames]
    names = {n for n, _ in decoded}
    assert {"TICK", "DAC_CMD_AX1", "DAC_CMD_AX2", "ADC_AX1", "ADC_AX2"} <= names, names
    # what the logger saw is what the controller commanded: each DAC command
    # decoded by cantools equals the trace's v1_v / v2_v of its tick (1 DAC code)
    with (out / "trace.csv").open() as fh:
        rows = {int(float(r["tick"])) & 0xFFFF: r for r in csv.DictReader(fh)}
    checked = 0
    for name, sig in decoded:
        if name.startswith("DAC_CMD_AX"):
            row = rows.get(int(sig["TICK_LO"]))
            if row is None:
                continue
            col = "v1_v" if name.endswith("1") else "v2_v"
            assert abs(float(sig["DAC_CODE"]) - float(row[col])) <= 20.0 / 65536 + 1e-9
            checked += 1
    assert checked >= 0.9 * 2 * len(rows), (checked, len(rows))

    # and can.player puts the recording back on a bus (another channel, ours)
    port = free_port()
    frames_in = [f for f in frames if not f.is_error_frame]
    with can.Bus(interface="zenoh", channel="replayed",
                 listen=[f"tcp/127.0.0.1:{port}"]) as rx:
        player = _can_tool("player", {"interface": "zenoh", "channel": "replayed",
                                      "connect": [f"tcp/127.0.0.1:{port}"]},
                           "--ignore-timestamps", str(log_path))
        got: list[can.Message] = []
        with reaped(player):
            deadline = time.monotonic() + 60
            while len(got) < len(frames_in) and time.monotonic() < deadline:
                msg = rx.recv(0.5)
                if msg is not None:
                    got.append(msg)
            _, perr = player.communicate(timeout=30)
            assert player.returncode == 0, perr
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == \
        [(m.arbitration_id, bytes(m.data)) for m in frames_in]
