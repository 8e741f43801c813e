"""The rig-parameters TOML: round trip, partial files, one-line errors, --rig on the commands."""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import pytest

from emulator.params import RigParams
from emulator.process.core import station_for
from emulator.rigfile import RigFileError, dump_rig, load_rig
from paper.arx import velocity_gain
from runtime.config import load_config
from twinrig.cli import main


def test_round_trip_is_exact(tmp_path: Path) -> None:
    rig = RigParams()
    rig = rig.with_axis(2, replace(rig.axis2, mass_kg=61.25, spool_tau_s=0.0043,
                                   deadzone=replace(rig.axis2.deadzone, b_l_v=-2.125)))
    path = dump_rig(rig, tmp_path / "rig.toml", "a header\nof two lines",
                    {"axis2.mass_kg": "fitted", "axis1.deadzone.m_r": "not identifiable"})
    text = path.read_text()
    assert text.startswith("# a header\n# of two lines\n")
    assert "mass_kg = 61.25  # fitted" in text and "m_r = 1.0  # not identifiable" in text
    assert load_rig(path) == rig
    doc = tomllib.loads(text)  # a plain TOML reader sees the same values
    assert doc["axis2"]["deadzone"]["b_l_v"] == -2.125
    assert doc["supply1"]["relief_crack_pa"] == RigParams().supply1.relief_crack_pa


def test_partial_file_overrides_only_what_it_names(tmp_path: Path) -> None:
    p = tmp_path / "partial.toml"
    p.write_text("[axis1]\nmass_kg = 80\n[axis2.deadzone]\nb_r_v = 3.5\n[coupling]\n"
                 "stiffness_n_m = 1e5\n")
    rig = load_rig(p)
    d = RigParams()
    assert rig.axis1.mass_kg == 80.0 and rig.axis2.deadzone.b_r_v == 3.5
    assert rig.coupling.stiffness_n_m == 1e5
    assert replace(rig, axis1=d.axis1, axis2=d.axis2, coupling=d.coupling) == d
    assert rig.axis1.viscous_n_s_m == d.axis1.viscous_n_s_m
    assert rig.axis2.deadzone.m_r == d.axis2.deadzone.m_r


def test_every_mistake_at_once_one_line_each(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("substeps_per_ms = 2.5\n[axis1]\nmass_kg = -1\nmas_kg = 3\n"
                 "[axis2.deadzone]\nb_r_v = 20\n[coupling]\nstiffness_n_m = \"stiff\"\n"
                 "[pump]\nx = 1\n")
    with pytest.raises(RigFileError) as exc:
        load_rig(p)
    lines = str(exc.value).splitlines()
    assert len(lines) == 6
    assert all(line.startswith(f"{p}: ") for line in lines)
    text = str(exc.value)
    for part in ("substeps_per_ms must be an integer", "[axis1] unknown key 'mas_kg'",
                 "AxisParams.mass_kg must be a finite number > 0, got -1.0",
                 "[axis2.deadzone] DeadZone.b_r_v must be in [0, 10) V, got 20.0",
                 "[coupling] stiffness_n_m must be a finite number, got 'stiff'",
                 "unknown key or table 'pump'"):
        assert part in text


def test_missing_and_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(RigFileError, match=r"rig parameters file .* not found"):
        load_rig(tmp_path / "nope.toml")
    bad = tmp_path / "x.toml"
    bad.write_text("[axis1\n")
    with pytest.raises(RigFileError, match="not valid TOML"):
        load_rig(bad)


def test_the_emulator_process_builds_its_station_from_the_rig_file(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text("[axis1]\nmass_kg = 77.0\n")
    cfg_file = tmp_path / "deploy.toml"
    cfg_file.write_text('[emulator]\nrig = "rig.toml"\n')  # relative to the config file
    cfg = load_config(cfg_file)
    assert cfg.emulator.rig == str(rig)
    assert station_for(cfg).params.rig.axis1.mass_kg == 77.0
    assert station_for(load_config(None)).params.rig == RigParams()


@pytest.mark.parametrize("command", [["simulate", "step"], ["experiment", "step"], ["paper"],
                                     ["emulator"]])
def test_commands_refuse_a_bad_rig_file_in_one_line_each(
        command: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[axis1]\nmass_kg = 0\nfoo = 1\n")
    assert main([*command, "--rig", str(p), "--out" if command[0] != "emulator" else
                 "--seed", str(tmp_path / "o") if command[0] != "emulator" else "0"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and all(e.startswith("twinrig: error: ") for e in err)
    assert "unknown key 'foo'" in err[0] and "mass_kg must be a finite number > 0" in err[1]


def test_simulate_runs_on_the_rig_file(tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    """A slower valve on axis 2 (a third of the gain) shows in the run's sync error."""
    import json

    p = tmp_path / "slow.toml"
    d = RigParams().axis2.deadzone
    p.write_text(f"[axis2.deadzone]\nm_r = {d.m_r / 3}\nm_l = {d.m_l / 3}\n")
    assert main(["simulate", "step", "--out", str(tmp_path / "a")]) == 0
    assert main(["simulate", "step", "--rig", str(p), "--out", str(tmp_path / "b")]) == 0
    capsys.readouterr()
    a = json.loads((tmp_path / "a" / "metrics.json").read_text())
    b = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert b["sync_error"] != a["sync_error"]
    # identification ran on the slower rig: axis 2's identified velocity gain is about
    # a third (the flow is linear in the spool opening), axis 1's unchanged
    ga = [velocity_gain(tuple(a["identified"][f"axis{i}"]["theta"]), 0.005) for i in (1, 2)]
    gb = [velocity_gain(tuple(b["identified"][f"axis{i}"]["theta"]), 0.005) for i in (1, 2)]
    assert gb[0] == pytest.approx(ga[0], rel=1e-9)
    assert 0.25 < gb[1] / ga[1] < 0.45
