"""Realtime runs: timing reported, watchdog on a killed controller, 0 V on SIGTERM.

Timing numbers are not asserted (this machine is shared and noisy): only
that every figure is there and plausible.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import can
import numpy as np
import pytest

from bus.codec import Codec
from bus.messages import DacCommand, Heartbeat, Process, ProcessState, from_decoded
from bus.zenoh_bus import ZenohBus
from paper.arx import TABLE1_G1, TABLE1_G2
from runtime.output import read_csv
from tests.integration.runtime_helpers import free_port, read_until, reaped, twinrig

STATS = ("p50", "p99", "max")


def ident_file(tmp_path: Path) -> Path:
    path = tmp_path / "ident.json"
    path.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    return path


@pytest.mark.timeout(60)
def test_realtime_experiment_completes_and_reports_timing(tmp_path: Path) -> None:
    out = tmp_path / "rt"
    p = twinrig("experiment", "step", "--clock", "realtime", "--duration", "2",
                "--out", str(out), "--record", str(tmp_path / "bus.log"), "--no-opcua")
    with reaped(p):
        _, err = p.communicate(timeout=50)
    assert p.returncode == 0, err
    m = json.loads((out / "metrics.json").read_text())
    assert m["clock"] == "realtime" and m["completed"] is True
    t = m["timing"]
    assert t["period_s"] == 0.005
    # every deadline of the 2 s is either run or counted as missed (load varies here)
    assert t["ticks"] >= 40 and t["ticks"] + t["missed_periods"] <= 400
    for key in ("lateness_s", "compute_s", "round_trip_s", "sensor_age_s"):
        assert set(t[key]) == set(STATS), key
        assert 0.0 <= t[key]["p50"] <= t[key]["p99"] <= t[key]["max"] < 1.0, (key, t[key])
    assert t["round_trip_s"]["p50"] < 0.05 and t["sensor_age_s"]["p50"] < 0.05
    assert m["sync_error"]["max_abs_m"] < 5e-3  # it controlled something
    assert "missed_ticks" in m["emulator"] and m["emulator"]["ticks"] > 1500
    trace = read_csv(out / "trace.csv")  # the emulator's truth joined on the command's tick
    assert np.mean(np.isfinite(trace["y1_true_m"])) > 0.5
    assert np.nanmax(np.abs(trace["y1_true_m"] - trace["y1_m"])) < 2e-3
    codec = Codec()  # the recording holds both processes' frames, as the DBC decodes them
    with can.LogReader(tmp_path / "bus.log") as reader:
        names = {codec.name_of(msg.arbitration_id) for msg in reader}
    assert {"TICK", "DAC_CMD_AX1", "ADC_AX2", "ADC_P_AX1", "HB_EMULATOR", "CTRL_STATUS"} <= names
    print("\nrealtime 2 s: lateness p50/p99/max "
          + "/".join(f"{t['lateness_s'][k] * 1e6:.0f}" for k in STATS)
          + f" us, missed {t['missed_periods']}, round trip p50/p99 "
          + "/".join(f"{t['round_trip_s'][k] * 1e3:.2f}" for k in ("p50", "p99")) + " ms")


def _observer(chan: str, port: int) -> ZenohBus:
    bus = ZenohBus(channel=chan, connect=[f"tcp/127.0.0.1:{port}"])
    assert bus.wait_for_peers(1, timeout=10)
    return bus


def _frames(bus: can.BusABC, codec: Codec, seconds: float) -> list[object]:
    out: list[object] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = bus.recv(timeout=0.05)
        if msg is not None and (d := codec.try_decode(msg)) is not None:
            out.append(from_decoded(d))
    return out


def _start_pair(tmp_path: Path, chan: str, port: int) -> tuple:
    emu = twinrig("emulator", "--transport", f"zenoh:{chan}?listen=tcp/127.0.0.1:{port}",
                  "--clock", "realtime", "--start-mm", "20")
    read_until(emu, "READY", 30)
    ctl = twinrig("controller", "--transport", f"zenoh:{chan}?connect=tcp/127.0.0.1:{port}",
                  "--clock", "realtime", "--scenario", "sine", "--duration", "30",
                  "--ident", str(ident_file(tmp_path)), "--out", str(tmp_path / "ctl"))
    return emu, ctl


@pytest.mark.timeout(60)
def test_killed_controller_trips_the_emulator_watchdog(tmp_path: Path) -> None:
    port, chan = free_port(), f"wd{os.getpid()}"
    codec = Codec()
    emu, ctl = _start_pair(tmp_path, chan, port)
    with reaped(emu, ctl):
        read_until(ctl, "READY", 30)
        obs = _observer(chan, port)
        try:
            seen: list[object] = []
            for _ in range(10):  # commands flowing (a loaded machine may trip it now and then)
                seen += _frames(obs, codec, 0.3)
                if any(isinstance(f, Heartbeat) and f.process is Process.EMULATOR
                       and f.state is ProcessState.RUNNING and f.fault_code == 0 for f in seen):
                    break
            else:
                pytest.fail("the emulator never reported RUNNING with valid commands")
            assert any(isinstance(f, DacCommand) for f in seen)
            ctl.send_signal(signal.SIGKILL)  # no chance to send a last 0 V
            ctl.wait(5)
            lines: dict[str, str] = {}
            while len(lines) < 2:  # the emulator's log says so, for each axis
                line = read_until(emu, "emulator: command timeout axis", 5, "stderr")
                lines[line.split("axis ")[1][0]] = line
            assert all("valve input 0.000 V" in ln for ln in lines.values()), lines
            after = [f for f in _frames(obs, codec, 0.5)
                     if isinstance(f, Heartbeat) and f.process is Process.EMULATOR]
            assert after and after[-1].fault_code == 0b11  # both axes centred
            assert after[-1].state is ProcessState.READY
        finally:
            obs.shutdown()
        emu.send_signal(signal.SIGTERM)
        assert emu.wait(10) == 0


@pytest.mark.timeout(60)
def test_sigterm_controller_commands_zero_volts_and_writes_results(tmp_path: Path) -> None:
    port, chan = free_port(), f"st{os.getpid()}"
    codec = Codec()
    emu, ctl = _start_pair(tmp_path, chan, port)
    with reaped(emu, ctl):
        read_until(ctl, "READY", 30)
        obs = _observer(chan, port)
        try:
            _frames(obs, codec, 0.3)
            ctl.send_signal(signal.SIGTERM)
            cmds = [f for f in _frames(obs, codec, 1.0) if isinstance(f, DacCommand)]
            assert ctl.wait(10) == 0
        finally:
            obs.shutdown()
        last = {c.axis: c.dac_code for c in cmds}
        assert last == {1: 32768, 2: 32768}  # code 32768 = 0 V exactly
        m = json.loads((tmp_path / "ctl" / "metrics.json").read_text())
        assert m["completed"] is False and m["timing"]["ticks"] > 10
        assert (tmp_path / "ctl" / "trace.csv").stat().st_size > 1000
        emu.send_signal(signal.SIGTERM)
        assert emu.wait(10) == 0


@pytest.mark.timeout(60)
def test_controller_follows_the_supervisor_heartbeat(tmp_path: Path) -> None:
    """start = "supervisor": 0 V until HB_SUPERVISOR says RUNNING, stop when it leaves."""
    from bus.messages import SupervisorState

    port, chan = free_port(), f"sv{os.getpid()}"
    codec = Codec()
    cfg = tmp_path / "supervised.toml"
    cfg.write_text('[controller]\nstart = "supervisor"\nclock = "realtime"\n')
    emu = twinrig("emulator", "--transport", f"zenoh:{chan}?listen=tcp/127.0.0.1:{port}",
                  "--clock", "realtime", "--start-mm", "100")
    read_until(emu, "READY", 30)
    ctl = twinrig("controller", "--config", str(cfg),
                  "--transport", f"zenoh:{chan}?connect=tcp/127.0.0.1:{port}",
                  "--scenario", "sine", "--duration", "30",
                  "--ident", str(ident_file(tmp_path)), "--out", str(tmp_path / "ctl"))
    with reaped(emu, ctl):
        read_until(ctl, "READY", 30)
        obs = _observer(chan, port)
        alive = 0

        def beat(state: SupervisorState, seconds: float) -> list[object]:
            nonlocal alive
            got: list[object] = []
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                obs.send(Heartbeat(Process.SUPERVISOR, state, alive & 0xFF).to_message(codec))
                alive += 1
                got += _frames(obs, codec, 0.05)
            return [f for f in got if isinstance(f, DacCommand)]

        try:
            held = beat(SupervisorState.READY, 0.6)
            assert held and {c.dac_code for c in held} == {32768}  # 0 V while not RUNNING
            running = beat(SupervisorState.RUNNING, 1.0)
            assert any(c.dac_code != 32768 for c in running)  # the sine is being tracked
            beat(SupervisorState.FAULT, 0.3)
            assert ctl.wait(10) == 0
        finally:
            obs.shutdown()
        assert "left RUNNING (state 6): stopping" in read_until(ctl, "controller: the supervisor",
                                                                5, "stderr")
        m = json.loads((tmp_path / "ctl" / "metrics.json").read_text())
        assert m["completed"] is False and 100 <= m["timing"]["ticks"] <= 320
        emu.send_signal(signal.SIGTERM)
        assert emu.wait(10) == 0
