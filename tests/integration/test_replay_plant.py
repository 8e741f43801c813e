"""A recorded run replayed into a controller: `twinrig emulator --replay RUN.log`.

A lockstep experiment is recorded (`--record`), then a fresh `twinrig
controller` runs against the recording instead of the emulated rig: it must
command, period for period and bit for bit, what the recorded controller
commanded (the recording answers each tick with the samples of that tick).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from bus.codec import Codec
from emulator.process.replay import ReplayError, group_answers
from paper.arx import TABLE1_G1, TABLE1_G2
from runtime.output import read_csv
from tests.integration.runtime_helpers import ROOT, free_port, read_until, reaped, twinrig

LAW = ("v1_v", "v2_v", "y1_m", "y2_m", "sync_error_m", "u_e_v", "d1_mr", "d2_ml")


@pytest.mark.timeout(240)
def test_controller_against_a_recording_commands_what_the_recorded_one_did(
        tmp_path: Path) -> None:
    ident = tmp_path / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    rec = tmp_path / "run.log"
    first = tmp_path / "recorded"
    exp = subprocess.run(
        [sys.executable, "-m", "twinrig.cli", "experiment", "step", "--clock", "lockstep",
         "--duration", "1.5", "--ident", str(ident), "--record", str(rec), "--out", str(first)],
        cwd=ROOT, capture_output=True, text=True, timeout=200, check=False)
    assert exp.returncode == 0, exp.stderr
    port = free_port()
    emu = twinrig("emulator", "--transport", f"zenoh:replay?listen=tcp/127.0.0.1:{port}",
                  "--clock", "lockstep", "--replay", str(rec))
    with reaped(emu):
        line = read_until(emu, "READY", 60)
        assert "replay=" in line and "ticks=300" in line, line
        again = tmp_path / "replayed"
        ctl = subprocess.run(
            [sys.executable, "-m", "twinrig.cli", "controller", "--transport",
             f"zenoh:replay?connect=tcp/127.0.0.1:{port}", "--clock", "lockstep",
             "--scenario", "step", "--duration", "1.5", "--ident", str(ident),
             "--out", str(again)],
            cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
        assert ctl.returncode == 0, ctl.stderr
        emu.terminate()
        out, _ = emu.communicate(timeout=20)
    assert "STOPPED emulator periods=300" in out and "beyond_recording=0" in out, out
    a, b = read_csv(first / "trace.csv"), read_csv(again / "trace.csv")
    assert len(b["t_s"]) == len(a["t_s"]) == 300
    for col in LAW:
        np.testing.assert_array_equal(b[col], a[col], err_msg=col)
    m = json.loads((again / "metrics.json").read_text())
    assert m["completed"] is True
    assert m["sync_error"] == json.loads((first / "metrics.json").read_text())["sync_error"]


def _frames(codec: Codec) -> list[can.Message]:
    def adc(name: str, tick_lo: int) -> can.Message:
        sigs = codec.signal_names(name)
        raw = dict.fromkeys(sigs, 0)
        raw["TICK_LO"] = tick_lo
        raw[next(s for s in sigs if s.endswith("COUNTS"))] = 100 + (tick_lo % 1000)
        return codec.encode(name, raw, scaling=False)

    def tick(k: int) -> can.Message:
        return codec.encode("TICK", {"TICK_CNT": k, "PERIOD_US": 5000}, scaling=False)

    names = ("ADC_AX1", "ADC_AX2", "ADC_P_AX1", "ADC_P_AX2")
    out = [adc(n, 0xFFFF) for n in names] * 2  # the initial samples, repeated
    for k in range(3):
        out.append(tick(k))
        out += [adc(n, k) for n in names]
        if k == 1:  # a resent tick: answered again, the first answer is kept
            out.append(tick(k))
            out += [adc(n, k) for n in names]
    return out


@pytest.mark.parametrize("ticks_first", [True, False])
def test_answers_are_grouped_by_tick_and_resends_skipped(ticks_first: bool) -> None:
    codec = Codec()
    frames = _frames(codec)
    if not ticks_first:  # a recorder may see an answer before the tick it answers
        tick_id = codec.frame_id("TICK")
        frames = [m for m in frames if m.arbitration_id != tick_id] + [
            m for m in frames if m.arbitration_id == tick_id]
    plant = group_answers(frames, codec)
    assert plant.ticks == 3 and len(plant.initial) == 4
    for k in range(3):
        got = plant.answer(k)
        assert got is not None
        assert [codec.decode(m).raw["TICK_LO"] for m in got] == [k] * 4
    assert plant.answer(3) is None


def test_a_recording_without_lockstep_answers_is_refused(tmp_path: Path) -> None:
    codec = Codec()
    # only the initial samples: the emulator never answered a tick
    frames = [m for m in _frames(codec) if m.arbitration_id != codec.frame_id("TICK")
              and codec.decode(m).raw["TICK_LO"] == 0xFFFF]
    with pytest.raises(ReplayError, match="no lockstep answers"):
        group_answers(frames, codec, "x.log")
    p = subprocess.run([sys.executable, "-m", "twinrig.cli", "emulator", "--clock", "realtime",
                        "--replay", str(tmp_path / "x.log")], cwd=ROOT, capture_output=True,
                       text=True, timeout=60, check=False)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "needs clock" in p.stderr
    p = subprocess.run([sys.executable, "-m", "twinrig.cli", "emulator", "--clock", "lockstep",
                        "--replay", str(tmp_path / "missing.log")], cwd=ROOT,
                       capture_output=True, text=True, timeout=60, check=False)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "not found" in p.stderr
