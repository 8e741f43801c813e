"""The rig across network namespaces, measured (`make bench`: ``router`` and
``netem_sweep``).

* :func:`namespaces_round_trip`: the realtime step, emulator and controller
  each in a namespace of its own, peer to peer (the controller connects to
  the emulator's address, the hub's kernel forwards) against through
  `twinrig router` in the hub (two hops each way through a process).
* :func:`sweep`: the same through the router with ``tc netem`` delay (and
  jitter) on both ends of both links, one-way 0..3 ms per link end: round
  trip, lateness, sensor age, and what the controller's own sample-age
  limits make of it.

The sample-age check (``controller/process/session.py``): a sample is stale
when it arrived more than ``[timing] max_sample_age_s`` (20 ms) ago, or its
tick echo last advanced longer ago than that; 100 ms of stale periods in a
row (``STALE_FAULT_S``, 20 periods) latch the fault. Both ages count from
the arrival at the controller, not from the sampling: a constant delay
shifts every arrival alike and ages nothing (the loop is pipelined: the
answer to period k may come after period k + 1 started). What ages samples
is a gap between arrivals: more than 20 ms is a stale period, and a gap of
``max_sample_age_s + STALE_FAULT_S`` (120 ms) is the fault. So the
predicted tolerance to a constant delay is not a sample-age bound at all
(the round trip grows by four hops' delay, 4 x d); jitter J delays frames
in order over TCP (a late segment holds those behind it), gaps up to about
2 J + one period.

Needs root and ``ip netns`` (skipped otherwise); the sweep needs
``sch_netem``: natively where the kernel has it, else inside a User-Mode
Linux guest (``tests/uml/guest.py``, whose kernel has it), with the guest
allowances (``tests/integration/netns.py``), or skipped with the reason.
The namespace helpers and the guest harness live with the tests
(``tests/``): the bench runs from the repository, as ``make bench`` does.

``python -m bench.network sweep --out FILE`` runs the sweep where it is
(what the guest runs).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from controller.process.session import STALE_FAULT_S, periods_in
from paper.arx import TABLE1_G1, TABLE1_G2
from runtime.config import PERIOD_S, TimingConfig, load_config
from runtime.output import read_csv
from tests.integration.netns import (
    GUEST_ALLOWANCES,
    Hosts,
    merged_toml,
    netem_unavailable,
    unavailable,
)
from tests.integration.runtime_helpers import read_until
from tests.uml.guest import (
    GUEST_ENV,
    NETEM_MODULES,
    netem_unavailable_reason,
    numba_cache_dir,
    run_in_guest,
    warm_numba_cache,
)
from twinrig.orchestration.children import child_argv

PORT = 7447
#: One-way delay and jitter per link end (ms): a frame crosses two delayed
#: hops each way (its host's end, then the hub's end towards the other host).
SWEEP: tuple[tuple[float, float], ...] = (
    (0.0, 0.0), (0.5, 0.0), (1.0, 0.0), (1.5, 0.0), (2.0, 0.0), (2.5, 0.0), (3.0, 0.0),
    (1.0, 0.5), (3.0, 1.5))


def in_guest() -> bool:
    return os.environ.get(GUEST_ENV) == "1"


def _files(folder: Path) -> tuple[Path, Path]:
    """The paper's Table 1 models as the identified ones (no identification
    run) and a realtime deployment file (in the guest: with its allowances)."""
    ident = folder / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    text = '[emulator]\nclock = "realtime"\n[controller]\nclock = "realtime"\n'
    cfg = folder / "deploy.toml"
    cfg.write_text(merged_toml(text, GUEST_ALLOWANCES) if in_guest() else text)
    return ident, cfg


def _run(h: Hosts, folder: Path, em_url: str, co_url: str, duration_s: float) -> dict[str, Any]:
    """The realtime step: the emulator in ``emu``, the controller in ``ctl``."""
    folder.mkdir(parents=True, exist_ok=True)
    ident, cfg_path = _files(folder)
    cfg = load_config(str(cfg_path), {"controller.scenario": "step",
                                      "controller.duration_s": duration_s})
    em = h.spawn("emu", child_argv(cfg, "emulator", em_url, folder, ident),
                 log=folder / "emulator.log")
    try:
        read_until(em, "READY emulator", 120)
        co = h.spawn("ctl", child_argv(cfg, "controller", co_url, folder, ident),
                     log=folder / "controller.log")
        read_until(co, "READY controller", 120)
        code = co.wait(120 + 4 * duration_s)
    finally:
        if em.poll() is None:
            os.kill(em.pid, signal.SIGTERM)
            em.wait(10)
    m = json.loads((folder / "metrics.json").read_text())
    t = m["timing"]
    age = read_csv(folder / "trace.csv")["sensor_age_s"]
    rt = read_csv(folder / "trace.csv")["round_trip_s"]
    limit = TimingConfig().max_sample_age_s  # the controller's own default
    over = np.nan_to_num(age, nan=np.inf) > limit
    longest = run = 0
    for flag in over:
        run = run + 1 if flag else 0
        longest = max(longest, run)
    return {
        "controller_exit": code, "completed": m["completed"], "ticks": t["ticks"],
        "missed_periods": t["missed_periods"], "stale_periods": t["stale_periods"],
        "round_trip_min_ms": float(np.nanmin(rt)) * 1e3 if np.isfinite(rt).any() else None,
        "round_trip_p50_ms": _ms(t["round_trip_s"]["p50"]),
        "round_trip_p99_ms": _ms(t["round_trip_s"]["p99"]),
        "lateness_p50_us": _ms(t["lateness_s"]["p50"], 1e6),
        "lateness_p99_us": _ms(t["lateness_s"]["p99"], 1e6),
        "sensor_age_p50_ms": _ms(t["sensor_age_s"]["p50"]),
        "sensor_age_p99_ms": _ms(t["sensor_age_s"]["p99"]),
        "sensor_age_max_ms": _ms(t["sensor_age_s"]["max"]),
        # what the controller's own 20 ms limit makes of those ages
        "periods_over_default_age_limit": int(over.sum()),
        "longest_run_over_limit": longest,
        "default_limits_would_fault": longest >= periods_in(STALE_FAULT_S, PERIOD_S),
        "sync_error_max_mm": m["sync_error"]["max_abs_m"] * 1e3,
    }


def _ms(v: float | None, scale: float = 1e3) -> float | None:
    return None if v is None else v * scale


def _hosts_with_router() -> tuple[Hosts, subprocess.Popen[str]]:
    h = Hosts(tag=f"b{os.getpid()}")
    h.make(["emu", "ctl"])
    router = h.spawn("hub", [sys.executable, "-m", "twinrig.cli", "router",
                             *(a for host in ("emu", "ctl")
                               for a in ("--listen", f"tcp/{h.addrs[host]}:{PORT}"))])
    read_until(router, "READY router", 60)
    return h, router


def _client_url(h: Hosts, host: str, channel: str) -> str:
    return f"zenoh:{channel}?mode=client&connect=tcp/{h.addrs[host]}:{PORT}"


def namespaces_round_trip(duration_s: float) -> dict[str, Any]:
    """Peer to peer against through the router, across namespaces."""
    why = unavailable()
    if why is not None:
        return {"skipped": why}
    out: dict[str, Any] = {}
    h, _ = _hosts_with_router()
    try:
        h.route_through_hub()
        with tempfile.TemporaryDirectory() as tmp:
            em_ep = f"tcp/{h.host_addr('emu')}:7460"
            cases = {"peer_to_peer": (f"zenoh:ns-p2p?listen={em_ep}",
                                      f"zenoh:ns-p2p?connect={em_ep}"),
                     "router": (_client_url(h, "emu", "ns-routed"),
                                _client_url(h, "ctl", "ns-routed"))}
            for name, (em_url, co_url) in cases.items():
                r = _run(h, Path(tmp, name), em_url, co_url, duration_s)
                for key in ("round_trip_p50_ms", "round_trip_p99_ms", "lateness_p99_us",
                            "missed_periods"):
                    out[f"namespaces.{name}.{key}"] = r[key]
    finally:
        h.close()
    return out


def sweep(duration_s: float = 3.0, cases: tuple[tuple[float, float], ...] = SWEEP
          ) -> dict[str, Any]:
    """Every case of ``cases`` through the router here (netem must work here)."""
    h, _ = _hosts_with_router()
    rows = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for delay_ms, jitter_ms in cases:
                h.netem(("emu", "ctl"), delay_ms, jitter_ms)
                before = h.netem_packets(("emu", "ctl"))
                name = f"d{delay_ms}_j{jitter_ms}"
                r = _run(h, Path(tmp, name), _client_url(h, "emu", name),
                         _client_url(h, "ctl", name), duration_s)
                rows.append({"delay_ms": delay_ms, "jitter_ms": jitter_ms,
                             "round_trip_added_ms": 4 * delay_ms,
                             "netem_packets": h.netem_packets(("emu", "ctl")) - before, **r})
                print(f"[netem] {delay_ms} ms +- {jitter_ms} ms: {json.dumps(rows[-1])}",
                      flush=True)
    finally:
        h.close()
    limit = TimingConfig().max_sample_age_s
    return {"guest": in_guest(), "duration_s": duration_s,
            "max_sample_age_s": limit, "stale_fault_s": STALE_FAULT_S,
            "predicted_fault_gap_s": limit + STALE_FAULT_S, "cases": rows}


def netem_sweep(out: Path, duration_s: float = 3.0) -> dict[str, Any]:
    """The sweep natively where netem works, else in a User-Mode Linux guest;
    the whole result written to ``out``; a flat summary returned."""
    why = unavailable() or netem_unavailable()
    if why is None:
        result = sweep(duration_s)
    else:
        result = _in_guest(out, duration_s, why)
        if "skipped" in result:
            return result
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    flat: dict[str, Any] = {"where": "uml guest" if result["guest"] else "native",
                            "file": str(out)}
    for c in result["cases"]:
        tag = f"{c['delay_ms']}ms" + (f"+-{c['jitter_ms']}ms" if c["jitter_ms"] else "")
        flat[f"{tag}.round_trip_p50_ms"] = c["round_trip_p50_ms"]
        flat[f"{tag}.round_trip_min_ms"] = c["round_trip_min_ms"]
        flat[f"{tag}.sensor_age_p99_ms"] = c["sensor_age_p99_ms"]
        flat[f"{tag}.stale_periods"] = c["stale_periods"]
        flat[f"{tag}.would_fault"] = c["default_limits_would_fault"]
    return flat


def _in_guest(out: Path, duration_s: float, native: str) -> dict[str, Any]:
    why = netem_unavailable_reason()
    if why is not None:
        return {"skipped": f"{native}; no User-Mode Linux guest either: {why}"}
    numba = numba_cache_dir()
    warm_numba_cache(numba)
    run_dir = Path(tempfile.mkdtemp(prefix="twinrig-netem-"))
    inner = run_dir / "sweep.json"
    result = run_in_guest(
        [sys.executable, "-m", "bench.network", "sweep", "--out", str(inner),
         "--duration", str(duration_s)],
        run_dir=run_dir, env={"NUMBA_CACHE_DIR": str(numba)}, writable=[numba],
        modules=NETEM_MODULES, timeout_s=1200.0)
    if not inner.exists():
        raise RuntimeError("the netem sweep in the guest wrote nothing\n" + result.describe())
    return dict(json.loads(inner.read_text()))


#: One-way delays (ms, each direction) of :func:`bus_delay_sweep`, past the
#: netem sweep's range, to where the loop stops keeping up.
BUS_DELAYS_MS: tuple[float, ...] = (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 40.0, 80.0)


def bus_delay_sweep(duration_s: float = 4.0,
                    delays_ms: tuple[float, ...] = BUS_DELAYS_MS) -> dict[str, Any]:
    """The realtime step on loopback with every frame delayed in the sender's
    bus (``twinrig faults``' ``delay`` on the controller's and the emulator's
    sends, the whole run): a network delay as the receiver sees it (the
    frame arrives late), on any kernel, to larger delays than netem here."""
    # imported here: the fault campaign's runner, for this bench only
    from twinrig.faults.runner import run_scenario
    from twinrig.faults.spec import parse_scenario

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for d in delays_ms:
            faults = [{"kind": "delay", "process": who, "direction": "send", "start_s": 0.0,
                       "end_s": duration_s + 1.0, "delay_ms": d}
                      for who in ("controller", "emulator")] if d else []
            sc = parse_scenario({
                "description": f"every frame {d} ms late, both ways", "category": "bus",
                "run": {"scenario": "step", "clock": "realtime", "duration_s": duration_s},
                "fault": faults, "expect": [{"measure": "completed", "equals": True}]},
                src=f"bus delay {d} ms")
            out = Path(tmp, f"d{d}")
            with open(os.devnull, "w") as quiet:
                run_scenario(sc, out, log=quiet)
            m = json.loads((out / "metrics.json").read_text())
            t = m["timing"]
            fault = m.get("fault") or {}
            rows.append({
                "one_way_ms": d, "completed": m["completed"],
                "fault": fault.get("names") or fault.get("bits") or None,
                "stop_reason": m.get("stop_reason"), "ticks": t["ticks"],
                "missed_periods": t["missed_periods"], "stale_periods": t["stale_periods"],
                "round_trip_p50_ms": _ms(t["round_trip_s"]["p50"]),
                "sensor_age_p99_ms": _ms(t["sensor_age_s"]["p99"]),
                "sync_error_max_mm": m["sync_error"]["max_abs_m"] * 1e3,
                "tracking_error_max_mm": max(m["tracking_error"][a]["max_abs_m"]
                                             for a in ("axis1", "axis2")) * 1e3})
            print(f"[bus delay] {json.dumps(rows[-1])}", flush=True)
    return {"duration_s": duration_s, "cases": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["sweep", "namespaces", "bus_delay"])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--duration", type=float, default=3.0)
    args = ap.parse_args()
    res = {"sweep": sweep, "namespaces": namespaces_round_trip,
           "bus_delay": bus_delay_sweep}[args.what](args.duration)
    args.out.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
