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
from tests.integration.runtime_helpers import ROOT, free_port, read_until, reaped, twinrig

pytestmark = pytest.mark.timeout(180)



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
    """The logger joins before the run's first frame (CAN has no history: a
    tool that joins late sees the rest), through a router whose bus the
    experiment is told to use; what the experiment announces is what the
    logger opened."""
    out = tmp_path / "exp"
    log_path = tmp_path / "watched.log"
    port = free_port()
    router = twinrig("router", "--port", str(port))
    with reaped(router):
        read_until(router, "READY router", 30)
        kwargs = {"interface": "zenoh", "channel": "watched", "mode": "client",
                  "connect": [f"tcp/127.0.0.1:{port}"]}
        logger = _can_tool("logger", kwargs, "-f", str(log_path))
        with reaped(logger):
            read_until(logger, "Connected to ZenohBus", 60)
            exp = twinrig("experiment", "step", "--duration", "2", "--transport",
                          f"zenoh:watched?mode=client&connect=tcp/127.0.0.1:{port}",
                          "--out", str(out))
            with reaped(exp):
                _, err = exp.communicate(timeout=150)
            assert exp.returncode == 0, err
            time.sleep(0.3)
            os.kill(logger.pid, signal.SIGINT)  # can.logger closes its file on Ctrl-C
            logger.wait(10)
    # the experiment said where its bus is, once, on stderr and in bus.json
    assert json.loads((out / "bus.json").read_text()) == kwargs
    announced = [ln for ln in err.splitlines() if ln.startswith("[bus] ")]
    assert len(announced) == 1 and "'watched'" in announced[0], err
    assert f"--bus-kwargs connect=tcp/127.0.0.1:{port} mode=client" in announced[0]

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
    assert checked == 2 * len(rows), (checked, len(rows))  # every command, both axes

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
