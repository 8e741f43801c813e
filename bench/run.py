"""`make bench`: the measured performance figures, printed and written to a file.

Numbers are CPU time (time.process_time) of this process, best of several
repeats, so that a noisy shared machine disturbs them less. The bus benches
(``bus``, ``zenoh_bursts``, ``paper_bus``) are wall clock with other processes
involved: read them with the machine's load in mind (``machine.load`` below).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np

from bench.network import bus_delay_sweep, namespaces_round_trip, netem_sweep
from bus.codec import Codec
from bus.load import DEFAULT_BITRATE, compute_bus_load, measured_load
from bus.zenoh_bus import ZenohBus
from controller.law import SyncLaw
from controller.paramsets import law_base
from emulator.daq import dac_code
from emulator.rig import Rig
from emulator.station import Station
from paper.arx import TABLE1_G1, TABLE1_G2
from runtime.config import PERIOD_S, load_config
from twinrig.closedloop import RunSpec, run
from twinrig.identification import identify_axis
from twinrig.orchestration.network import free_port
from twinrig.twin.fit import FitSettings
from twinrig.twin.hidden import hidden_truth


def _best_cpu(fn: Callable[[], None], repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best


def bench_physics(sim_s: float = 10.0) -> dict[str, Any]:
    rig = Rig(start_pos_m=(0.1, 0.1))
    rig.advance(1e-3)  # load the compiled code outside the timing

    def physics() -> None:
        for k in range(round(sim_s / 1e-3)):
            if k % 5 == 0:  # reversing commands, both axes
                v = 6.0 if (k // 400) % 2 == 0 else -6.0
                rig.set_valve_input(1, v)
                rig.set_valve_input(2, -v)
            rig.advance(1e-3)

    st = Station(seed=0, pressurised=True, start_pos_m=(0.1, 0.1))
    st.tick()

    def station() -> None:
        for k in range(round(sim_s / 1e-3)):
            if k % 5 == 0:
                v = 6.0 if (k // 400) % 2 == 0 else -6.0
                st.write_dac(1, dac_code(v))
                st.write_dac(2, dac_code(-v))
            st.tick()

    t_phys = _best_cpu(physics)
    t_station = _best_cpu(station)
    return {
        "substep_s": 1e-3 / rig.params.substeps_per_ms,
        "physics_both_axes_x_realtime": sim_s / t_phys,
        "station_with_daq_plc_x_realtime": sim_s / t_station,
        "target_x_realtime": 20.0,
    }


def bench_controller(ticks: int = 20000) -> dict[str, Any]:
    """Compute time of one law.step (both axes' PI + MRADIC, LADRC, TD), per tick."""


    law = SyncLaw(law_base("tuned", TABLE1_G1, TABLE1_G2))
    rng = np.random.default_rng(0)
    noise = rng.normal(0.0, 2e-4, size=(ticks, 2)).tolist()
    samples = []
    clock = time.perf_counter_ns
    for k in range(ticks):
        t = k * 0.005
        r = 0.1 + 0.05 * math.sin(0.25 * math.pi * t)
        y1 = r - 1e-3 + noise[k][0]
        y2 = r - 1.2e-3 + noise[k][1]
        t0 = clock()
        law.step(r, y1, y2, 0.005)
        samples.append(clock() - t0)
    arr = np.asarray(samples[100:]) * 1e-9
    return {
        "compute_p50_s": float(np.percentile(arr, 50)),
        "compute_p99_s": float(np.percentile(arr, 99)),
        "compute_max_s": float(arr.max()),
        "target_p99_s": 50e-6,
    }


def bench_paper_suite() -> dict[str, Any]:
    """The in-process Section 5 runs (identification + 8 runs per parameter set), CPU time."""

    t0 = time.process_time()
    th1, th2 = identify_axis(1, "physics").theta, identify_axis(2, "physics").theta
    sim_s = 3.0
    for ps in ("tuned", "paper"):
        base = law_base(ps, th1, th2)
        specs = [RunSpec("sine", sync="ladrc", law=base)]
        specs += [
            RunSpec(scen, sync=s, law=base)
            for scen in ("step", "slope")
            for s in ("none", "pid", "ladrc")
        ]
        for spec in specs:
            res = run(spec, th1, th2)
            sim_s += res.metrics["duration_s"]
    cpu = time.process_time() - t0
    return {
        "simulated_s": sim_s,
        "cpu_s": cpu,
        "suite_x_realtime": sim_s / cpu,
        "target_x_realtime": 50.0,
    }


def bench_bus() -> dict[str, Any]:
    """All three processes over Zenoh, realtime for 60 s (a 30 s slope, then holding
    its end; the supervisor sequences the rig): timing, CPU per process; the bus load
    of a recorded 10 s realtime run; a lockstep step run."""


    exe = str(Path(sys.executable).parent / "twinrig")
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, argv in (("realtime_60s", ["slope", "--clock", "realtime", "--duration", "60"]),
                           ("lockstep_step_12s", ["step", "--clock", "lockstep"])):
            folder = Path(tmp) / name
            steal0 = _steal_s()
            subprocess.run([exe, "experiment", *argv, "--transport", "zenoh", "--out",
                            str(folder)], check=True, capture_output=True, timeout=600)
            steal1 = _steal_s()
            if steal0 is not None and steal1 is not None:
                out[f"{name}.host_steal_ms"] = (steal1 - steal0) * 1e3
            m = json.loads((folder / "metrics.json").read_text())
            timing = m["timing"]
            for key in ("ticks", "missed_periods", "x_realtime"):
                if key in timing:
                    out[f"{name}.{key}"] = timing[key]
            for key in ("lateness_s", "compute_s", "round_trip_s", "sensor_age_s"):
                for q, v in (timing.get(key) or {}).items():
                    if v is not None:
                        out[f"{name}.{key}.{q}"] = v
            # CPU of each process over its run loop, as a share of one core: all of it,
            # and its loop's own thread (the rest: the bus's threads, Zenoh's)
            cpu_ms = {"controller": (timing["wall_s"] * 1e3, timing["cpu_s"] * 1e3,
                                     timing["loop_cpu_s"] * 1e3)}
            for proc in ("emulator", "supervisor"):
                stats = m.get(proc) or {}
                if stats.get("wall_ms"):
                    cpu_ms[proc] = (stats["wall_ms"], stats["cpu_ms"], stats["loop_cpu_ms"])
            for proc, (wall, total, loop) in cpu_ms.items():
                out[f"{name}.cpu_share.{proc}"] = total / wall
                out[f"{name}.cpu_share.{proc}.loop_thread"] = loop / wall
                if timing["clock"] == "lockstep":  # the loops span the run's periods
                    out[f"{name}.cpu_per_period_ms.{proc}.loop_thread"] = loop / timing["ticks"]
                    out[f"{name}.cpu_per_period_ms.{proc}.other_threads"] = (
                        (total - loop) / timing["ticks"])
        log = Path(tmp) / "bus.log"
        subprocess.run([exe, "experiment", "slope", "--clock", "realtime", "--duration", "10",
                        "--transport", "zenoh", "--record", str(log), "--out",
                        str(Path(tmp) / "recorded")], check=True, capture_output=True,
                       timeout=600)
        frames = list(can.LogReader(str(log)))
        tick_id = _frame_id("TICK")
        ticks = [f.timestamp for f in frames if f.arbitration_id == tick_id]
        # the run itself: from its first to its last TICK (not the supervisor's sequence)
        measured = measured_load([f for f in frames if ticks[0] <= f.timestamp <= ticks[-1]],
                                 DEFAULT_BITRATE)
    out["bus_load.measured_percent"] = 100 * measured.load
    out["bus_load.frames_per_s"] = measured.frames / measured.span_s
    out["bus_load.dbc_worst_case_percent"] = 100 * compute_bus_load().load
    out["targets"] = ("lateness p99 <= 200 us, max <= 1 ms, 0 missed; round trip p99 <= 1.5 ms; "
                      "bus load < 50 %; lockstep >= 20x")
    return out


def _frame_id(name: str) -> int:
    """The frame id of message ``name`` in the DBC."""

    return int(Codec().frame_id(name))


_BURST_PEER = r"""
import sys, can
from bench.network import bus_delay_sweep, namespaces_round_trip, netem_sweep
from bus.zenoh_bus import ZenohBus
port, burst, batch = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
bus = ZenohBus(channel="bench", connect=[f"tcp/127.0.0.1:{port}"], batch=batch)
assert bus.wait_for_peers(1, timeout=10)
print("READY", flush=True)
got = 0
while True:
    msg = bus.recv(timeout=10)
    if msg is None or msg.arbitration_id == 0x7FF:
        break
    got += 1
    if got % burst == 0:  # answer a whole burst with a burst, then wait again
        for i in range(burst):
            bus.send(can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=msg.data))
bus.shutdown()
"""


def bench_zenoh_bursts(periods: int = 2000, burst: int = 4) -> dict[str, Any]:
    """The lockstep pattern on the Zenoh plugin alone, between two processes: a burst
    of ``burst`` frames each way per period, one frame-by-frame (``batch=False``,
    a put each) and batched (one put per burst, sent at the recv)."""


    out: dict[str, Any] = {"burst_frames": burst, "periods": periods}
    for batch in (False, True):
        port = free_port()
        bus = ZenohBus(channel="bench", listen=[f"tcp/127.0.0.1:{port}"], batch=batch)
        peer = subprocess.Popen([sys.executable, "-c", _BURST_PEER, str(port), str(burst),
                                 "1" if batch else "0"], stdout=subprocess.PIPE, text=True)
        try:
            assert peer.stdout is not None and peer.stdout.readline().strip() == "READY"
            assert bus.wait_for_peers(1, timeout=10)
            times = []
            c0 = time.process_time()
            for k in range(periods):
                t0 = time.perf_counter()
                for i in range(burst):
                    bus.send(can.Message(arbitration_id=0x10 + i, is_extended_id=False,
                                         data=k.to_bytes(4, "little")))
                got = 0
                while got < burst:
                    if bus.recv(timeout=5) is None:
                        raise RuntimeError("burst bench: the peer stopped answering")
                    got += 1
                times.append(time.perf_counter() - t0)
            cpu = time.process_time() - c0
            bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))
            bus.flush()
            peer.wait(10)
        finally:
            if peer.poll() is None:
                peer.kill()
                peer.wait(5)
            bus.shutdown()
        name = "batched" if batch else "frame_by_frame"
        times.sort()
        out[f"{name}.period_p50_s"] = statistics.median(times)
        out[f"{name}.period_p90_s"] = times[int(0.9 * len(times))]
        out[f"{name}.cpu_per_period_s"] = cpu / periods
        out[f"{name}.puts_per_period"] = bus.stats.tx_puts / periods
    return out


