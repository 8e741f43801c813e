"""The reference in the deployment config: scenario "file" with its profile, scenario
"bus" with the reference roles of the signal map; every mistake one line, all at once."""

from __future__ import annotations

from pathlib import Path

import pytest

from runtime.config import ConfigError, load_config
from runtime.signalplan import resolve
from twinrig.cli import main

ROOT = Path(__file__).resolve().parents[3]
VENDOR_REF_DBC = ROOT / "tests" / "integration" / "vendor_dbc" / "vendor_reference.dbc"
VENDOR_SIGNALS = ('position_ax1 = "POS_AX1.POSITION"\nposition_ax2 = "POS_AX2.POSITION"\n'
                  'command_ax1 = "VALVE_CMD_AX1.SETPOINT"\n'
                  'command_ax2 = "VALVE_CMD_AX2.SETPOINT"\ncommand_seq = "ALIVE"\n')
STAIRS = "t [s], r [mm]\n0, 20\n1, 20\n1.001, 60\n4, 60\n"


def vendor(tmp_path: Path, controller: str, signals: str = "") -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(f'[bus]\ndbc = "{VENDOR_REF_DBC}"\n[controller]\nclock = "realtime"\n'
                    f'{controller}\n[signals]\n{VENDOR_SIGNALS}{signals}')
    return path


def test_a_profile_is_found_next_to_the_config_file(tmp_path: Path) -> None:
    (tmp_path / "profiles").mkdir()
    (tmp_path / "profiles" / "stairs.csv").write_text(STAIRS)
    path = tmp_path / "c.toml"
    path.write_text('[controller]\nscenario = "file"\nprofile = "profiles/stairs.csv"\n')
    cfg = load_config(path)
    assert cfg.controller.profile == str(tmp_path / "profiles" / "stairs.csv")


def test_a_profile_on_the_command_line_is_relative_to_the_working_folder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "stairs.csv").write_text(STAIRS)
    monkeypatch.chdir(tmp_path)
    cfg = load_config(None, {"controller.scenario": "file", "controller.profile": "stairs.csv"})
    assert cfg.controller.profile == "stairs.csv" and Path(cfg.controller.profile).exists()


@pytest.mark.parametrize(("controller", "signals", "needle"), [
    ('scenario = "file"', "", '[controller] scenario = "file" needs profile = "FILE.csv"'),
    ('scenario = "step"\nprofile = "x.csv"', "",
     "[controller] profile is set but scenario = 'step'"),
    ('scenario = "bus"\nduration_s = 5.0', "",
     '[controller] scenario = "bus" needs the [signals] reference'),
    ('scenario = "bus"', 'reference = "REF_POS.REF_AX1"\n',
     '[controller] scenario = "bus" needs duration_s > 0'),
    ('scenario = "step"', 'reference = "REF_POS.REF_AX1"\n',
     "[signals] reference mapped but [controller] scenario = 'step'"),
    ('scenario = "bus"\nduration_s = 5.0',
     'reference = "REF_POS.REF_AX1"\nreference_ax1 = "REF_POS.REF_AX1"\n'
     'reference_ax2 = "REF_POS.REF_AX2"\n', "[signals] give reference (both axes) or"),
    ('scenario = "bus"\nduration_s = 5.0', 'reference_ax2 = "REF_POS.REF_AX2"\n',
     "[signals] reference_ax2 needs reference_ax1 too"),
    ('scenario = "bus"\nduration_s = 5.0', 'reference = "REF_POS.REF_AX3"\n',
     "[signals] reference: message REF_POS has no signal 'REF_AX3'"),
    ('scenario = "bus"\nduration_s = 5.0', 'reference = "REF.REF_AX1"\n',
     "[signals] reference: no message 'REF' in the DBC"),
    ('scenario = "bus"\nduration_s = 5.0',
     'reference = { signal = "REF_POS.REF_AX1", scale = 0.0 }\n',
     "[signals] reference.scale must not be 0"),
    ('scenario = "walk"', "", "[controller] scenario must be one of sine, step, slope, file, bus"),
])
def test_a_reference_mistake_is_one_line(tmp_path: Path, controller: str, signals: str,
                                         needle: str) -> None:
    path = vendor(tmp_path, controller, signals)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg and str(path) in msg, msg


def test_profile_mistakes_come_with_the_others_one_line_each(tmp_path: Path) -> None:
    (tmp_path / "bad.csv").write_text("t, r [mm]\n0, 20\n0, 250\n")
    path = tmp_path / "c.toml"
    path.write_text('[controller]\nscenario = "file"\nprofile = "bad.csv"\nsynk = "pid"\n'
                    'stroke_m = 0.3\nposition_window_m = [0.0, 0.24]\n')
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    lines = str(exc.value).splitlines()
    assert any("unknown key 'synk'" in ln for ln in lines), lines
    bad = str(tmp_path / "bad.csv")
    assert f"{bad}:3: t = 0 s does not come after 0 s (line 2): t must increase" in lines
    # the window: the stroke (300 mm) within the position window (0..240 mm)
    assert any(ln.startswith(f"{bad}:3: r = 250 mm is outside 0..240 mm") for ln in lines), lines
    assert len(lines) == 3


def test_the_bus_reference_in_mm_is_converted_like_the_positions(tmp_path: Path) -> None:
    cfg = load_config(vendor(tmp_path, 'scenario = "bus"\nduration_s = 5.0',
                             'reference_ax1 = "REF_POS.REF_AX1"\n'
                             'reference_ax2 = "REF_POS.REF_AX2"\n'))
    errors: list[str] = []
    plan = resolve(cfg.signals, cfg.codec(), errors, cfg.source)
    assert not errors
    for role in ("reference_ax1", "reference_ax2", "position_ax1"):
        lin = plan.scalings[role]
        assert lin.factor == pytest.approx(1e-3 if role.startswith("ref") else 1.0)
        assert lin.offset == 0.0


def test_the_cli_profile_option_implies_the_file_scenario(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bad.csv").write_text("t, r\n0, 0.1\n1, nan\n2\n")
    assert main(["controller", "--profile", str(tmp_path / "bad.csv"), "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "Traceback" not in "".join(err), err
    assert ":3: r = nan" in err[0] and ":4: 1 fields" in err[1], err


def test_another_scenario_on_the_cli_sets_the_file_aside(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "stairs.csv").write_text(STAIRS)
    path = tmp_path / "c.toml"
    path.write_text('[controller]\nscenario = "file"\nprofile = "stairs.csv"\n')
    assert main(["controller", "--config", str(path), "--scenario", "step", "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "identified models" in err and "profile" not in err, err  # loaded; no models
