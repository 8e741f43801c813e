"""``[canopen]`` in the deployment config: the contract's defaults, every mistake one
line, all at once."""

from __future__ import annotations

from pathlib import Path

import pytest

from runtime.config import ConfigError, load_config


def test_defaults_are_the_contract() -> None:
    co = load_config().canopen
    assert not co.enabled
    assert co.node_ids() == {"valve_ax1": 0x11, "valve_ax2": 0x12, "encoder_ax1": 0x21,
                             "encoder_ax2": 0x22, "io": 0x30}
    assert (co.master_id, co.heartbeat_ms, co.heartbeat_timeout_ms, co.sync_window_us,
            co.boot_timeout_s) == (0x01, 50, 150, 4000, 3.0)


def test_a_file_sets_the_table(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[canopen]\nenabled = true\nvalve_ax1 = 0x15\nheartbeat_ms = 20\n"
                 "[canopen.master]\n")
    co = load_config(p).canopen
    assert co.enabled and co.valve_ax1 == 0x15 and co.heartbeat_ms == 20


def test_mistakes_are_one_line_each_all_at_once(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[canopen]\nenabled = true\nvalve_ax2 = 0x11\nio = 300\nheartbeat_ms = 200\n"
                 "sync_window_us = 6000\nspeed = 1\n")
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    lines = str(exc.value).splitlines()
    assert len(lines) == 5, lines
    assert any("unknown key 'speed' in [canopen]" in x for x in lines)
    assert any("valve_ax2 = 0x11 is also valve_ax1's node id" in x for x in lines)
    assert any("io must be a node id within 1..127, got 300" in x for x in lines)
    assert any("heartbeat_timeout_ms (150) must exceed heartbeat_ms (200)" in x for x in lines)
    assert any("sync_window_us (6000) must be shorter than the period" in x for x in lines)


def test_master_is_the_masters_table_not_its_id(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[canopen]\nmaster = 1\n")
    with pytest.raises(ConfigError, match=r"master is the \[canopen.master\] table .*master_id"):
        load_config(p)


def test_canopen_does_not_go_with_a_replay_or_a_vendor_dbc(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    dbc = tmp_path / "rig.dbc"
    dbc.write_text('VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_:\n')
    p.write_text(f'[bus]\ndbc = "{dbc}"\n[canopen]\nenabled = true\n'
                 '[emulator]\nreplay = "run.log"\n')
    with pytest.raises(ConfigError) as exc:
        load_config(p)
    msg = str(exc.value)
    assert "does not go with [emulator] replay" in msg
    assert "replaces the DBC side: it does not go with [bus] dbc" in msg