def bench_paper_bus() -> dict[str, Any]:
    """`twinrig paper --params tuned` over Zenoh in lockstep (every run, variants
    included, two at a time): wall clock against simulated time, start-up included;
    each run's processes forked from the warm fork server (the default), then as
    fresh interpreters (``--launcher exec``) for comparison."""

    out: dict[str, Any] = {"target_x_realtime": 20.0}
    # every core busy with run loops and nothing else: the most CPU a period may take
    out["cpu_budget_per_period_ms_at_target"] = (
        (os.cpu_count() or 1) * PERIOD_S * 1e3 / out["target_x_realtime"])
    for launcher in ("fork", "exec"):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "twinrig.cli", "paper", "--params", "tuned",
                            "--launcher", launcher, "--out", tmp],
                           check=True, capture_output=True, timeout=1800)
            wall = time.perf_counter() - t0
            summary = json.loads((Path(tmp) / "summary.json").read_text())
        runs = summary["runs"]["tuned"].values()
        loops = sorted(m["timing"]["x_realtime"] for m in runs)
        loop_wall = sum(m["timing"]["wall_s"] for m in runs)
        prefix = "" if launcher == "fork" else "exec."
        # CPU per control period in the run loops (both processes, every thread), and
        # what this machine's cores allow per period for the 20x target
        periods = sum(m["timing"]["ticks"] for m in runs)
        loop_ms = sum(m["timing"]["loop_cpu_s"] * 1e3 + m["emulator"]["loop_cpu_ms"]
                      for m in runs)
        all_ms = sum(m["timing"]["cpu_s"] * 1e3 + m["emulator"]["cpu_ms"] for m in runs)
        out[f"{prefix}cpu_per_period_ms.loop_threads"] = loop_ms / periods
        out[f"{prefix}cpu_per_period_ms.other_threads"] = (all_ms - loop_ms) / periods
        out.update({
            f"{prefix}runs": len(loops),
            f"{prefix}simulated_s": summary["simulated_s"],
            f"{prefix}wall_s": wall,
            f"{prefix}suite_x_realtime": summary["simulated_s"] / wall,
            f"{prefix}per_run_loop_x_realtime_median": loops[len(loops) // 2],
            # the share of the workers' time spent in run loops (the rest: start-up, results)
            f"{prefix}loop_share": loop_wall / (wall * summary["workers"]),
            f"{prefix}workers": summary["workers"],
        })
    return out


_CYCLIC = r"""
import json, sys
from runtime.clock import PeriodicTimer, realtime_priority
sched = realtime_priority(20)
n = int(sys.argv[1])
lat, missed = [], 0
with PeriodicTimer(0.005) as t:
    t.start()
    for _ in range(n):
        e = t.wait()
        lat.append(e.lateness_s)
        missed += e.missed
lat.sort()
print(json.dumps({"scheduler": sched, "p50_s": lat[n // 2], "p99_s": lat[int(0.99 * n)],
                  "max_s": lat[-1], "missed": missed, "over_1ms": sum(x > 1e-3 for x in lat)}))
"""


def bench_platform(periods: int = 4000) -> dict[str, Any]:
    """What the machine gives any 5 ms loop: a bare SCHED_FIFO timerfd loop (no
    bus, no law, nothing between wake-ups), alone and while a lockstep
    experiment (normal priority) runs next to it. The realtime targets are
    measured against this floor: a rig's loop cannot be later than the platform
    wakes it, and on a kernel without forced preemption (``PREEMPT_NONE``, a
    VM's shared vCPUs) that is often over a millisecond."""

    def cyclic() -> dict[str, Any]:
        got = subprocess.run([sys.executable, "-c", _CYCLIC, str(periods)], check=True,
                             capture_output=True, text=True, timeout=periods * 0.005 + 60)
        return dict(json.loads(got.stdout.strip().splitlines()[-1]))

    out: dict[str, Any] = {"periods": periods, "kernel": platform.release(),
                           "preemption": _preemption()}
    steal0 = _steal_s()
    for k, v in cyclic().items():
        out[f"idle.{k}"] = v
    steal1 = _steal_s()
    if steal0 is not None and steal1 is not None:
        out["idle.host_steal_ms"] = (steal1 - steal0) * 1e3
    exe = str(Path(sys.executable).parent / "twinrig")
    with tempfile.TemporaryDirectory() as tmp:
        load = subprocess.Popen([exe, "experiment", "slope", "--clock", "lockstep",
                                 "--transport", "zenoh", "--out", tmp],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            time.sleep(5.0)  # identified, its processes up and exchanging ticks
            loaded = cyclic()
        finally:
            load.terminate()
            load.wait(30)
    for k, v in loaded.items():
        out[f"next_to_lockstep_run.{k}"] = v
    return out


def _steal_s() -> float | None:
    """CPU time the hypervisor gave other guests while this VM's vCPUs wanted to run
    (``steal`` in /proc/stat, all CPUs, since boot); None where not reported. A
    stolen vCPU stops every thread on it, SCHED_FIFO or not: late periods that no
    process caused."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _preemption() -> str:
    for path in ("/sys/kernel/debug/sched/preempt",):
        try:
            return Path(path).read_text().strip()
        except OSError:
            pass
    v = platform.version()
    for mode in ("PREEMPT_RT", "PREEMPT_DYNAMIC", "PREEMPT"):
        if mode in v:
            return mode + " (boot default unknown: see /proc/cmdline preempt=)"
    return "none reported"


def bench_fault_matrix() -> dict[str, Any]:
    """Every shipped fault scenario and every mutant (`twinrig faults --matrix
    --mutants`, realtime ones included): how many pass, how many mutants are caught."""
    out = Path("bench/results/faults")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "twinrig.cli", "faults", "--matrix",
                           "--mutants", "--out", str(out)], capture_output=True, text=True,
                          check=False)
    wall = time.perf_counter() - t0
    m = json.loads((out / "matrix.json").read_text())
    weak = [s["scenario"] for s in m["scenarios"] if s["mutant_verdict"] not in ("-", "caught")]
    return {"scenarios": m["total"], "passed": m["passed"], "invalid": m["invalid"],
            "mutants_run": m["mutants_run"], "mutants_caught": m["mutants_caught"],
            "mutants_not_caught": ", ".join(weak) or "none", "exit_code": proc.returncode,
            "wall_s": wall, "matrix": str(out / "matrix.md")}


def bench_hmi_cost() -> dict[str, Any]:
    """The operator station's price (``bench.hmi_cost``): two 120 s supervised
    realtime runs, 8 OPC UA sessions subscribed to every variable in both, the
    second with headless Chromium on the HMI's page; the longest GC pause of any
    realtime process (the target: <= 2 ms) and the controller's lateness ratio."""
    # imported here: selenium (the dev extra) is needed by this bench only
    from bench.hmi_cost import measure

    if shutil.which("chromium") is None or shutil.which("chromedriver") is None:
        return {"skipped": "no chromium/chromedriver (apt-get install chromium chromium-driver)"}
    res = measure(seconds=120.0, opcua_sessions=8, out=Path("bench/results/hmi_cost"))
    flat: dict[str, Any] = {"gc_max_pause_ms": res["gc_max_pause_ms"],
                            "gc_under_2ms": res["gc_under_2ms"],
                            "lateness_p99_ratio_with_browser": res["lateness_p99_ratio"]}
    for r in res["runs"]:
        tag = "with_browser" if r["browser"] else "without"
        flat[f"{tag}_lateness_p99_ms"] = r["lateness_ms"]["p99"]
        flat[f"{tag}_round_trip_p99_ms"] = r["round_trip_ms"]["p99"]
        flat[f"{tag}_missed_periods"] = r["missed_periods"]
        flat[f"{tag}_gc_max_ms"] = max(r["controller_gc_max_ms"], r["emulator_gc_max_ms"],
                                       r["supervisor_gc_max_ms"])
        flat[f"{tag}_opcua_connected"] = r["opcua_connected"]
    return flat


def bench_opcua_estop() -> dict[str, Any]:
    """EStop -> ESTOP over OPC UA with 8 sessions subscribed to every variable
    (``bench.opcua_estop``): 10 calls, median and max."""
    # imported here: the OPC UA client (asyncua) is this bench's alone
    from bench.opcua_estop import measure

    res = measure(sessions=8, calls=10)
    return {"estop_median_ms": res["estop_ms"]["median"], "estop_max_ms": res["estop_ms"]["max"],
            "sessions_connected": res["connected"]}


def bench_router(duration_s: float = 10.0) -> dict[str, Any]:
    """Round trip peer to peer against through `twinrig router`, on loopback: the
    same realtime step experiment (emulator and controller, no supervisor) with
    the controller connecting to the emulator, then with both as the router's
    clients (two hops each way); then both across network namespaces
    (``bench.network``: peer to peer through the hub's kernel, or through the
    router in the hub)."""

    out: dict[str, Any] = {"duration_s": duration_s}
    port = free_port()
    router = subprocess.Popen([sys.executable, "-m", "twinrig.cli", "router", "--port",
                               str(port)], stdout=subprocess.PIPE, text=True)
    try:
        assert router.stdout is not None
        if not router.stdout.readline().startswith("READY router"):
            raise RuntimeError("twinrig router did not start")
        for name, transport in (("peer_to_peer", "zenoh"),
                                ("router", f"zenoh:bench-router?mode=client&connect="
                                           f"tcp/127.0.0.1:{port}")):
            with tempfile.TemporaryDirectory() as tmp:
                subprocess.run([sys.executable, "-m", "twinrig.cli", "experiment", "step",
                                "--clock", "realtime", "--no-supervisor", "--duration",
                                str(duration_s), "--transport", transport, "--out", tmp],
                               check=True, capture_output=True, timeout=300)
                t = json.loads((Path(tmp) / "metrics.json").read_text())["timing"]
            out[f"{name}.round_trip_p50_ms"] = t["round_trip_s"]["p50"] * 1e3
            out[f"{name}.round_trip_p99_ms"] = t["round_trip_s"]["p99"] * 1e3
            out[f"{name}.lateness_p99_us"] = t["lateness_s"]["p99"] * 1e6
            out[f"{name}.missed_periods"] = t["missed_periods"]
    finally:
        router.terminate()
        router.wait(10)
    # the same across network namespaces (root and ip netns; skipped otherwise)
    out.update(namespaces_round_trip(duration_s))
    return out


def bench_netem_sweep() -> dict[str, Any]:
    """The delay the 5 ms loop tolerates (``bench.network``): the realtime step
    through the router across namespaces, netem delay 0..3 ms per link end and
    jitter; natively where the kernel has sch_netem, else in a User-Mode Linux
    guest. Every case in ``bench/results/netem_sweep.json``."""
    return netem_sweep(Path("bench/results/netem_sweep.json"))


def bench_delay_tolerance() -> dict[str, Any]:
    """The delay the 5 ms loop tolerates, natively on any kernel
    (``bench.network.bus_delay_sweep``): every frame of both processes held in
    its sender's bus for 0..80 ms, the realtime step on loopback; per delay the
    round trip, the sensor age, the stale periods, the sync error and how the
    run ended. Every case in ``bench/results/delay_tolerance.json``."""
    res = bus_delay_sweep()
    out = Path("bench/results/delay_tolerance.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2) + "\n")
    flat: dict[str, Any] = {"file": str(out)}
    for c in res["cases"]:
        tag = f"{c['one_way_ms']:g}ms"
        flat[f"{tag}.round_trip_p50_ms"] = c["round_trip_p50_ms"]
        flat[f"{tag}.sensor_age_p99_ms"] = c["sensor_age_p99_ms"]
        flat[f"{tag}.sync_error_max_mm"] = c["sync_error_max_mm"]
        flat[f"{tag}.ended"] = "completed" if c["completed"] else c["stop_reason"]
    return flat


DROP_IN_DBC = (
    'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: CONTROLLER RIG_IO\n\n'
    'BO_ 385 POS_AX1: 2 RIG_IO\n SG_ POSITION : 0|16@1+ (0.005,0) [0|250] "mm" CONTROLLER\n\n'
    'BO_ 386 POS_AX2: 2 RIG_IO\n SG_ POSITION : 0|16@1+ (0.005,0) [0|250] "mm" CONTROLLER\n\n'
    'BO_ 513 VALVE_CMD_AX1: 2 CONTROLLER\n SG_ SETPOINT : 0|16@1- (0.001,0) [-10|10] "V" RIG_IO\n\n'
    'BO_ 514 VALVE_CMD_AX2: 2 CONTROLLER\n SG_ SETPOINT : 0|16@1- (0.001,0) [-10|10] "V" RIG_IO\n')
DROP_IN_TOML = (
    '[bus]\ndbc = "rig.dbc"\n[controller]\nclock = "realtime"\n[emulator]\nclock = "realtime"\n'
    '[signals]\nposition_ax1 = "POS_AX1.POSITION"\nposition_ax2 = "POS_AX2.POSITION"\n'
    'command_ax1 = "VALVE_CMD_AX1.SETPOINT"\ncommand_ax2 = "VALVE_CMD_AX2.SETPOINT"\n')


def bench_twin_fit(seeds: int = 3, scale: float = 1.5) -> dict[str, Any]:
    """The hidden-truth check of `twinrig fit`, larger than the test's: ``seeds`` hidden
    rigs (+-30 %), records ``scale`` times as long, 3 starts; twinrig's DBC (positions
    and pressures) and a drop-in map (positions only, mm, no tick). Written to
    ``bench/results/twin_fit.json`` too."""
    out: dict[str, Any] = {}
    rows = []
    with tempfile.TemporaryDirectory(prefix="twinrig-bench-twin-") as tmp:
        (Path(tmp) / "rig.dbc").write_text(DROP_IN_DBC)
        (Path(tmp) / "rig.toml").write_text(DROP_IN_TOML)
        maps = {"twinrig": load_config(None), "drop_in": load_config(Path(tmp) / "rig.toml")}
        for label, cfg in maps.items():
            for seed in range(seeds):
                t0 = time.perf_counter()
                h = hidden_truth(100 + seed, scale=scale, settings=FitSettings(starts=3),
                                 scenarios=("step", "slope", "sine"), cfg=cfg)
                row = {"map": label, **h.as_json(), "wall_s": time.perf_counter() - t0}
                rows.append(row)
                n_id = sum(p["identifiable"] for ax in h.params.values() for p in ax.values())
                print(f"  {label} seed {100 + seed}: identifiable {n_id}/18, worst error "
                      f"{100 * h.worst_identifiable_error:.2f} %, held out "
                      f"{min(h.held_out_percent.values()):.2f} %, mu_e difference "
                      f"{100 * h.worst_mu_e_difference:.2f} %", flush=True)
            sel = [r for r in rows if r["map"] == label]
            out[f"{label}_worst_identifiable_error"] = max(
                r["worst_identifiable_error"] for r in sel)
            out[f"{label}_min_held_out_percent"] = min(
                v for r in sel for v in r["held_out_percent"].values())
            out[f"{label}_worst_mu_e_difference"] = max(
                v for r in sel for v in r["mu_e_difference"].values())
            not_id: dict[str, int] = {}
            for r in sel:
                for ax in r["params"].values():
                    for name, p in ax.items():
                        if not p["identifiable"]:
                            not_id[name] = not_id.get(name, 0) + 1
            out[f"{label}_not_identifiable"] = ", ".join(
                f"{k} x{v}" for k, v in sorted(not_id.items())) or "none"
            out[f"{label}_fit_s_mean"] = statistics.mean(r["seconds_fit"] for r in sel)
    path = Path("bench/results/twin_fit.json")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"rows": rows, **out}, indent=2) + "\n")
    out["file"] = str(path)
    return out


