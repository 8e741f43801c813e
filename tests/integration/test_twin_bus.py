"""Recordings of runs over the bus for `twinrig fit`: a lockstep `twinrig experiment
--record` (timed by its ticks), and `twinrig excite --transport` driving a realtime
emulator process over Zenoh (loopback, a free port, killed by pid)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from emulator.openloop import run_commands
from emulator.params import RigParams
from runtime.config import load_config
from tests.integration.runtime_helpers import free_port, read_until, reaped, twinrig
from twinrig.cli import main
from twinrig.twin.recording import read_recording

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


def test_a_lockstep_run_folder_reads_on_its_ticks(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """The frames of `twinrig experiment --record` (lockstep: wall-clock stamps that say
    nothing of the plant's time) put on the plant's time by their ticks: the default
    plant driven by the recorded commands lands on the recorded positions."""
    out = tmp_path / "run"
    assert main(["experiment", "step", "--duration", "3", "--out", str(out),
                 "--record", str(out / "bus.blf")]) == 0
    capsys.readouterr()
    rec = read_recording(out, load_config(None))  # the run folder: its one recording
    assert rec.lockstep and rec.period_s == 0.005 and rec.gaps == 0
    assert rec.n == pytest.approx(3.0 / 0.001, abs=10)
    for axis in (1, 2):
        ax = rec.axes[axis]
        ok = np.isfinite(ax.pos_m)
        assert ok.sum() == pytest.approx(600, abs=3)  # one sample a period
        y0 = float(ax.pos_m[ok][0])
        pos, _, _ = run_commands(RigParams(), axis, ax.volts[:-1], rec.tick_s, y0)
        # the run starts from rest (not settled), as the simulation without SETTLE_S
        rms = float(np.sqrt(np.mean((pos[ok] - ax.pos_m[ok]) ** 2)))
        assert rms < 0.2e-3, (axis, rms)
        assert float(np.ptp(ax.pos_m[ok])) > 0.05  # the step moved it


@pytest.mark.timeout(90)
def test_excite_drives_a_realtime_emulator_over_zenoh(tmp_path: Path) -> None:
    port, chan = free_port(), f"exc{os.getpid()}"
    emu = twinrig("emulator", "--transport", f"zenoh:{chan}?listen=tcp/127.0.0.1:{port}",
                  "--clock", "realtime", "--start-mm", "100")
    out = tmp_path / "rec.blf"
    with reaped(emu):
        read_until(emu, "READY", 30)
        exc = twinrig("excite", "--transport", f"zenoh:{chan}?connect=tcp/127.0.0.1:{port}",
                      "--out", str(out), "--scale", "0.4")
        with reaped(exc):
            assert exc.wait(60) == 0, exc.stderr.read() if exc.stderr else ""
            assert exc.stdout is not None and "wrote" in exc.stdout.read()
    rec = read_recording(out, load_config(None))
    assert not rec.lockstep and rec.period_s == pytest.approx(0.005, rel=0.05)
    for axis in (1, 2):
        ax = rec.axes[axis]
        ok = np.isfinite(ax.pos_m)
        assert ok.sum() > 0.8 * rec.n / 5  # samples throughout
        assert ax.volts.max() > 9.9 and ax.volts.min() < -9.9
        y = ax.pos_m[ok]
        assert y.min() > 0.05 and y.max() < 0.15 and np.ptp(y) > 0.02
        # the realtime plant answered the commands: beyond the dead-zone the rod moves
        # the command's way (how closely the plant's timing follows the frames'
        # stamps on a loaded machine is not the point here: the README's numbers)
        t = np.flatnonzero(ok)
        moved = np.interp(t + 20, t, y) - y  # 20 ms later
        strong = np.abs(ax.volts[t]) > 6.5
        agree = np.mean(np.sign(moved[strong]) == np.sign(ax.volts[t][strong]))
        assert strong.sum() > 100 and agree > 0.8, agree
