"""Deployment config: the shipped files load; every mistake is one line, exit 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from runtime.config import ConfigError, load_config
from twinrig.cli import main

ROOT = Path(__file__).resolve().parents[3]


@pytest.mark.parametrize("name", ["local.toml", "real-rig.toml", "hosts.toml"])
def test_shipped_configs_load(name: str) -> None:
    cfg = load_config(ROOT / "config" / name)
    assert cfg.timing.period_s == 0.005
    assert Path(cfg.bus.dbc).exists()


def test_the_hosts_config_reaches_a_tls_router() -> None:
    """Each process of the deployment across hosts is a client of the router's
    tls/ endpoint, trusting its CA and giving its user:password."""
    # imported here: this test alone needs them
    import tomllib

    from bus.transport import parse_bus_url

    path = ROOT / "config" / "hosts.toml"
    cfg = load_config(path)
    supervisor = tomllib.loads(path.read_text())["supervisor"]["transport"]  # its own loader
    for url in (cfg.emulator.transport, cfg.controller.transport, supervisor):
        spec = parse_bus_url(url)
        assert spec.options == {"mode": "client", "connect": ["tls/10.0.0.1:7447"],
                                "tls_ca": "/etc/twinrig/ca.pem",
                                "auth": "/etc/twinrig/zenoh.auth"}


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
    ('[timing]\nperiod_s = 0.0005\n', "[timing] period_s must be within 0.001..0.02 s"),
    ('[timing]\nperiod_s = 0.025\n', "[timing] period_s must be within 0.001..0.02 s"),
    ('[timing]\nperiod_s = 0.0025\n', "[timing] period_s must be a whole number of milliseconds"),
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


# --------------------------------------------------------------------------- the period

TH = {"controller.theta1": [-1.118, 0.1751, -0.1332, 0.0761, 4.437e-5, 1.81e-5, 1.099e-6,
                            -6.873e-7],
      "controller.theta2": [-1.003, 0.03041, -0.01021, -0.0172, 5.795e-5, 1.504e-6, -1.342e-5,
                            3.025e-5]}


@pytest.mark.parametrize(("period_s", "ok"), [(0.001, True), (0.002, True), (0.01, True),
                                              (0.02, True), (0.0005, False), (0.025, False),
                                              (0.0015, False), (0.0, False)])
def test_the_period_is_whole_ms_within_1_to_20_ms(period_s: float, ok: bool) -> None:
    if ok:
        assert load_config(None, {"timing.period_s": period_s}).timing.period_s == period_s
        return
    with pytest.raises(ConfigError) as exc:
        load_config(None, {"timing.period_s": period_s})
    assert str(exc.value).startswith("defaults: [timing] period_s must be")
    assert "\n" not in str(exc.value)


def test_what_is_counted_in_periods_follows_the_period_unless_set(tmp_path: Path) -> None:
    d = load_config(None)
    assert (d.emulator.command_timeout_s, d.timing.max_sample_age_s) == (0.015, 0.02)
    slow = load_config(None, {"timing.period_s": 0.02})
    assert (slow.emulator.command_timeout_s, slow.timing.max_sample_age_s) == (0.06, 0.08)
    fast = load_config(None, {"timing.period_s": 0.002})
    assert (fast.emulator.command_timeout_s, fast.timing.max_sample_age_s) == (0.006, 0.02)
    path = tmp_path / "set.toml"
    path.write_text("[timing]\nperiod_s = 0.02\nmax_sample_age_s = 0.05\n"
                    "[emulator]\ncommand_timeout_s = 0.1\n")
    given = load_config(path)
    assert (given.emulator.command_timeout_s, given.timing.max_sample_age_s) == (0.1, 0.05)
    path.write_text("[timing]\nperiod_s = 0.02\nmax_sample_age_s = 0.02\n")
    with pytest.raises(ConfigError, match=r"max_sample_age_s \(0\.02 s\) must exceed \[timing\] "
                                          r"period_s \(0\.02 s\)"):
        load_config(path)


def test_models_of_another_period_are_refused_in_one_line_unless_resampled() -> None:
    with pytest.raises(ConfigError) as exc:
        load_config(None, {"timing.period_s": 0.01, **TH})
    msg = str(exc.value)
    assert "\n" not in msg and msg == (
        "defaults: [controller] theta1/theta2 were identified at 5 ms (theta_period_s) but the "
        "control period is 10 ms ([timing] period_s): identify the rig at 10 ms, or set "
        "[controller] resample_models = true (zero-order-hold resampling)")
    ok = load_config(None, {"timing.period_s": 0.01, "controller.resample_models": True, **TH})
    assert ok.controller.resample_models and ok.controller.theta_period_s == 0.005
    same = load_config(None, {"timing.period_s": 0.01, "controller.theta_period_s": 0.01, **TH})
    assert same.controller.theta_period_s == 0.01
    with pytest.raises(ConfigError) as exc:  # G2's pole at -0.222: no 2 ms equivalent
        load_config(None, {"timing.period_s": 0.002, "controller.resample_models": True, **TH})
    assert str(exc.value) == (
        "defaults: [controller] resample_models: theta2 has a pole at z = -0.2221: no "
        "zero-order-hold continuous equivalent, so it cannot be resampled from 5 ms to 2 ms; "
        "identify the rig at 2 ms")
