"""The web HMI's parts: its config, the bus watch, the sample, the HTTP API (urllib as the
client), the run viewer's errors."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import can
import pytest

from bus.load import frame_bits_worst_case
from runtime.output import UserError
from supervisor.hmi import feed, runview
from supervisor.hmi.config import HmiConfig
from supervisor.hmi.server import AlarmLog, Hmi, Users, listen
from supervisor.inputs import SupervisorInputs
from supervisor.opcua_server import OpcUser
from supervisor.process.bus_watch import BusWatch
from supervisor.process.config import SupervisorProcessConfig, load_process_config
from supervisor.state_machine import SupervisorStateMachine
from supervisor.telemetry import AxisTelemetry, Telemetry

ROOT = Path(__file__).resolve().parents[3]


# ---------------------------------------------------------------------------- config


def test_hmi_is_on_from_a_file_off_in_code_and_plain_http_only_on_loopback(tmp_path: Path) -> None:
    assert not SupervisorProcessConfig().hmi.enabled
    default = load_process_config(None)
    assert default.hmi.enabled and default.hmi.port == 8080 and not default.hmi.port_given
    f = tmp_path / "s.toml"
    f.write_text("[supervisor.hmi]\nport = 9123\n")
    got = load_process_config(f).hmi
    assert got.port == 9123 and got.port_given and got.scheme == "http"
    assert not load_process_config(f, {"hmi_enabled": False}).hmi.enabled
    for bad, match in (('host = "0.0.0.0"', "not loopback: plain HTTP is for loopback only"),
                       ("colour = 1", "unknown keys in \\[supervisor.hmi\\]"),
                       ("port = 70000", "port must be an integer 0..65535"),
                       ('tls_cert = "c.pem"', "tls_cert and tls_key go together"),
                       ("sample_s = 0.5", ">= 10 Hz")):
        f.write_text(f"[supervisor.hmi]\n{bad}\n")
        with pytest.raises(UserError, match=match) as exc:
            load_process_config(f)
        assert "\n" not in str(exc.value) and str(f) in str(exc.value)
    assert HmiConfig(host="::1").host == "::1" and HmiConfig(host="localhost").tls is False


# ---------------------------------------------------------------------------- bus watch


def _msg(fid: int, t: float, dlc: int = 6) -> can.Message:
    return can.Message(arbitration_id=fid, data=bytes(dlc), is_extended_id=False, timestamp=t)


def test_bus_watch_round_trip_sensor_age_missed_periods_and_load() -> None:
    w = BusWatch(0.005)
    t = 100.0
    ticks = [0, 1, 2, 4, 5]  # period 3 is missing
    for k in ticks:
        tc = t + 0.005 * k + 0.0007  # the command 0.7 ms after its period starts
        w.command(k, tc)
        w.sample(k, tc + 0.0012)  # its echo 1.2 ms later
        w.frame(_msg(0x20, tc), tc)
        w.frame(_msg(0x30, tc + 0.0012, 7), tc + 0.0012)
    s = w.summary(t + 0.03)
    assert s["missed_periods"] == 1
    assert s["round_trip_s"]["p50"] == pytest.approx(0.0012)  # type: ignore[index]
    assert s["sensor_age_s"]["p50"] == pytest.approx(0.005 - 0.0012)  # type: ignore[index]
    assert s["sensor_age_s"]["max"] == pytest.approx(0.010 - 0.0012)  # type: ignore[index]
    assert s["cadence_s"]["max"] == pytest.approx(0.0, abs=1e-9)  # type: ignore[index]
    bits = 5 * (frame_bits_worst_case(6) + frame_bits_worst_case(7))
    assert s["bus_load"] == pytest.approx(bits / 1e6)
    assert w.load(t + 5.0) == 0.0  # a second later the window is empty
    w.command(5, t + 1.0)  # a duplicate is not a period
    assert w.missed == 1


# ---------------------------------------------------------------------------- the sample


def test_sample_has_no_nan_and_alarm_times_on_the_wall_clock() -> None:
    from supervisor.state_machine import Command  # the operator's command, for an alarm

    m = SupervisorStateMachine()
    out = m.step(50.0, SupervisorInputs(), [Command.estop()])
    tel = Telemetry(axis1=AxisTelemetry(pos_m=0.1, deadzone=(1.2, 3.96, 1.6, -5.28)))
    s = feed.sample(out, SupervisorInputs(position_m=(0.1, None)), tel, wall_s=1000.0,
                    mono_s=50.0, valve_v={1: 2.5, 2: math.nan}, bus={"x": math.inf},
                    reference_m=0.1)
    text = json.dumps(s, allow_nan=False)  # raises on NaN/inf
    assert json.loads(text)["state"] == "ESTOP"
    assert s["alarms"][0]["name"] == "ESTOP_COMMAND" and s["alarms"][0]["t"] == 1000.0
    assert s["y2"] is None and s["v2"] is None and s["timing"]["bus"] == {"x": None}
    assert s["dz1"] == pytest.approx([3.3, -3.3]) and s["dz2"] == [None, None]


def test_alarm_log_keeps_one_entry_from_latch_to_clearing_and_who_acknowledged() -> None:
    log = AlarmLog()
    a = {"name": "ESTOP_COMMAND", "text": "e-stop", "reaction": "ESTOP"}
    assert log.update({"t": 1.0, "alarms": [{**a, "t": 0.9}]})
    assert not log.update({"t": 1.05, "alarms": [{**a, "t": 0.9004}]})  # jitter: same alarm
    assert log.ack("ESTOP_COMMAND", 0.9, "op") and not log.ack("ESTOP_COMMAND", 0.9, "op2")
    assert log.update({"t": 2.0, "alarms": []})
    (e,) = log.as_json()
    assert e["cleared"] == 2.0 and e["acked_by"] == "op"


# ---------------------------------------------------------------------------- the API


def _call(url: str, body: Any = None, *, cookie: str = "", origin: str = "",
          ctype: str = "application/json") -> tuple[int, dict[str, Any], str]:
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    headers = {"Content-Type": ctype}
    if cookie:
        headers["Cookie"] = cookie
    if origin:
        headers["Origin"] = origin
    req = urllib.request.Request(url, data, headers)
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, json.loads(r.read() or b"{}"), r.headers.get("Set-Cookie", "")
    except urllib.error.HTTPError as exc:
        return exc.code, {}, ""


async def test_api_login_commands_and_refusals_with_an_independent_client() -> None:
    sent: list[dict[str, Any]] = []
    hmi: Hmi
    user = OpcUser.with_password("op", "pw")

    def send(msg: dict[str, Any]) -> None:  # the supervisor's end: answer at once
        sent.append(msg)
        asyncio.get_running_loop().call_soon(hmi.on_reply, {
            "reply": msg["cmd"], "accepted": True, "reason": "e-stop", "state": "ESTOP"})

    hmi = Hmi(mode="live", users=Users({user.name: user.password_sha256}), profiles=["sine"],
              send=send)
    runner, url = await listen(hmi.app(), "127.0.0.1", 0, port_given=False, tls=None)
    try:
        call = asyncio.to_thread
        page = await call(urllib.request.urlopen, url, None, 5)
        assert b"uPlot.iife.min.js" in page.read() and "default-src 'self'" in page.headers[
            "Content-Security-Policy"]
        assert (await call(_call, url + "api/command", {"kind": "estop"}))[0] == 401
        assert (await call(_call, url + "api/login", {"user": "op", "password": "no"}))[0] == 401
        assert (await call(_call, url + "api/login", {"user": "x", "password": "pw"}))[0] == 401
        status, body, cookie = await call(_call, url + "api/login",
                                          {"user": "op", "password": "pw"})
        assert status == 200 and body == {"user": "op"}
        assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
        token = cookie.split(";")[0]
        assert (await call(_call, url + "api/command", {"kind": "estop"},
                           cookie=token, origin="http://evil.example"))[0] == 403
        assert (await call(_call, url + "api/command", b"kind=estop", cookie=token,
                           ctype="application/x-www-form-urlencoded"))[0] == 415
        assert (await call(_call, url + "api/command", {"kind": "launch"}, cookie=token))[0] == 400
        status, body, _ = await call(_call, url + "api/command", {"kind": "estop"},
                                     cookie=token, origin=url.rstrip("/"))
        assert status == 200 and body["accepted"] and body["state"] == "ESTOP"
        assert sent == [{"cmd": 1, "kind": "estop", "profile": None, "user": "op"}]
        assert (await call(_call, url + "api/logout", {}, cookie=token))[0] == 200
        assert (await call(_call, url + "api/command", {"kind": "stop"}, cookie=token))[0] == 401
    finally:
        await runner.cleanup()


async def test_a_named_port_that_is_taken_is_an_error_the_default_falls_back() -> None:
    hmi = Hmi(mode="live", users=Users({}), profiles=[])
    runner, url = await listen(hmi.app(), "127.0.0.1", 0, port_given=False, tls=None)
    port = int(url.rsplit(":", 1)[1].strip("/"))
    try:
        with pytest.raises(OSError):
            await listen(Hmi(mode="live", users=Users({}), profiles=[]).app(), "127.0.0.1",
                         port, port_given=True, tls=None)
        other, url2 = await listen(Hmi(mode="live", users=Users({}), profiles=[]).app(),
                                   "127.0.0.1", port, port_given=False, tls=None)
        assert url2 != url
        await other.cleanup()
    finally:
        await runner.cleanup()


# ---------------------------------------------------------------------------- run viewer


def test_run_viewer_refuses_a_folder_that_is_not_a_run(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="not found"):
        runview.load(tmp_path / "nope")
    with pytest.raises(UserError, match=r"not a run's output folder \(no trace.csv or "
                                        r"metrics.json\)"):
        runview.load(tmp_path)
    p = subprocess.run([sys.executable, "-m", "twinrig.cli", "hmi", "--run", str(tmp_path)],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "not a run's output" in p.stderr
    p = subprocess.run([sys.executable, "-m", "twinrig.cli", "hmi", "--run", str(tmp_path),
                        "--host", "192.0.2.1"], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "not loopback" in p.stderr


# ---------------------------------------------------------------------------- the link


async def test_link_feeds_the_child_server_and_submits_its_commands() -> None:
    """The supervisor's end with a fake scan: samples reach a websocket client through the
    child process, a logged-in command comes back to ``submit`` and its result to the
    client; a port the config names that is taken is a one-line HmiError."""
    import aiohttp  # the test's websocket client (urllib has none)

    from supervisor.process.hmi_link import HmiError, HmiLink
    from supervisor.state_machine import Command, CommandResult

    machine = SupervisorStateMachine()
    got: list[Command] = []

    async def submit(cmd: Command) -> CommandResult:
        got.append(cmd)
        out = machine.step(1.0, SupervisorInputs(), [cmd])
        return out.results[0]

    def make(out: Any) -> dict[str, Any]:
        return feed.sample(out, SupervisorInputs(position_m=(0.05, 0.06)), Telemetry(),
                           wall_s=1000.0 + out.t_s, mono_s=out.t_s)

    user = OpcUser.with_password("op", "pw")
    link = HmiLink(HmiConfig(enabled=True, port=0, sample_s=0.01), (user,), ("sine",), submit,
                   make)
    url = await asyncio.wait_for(link.start(), 30)
    try:
        for k in range(5):
            link.on_scan(machine.step(0.01 * k, SupervisorInputs(), []))
            await asyncio.sleep(0.02)
        jar = aiohttp.CookieJar(unsafe=True)  # cookies for an IP address host
        async with aiohttp.ClientSession(cookie_jar=jar) as s:
            async with s.ws_connect(url + "ws") as ws:
                hist = json.loads((await ws.receive(timeout=5)).data)
                assert hist["type"] == "history" and len(hist["samples"]) >= 3
                assert hist["samples"][-1]["y2"] == 0.06
                link.on_scan(machine.step(0.2, SupervisorInputs(), []))
                live = json.loads((await ws.receive(timeout=5)).data)
                assert live["type"] == "s" and live["s"]["state"] == "OFF"
            r = await s.post(url + "api/login", json={"user": "op", "password": "pw"})
            assert r.status == 200
            r = await s.post(url + "api/command", json={"kind": "estop"})
            body = await r.json()
        assert got == [Command.estop()] and body["accepted"] and body["state"] == "ESTOP"
        assert link.sent >= 6 and link.dropped == 0
        port = int(url.rsplit(":", 1)[1].strip("/"))
        taken = HmiLink(HmiConfig(enabled=True, port=port, port_given=True), (), (), submit,
                        make)
        with pytest.raises(HmiError, match=f"cannot serve the HMI on 127.0.0.1:{port}") as exc:
            await asyncio.wait_for(taken.start(), 30)
        assert "\n" not in str(exc.value)
    finally:
        await link.stop()


async def test_https_with_a_configured_certificate(tmp_path: Path) -> None:
    """HTTPS (what a non-loopback host needs) on loopback, with a certificate made here;
    the client trusts only that certificate; the session cookie is Secure."""
    import datetime
    import ipaddress
    import ssl

    # cryptography (asyncua's dependency) makes the test's own self-signed certificate
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    from supervisor.hmi.server import ssl_context  # the server's TLS set-up

    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "twinrig hmi test")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=1))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName(
                [x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]), critical=False)
            .sign(key, hashes.SHA256()))
    cert_pem, key_pem = tmp_path / "hmi.crt", tmp_path / "hmi.key"
    cert_pem.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_pem.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                          serialization.PrivateFormat.PKCS8,
                                          serialization.NoEncryption()))
    cfg = HmiConfig(enabled=True, host="127.0.0.1", port=0, tls_cert=str(cert_pem),
                    tls_key=str(key_pem))
    assert cfg.scheme == "https"
    user = OpcUser.with_password("op", "pw")
    hmi = Hmi(mode="live", users=Users({"op": user.password_sha256}), profiles=[],
              secure_cookie=True)
    runner, url = await listen(hmi.app(), cfg.host, 0, port_given=False,
                               tls=ssl_context(cfg.tls_cert, cfg.tls_key))
    try:
        assert url.startswith("https://127.0.0.1:")
        trust = ssl.create_default_context(cafile=str(cert_pem))

        def login() -> str:
            req = urllib.request.Request(url + "api/login",
                                         json.dumps({"user": "op", "password": "pw"}).encode(),
                                         {"Content-Type": "application/json"})
            with urllib.request.urlopen(req, timeout=5, context=trust) as r:
                return str(r.headers.get("Set-Cookie", ""))

        assert "Secure" in await asyncio.to_thread(login)
        with pytest.raises(urllib.error.URLError, match="CERTIFICATE_VERIFY_FAILED"):
            await asyncio.to_thread(urllib.request.urlopen, url, None, 5)  # untrusted
    finally:
        await runner.cleanup()


def test_run_viewer_reads_a_runs_folder(tmp_path: Path) -> None:
    import numpy as np

    from runtime.output import write_csv, write_json  # how runs write their files

    n = 400  # 2 s at 5 ms
    t = np.arange(n) * 0.005
    # the profile steps to 0.1 m; the controller follows its tracking differentiator
    cols = {"t_s": t, "r_ref_m": 0.1 + 0 * t, "r_m": t / 20, "y1_m": 0.05 + t / 100,
            "y2_m": 0.05 + t / 200,
            "sync_error_m": t / 200, "v1_v": 1 + 0 * t, "v2_v": np.full(n, np.nan),
            "d1_mr": np.full(n, 1.2), "d1_mrbr": np.full(n, 3.96), "d1_ml": np.full(n, 1.6),
            "d1_mlbl": np.full(n, -5.28), "tick": np.arange(n, dtype=float),
            "stale": np.zeros(n)}
    cols["stale"][-1] = 1.0  # a stale last row is not shown
    write_csv(tmp_path / "trace.csv", cols)
    write_json(tmp_path / "metrics.json", {"scenario": "step", "completed": False,
                                           "timing": {"lateness_s": {"p50": 1e-4}}})
    (tmp_path / "events_supervisor.jsonl").write_text(
        '{"wall_s": 5.0, "state": "RUNNING", "tripped": [], "alarms": []}\n'
        '{"wall_s": 6.0, "state": "ESTOP", "tripped": ["ESTOP_COMMAND"], '
        '"alarms": ["ESTOP_COMMAND"]}\nnot json\n')
    run = runview.load(tmp_path)
    s = run["series"]
    assert len(s["t"]) == 40 and s["t"][1] == pytest.approx(0.05)  # every 10th row: 20 Hz
    assert s["t"][-1] <= t[-2] and s["v2"][0] is None
    assert s["ref"][:3] == pytest.approx([0.0, 0.0025, 0.005])  # r_m, not the profile
    assert s["dzr1"][0] == pytest.approx(3.3) and s["dzl1"][0] == pytest.approx(-3.3)
    assert "dzr2" not in s and "ps1" not in s
    assert [e["state"] for e in run["events"]] == ["RUNNING", "ESTOP"]
    assert run["events"][1]["tripped"] == ["ESTOP_COMMAND"]
    assert run["metrics"] == {"scenario": "step", "completed": False,
                              "timing": {"lateness_s": {"p50": 1e-4}}}
    json.dumps(run, allow_nan=False)
    del cols["r_m"]  # a trace without the controller's r: the profile
    write_csv(tmp_path / "trace.csv", cols)
    assert runview.load(tmp_path)["series"]["ref"][0] == pytest.approx(0.1)
