"""The web HMI in a real browser: headless Chromium (Debian's) driven by selenium.

A supervised realtime run (emulator, controller gated by the supervisor,
supervisor with its HMI, Zenoh on loopback): the page is read-only until an
operator logs in (a wrong password is refused); the operator selects the
sine profile and presses Start through the sequence, the trends move (the
positions shown change, the reference appears), E-STOP gives ESTOP and its
alarm, which is acknowledged, and Reset brings the rig back to OFF. Then the
same page over the finished run's folder (`twinrig hmi --run`). Screenshots
go to the test's tmp folder (``*.png``).
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from paper.arx import TABLE1_G1, TABLE1_G2
from tests.integration.runtime_helpers import free_port, read_until, reaped, twinrig

CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")
try:
    from selenium import webdriver
    from selenium.common.exceptions import StaleElementReferenceException
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select
except ImportError:  # pragma: no cover - the dev extra installs it
    webdriver = None  # type: ignore[assignment]
    StaleElementReferenceException = RuntimeError  # type: ignore[assignment,misc]

pytestmark = [
    pytest.mark.skipif(webdriver is None, reason="selenium not installed (the dev extra)"),
    pytest.mark.skipif(CHROMIUM is None or DRIVER is None,
                       reason="no chromium/chromedriver (Debian: apt-get install chromium "
                              "chromium-driver)"),
]

USER, PASSWORD = "operator", "s3cret-op"


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Any]:
    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    profile = tempfile.mkdtemp(prefix="chromium-", dir=tmp_path)
    for arg in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", f"--user-data-dir={profile}",
                "--window-size=1500,1250"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(service=Service(str(DRIVER)), options=opts)
    driver.set_page_load_timeout(20)
    try:
        yield driver
    finally:
        driver.quit()


def wait_for(pred: Callable[[], Any], timeout_s: float, what: str) -> Any:
    """``pred()`` until truthy; an element the page re-rendered between finding and
    reading it (the alarm list redraws on every change) is looked up again."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            got = pred()
        except StaleElementReferenceException:
            got = None
        if got:
            return got
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s} s: {what}")
        time.sleep(0.05)


