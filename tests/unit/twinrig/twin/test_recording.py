"""Reading a recording for `twinrig fit`: a candump log of a vendor rig, written here
with python-can and cantools only (the independent party), decoded through the
signal map onto the period grid; the user errors."""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from runtime.config import load_config
from twinrig.cli import main
from twinrig.twin.recording import RecordingError, read_recording

DBC = """VERSION ""

NS_ :

BS_:

BU_: CONTROLLER RIG_IO

BO_ 385 POS_AX1: 2 RIG_IO
 SG_ POSITION : 0|16@1+ (0.005,0) [0|250] "mm" CONTROLLER

BO_ 386 POS_AX2: 2 RIG_IO
 SG_ POSITION : 0|16@1+ (0.005,0) [0|250] "mm" CONTROLLER

BO_ 513 VALVE_CMD_AX1: 2 CONTROLLER
 SG_ SETPOINT : 0|16@1- (1,0) [-10000|10000] "mV" RIG_IO

BO_ 514 VALVE_CMD_AX2: 2 CONTROLLER
 SG_ SETPOINT : 0|16@1- (1,0) [-10000|10000] "mV" RIG_IO
"""

SIGNALS = """[bus]
dbc = "rig.dbc"

[controller]
clock = "realtime"

[emulator]
clock = "realtime"

[signals]
position_ax1 = "POS_AX1.POSITION"
position_ax2 = "POS_AX2.POSITION"
command_ax1 = "VALVE_CMD_AX1.SETPOINT"
command_ax2 = "VALVE_CMD_AX2.SETPOINT"
"""

PERIOD = 0.005


def _write_rig(tmp: Path, n: int, lost_pos: set[int], lost_cmd: set[int]
               ) -> tuple[Path, Path, np.ndarray, np.ndarray]:
    (tmp / "rig.dbc").write_text(DBC)
    (tmp / "rig.toml").write_text(SIGNALS)
    db = cantools.database.load_string(DBC, database_format="dbc")
    rng = np.random.default_rng(7)
    t = np.arange(n) * PERIOD
    pos_mm = 100.0 + 30.0 * np.sin(2 * np.pi * 0.7 * t)
    cmd_mv = np.round(6000.0 * np.sign(np.sin(2 * np.pi * 1.3 * t + 0.1)))
    log = tmp / "rig.log"
    with can.Logger(str(log)) as w:  # type: ignore[abstract]
        for k in range(n):
            ts = 1000.0 + t[k] + rng.uniform(-0.2e-3, 0.2e-3)  # bus jitter
            for axis in (1, 2):
                if k not in lost_pos:
                    m = db.get_message_by_name(f"POS_AX{axis}")
                    w(can.Message(timestamp=ts, arbitration_id=m.frame_id,
                                  is_extended_id=False,
                                  data=m.encode({"POSITION": pos_mm[k] + axis})))
                if k not in lost_cmd:  # the controller answers 1 ms after the sample
                    m = db.get_message_by_name(f"VALVE_CMD_AX{axis}")
                    w(can.Message(timestamp=ts + 1e-3, arbitration_id=m.frame_id,
                                  is_extended_id=False,
                                  data=m.encode({"SETPOINT": axis * cmd_mv[k] / 2})))
    return log, tmp / "rig.toml", pos_mm, cmd_mv


def test_vendor_log_on_the_grid_in_si_units(tmp_path: Path) -> None:
    n = 400
    lost_pos, lost_cmd = {50, 51, 300}, {120, 121, 122}
    log, cfg_path, pos_mm, cmd_mv = _write_rig(tmp_path, n, lost_pos, lost_cmd)
    rec = read_recording(log, load_config(cfg_path))
    assert not rec.lockstep and rec.tick_s == 0.001
    assert rec.period_s == pytest.approx(0.005, abs=1e-5)
    # from the first command (1 ms after the first sample) to the last one
    assert rec.n == 5 * (n - 1) + 1
    assert rec.gaps == 2 * len(lost_pos)  # both axes
    for axis in (1, 2):
        ax = rec.axes[axis]
        assert not ax.has_pressures
        # sample k lands on tick 5 k - 1 (1 ms before its period's command); mm -> m by
        # the DBC's unit, within the signal's 0.005 mm resolution
        sampled = np.flatnonzero(np.isfinite(ax.pos_m))
        kept = [k for k in range(1, n) if k not in lost_pos]
        np.testing.assert_array_equal(sampled, [5 * k - 1 for k in kept])
        np.testing.assert_allclose(ax.pos_m[sampled], (pos_mm[kept] + axis) / 1000.0,
                                   atol=3e-6)
        want = axis * cmd_mv / 2 / 1000.0  # mV to V
        for i in range(rec.n):  # command k acts from tick 5 k; a lost one: the last held
            k = i // 5
            while k in lost_cmd:
                k -= 1
            assert ax.volts[i] == pytest.approx(want[k], abs=1e-9), i


def test_a_run_folder_with_one_log_reads_the_same(tmp_path: Path) -> None:
    log, cfg_path, _, _ = _write_rig(tmp_path, 300, set(), set())
    cfg = load_config(cfg_path)
    a = read_recording(log, cfg)
    b = read_recording(tmp_path, cfg)
    np.testing.assert_array_equal(a.axes[1].pos_m, b.axes[1].pos_m)


def test_user_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log, cfg_path, _, _ = _write_rig(tmp_path, 300, set(), set())
    # the default config (twinrig's DBC) maps none of this rig's frames
    with pytest.raises(RecordingError, match="no frame maps to command_ax1"):
        read_recording(log, load_config(None))
    (tmp_path / "s").mkdir()
    short, _, _, _ = _write_rig(tmp_path / "s", 50, set(), set())
    with pytest.raises(RecordingError, match="too short"):
        read_recording(short, load_config(tmp_path / "s" / "rig.toml"))
    with pytest.raises(RecordingError, match="not found"):
        read_recording(tmp_path / "none.blf", load_config(None))
    for argv in (["fit", str(log)], ["fit", str(short), "--config", str(cfg_path)],
                 ["fit", str(tmp_path / "x.csv")]):
        assert main([*argv, "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.splitlines()
        assert len(err) == 1 and err[0].startswith("twinrig: error: "), err
