"""`[plant.fmu]` and `plant = "fmu:..."` in the deployment config (the FMU itself is
checked in tests/integration/test_fmu_plant.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from runtime.config import ConfigError, load_config
from runtime.plant_fmu import FmuMap


def _load(tmp_path: Path, text: str) -> list[str]:
    cfg = tmp_path / "rig.toml"
    cfg.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(cfg)
    return str(exc.value).splitlines()


def test_defaults_are_the_export() -> None:
    cfg = load_config(None)
    assert cfg.fmu == FmuMap()
    assert cfg.fmu.v1 == "ax1.valve_v" and cfg.fmu.x2 == "ax2.pos_m"


def test_map_mistakes_all_at_once(tmp_path: Path) -> None:
    lines = _load(tmp_path, '[emulator]\nplant = "fmu:none.fmu"\n\n[plant.fmu]\n'
                            'v1 = "a"\nx1 = 3\nspeed = "b"\n')
    assert any("unknown key 'speed' in [plant.fmu]" in line for line in lines), lines
    assert any("[plant.fmu] x1 must be a string" in line for line in lines), lines
    assert any("[plant.fmu] v2 is required" in line for line in lines), lines
    # the path is relative to the file, and its absence is one line of the same error
    assert any(f"FMU '{tmp_path / 'none.fmu'}' not found" in line for line in lines), lines
    assert all(line.startswith(str(tmp_path / "rig.toml")) for line in lines), lines


def test_plant_table_and_names(tmp_path: Path) -> None:
    lines = _load(tmp_path, '[emulator]\nplant = "fmux"\n\n[plant.other]\na = 1\n')
    assert any("[plant] has one table, [plant.fmu], not other" in line for line in lines)
    assert any("plant must be physics, arx or fmu:PATH.fmu, got 'fmux'" in line
               for line in lines), lines
