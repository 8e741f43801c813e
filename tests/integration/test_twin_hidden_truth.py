"""The twin from data against a hidden truth: an emulated rig whose parameters are
scaled by seeded random factors (+-30 %) is excited and recorded (the bus sides'
frames, DAQ noise and quantisation), `twinrig fit` recovers them, and the
controller tuned on the fitted twin performs on the hidden rig as on the twin.

The optimiser is scipy's; what is checked is against the hidden truth, which the
fit never sees. A larger version (more seeds, longer records, the drop-in map)
is in `make bench` (``twin_fit``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from emulator.params import RigParams
from emulator.rigfile import load_rig
from runtime.config import load_config
from twinrig.cli import main
from twinrig.twin.fit import PARAMS, FitSettings, physical
from twinrig.twin.hidden import hidden_truth, perturbed
from twinrig.twin.recording import record_emulated

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def test_hidden_truth_recovered_and_the_tuned_controller_transfers() -> None:
    h = hidden_truth(11, settings=FitSettings(starts=2))
    ident = [(a, n) for a, ps in h.params.items() for n, p in ps.items() if p["identifiable"]]
    assert len(ident) >= 12, h.as_json()  # with pressures recorded most are determined
    for axis, name in ident:
        p = h.params[axis][name]
        assert abs(p["error"]) <= 0.10, (axis, name, p)
        # the truth was hidden: the prior was off by up to 30 %
    assert max(abs(p["truth"] / p["prior"] - 1.0) for ps in h.params.values()
               for p in ps.values()) > 0.2
    for axis in (1, 2):
        assert h.held_out_percent[axis] >= 95.0
    assert h.mu_e_difference("step") <= 0.10, (h.mu_e_rig_m, h.mu_e_twin_m)


def test_fit_command_on_a_drop_in_map(tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    """The emulator presenting itself as a vendor rig (positions in mm, commands in
    V, no pressures, no tick): `twinrig fit` on its log, one axis."""
    dbc = tmp_path / "rig.dbc"
    dbc.write_text(
        'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: CONTROLLER RIG_IO\n\n'
        'BO_ 385 POS_AX1: 2 RIG_IO\n SG_ POSITION : 0|16@1+ (0.005,0) [0|250] "mm" CONTROLLER\n\n'
        'BO_ 386 POS_AX2: 2 RIG_IO\n SG_ POSITION : 0|16@1+ (0.005,0) [0|250] "mm" CONTROLLER\n\n'
        'BO_ 513 VALVE_CMD_AX1: 2 CONTROLLER\n'
        ' SG_ SETPOINT : 0|16@1- (0.001,0) [-10|10] "V" RIG_IO\n\n'
        'BO_ 514 VALVE_CMD_AX2: 2 CONTROLLER\n'
        ' SG_ SETPOINT : 0|16@1- (0.001,0) [-10|10] "V" RIG_IO\n')
    cfg_path = tmp_path / "rig.toml"
    cfg_path.write_text(
        '[bus]\ndbc = "rig.dbc"\n[controller]\nclock = "realtime"\n[emulator]\n'
        'clock = "realtime"\n[signals]\nposition_ax1 = "POS_AX1.POSITION"\n'
        'position_ax2 = "POS_AX2.POSITION"\ncommand_ax1 = "VALVE_CMD_AX1.SETPOINT"\n'
        'command_ax2 = "VALVE_CMD_AX2.SETPOINT"\n')
    cfg = load_config(cfg_path)
    truth, _ = perturbed(4)
    log = tmp_path / "rig.log"
    record_emulated(cfg, log, truth, seed=4)
    out = tmp_path / "fit"
    assert main(["fit", str(log), "--config", str(cfg_path), "--out", str(out), "--axis", "1",
                 "--starts", "1"]) == 0
    capsys.readouterr()
    doc = json.loads((out / "fit.json").read_text())
    ax = doc["axis1"]
    assert "axis2" not in doc and ax["pressure_fit_percent"] is None
    assert ax["held_out_percent"] >= 95.0
    true = physical(truth.axis(1))
    fitted = load_rig(out / "rig.toml")  # what --rig loads
    got = physical(fitted.axis(1))
    for name in PARAMS:
        p = ax["parameters"][name]
        assert p["value"] == pytest.approx(got[name], rel=1e-9)
        if p["identifiable"]:
            assert got[name] == pytest.approx(true[name], rel=0.10), name
            lo, hi = p["ci95"]
            assert lo <= p["value"] <= hi
        else:  # kept at its prior, and said so in the file
            assert p["value"] == pytest.approx(p["prior"], rel=1e-12)
            assert "not identifiable" in _line(out / "rig.toml", name)
    assert fitted.axis2 == RigParams().axis2  # not fitted: the prior
    report = (out / "fit.md").read_text()
    assert "held-out position fit %" in report and (out / "fit.png").stat().st_size > 10_000
    assert math.isfinite(ax["fit_percent"]) and np.isfinite(ax["singular_values"]).all()


def _line(path: Path, name: str) -> str:
    from twinrig.twin.fit import KEYS

    key = KEYS[name].rsplit(".", 1)[-1]
    section = "[axis1.deadzone]" if KEYS[name].startswith("deadzone") else "[axis1]"
    text = path.read_text().split(section, 1)[1]
    return next(line for line in text.splitlines() if line.startswith(f"{key} ="))
