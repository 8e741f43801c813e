"""The rig across hosts: `twinrig router` in one network namespace, the
emulator and the controller each in a namespace of its own, linked to the
router's by veth pairs on private /30s (tests/integration/netns.py). Needs
root and `ip netns` (skipped otherwise); realtime cases: run under
``flock /tmp/twinrig-rt.lock``.

* lockstep through the router across namespaces = the in-process run, bit for bit;
* realtime: it runs and reports round trip and lateness;
* the controller's link down for 300 ms: the emulator's amplifier watchdog
  centres both valves within its bound (15 ms + a tick), the controller
  faults on stale samples;
* a process whose link is gone still stops on SIGTERM within a second, its
  results written;
* delay and jitter (tc netem): skipped where the kernel has no sch_netem;
  where this kernel has none, ``test_network_uml.py`` runs those cases in a
  User-Mode Linux guest (its kernel has sch_netem and veth), with the guest
  tests' allowances (one slow guest CPU for the router and both processes).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from runtime.config import load_config
from runtime.faults import read_events
from runtime.output import read_csv
from tests.integration.netns import (
    GUEST_ALLOWANCES,
    Hosts,
    merged_toml,
    netem_unavailable,
    nft_unavailable,
    unavailable,
)
from tests.integration.runtime_helpers import read_until
from tests.integration.test_network_router import DURATION_S, inprocess_cut
from tests.uml.guest import GUEST_ENV, RESULTS_ENV
from twinrig.identification import identify_both
from twinrig.orchestration.children import child_argv
from twinrig.orchestration.experiment import supervised_config

pytestmark = pytest.mark.timeout(240)

_WHY = unavailable()
needs_netns = pytest.mark.skipif(_WHY is not None, reason=_WHY or "")
PORT = 7447
CHANNEL = "hosts"


@pytest.fixture
def hosts() -> Iterator[Hosts]:
    """Namespaces hub (the router), emu, ctl; the router running in the hub,
    listening on its address on each link. Everything removed at the end,
    processes first (by pid), also when the test fails."""
    h = Hosts()
    try:
        h.make(["emu", "ctl", "sup"])
        router = h.spawn("hub", [sys.executable, "-m", "twinrig.cli", "router",
                                 *(a for host in ("emu", "ctl", "sup")
                                   for a in ("--listen", f"tcp/{h.addrs[host]}:{PORT}"))])
        read_until(router, "READY router", 30)
        h.procs.remove(router)
        h.procs.insert(0, router)  # hosts.procs[0]: the router
        yield h
    finally:
        h.close()


def _url(h: Hosts, host: str) -> str:
    return f"zenoh:{CHANNEL}?mode=client&connect=tcp/{h.addrs[host]}:{PORT}"


def in_guest() -> bool:
    return os.environ.get(GUEST_ENV) == "1"


def _run_files(tmp_path: Path, clock: str) -> tuple[Path, Path]:
    """The identified models and a deployment file with an event log per process
    (in the UML guest: with its allowances)."""
    ident = identify_both("physics", 0)
    ident_path = tmp_path / "identify.json"
    ident_path.write_text(json.dumps({f"axis{a}": ident[a].as_json() for a in (1, 2)}))
    (tmp_path / "faults.json").write_text(json.dumps({"seed": 0}))
    cfg_path = tmp_path / "deploy.toml"
    text = (f'[faults]\nspec = "faults.json"\nevents_dir = "{tmp_path}"\n'
            f'[emulator]\nclock = "{clock}"\n[controller]\nclock = "{clock}"\n')
    if in_guest():  # TOML tables may not repeat: the allowances' keys go into the same ones
        text = merged_toml(text, GUEST_ALLOWANCES)
    cfg_path.write_text(text)
    return ident_path, cfg_path


def _start(h: Hosts, tmp_path: Path, clock: str, duration_s: float,
           urls: tuple[str, str] | None = None) -> \
        tuple[subprocess.Popen[str], subprocess.Popen[str]]:
    """The emulator in ``emu``, then the controller in ``ctl``, as `twinrig
    experiment` starts them (the same command lines), each up to READY;
    ``urls``: their transports (default: both the router's clients)."""
    ident_path, cfg_path = _run_files(tmp_path, clock)
    cfg = load_config(str(cfg_path), {"controller.scenario": "step",
                                      "controller.duration_s": duration_s})
    em_url, co_url = urls or (_url(h, "emu"), _url(h, "ctl"))
    em_argv = child_argv(cfg, "emulator", em_url, tmp_path, ident_path)
    co_argv = child_argv(cfg, "controller", co_url, tmp_path, ident_path)
    em = h.spawn("emu", em_argv, log=tmp_path / "emulator.log")
    read_until(em, "READY emulator", 60)
    co = h.spawn("ctl", co_argv, log=tmp_path / "controller.log")
    read_until(co, "READY controller", 60)
    return em, co


def _stop(proc: subprocess.Popen[str], within_s: float) -> float:
    t0 = time.monotonic()
    os.kill(proc.pid, signal.SIGTERM)
    try:
        proc.wait(within_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"pid {proc.pid} still running {within_s} s after SIGTERM")
    return time.monotonic() - t0


@needs_netns
def test_lockstep_across_namespaces_equals_the_inprocess_run(hosts: Hosts,
                                                             tmp_path: Path) -> None:
    em, co = _start(hosts, tmp_path, "lockstep", DURATION_S)
    assert co.wait(150) == 0, (tmp_path / "controller.log").read_text()[-2000:]
    _stop(em, 5.0)
    assert em.returncode == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    ref = inprocess_cut(DURATION_S)
    assert m["timing"]["ticks"] == round(DURATION_S / 0.005)
    for key in ("sync_error", "tracking_error", "deadzone_estimate"):
        assert m[key] == ref.metrics[key], key
    trace = read_csv(tmp_path / "trace.csv")
    for col in ("y1_m", "y2_m", "v1_v", "v2_v", "u_e_v"):
        assert (trace[col] == ref.trace[col]).all(), col


@needs_netns
def test_peer_to_peer_across_namespaces_through_the_hubs_kernel(hosts: Hosts,
                                                               tmp_path: Path) -> None:
    """No router: the hub forwards IP between the hosts' links (what the bench's
    peer-to-peer case across namespaces uses); the controller connects to the
    emulator's own address; lockstep equals the in-process run bit for bit."""
    hosts.route_through_hub()
    em_ep = f"tcp/{hosts.host_addr('emu')}:7460"
    em, co = _start(hosts, tmp_path, "lockstep", DURATION_S,
                    (f"zenoh:p2p?listen={em_ep}", f"zenoh:p2p?connect={em_ep}"))
    assert co.wait(150) == 0, (tmp_path / "controller.log").read_text()[-2000:]
    _stop(em, 5.0)
    m = json.loads((tmp_path / "metrics.json").read_text())
    ref = inprocess_cut(DURATION_S)
    for key in ("sync_error", "tracking_error", "deadzone_estimate"):
        assert m[key] == ref.metrics[key], key


@needs_netns
def test_realtime_across_namespaces_reports_round_trip_and_lateness(
        hosts: Hosts, tmp_path: Path) -> None:
    em, co = _start(hosts, tmp_path, "realtime", 3.0)
    assert co.wait(60) == 0, (tmp_path / "controller.log").read_text()[-2000:]
    _stop(em, 2.0)
    t = json.loads((tmp_path / "metrics.json").read_text())["timing"]
    rt, late = t["round_trip_s"], t["lateness_s"]
    print(f"\nacross namespaces through the router, realtime 3 s: {t['ticks']} periods, "
          f"{t['missed_periods']} missed; round trip p50 {rt['p50'] * 1e3:.2f} ms, "
          f"p99 {rt['p99'] * 1e3:.2f} ms; lateness p50 {late['p50'] * 1e6:.0f} us, "
          f"p99 {late['p99'] * 1e6:.0f} us")
    assert t["ticks"] == 600
    # a round trip is two hops through the router: more than nothing, less than a period
    assert 0.0 < rt["p50"] < 0.005
    assert late["p50"] < 0.005


@needs_netns
def test_controller_link_down_300_ms_the_watchdog_centres_the_valves(
        hosts: Hosts, tmp_path: Path) -> None:
    em, co = _start(hosts, tmp_path, "realtime", 3.0)
    time.sleep(1.5)
    before = time.time()
    hosts.link("ctl", up=False)
    after = time.time()  # the link went down in [before, after]
    time.sleep(0.3)
    hosts.link("ctl", up=True)
    co.wait(60)
    _stop(em, 2.0)
    trips = {int(ev["axis"]): float(ev["wall_s"])
             for ev in reversed(read_events(tmp_path / "events_emulator.jsonl"))
             if ev.get("event") == "command_timeout" and float(ev["wall_s"]) >= before}
    assert set(trips) == {1, 2}, "both amplifiers' watchdogs tripped after the link went down"
    # the last command came at most when the link went down; 15 ms without one
    # and the next 1 ms tick centre the spool
    bound_s = 0.015 + 0.001
    print(f"\nlink down ({(after - before) * 1e3:.1f} ms to take it down): valves at 0 V "
          f"{(trips[1] - before) * 1e3:.1f} / {(trips[2] - before) * 1e3:.1f} ms after")
    for axis in (1, 2):
        assert before <= trips[axis] <= after + bound_s, (axis, trips[axis] - before)
    m = json.loads((tmp_path / "metrics.json").read_text())
    # the controller latched "samples stale": 0 V until a reset, the run not completed
    assert (m["completed"], m["fault"]["bits"]) == (False, 1), m["fault"]


@needs_netns
@pytest.mark.parametrize("who", ["emulator", "controller"])
def test_a_process_whose_link_is_gone_stops_on_sigterm_within_a_second(
        hosts: Hosts, tmp_path: Path, who: str) -> None:
    em, co = _start(hosts, tmp_path, "realtime", 30.0)
    time.sleep(1.0)
    hosts.link("emu" if who == "emulator" else "ctl", up=False)
    time.sleep(1.5)  # its sends pile up on a link that no longer answers
    victim = em if who == "emulator" else co
    took = _stop(victim, 1.0)
    print(f"\n{who} with its link down: stopped {took * 1e3:.0f} ms after SIGTERM")
    assert victim.returncode == 0 or (who == "controller" and victim.returncode == 1)
    if who == "emulator":
        assert read_csv(tmp_path / "emulator_trace.csv")["t_s"].size > 0
    else:
        m = json.loads((tmp_path / "metrics.json").read_text())
        assert m["timing"]["ticks"] > 0


@needs_netns
@pytest.mark.parametrize(("delay_ms", "jitter_ms"), [(0.5, 0.0), (1.0, 0.5)])
def test_netem_delay_on_every_link(hosts: Hosts, tmp_path: Path, delay_ms: float,
                                   jitter_ms: float) -> None:
    """netem delay (and jitter) on both ends of both links: a round trip
    crosses four delayed hops, at least 4 x (delay - jitter); the 5 ms loop
    runs and reports round trip and lateness."""
    why = netem_unavailable()
    if why is not None:
        pytest.skip(why)
    hosts.netem(("emu", "ctl"), delay_ms, jitter_ms)
    em, co = _start(hosts, tmp_path, "realtime", 3.0)
    code = co.wait(90)
    assert code == 0, (tmp_path / "controller.log").read_text()[-2000:]
    _stop(em, 5.0 if in_guest() else 2.0)
    m = json.loads((tmp_path / "metrics.json").read_text())
    t = m["timing"]
    rt, late = t["round_trip_s"], t["lateness_s"]
    # the trace's round trips (its rows are written a period late: a round trip
    # longer than that, as in a loaded guest, is in metrics.json only)
    col = read_csv(tmp_path / "trace.csv")["round_trip_s"]
    col = col[np.isfinite(col)]
    rt_min = float(col.min()) if col.size else math.nan
    floor = 4 * (delay_ms - jitter_ms) * 1e-3
    values = {"delay_ms": delay_ms, "jitter_ms": jitter_ms, "ticks": t["ticks"],
              "missed_periods": t["missed_periods"], "stale_periods": t["stale_periods"],
              "round_trip_ms": {"min": None if math.isnan(rt_min) else round(rt_min * 1e3, 3),
                                **{k: round(v * 1e3, 3) for k, v in rt.items()}},
              "lateness_us": {k: round(v * 1e6) for k, v in late.items()},
              "netem_packets": hosts.netem_packets(("emu", "ctl")), "guest": in_guest()}
    report(f"netem_{delay_ms}ms_{jitter_ms}ms", values)
    assert values["netem_packets"] > 0, "nothing went through netem: not the test's network"
    # no round trip beats the four delayed hops (netem is in the path, load only adds)
    assert rt["p50"] >= floor and not rt_min < floor, (rt_min, rt["p50"], floor)
    assert m["completed"] and t["ticks"] > 0
    assert all(math.isfinite(v) for v in (*rt.values(), *late.values()))
    if not in_guest():  # a loaded guest misses periods; a host does not
        assert t["ticks"] + t["missed_periods"] >= 600 and col.size > 0


def report(name: str, values: dict[str, object]) -> None:
    """Print a measurement; in the guest also leave it for the host test."""
    print(f"\n{name}: {json.dumps(values)}")
    results = os.environ.get(RESULTS_ENV)
    if results:
        folder = Path(results, "measurements")
        folder.mkdir(exist_ok=True)
        (folder / f"{name}.json").write_text(json.dumps(values))


@needs_netns
def test_one_percent_loss_on_the_emulators_link(hosts: Hosts, tmp_path: Path) -> None:
    """nftables drops 1 % of the emulator's packets at random. Zenoh runs over
    TCP: the kernel resends them, so no frame is lost, frames come late (a
    resend waits 200 ms at least): the run completes, or the controller
    faults on stale samples as its safety chain says, nothing else."""
    why = nft_unavailable()
    if why is not None:
        pytest.skip(why)
    hosts.drop("emu", 1)
    resent0 = hosts.tcp_retransmits("emu")
    em, co = _start(hosts, tmp_path, "realtime", 3.0)
    code = co.wait(60)
    _stop(em, 2.0)
    m = json.loads((tmp_path / "metrics.json").read_text())
    t = m["timing"]
    dropped, resent = hosts.dropped("emu"), hosts.tcp_retransmits("emu") - resent0
    print(f"\n1 % loss: {dropped} packets dropped, {resent} TCP segments resent; "
          f"completed {m['completed']}, stop: {m['stop_reason']}; stale periods "
          f"{t['stale_periods']}, sensor age p99 {t['sensor_age_s']['p99'] * 1e3:.2f} ms, "
          f"round trip p99 {t['round_trip_s']['p99'] * 1e3:.2f} ms")
    # (a drop may be a bare ACK, which a later ACK covers: no resend needed; seen:
    # 27 dropped, 0 resent)
    assert dropped > 0, "nftables dropped nothing: not the test's network"
    if m["completed"]:
        assert code == 0 and m["fault_bits"] == 0
    else:
        assert code == 1 and m["fault"]["bits"] == 1, m["fault"]  # samples stale, only


@needs_netns
def test_controller_outage_trips_the_supervisors_heartbeat_interlock(
        hosts: Hosts, tmp_path: Path) -> None:
    """The supervisor in a namespace of its own sequences the rig (pumps,
    pressure, amplifiers, profile); the controller's link down for 300 ms:
    its heartbeat interlock trips and latches (recovery needs a reset)."""
    ident_path, cfg_path = _run_files(tmp_path, "realtime")
    cfg = load_config(str(cfg_path), {"controller.scenario": "step",
                                      "controller.duration_s": 4.0})
    cfg = supervised_config(cfg, tmp_path, {"faults": {"spec": str(tmp_path / "faults.json"),
                                                       "events_dir": str(tmp_path)}})
    em = hosts.spawn("emu", child_argv(cfg, "emulator", _url(hosts, "emu"), tmp_path,
                                       ident_path), log=tmp_path / "emulator.log")
    read_until(em, "READY emulator", 60)
    co = hosts.spawn("ctl", child_argv(cfg, "controller", _url(hosts, "ctl"), tmp_path,
                                       ident_path), log=tmp_path / "controller.log")
    read_until(co, "READY controller", 60)
    sup = hosts.spawn("sup", [sys.executable, "-m", "twinrig.cli", "supervisor", "--config",
                              cfg.source, "--transport", _url(hosts, "sup")],
                      log=tmp_path / "supervisor.log")
    read_until(co, "RUN controller", 60)  # the sequence reached RUNNING, the profile runs
    time.sleep(1.0)
    before = time.time()
    hosts.link("ctl", up=False)
    after = time.time()
    time.sleep(0.3)
    hosts.link("ctl", up=True)
    co.wait(60)
    for p in (sup, em):
        _stop(p, 3.0)
    events = read_events(tmp_path / "events_supervisor.jsonl")
    trips = [ev for ev in events if "HEARTBEAT_CONTROLLER" in ev.get("tripped", ())
             and float(ev["wall_s"]) >= before]
    assert trips, [ev.get("state") for ev in events][-10:]
    print(f"\nsupervisor: HEARTBEAT_CONTROLLER tripped "
          f"{(float(trips[0]['wall_s']) - before) * 1e3:.0f} ms after the link went down, "
          f"state {trips[0]['state']}")
    # the last heartbeat came before the link went down: 0.3 s without one (the
    # interlock's timeout), within a few 10 ms scans
    assert float(trips[0]["wall_s"]) <= after + 0.3 + 0.03
    later = [ev["state"] for ev in events if float(ev["wall_s"]) > float(trips[0]["wall_s"])
             and "state" in ev]
    assert "RUNNING" not in later  # latched: no running again without a reset


@needs_netns
def test_with_the_router_gone_both_stop_on_sigterm_within_a_second(
        hosts: Hosts, tmp_path: Path) -> None:
    em, co = _start(hosts, tmp_path, "realtime", 30.0)
    time.sleep(1.0)
    router = hosts.procs[0]
    os.kill(router.pid, signal.SIGKILL)
    router.wait(5)
    time.sleep(1.0)
    took = {name: _stop(p, 1.0) for name, p in (("emulator", em), ("controller", co))}
    print(f"\nrouter killed: emulator stopped {took['emulator'] * 1e3:.0f} ms, controller "
          f"{took['controller'] * 1e3:.0f} ms after SIGTERM")
    assert read_csv(tmp_path / "emulator_trace.csv")["t_s"].size > 0
    assert json.loads((tmp_path / "metrics.json").read_text())["timing"]["ticks"] > 0
