"""The deployment file checked whole before a run starts (`twinrig experiment`): the
tables of every process, [supervisor] and [supervisor.opcua] included, lockstep too;
one line per mistake, all at once, exit 2, nothing started."""

from __future__ import annotations

from pathlib import Path

import pytest

from twinrig.cli import main

BAD = """\
[controler]
sync = "pid"
[controller]
sinc = 1
[supervisor]
scan_ss = 0.01
heartbeat_s = "often"
[supervisor.opcua]
host = "0.0.0.0"
port = 70000
[supervisor.interlocks]
heartbeat_timeout_s = -1
sync_error_limt_m = 0.01
"""


@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_every_mistake_of_every_table_before_anything_starts(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], clock: str) -> None:
    cfg = tmp_path / "rig.toml"
    cfg.write_text(BAD)
    out = tmp_path / "out"
    code = main(["experiment", "step", "--clock", clock, "--config", str(cfg),
                 "--out", str(out)])
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert all(ln.startswith(f"twinrig: error: {cfg}: ") for ln in lines), lines
    expected = [
        "unknown table [controler] (valid: [bus], [emulator], [controller], [timing], "
        "[signals], [canopen], [supervisor], [faults])",
        "unknown key 'sinc' in [controller]",
        "[supervisor] unknown keys ['scan_ss']",
        "[supervisor] heartbeat_s must be a number, got 'often'",
        "[supervisor.opcua] port must be an int in 1..65535, got 70000",
        "[supervisor.opcua] security \"None\" on host '0.0.0.0' (not loopback)",
        "[supervisor.interlocks] unknown keys ['sync_error_limt_m']",
        "[supervisor.interlocks] InterlockParams.heartbeat_timeout_s must be a finite "
        "number > 0, got -1",
    ]
    for want in expected:
        assert sum(want in ln for ln in lines) == 1, (want, lines)
    assert len(lines) == len(expected)
    assert not out.exists()  # nothing started, nothing written


def test_a_good_supervisor_table_passes(tmp_path: Path) -> None:
    from twinrig.orchestration.validate import load_run_config

    cfg = tmp_path / "rig.toml"
    cfg.write_text('[controller]\nsync = "pid"\n[supervisor]\nscan_s = 0.01\n'
                   '[supervisor.opcua]\nport = 4841\n')
    assert load_run_config(cfg).controller.sync == "pid"
