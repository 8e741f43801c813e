"""[controller] law-variant keys and flags: validated, one-line errors, passed to the children."""

from __future__ import annotations

from pathlib import Path

import pytest

from runtime.config import ConfigError, load_config
from twinrig.cli import build_parser, main
from twinrig.commands import experiment
from twinrig.orchestration.children import child_argv


@pytest.mark.parametrize(("key", "value", "words"), [
    ("pid_gains", "tuned", "pid_gains must be one of set, paper"),
    ("mradic_update", "sometimes", "mradic_update must be one of set, stepped, continuous"),
    ("hold_band_v", 1.0, "hold_band_v must be within [0, 1) V"),
    ("hold_band_v", -0.5, "hold_band_v must be within [0, 1) V"),
    ("hold_band_v", "wide", "hold_band_v must be a number"),
])
def test_bad_law_options_are_config_errors(tmp_path: Path, key: str, value: object,
                                           words: str) -> None:
    text = f'"{value}"' if isinstance(value, str) else repr(value)
    path = tmp_path / "c.toml"
    path.write_text(f"[controller]\n{key} = {text}\n")
    with pytest.raises(ConfigError, match=r"\[controller\] " + key) as info:
        load_config(path)
    assert words in str(info.value) and "\n" not in str(info.value)


def test_defaults_keep_the_parameter_set() -> None:
    c = load_config(None).controller
    assert (c.pid_gains, c.mradic_update, c.hold_band_v) == ("set", "set", -1.0)


@pytest.mark.parametrize("argv", [
    ["experiment", "step", "--hold-band", "1"],
    ["experiment", "step", "--hold-band", "x"],
    ["controller", "--pid-gains", "tuned"],
    ["experiment", "slope", "--mradic-update", "never"],
])
def test_bad_flags_are_one_line_errors(argv: list[str], capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err


def test_experiment_passes_the_options_to_the_controller(tmp_path: Path) -> None:
    args = build_parser().parse_args(["experiment", "slope", "--sync", "pid", "--pid-gains",
                                      "paper", "--mradic-update", "continuous",
                                      "--hold-band", "0.05", "--inverse", "fixed"])
    cfg = experiment.config(args)
    argv = child_argv(cfg, "controller", "zenoh:x?connect=tcp/127.0.0.1:9", tmp_path,
                      tmp_path / "identify.json")
    child = build_parser().parse_args(argv[3:])
    assert (child.pid_gains, child.mradic_update, child.hold_band, child.inverse) == (
        "paper", "continuous", 0.05, "fixed")
    default = child_argv(load_config(None), "controller", "zenoh:x?connect=tcp/127.0.0.1:9",
                         tmp_path, tmp_path / "identify.json")
    assert "--hold-band" not in default
    parsed = build_parser().parse_args(default[3:])
    assert (parsed.pid_gains, parsed.mradic_update, parsed.hold_band) == ("set", "set", None)