BENCHES: dict[str, Callable[[], dict[str, Any]]] = {
    "platform": bench_platform,
    "bus": bench_bus,
    "zenoh_bursts": bench_zenoh_bursts,
    "router": bench_router,
    "netem_sweep": bench_netem_sweep,
    "delay_tolerance": bench_delay_tolerance,
    "paper_bus": bench_paper_bus,
    "physics": bench_physics,
    "controller": bench_controller,
    "paper_suite": bench_paper_suite,
    "fault_matrix": bench_fault_matrix,
    "hmi_cost": bench_hmi_cost,
    "opcua_estop": bench_opcua_estop,
    "twin_fit": bench_twin_fit,
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="bench/results")
    ap.add_argument("--only", choices=sorted(BENCHES), action="append")
    args = ap.parse_args()
    results: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "processor": platform.machine(),
                    "load": list(os.getloadavg())},
        "date": time.strftime("%Y-%m-%dT%H:%M:%S"),
    }
    for name in args.only or list(BENCHES):
        print(f"[bench] {name} ...", flush=True)
        results[name] = BENCHES[name]()
        for k, v in results[name].items():
            print(f"  {k:40s} {v:.4g}" if isinstance(v, float) else f"  {k:40s} {v}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "bench.json"
    if args.only and path.exists():  # --only: the other benches' last results stay
        with contextlib.suppress(OSError, json.JSONDecodeError):
            results = {**json.loads(path.read_text()), **results}
    path.write_text(json.dumps(results, indent=2) + "\n")
    print(f"[bench] wrote {path}")


if __name__ == "__main__":
    main()
