"""A run's config file (``write_run_config``) keeps a vendor signal map: the roles
with their own scaling and the command extras read back as they were given."""

from __future__ import annotations

from pathlib import Path

from runtime.config import load_config
from twinrig.orchestration.runconfig import write_run_config

ROOT = Path(__file__).resolve().parents[3]


def test_a_vendor_signal_map_survives_the_run_config(tmp_path: Path) -> None:
    text = (ROOT / "config" / "real-rig.toml").read_text()
    text = text.replace('dbc = "example-rig.dbc"', f'dbc = "{ROOT / "config" / "example-rig.dbc"}"')
    text = text.replace('position_ax1 = "POS_AX1.POSITION"',
                        'position_ax1 = { signal = "POS_AX1.POSITION", scale = 0.001, '
                        'offset = 0.0005 }')
    user = tmp_path / "rig.toml"
    user.write_text(text)
    cfg = load_config(user)
    assert cfg.signals.scaling == (("position_ax1", 0.001, 0.0005),)
    assert dict(cfg.signals.extras) == {"ENABLE": "enable"}
    back = write_run_config(cfg, tmp_path / "run.toml", {})
    assert back.signals == cfg.signals
    assert back.bus.dbc == cfg.bus.dbc