def post(url: str, body: dict[str, Any]) -> int:
    req = urllib.request.Request(url, json.dumps(body).encode(),
                                 {"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return int(r.status)
    except urllib.error.HTTPError as exc:
        return int(exc.code)


@pytest.mark.timeout(150)
def test_operator_runs_estops_and_resets_the_rig_from_the_page(tmp_path: Path,
                                                               browser: Any) -> None:
    port, hmi_port, chan = free_port(), free_port(), f"hmi{time.monotonic_ns() % 10**6}"
    listen = f"zenoh:{chan}?listen=tcp/127.0.0.1:{port}"
    connect = f"zenoh:{chan}?connect=tcp/127.0.0.1:{port}"
    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        '[emulator]\nclock = "realtime"\npressurised = false\nstart_mm = 100.0\n'
        f'[controller]\nclock = "realtime"\nstart = "supervisor"\nscenario = "sine"\n'
        f'duration_s = 40.0\ntheta1 = {list(TABLE1_G1)}\ntheta2 = {list(TABLE1_G2)}\n'
        f'[supervisor]\nopcua_enabled = false\nevents = "{tmp_path / "events.jsonl"}"\n'
        f'[supervisor.hmi]\nport = {hmi_port}\n'
        f'[[supervisor.opcua.users]]\nname = "{USER}"\npassword = "{PASSWORD}"\n')
    out = tmp_path / "run"
    emu = twinrig("emulator", "--config", str(cfg), "--transport", listen)
    ctl = twinrig("controller", "--config", str(cfg), "--transport", connect, "--out", str(out))
    sup = None
    with reaped(emu, ctl):
        read_until(emu, "READY emulator", 30)
        read_until(ctl, "READY controller", 30)
        sup = twinrig("supervisor", "--config", str(cfg), "--transport", connect)
        with reaped(sup):
            line = read_until(sup, "READY supervisor", 30)
            url = f"http://127.0.0.1:{hmi_port}/"
            assert f"hmi={url}" in line
            _operate(browser, url, tmp_path)
            sup.send_signal(signal.SIGTERM)
            assert "STOPPED supervisor" in read_until(sup, "STOPPED supervisor", 15)
            assert sup.wait(10) == 0
        assert ctl.wait(20) == 0  # its run ended when the supervisor left RUNNING
        emu.send_signal(signal.SIGTERM)
        assert emu.wait(10) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is False and m["timing"]["ticks"] > 100
    _view_the_run(browser, out, tmp_path)


def _operate(d: Any, url: str, shots: Path) -> None:
    def text(el_id: str) -> str:
        return str(d.find_element(By.ID, el_id).text)

    def state() -> str:
        return text("state")

    def click(el_id: str) -> None:
        d.find_element(By.ID, el_id).click()

    d.get(url)
    wait_for(lambda: "live" in text("conn"), 10, "the websocket connects")
    wait_for(lambda: state() == "OFF", 10, "the page shows OFF")
    # read-only without a login: the buttons are off, and the API refuses commands
    assert not d.find_element(By.ID, "estop-btn").is_enabled()
    assert not d.find_element(By.ID, "start-btn").is_enabled()
    assert post(url + "api/command", {"kind": "estop"}) == 401
    assert post(url + "api/login", {"user": USER, "password": "wrong"}) == 401
    d.find_element(By.ID, "user").send_keys(USER)
    d.find_element(By.ID, "password").send_keys("wrong")
    click("login-btn")
    wait_for(lambda: "wrong user or password" in text("result"), 5, "a wrong password refused")
    d.find_element(By.ID, "user").clear()
    d.find_element(By.ID, "user").send_keys(USER)
    d.find_element(By.ID, "password").send_keys(PASSWORD)
    click("login-btn")
    wait_for(lambda: d.find_element(By.ID, "start-btn").is_enabled(), 5, "logged in")
    assert USER in text("user-name")

    Select(d.find_element(By.ID, "profile-select")).select_by_visible_text("sine")
    click("profile-btn")
    wait_for(lambda: text("profile").startswith("sine"), 5, "profile sine selected")
    click("start-btn")
    wait_for(lambda: state() == "PRESSURISED", 15, "pumps on and pressurised")
    click("start-btn")
    wait_for(lambda: state() == "READY", 5, "amplifiers enabled")
    click("start-btn")
    wait_for(lambda: state() == "RUNNING", 5, "running the profile")
    y1_before = text("val-y1")
    time.sleep(2.5)  # the sine (100 mm +- 50 mm, 8 s period) moves the rods
    y1_after, ref_after = text("val-y1"), text("val-ref")
    d.save_screenshot(str(shots / "hmi_running.png"))
    assert ref_after not in ("—", "") and y1_after not in ("—", "")
    assert y1_after != y1_before, "the position on the page did not change"
    assert abs(float(y1_after) - float(y1_before)) > 1.0  # mm: the rods move
    wait_for(lambda: re.search(r"round trip\s+\d+\.\d+ / \d+\.\d+ / \d+\.\d+ ms",
                               text("timing")), 5, "timing health filled")
    assert re.search(r"bus load \(1 s\)\s+\d+\.\d %", text("timing")), text("timing")
    # nothing from a CDN: every resource the page loaded came from this server
    loaded = d.execute_script(
        "return performance.getEntriesByType('resource').map(e => e.name)"
        ".concat([location.href])")
    assert loaded and all(u.startswith(url) or u.startswith(url.replace("http", "ws"))
                          for u in loaded), loaded
    assert any(u.endswith("/static/vendor/uPlot.iife.min.js") for u in loaded)

    click("estop-btn")
    wait_for(lambda: state() == "ESTOP", 3, "ESTOP after the button")
    row = wait_for(lambda: d.find_elements(By.CSS_SELECTOR, "tr[data-alarm='ESTOP_COMMAND']"),
                   3, "the e-stop alarm listed")
    assert "latched" in row[0].text and "unack" in row[0].get_attribute("class")
    assert "e-stop commanded" in row[0].text
    d.save_screenshot(str(shots / "hmi_estop.png"))
    row[0].find_element(By.CSS_SELECTOR, "button.ack").click()
    wait_for(lambda: f"ack {USER}" in d.find_element(
        By.CSS_SELECTOR, "tr[data-alarm='ESTOP_COMMAND']").text, 3, "alarm acknowledged")
    click("reset-btn")
    wait_for(lambda: state() == "OFF", 5, "OFF after reset")
    wait_for(lambda: "cleared" in d.find_element(
        By.CSS_SELECTOR, "tr[data-alarm='ESTOP_COMMAND']").text, 3, "the alarm cleared")
    d.save_screenshot(str(shots / "hmi_reset.png"))


def _view_the_run(d: Any, out: Path, shots: Path) -> None:
    port = free_port()
    viewer = twinrig("hmi", "--run", str(out), "--port", str(port))
    with reaped(viewer):
        line = read_until(viewer, "READY hmi", 30)
        url = f"http://127.0.0.1:{port}/"
        assert f"url={url}" in line
        d.get(url)
        wait_for(lambda: "finished run" in d.find_element(By.ID, "conn").text, 10, "run loaded")
        timing = d.find_element(By.ID, "timing").text
        assert "tick lateness" in timing and "ms" in timing
        assert not d.find_element(By.ID, "estop-btn").is_enabled()
        assert d.find_element(By.ID, "login").get_attribute("class").count("hidden")
        assert post(url + "api/command", {"kind": "estop"}) in (401, 403)
        from runtime.output import read_csv  # the run's own trace, to compare with the page

        y1_mm = read_csv(out / "trace.csv", ["y1_m"])["y1_m"] * 1e3
        shown = float(d.find_element(By.ID, "val-y1").text)  # the page's last y1, 2 decimals
        assert abs(y1_mm - shown).min() < 0.006
        d.save_screenshot(str(shots / "hmi_run_viewer.png"))
        viewer.send_signal(signal.SIGTERM)
        assert viewer.wait(10) == 0
