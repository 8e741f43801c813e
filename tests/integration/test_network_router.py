"""`twinrig router`: the emulator and the controller as clients of a Zenoh
router (they cannot reach each other but through it) run the lockstep
experiment of the in-process loop, bit for bit; the router stops on SIGTERM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from functools import cache
from pathlib import Path

import can
import pytest

from bus.transport import open_bus
from controller.paramsets import law_base
from runtime.output import read_csv
from tests.integration.runtime_helpers import free_port, read_until, reaped, twinrig
from twinrig.closedloop import RunResult, RunSpec, run
from twinrig.experiments import cut_run
from twinrig.identification import identify_both

pytestmark = pytest.mark.timeout(180)

DURATION_S = 2.0


@cache
def inprocess_cut(duration_s: float) -> RunResult:
    ident = identify_both("physics", 0)
    th1, th2 = ident[1].theta, ident[2].theta
    spec = RunSpec("step", sync="ladrc", law=law_base("tuned", th1, th2), param_set="tuned")
    return cut_run(run(spec, th1, th2), duration_s)


def stop_within(proc: subprocess.Popen[str], seconds: float) -> float:
    """SIGTERM by pid; the time it took to exit (fails past ``seconds``)."""
    t0 = time.monotonic()
    os.kill(proc.pid, signal.SIGTERM)
    proc.wait(seconds)
    return time.monotonic() - t0


def test_lockstep_through_the_router_equals_the_inprocess_run(tmp_path: Path) -> None:
    port = free_port()
    router = twinrig("router", "--port", str(port))
    with reaped(router):
        ready = read_until(router, "READY router", 30)
        assert f"listen=tcp/127.0.0.1:{port}" in ready
        url = f"zenoh:routed?mode=client&connect=tcp/127.0.0.1:{port}"
        out = tmp_path / "routed"
        exp = twinrig("experiment", "step", "--duration", str(DURATION_S), "--transport", url,
                      "--out", str(out))
        with reaped(exp):
            _, err = exp.communicate(timeout=150)
        assert exp.returncode == 0, err
        took = stop_within(router, 1.0)
        assert read_until(router, "STOPPED router", 5)
    assert router.returncode == 0 and took < 1.0
    # both processes were the router's clients: a client reaches others only through it
    assert json.loads((out / "bus.json").read_text()) == {
        "interface": "zenoh", "channel": "routed", "mode": "client",
        "connect": [f"tcp/127.0.0.1:{port}"]}
    m = json.loads((out / "metrics.json").read_text())
    ref = inprocess_cut(DURATION_S)
    assert m["timing"]["ticks"] == round(DURATION_S / 0.005)
    for key in ("sync_error", "tracking_error", "deadzone_estimate"):
        assert m[key] == ref.metrics[key], key  # bit for bit
    trace = read_csv(out / "trace.csv")
    for col in ("y1_m", "y2_m", "v1_v", "v2_v", "u_e_v"):
        assert (trace[col] == ref.trace[col]).all(), col


def test_router_refuses_a_taken_port_in_one_line() -> None:
    port = free_port()
    first = twinrig("router", "--port", str(port))
    with reaped(first):
        read_until(first, "READY router", 30)
        second = twinrig("router", "--port", str(port))
        with reaped(second):
            _, err = second.communicate(timeout=30)
        assert second.returncode == 2
        assert err.count("\n") == 1 and "Address already in use" in err, err
        stop_within(first, 1.0)


def test_a_router_with_auth_routes_only_for_its_users(tmp_path: Path) -> None:
    """``twinrig router --auth``: buses with a user:password of its file exchange
    frames through it; a wrong password is refused, in one line."""
    users = tmp_path / "users"
    users.write_text("emulator:pw-e\ncontroller:pw-c\n")
    (tmp_path / "e").write_text("emulator:pw-e\n")
    (tmp_path / "c").write_text("controller:pw-c\n")
    (tmp_path / "bad").write_text("controller:guess\n")
    port = free_port()
    router = twinrig("router", "--port", str(port), "--auth", str(users))
    with reaped(router):
        read_until(router, "READY router", 30)
        url = f"zenoh:auth?mode=client&connect=tcp/127.0.0.1:{port}&auth="
        with open_bus(url + str(tmp_path / "e")) as em, open_bus(url + str(tmp_path / "c")) as co:
            assert co.wait_for_peers(1, timeout=10)  # type: ignore[attr-defined]
            em.send(can.Message(arbitration_id=0x30, data=b"\x07", is_extended_id=False))
            msg = co.recv(5)
            assert msg is not None and bytes(msg.data) == b"\x07"
        with pytest.raises(can.CanInitializationError) as info:
            open_bus(url + str(tmp_path / "bad"))
        assert "\n" not in str(info.value) and "user:password" in str(info.value)
        stop_within(router, 1.0)
    bad_file = tmp_path / "nocolon"
    bad_file.write_text("just-a-name\n")
    with pytest.raises(can.CanInitializationError, match="user:password"):
        open_bus(url + str(bad_file))
