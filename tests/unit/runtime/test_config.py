"""Deployment config: the shipped files load; every mistake is one line, exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from runtime.config import ConfigError, load_config
from twinrig.cli import main

ROOT = Path(__file__).resolve().parents[3]


@pytest.mark.parametrize("name", ["local.toml", "real-rig.toml"])
def test_shipped_configs_load(name: str) -> None:
    cfg = load_config(ROOT / "config" / name)
    assert cfg.timing.period_s == 0.005
    assert Path(cfg.bus.dbc).exists()


def test_local_config_is_the_defaults() -> None:
    cfg = load_config(ROOT / "config" / "local.toml")
    default = load_config(None)
    for section in ("emulator", "controller", "timing", "signals"):
        assert getattr(cfg, section) == getattr(default, section), section


def test_command_line_overrides_win(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('[controller]\nsync = "pid"\nscenario = "sine"\n')
    cfg = load_config(path, {"controller.sync": "none", "controller.scenario": None})
    assert cfg.controller.sync == "none"  # given on the command line
    assert cfg.controller.scenario == "sine"  # not given: the file's


@pytest.mark.parametrize(("text", "needle"), [
    ('[controler]\nsync = "pid"\n', "unknown table [controler]"),
    ('[controller]\nsynk = "pid"\n', "unknown key 'synk' in [controller]"),
    ('[emulator]\nseed = "zero"\n', "[emulator] seed must be an integer"),
    ('[emulator]\nseed = 1.5\n', "[emulator] seed must be an integer"),
    ('[emulator]\npressurised = 1\n', "[emulator] pressurised must be true or false"),
    ('[controller]\nsync = "lqr"\n', "[controller] sync must be one of none, pid, ladrc"),
    ('[timing]\nperiod_s = 0.001\n', "[timing] period_s must be 0.005"),
    ('[timing]\nmax_sample_age_s = -1\n', "[timing] max_sample_age_s must be > 0"),
    ('[controller]\ntheta1 = [1, 2]\ntheta2 = [1, 2, 3, 4, 5, 6, 7, 8]\n',
     "theta1 needs 8 values"),
    ('[controller]\ntheta1 = [1, 2, 3, 4, 5, 6, 7, 8]\n', "give both theta1 and theta2"),
    ('[controller]\ntheta1 = "abc"\n', "theta1 must be a list of numbers"),
    ('[controller]\ndeadzone_start_ax1 = [1.0, 1.0, 1.0]\n', "deadzone_start_ax1 must be"),
    ('[controller]\ndeadzone_start_ax2 = [1.0, 1.0, 1.0, 1.0]\n',
     "deadzone_start_ax2 must be [m_r, b_r, m_l, b_l]"),
    ('[controller]\ndeadzone_start_ax1 = [9.0, 1.0, 1.0, -1.0]\n', "slopes in [0.2, 5]"),
    ('[emulator]\ntransport = "can0"\n', "[emulator] transport: invalid transport 'can0'"),
    ('[signals]\nposition_ax1 = "ADC_AX9.POS_COUNTS"\n', "no message 'ADC_AX9' in the DBC"),
    ('[signals]\nposition_ax1 = "ADC_AX1.POS"\n', "message ADC_AX1 has no signal 'POS'"),
    ('[signals]\nposition_ax1 = "ADC_AX1"\n', "must look like MESSAGE.SIGNAL"),
    ('[signals]\ncommand_ax1 = ""\n', "[signals] command_ax1 is required"),
    ('[signals]\ntick = ""\n', 'clock = "lockstep" needs the [signals] tick'),
    ('[controller]\nstart = "supervisor"\n', 'start = "supervisor" needs clock = "realtime"'),
    ('[controller]\nstart = "later"\n', "[controller] start must be one of at_once, supervisor"),
    ('[bus]\ndbc = "nowhere.dbc"\n', "[bus] dbc"),
    ("[emulator\n", "not valid TOML"),
    ('emulator = 3\n', "[emulator] must be a table"),
])
def test_bad_config_is_a_one_line_error(tmp_path: Path, text: str, needle: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg
    assert str(path) in msg or "config file" in msg


def test_the_supervisor_table_belongs_to_the_supervisor(tmp_path: Path) -> None:
    path = tmp_path / "deploy.toml"
    path.write_text('[supervisor]\nheartbeat_s = 0.1\n[controller]\nsync = "pid"\n')
    assert load_config(path).controller.sync == "pid"


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")


@pytest.mark.parametrize("argv", [
    ["emulator", "--config", "{bad}"],
    ["controller", "--config", "{bad}"],
    ["experiment", "step", "--config", "{bad}"],
    ["emulator", "--transport", "can0"],
    ["emulator", "--transport", "zenoh:x?listen=tcp/127.0.0.1:1&bogus=1"],
    ["controller", "--ident", "/nonexistent/ident.json"],
    ["controller", "--clock", "sometimes"],
    ["experiment", "step", "--transport", "virtual"],
    ["experiment", "step", "--transport", "carrier-pigeon"],
])
def test_cli_reports_config_errors_on_one_line(tmp_path: Path, argv: list[str],
                                               capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[emulator]\nplant = "steam"\n')
    argv = [a.replace("{bad}", str(bad)) for a in argv]
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse errors
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err and "Traceback" not in err


def test_controller_without_models_is_a_user_error(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["controller", "--out", str(tmp_path)]) == 2
    assert "identified models" in capsys.readouterr().err


def test_port_in_use_is_a_one_line_error(capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc = main(["emulator", "--transport", f"zenoh:t?listen=tcp/127.0.0.1:{port}"])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot open the bus" in err


@pytest.mark.parametrize(("url", "hint"), [
    ("socketcan:vcan1", "modprobe vcan; ip link add dev vcan1 type vcan; ip link set up vcan1"),
    ("socketcan:can0", "ip link set can0 up type can bitrate 1000000"),
])
def test_an_unavailable_socketcan_interface_says_how_to_set_it_up(url: str, hint: str) -> None:
    from twinrig.orchestration.children import socketcan_unavailable

    # what bus.transport.open_bus raises: the URL, then the OS's reason
    exc = OSError(f"{url}: No such device\nsecond line")
    assert socketcan_unavailable(url, exc) == f"{url}: No such device (on Linux: {hint})"


def test_deadzone_start_reaches_the_law(tmp_path: Path) -> None:
    from controller.process.core import ControllerCore  # a layer-3 module, for this check only
    from paper.arx import TABLE1_G1, TABLE1_G2

    path = tmp_path / "dz.toml"
    path.write_text("[controller]\ndeadzone_start_ax2 = [1.5, 0.8, 1.2, -0.6]\n")
    cfg = load_config(path)
    core = ControllerCore.from_config(cfg, TABLE1_G1, TABLE1_G2)
    p = core.law.params
    assert p.delta20 == pytest.approx((1.5, 1.2, 1.2, -0.72))
    assert p.delta10 == (1.2, 3.96, 1.6, -5.28)  # the paper's, untouched
