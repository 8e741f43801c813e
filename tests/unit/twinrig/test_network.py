"""An experiment's bus: fixed once, announced as python-can keyword arguments."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from io import StringIO
from pathlib import Path

import can
import pytest

from runtime.config import load_config
from runtime.output import UserError
from tests.integration.runtime_helpers import ROOT
from twinrig.orchestration import network


def _cfg(transport: str):  # type: ignore[no-untyped-def]
    return load_config(None, {"bus.transport": transport})


@pytest.mark.parametrize(("transport", "channel", "listen", "url"), [
    (None, None, None, None),
    ("zenoh", None, None, "zenoh"),
    (None, "watch", None, "zenoh:watch"),
    (None, None, "tcp/127.0.0.1:7460", "zenoh?listen=tcp/127.0.0.1:7460"),
    (None, "w", "tcp/127.0.0.1:7460", "zenoh:w?listen=tcp/127.0.0.1:7460"),
    ("zenoh:a?mode=client&connect=tcp/10.0.0.1:7447", "b", None,
     "zenoh:b?connect=tcp/10.0.0.1:7447&mode=client"),
])
def test_options_fold_into_the_transport(transport: str | None, channel: str | None,
                                         listen: str | None, url: str | None) -> None:
    assert network.transport_option(transport, channel, listen) == url


@pytest.mark.parametrize(("transport", "channel", "listen", "why"), [
    ("socketcan:vcan0", "x", None, "zenoh settings"),
    ("zenoh?mode=client&connect=tcp/127.0.0.1:7447", None, "tcp/127.0.0.1:1", "router"),
    (None, "bad*name", None, "bad channel"),
])
def test_options_that_do_not_fit_are_one_line_errors(transport: str | None, channel: str | None,
                                                     listen: str | None, why: str) -> None:
    with pytest.raises(UserError, match=re.escape(why)) as info:
        network.transport_option(transport, channel, listen)
    assert "\n" not in str(info.value)


def test_a_free_port_and_a_channel_of_the_run() -> None:
    cfg = network.fixed_transport(_cfg("zenoh"), pid=42)
    em, others = network.urls(cfg)
    m = re.fullmatch(r"zenoh:twinrig-42\?listen=tcp/127\.0\.0\.1:(\d+)", em)
    assert m, em
    assert others == f"zenoh:twinrig-42?connect=tcp/127.0.0.1:{m.group(1)}"
    assert network.fixed_transport(cfg, pid=7) == cfg  # fixed once: no new port


@pytest.mark.parametrize(("transport", "em", "others", "kwargs"), [
    ("zenoh:c?listen=tcp/0.0.0.0:7460", "zenoh:c?listen=tcp/0.0.0.0:7460",
     "zenoh:c?connect=tcp/127.0.0.1:7460",
     {"interface": "zenoh", "channel": "c", "connect": ["tcp/127.0.0.1:7460"]}),
    ("zenoh:c?mode=client&connect=tcp/10.203.0.1:7447",
     "zenoh:c?connect=tcp/10.203.0.1:7447&mode=client",
     "zenoh:c?connect=tcp/10.203.0.1:7447&mode=client",
     {"interface": "zenoh", "channel": "c", "connect": ["tcp/10.203.0.1:7447"],
      "mode": "client"}),
    ("zenoh:c?listen=tcp/127.0.0.1:7460&auth=/a", "zenoh:c?listen=tcp/127.0.0.1:7460&auth=/a",
     "zenoh:c?connect=tcp/127.0.0.1:7460&auth=/a",
     {"interface": "zenoh", "channel": "c", "connect": ["tcp/127.0.0.1:7460"], "auth": "/a"}),
    ("zenoh:c?mode=client&connect=tls/10.203.0.1:7447&tls_ca=/ca.pem",
     "zenoh:c?connect=tls/10.203.0.1:7447&mode=client&tls_ca=/ca.pem",
     "zenoh:c?connect=tls/10.203.0.1:7447&mode=client&tls_ca=/ca.pem",
     {"interface": "zenoh", "channel": "c", "connect": ["tls/10.203.0.1:7447"],
      "mode": "client", "tls_ca": "/ca.pem"}),
    ("socketcan:vcan0", "socketcan:vcan0", "socketcan:vcan0",
     {"interface": "socketcan", "channel": "vcan0"}),
])
def test_urls_and_what_a_tool_attaches_with(transport: str, em: str, others: str,
                                            kwargs: dict[str, object]) -> None:
    cfg = network.fixed_transport(_cfg(transport))
    assert network.urls(cfg) == (em, others)
    assert network.bus_kwargs(others) == kwargs


@pytest.mark.parametrize(("transport", "why"), [
    ("virtual", "in-process bus"),
    ("zenoh?mode=client", "needs connect"),
    ("zenoh?listen=tcp/127.0.0.1:1&connect=tcp/127.0.0.1:2", "not both"),
])
def test_transports_an_experiment_cannot_run_on(transport: str, why: str) -> None:
    with pytest.raises(UserError, match=why):
        network.fixed_transport(_cfg(transport))


def test_announce_writes_kwargs_that_python_can_opens(tmp_path: Path) -> None:
    cfg = network.fixed_transport(_cfg("zenoh:ann"), pid=1)
    log = StringIO()
    kwargs = network.announce(cfg, tmp_path, log)
    assert json.loads((tmp_path / "bus.json").read_text()) == kwargs
    line = log.getvalue()
    assert line.count("\n") == 1 and line.startswith("[bus] zenoh channel 'ann'")
    # the file is what python-can takes: open it, and a listener on the port sees the frame
    em_url = network.urls(cfg)[0]
    port = em_url.rsplit(":", 1)[1]
    with can.Bus(interface="zenoh", channel="ann", listen=[f"tcp/127.0.0.1:{port}"]) as em, \
            can.Bus(**kwargs) as tool:
        assert tool.wait_for_peers(1, timeout=10)  # type: ignore[attr-defined]
        em.send(can.Message(arbitration_id=0x30, data=b"\x01\x02", is_extended_id=False))
        msg = tool.recv(5)
    assert msg is not None and (msg.arbitration_id, bytes(msg.data)) == (0x30, b"\x01\x02")


def test_the_printed_logger_command_parses_in_python_can() -> None:
    cfg = network.fixed_transport(_cfg("zenoh:cmd?mode=client&connect=tcp/127.0.0.1:7447"))
    words = network.logger_command(network.bus_kwargs(network.urls(cfg)[1])).split()
    assert words[:3] == ["python", "-m", "can.logger"]
    # python-can's own argument parsing of the same words (no bus opened)
    code = ("import sys, argparse, can.cli as c; p = argparse.ArgumentParser(); "
            "c.add_bus_arguments(p); a, _ = p.parse_known_args(sys.argv[1:]); "
            "print(a.interface, a.channel, sorted(a.bus_kwargs.items()))")
    out = subprocess.run([sys.executable, "-c", code, *words[3:]], cwd=ROOT, check=True,
                         capture_output=True, text=True, timeout=60).stdout.strip()
    assert out == "zenoh cmd [('connect', 'tcp/127.0.0.1:7447'), ('mode', 'client')]"


def test_metrics_name_the_kind_only() -> None:
    assert network.kind("zenoh:c?listen=tcp/127.0.0.1:1") == "zenoh"
    assert network.kind("socketcan:vcan0") == "socketcan:vcan0"


def test_faults_fix_one_bus_for_every_scenario_and_say_it_once(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import argparse
    from typing import Any

    from twinrig.commands import faults as faults_command
    from twinrig.faults import runner
    from twinrig.faults.runner import ScenarioResult

    seen: list[str] = []

    def fake_run(sc: Any, out_dir: Path, **kw: Any) -> ScenarioResult:
        seen.append(kw["transport"])
        return ScenarioResult(sc, out_dir, [])

    monkeypatch.setattr(runner, "run_scenario", fake_run)
    args = argparse.Namespace(scenario=["bus_drop_samples", "bus_silence_emulator"],
                              matrix=False, category=None, list=False, transport="zenoh",
                              channel="fx", listen="tcp/127.0.0.1:7461", config=None,
                              ident=None, out=str(tmp_path / "out"), mutants=False)
    faults_command.run(args)
    err = capsys.readouterr().err
    assert seen == ["zenoh:fx?listen=tcp/127.0.0.1:7461"] * 2
    announced = [ln for ln in err.splitlines() if ln.startswith("[bus] ")]
    assert len(announced) == 1
    assert "--bus-kwargs connect=tcp/127.0.0.1:7461" in announced[0]


def test_paper_refuses_fixed_endpoints_with_parallel_runs() -> None:
    out = subprocess.run([sys.executable, "-m", "twinrig.cli", "paper", "--listen",
                          "tcp/127.0.0.1:7462", "--jobs", "2", "--out", "/nonexistent/x"],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "--jobs 1" in out.stderr, out.stderr
