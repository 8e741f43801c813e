"""The closed-loop identification on the emulated rig, through the DAQ: the targets.

Seeds chosen here (not the 0-4 of the README's table), both plants, both
axes: held-out free-run fit >= 95 %, staircase break-points within 0.1 V of
the valve's, velocity gain within 2 % of Table 1 on the arx plant.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from emulator.params import RigParams
from paper.arx import TABLE1_G1, TABLE1_G2, velocity_gain
from twinrig.cli import main
from twinrig.identification import identify_axis, record_closed

SEEDS = (17, 31)


@pytest.mark.parametrize("plant", ["arx", "physics"])
@pytest.mark.parametrize("axis", [1, 2])
def test_closed_identification_meets_its_targets(plant: str, axis: int) -> None:
    dz = RigParams().axis(axis).deadzone
    for seed in SEEDS:
        res = identify_axis(axis, plant, "closed", seed=seed)
        v = res.validation
        assert v is not None and res.end_stop_s is None
        assert v.held_out_fit_percent >= 95.0, (seed, v)
        assert v.held_out_k_step_fit_percent >= 95.0, (seed, v)
        b_r, b_l = v.staircase_breakpoints_v
        assert abs(b_r - dz.b_r_v) <= 0.1 and abs(b_l - dz.b_l_v) <= 0.1, (seed, v)
        if plant == "arx":
            table1 = TABLE1_G1 if axis == 1 else TABLE1_G2
            assert v.velocity_gain_m_s_v == pytest.approx(velocity_gain(table1), rel=0.02)


def test_the_closed_excitation_keeps_the_rod_in_stroke() -> None:
    """Axis 2 on the arx plant is the one the open-loop PRBS drives into its stop."""
    u, y = record_closed(2, "arx", 1600, seed=3)
    assert float(y.min()) > 0.04 and float(y.max()) < 0.16  # 40 mm from either stop
    assert np.all(np.abs(u) >= 4.5 - 1e-3) and np.all(np.abs(u) <= 8.0 + 1e-3)
    assert (u > 0).mean() == pytest.approx(0.5, abs=0.15)


def test_cli_json_and_table_report_the_runs(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", "--axis", "2", "--plant", "arx", "--excitation", "closed",
                 "--seed", "1", "--json"]) == 0
    one = json.loads(capsys.readouterr().out)
    assert one["excitation"] == "closed" and one["forgetting_factor"] == 1.0
    assert main(["identify", "--excitation", "closed", "--table", "--seeds", "2",
                 "--plant", "arx", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "4 of 4 rows meet the targets" in out
    rows = json.loads((tmp_path / "identification.json").read_text())["rows"]
    assert [(r["axis"], r["seed"]) for r in rows] == [(1, 0), (1, 1), (2, 0), (2, 1)]
    # the table's numbers are the runs' (no constants): axis 2, seed 1 again
    assert rows[3]["held_out_fit_percent"] == one["validation"]["held_out_fit_percent"]
    assert rows[3]["theta"] == one["theta"]
    assert f"{one['validation']['held_out_fit_percent']:.1f} %" in (
        tmp_path / "identification.md").read_text()


def test_table_wants_the_closed_excitation(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["identify", "--table"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--excitation closed" in err


@pytest.mark.parametrize("plant", ["arx", "physics"])
def test_closed_identification_at_10_ms_meets_the_targets_and_carries_its_period(
        plant: str) -> None:
    """At a 10 ms control period the same records (in periods: holds, the 100 ms
    horizon, the staircase) give a 10 ms model that meets the same targets."""
    dz = RigParams().axis(2).deadzone
    res = identify_axis(2, plant, "closed", seed=SEEDS[0], period_s=0.010)
    v = res.validation
    assert v is not None and res.period_s == 0.010 and res.as_json()["period_s"] == 0.010
    assert v.held_out_fit_percent >= 95.0 and v.held_out_k_step_fit_percent >= 95.0, v
    b_r, b_l = v.staircase_breakpoints_v
    assert abs(b_r - dz.b_r_v) <= 0.1 and abs(b_l - dz.b_l_v) <= 0.1, v
    if plant == "arx":
        assert velocity_gain(res.theta, 0.010) == pytest.approx(velocity_gain(TABLE1_G2),
                                                                rel=0.02)


def test_identify_takes_the_period_and_says_it(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["identify", "--period", "0.0005"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("argument --period: the period must be within 0.001..0.02 s "
                            "(1..20 ms), got 0.0005")
    assert main(["identify", "--period", "0.01", "--plant", "arx", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["period_s"] == 0.01 and len(out["theta"]) == 8
    assert velocity_gain(tuple(out["theta"]), 0.01) == pytest.approx(velocity_gain(TABLE1_G1),
                                                                     rel=0.05)
