"""`twinrig plant`: outputs, JSON contract, user errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from runtime.output import read_csv
from twinrig.cli import main


def test_plant_json_and_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        [
            "plant",
            "--volts",
            "7",
            "--duration",
            "1.5",
            "--axis",
            "2",
            "--json",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) == {"axis", "plant", "volts", "velocity_m_s", "arx_fit_percent",
                           "end_stop_s"}
    assert result["end_stop_s"] is None  # 10 mm + 1.5 s at ~0.1 m/s stays in stroke
    assert result["axis"] == 2 and result["plant"] == "physics" and result["volts"] == 7.0
    assert result["velocity_m_s"] == pytest.approx(0.1025, rel=0.01)
    assert result["arx_fit_percent"] >= 90.0
    trace = read_csv(tmp_path / "plant_axis2_physics.csv")
    assert trace["t_s"][1] - trace["t_s"][0] == pytest.approx(0.005)  # one row per 5 ms
    assert len(trace["t_s"]) == 301
    assert trace["pos_m"][0] == pytest.approx(0.010)  # SI units: metres
    assert (tmp_path / "plant_axis2_physics.png").stat().st_size > 10_000


def test_plant_into_the_end_stop_says_so(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """-7 V from 10 mm reaches the 0 mm stop in ~0.1 s: a warning with the time,
    and the fit only over the samples before it (the whole run would fit the
    model's free run through the stop: a large negative number)."""
    assert main(["plant", "--volts", "-7", "--json", "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert 0.05 < result["end_stop_s"] < 0.2
    assert captured.err.count("\n") == 1 and "reached its end stop at" in captured.err
    assert f"{result['end_stop_s']:.3f} s" in captured.err
    assert result["arx_fit_percent"] is not None and result["arx_fit_percent"] > 0.0
    assert result["velocity_m_s"] < -0.05


def test_identify_says_when_the_record_hit_a_stop(capsys: pytest.CaptureFixture[str]) -> None:
    """The PRBS on the arx plant drives axis 2 into its 0 mm stop (the PRBS
    balances the command, not the dead-zone's output): a warning, and the time
    in the JSON; the 7 V step stays in stroke."""
    assert main(["identify", "--axis", "2", "--plant", "arx", "--excitation", "prbs",
                 "--json"]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert result["end_stop_s"] is not None and result["forgetting_factor"] == 1.0
    assert "reached an end stop at" in captured.err
    assert main(["identify", "--axis", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["end_stop_s"] is None


@pytest.mark.parametrize(
    "argv",
    [
        ["plant", "--volts", "11"],
        ["plant", "--axis", "0"],
        ["plant", "--plant", "spice"],
        ["plant", "--duration", "-1"],
        ["plant", "--start-mm", "250"],
        ["plant", "--volts", "x"],
        ["nonsense"],
    ],
)
def test_bad_arguments_one_line_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err


def test_unwritable_output_is_a_user_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plant", "--out", "/proc/not-here"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("twinrig: error: cannot create output folder")
    assert "Traceback" not in err


def test_console_script_is_installed(tmp_path: Path) -> None:
    exe = Path(sys.executable).parent / "twinrig"
    proc = subprocess.run(
        [str(exe), "plant", "--plant", "arx", "--json", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["arx_fit_percent"] == pytest.approx(100.0, abs=1e-6)


def test_paper_bad_transport_is_a_user_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["paper", "--transport", "carrier-pigeon", "--out", "/tmp/unused"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "carrier-pigeon" in err
