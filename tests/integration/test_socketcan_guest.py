"""SocketCAN tests over a real kernel CAN stack (vcan0, vcan1).

They run where vcan exists: natively on a kernel with CAN (vcan0 present or
creatable), or inside the User-Mode Linux guest that
``test_socketcan_uml.py`` boots on kernels without CAN (this machine's). On
the host of such a kernel they skip here and are reported there, one host
test per test below.

What they check: python-can's socketcan bus through ``bus.transport.open_bus``
between two processes; the CAN tools engineers use against our codec and DBC
(``candump -L`` + ``cantools decode``, ``canplayer`` of our recording,
``cangen`` noise, ``cangw`` frame modification as a fault injector); and,
where ``twinrig experiment`` exists, the processes on ``socketcan:vcan0``:
a lockstep experiment equal to ``twinrig simulate``, a realtime one with its
timing block, the command-timeout safe state, a candump recording replayed
by canplayer into a fresh emulator (equal truth), cangen noise against a
running pair, and the supervisor's sequence and heartbeat-loss e-stop from
an OPC UA client (the guest's loopback is up for it; it has no other
network).

Realtime in the guest: one UML CPU, slow system calls, shared with the
host's load. Timing is measured and reported, never asserted against the
targets; timeouts that a stalled process would trip are raised and say why.

Measurements (round trip, counts) are printed and, in the guest, written as
JSON into ``$TWINRIG_GUEST_RESULTS/measurements/`` for the host to report.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import shutil
import signal
import statistics
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:  # the harness lives in tests/uml (not installed)
    sys.path.insert(0, str(ROOT))

from bus import DBC_PATH  # noqa: E402
from bus.codec import Codec  # noqa: E402
from bus.decoded import DecodeError, DecodeFailure  # noqa: E402
from bus.messages import (  # noqa: E402
    DacCommand,
    Heartbeat,
    Process,
    ProcessState,
    from_decoded,
)
from bus.transport import open_bus, open_recorder  # noqa: E402
from paper.arx import TABLE1_G1, TABLE1_G2  # noqa: E402
from runtime.config import TimingConfig  # noqa: E402
from tests.integration.bus_traffic import traffic  # noqa: E402
from tests.integration.runtime_helpers import free_port  # noqa: E402
from tests.uml.guest import INSTALL_HINT, RESULTS_ENV  # noqa: E402
from tests.uml.vcan import native_vcan, where  # noqa: E402

pytestmark = pytest.mark.timeout(60)

IFACE = "vcan0"
URL = f"socketcan:{IFACE}"
PROBE_ID = 0x7FF  # not in the DBC: readiness probes and end markers
END_ID = 0x7FE


@pytest.fixture(scope="module")
def vcan() -> str:
    """``vcan0``, usable here; otherwise skip (the UML host test runs us)."""
    mode, detail = where()
    if mode in ("native", "guest"):
        return IFACE
    if mode == "uml":
        pytest.skip(f"{detail}: these run inside the guest (test_socketcan_uml.py)")
    pytest.skip(detail)


def need_tools(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        pytest.skip(f"missing {', '.join(missing)}: {INSTALL_HINT}")


def report(name: str, values: dict[str, object]) -> None:
    """Print a measurement; in the guest also leave it for the host test."""
    print(f"\n{name}: {json.dumps(values)}")
    results = os.environ.get(RESULTS_ENV)
    if results:
        folder = Path(results, "measurements")
        folder.mkdir(exist_ok=True)
        (folder / f"{name}.json").write_text(json.dumps(values))


def key(msg: can.Message) -> tuple[int, bytes]:
    return msg.arbitration_id, bytes(msg.data)


def receive(bus: can.BusABC, count: int, timeout_s: float) -> list[can.Message]:
    """Up to ``count`` frames, waiting at most ``timeout_s`` in total."""
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < count and (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=min(left, 0.5))
        if msg is not None:
            got.append(msg)
    return got


def marker(arb_id: int) -> can.Message:
    return can.Message(arbitration_id=arb_id, is_extended_id=False, data=b"\x00")


# ------------------------------------------------------------------ two processes

ECHO = r"""
import sys
from bus.transport import open_bus
bus = open_bus(sys.argv[1])
print("READY", flush=True)  # bound: every frame sent from now on reaches us
n = 0
while True:
    msg = bus.recv(timeout=30)
    if msg is None:
        print("TIMEOUT", flush=True)
        sys.exit(3)
    if msg.arbitration_id == 0x7FF:
        break
    bus.send(msg)
    n += 1
bus.shutdown()
print(f"DONE {n}", flush=True)
"""


def read_line(proc: subprocess.Popen[str], timeout_s: float) -> str:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    if not ready:
        raise TimeoutError(f"no output from the child within {timeout_s} s")
    return proc.stdout.readline().strip()


@pytest.fixture
def echo_peer(vcan: str) -> Iterator[tuple[can.BusABC, subprocess.Popen[str]]]:
    proc = subprocess.Popen(
        [sys.executable, "-c", ECHO, URL], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    bus = open_bus(URL)
    try:
        assert read_line(proc, 30) == "READY"
        yield bus, proc
    finally:
        bus.shutdown()
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=5)
        if proc.stdout:
            proc.stdout.close()


def frame(i: int) -> can.Message:
    return can.Message(
        arbitration_id=0x020 + i % 7, is_extended_id=False, data=i.to_bytes(4, "little")
    )


def test_thousand_frames_between_two_processes(
    echo_peer: tuple[can.BusABC, subprocess.Popen[str]],
) -> None:
    bus, proc = echo_peer
    n, window = 1000, 32  # a window keeps the peer's socket queue from overflowing
    sent = [frame(i) for i in range(n)]
    got: list[can.Message] = []
    deadline = time.monotonic() + 30
    next_i = 0
    while len(got) < n and time.monotonic() < deadline:
        while next_i < n and next_i - len(got) < window:
            bus.send(sent[next_i])
            next_i += 1
        msg = bus.recv(timeout=0.5)
        if msg is not None:
            got.append(msg)
    assert len(got) == n, f"lost {n - len(got)} of {n} frames"
    assert [key(m) for m in got] == [key(m) for m in sent], "same ids, data and order"

    rtt = []
    for i in range(n):  # one frame in flight: the round trip
        t0 = time.perf_counter()
        bus.send(frame(i))
        echoed = bus.recv(timeout=2)
        rtt.append(time.perf_counter() - t0)
        assert echoed is not None and key(echoed) == key(frame(i))
    rtt.sort()
    p50, p99 = statistics.median(rtt), rtt[int(0.99 * n) - 1]
    report(
        "vcan_round_trip",
        {
            "frames": 2 * n,
            "p50_us": round(p50 * 1e6),
            "p99_us": round(p99 * 1e6),
            "max_us": round(rtt[-1] * 1e6),
        },
    )
    assert p50 < 0.02

    bus.send(marker(PROBE_ID))
    line = read_line(proc, 10)
    assert proc.wait(timeout=10) == 0
    assert line == f"DONE {2 * n}"


# ------------------------------------------------------------------ can-utils


class Candump:
    """``candump -L`` into a file, started and known to be listening."""

    def __init__(self, ifname: str, path: Path, tx: can.BusABC) -> None:
        self.path = path
        self._out = path.open("w")
        # candump writes through stdio: line buffering so the file grows per frame
        self.proc = subprocess.Popen(
            ["stdbuf", "-oL", "candump", "-L", ifname], stdout=self._out, stderr=subprocess.PIPE
        )
        self.wait_for(tx, PROBE_ID, resend=True)

    def lines(self) -> list[str]:
        return self.path.read_text().splitlines()

    def wait_for(self, tx: can.BusABC, arb_id: int, *, resend: bool, timeout_s: float = 15) -> None:
        """Send a marker (again every 50 ms when ``resend``) until candump logs it."""
        tag = f" {IFACE} {arb_id:03X}#"
        deadline = time.monotonic() + timeout_s
        tx.send(marker(arb_id))
        while not any(tag in line for line in self.lines()):
            if self.proc.poll() is not None:
                raise AssertionError(f"candump exited {self.proc.returncode}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"candump did not log 0x{arb_id:03X} within {timeout_s} s")
            time.sleep(0.05)
            if resend:
                tx.send(marker(arb_id))

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
        self.proc.wait(timeout=5)
        self._out.close()


def test_candump_log_of_codec_traffic_decodes_with_cantools(vcan: str, tmp_path: Path) -> None:
    need_tools("candump", "stdbuf")
    codec = Codec()
    sent = traffic(codec)
    with open_bus(URL) as tx:
        dump = Candump(vcan, tmp_path / "candump.log", tx)
        try:
            for msg in sent:
                tx.send(msg)
            dump.wait_for(tx, END_ID, resend=False)
        finally:
            dump.stop()
    lines = [ln for ln in dump.lines() if "#" in ln and ln.split()[2][:3] not in ("7FF", "7FE")]
    assert len(lines) == len(sent), "candump saw every frame"
    # (timestamp) vcan0 020#0080000000C5: the bytes on the wire are the codec's
    wire = [(int(ln.split()[2].split("#")[0], 16), bytes.fromhex(ln.split("#")[1])) for ln in lines]
    assert wire == [key(m) for m in sent]

    (tmp_path / "traffic.log").write_text("\n".join(lines) + "\n")
    # cantools' command line imports matplotlib at start-up for its `plot`
    # subcommand (seconds in the guest); an ImportError just disables `plot`.
    blocker = tmp_path / "no_matplotlib" / "matplotlib"
    blocker.mkdir(parents=True)
    (blocker / "__init__.py").write_text("raise ImportError('not needed by cantools decode')\n")
    env = {**os.environ, "PYTHONPATH": str(blocker.parent)}
    with (tmp_path / "traffic.log").open() as stdin:
        out = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
            stdin=stdin,
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
            env=env,
        ).stdout.splitlines()
    assert len(out) == len(sent)
    assert not [line for line in out if "Unknown frame id" in line or " :: " not in line]
    names = {line.split(" :: ", 1)[1].split("(", 1)[0] for line in out}
    assert names == set(codec.message_names)
    dac = next(line for line in out if "DAC_CMD_AX1(" in line)
    assert "DAC_CODE:" in dac and " V" in dac and "SEQ: 0" in dac
    adc = next(line for line in out if "ADC_AX1(" in line)
    assert "POS_COUNTS:" in adc and " m" in adc
    hb = next(line for line in out if "HB_SUPERVISOR(" in line)
    assert "STATE: RUNNING" in hb
    report("candump_cantools", {"frames": len(sent), "messages": len(names)})


@pytest.mark.timeout(150)
def test_the_controller_drives_the_vendor_rig_over_vcan(vcan: str, tmp_path: Path) -> None:
    """The drop-in controller (`twinrig controller --config`) against the fake vendor
    rig (python-can + cantools only) on vcan0, with the rig's own heartbeats both
    ways; candump sees the bus and cantools decodes it with the rig's DBC."""
    need_tools("candump", "stdbuf")
    # (the vendor tests' harness: a test module, imported for its helpers only)
    from tests.integration.test_vendor_rig import (
        CTRL_STATES,
        RIG_HB,
        TRACKING_TOL_M,
        run_pair,
        status_signals,
        tracking_error_m,
    )

    with open_bus(URL) as tx:
        dump = Candump(vcan, tmp_path / "candump.log", tx)
        try:
            # one UML CPU for both processes: the rig steps its physics every 5 ms
            # (a 1 ms loop in the guest fell behind: following errors of 50 mm,
            # its own alive fault), samples may be later than the bench's 20 ms;
            # the bus contract is judged here, the tracking loosely (the bench's
            # limits are the vendor tests' on Zenoh), the timing reported
            run = run_pair(tmp_path, "status", transport=URL, rig_args=("--tick-ms", "5"),
                           sig=status_signals(emulator_heartbeat=RIG_HB),
                           timing={"max_sample_age_s": 0.1, "ready_timeout_s": 30.0},
                           controller={"sync_error_max_m": 0.05,
                                       "following_error_max_m": 0.05})
            dump.wait_for(tx, END_ID, resend=True)
        finally:
            dump.stop()
    run.ran()
    err = tracking_error_m(run)
    assert err <= 5 * TRACKING_TOL_M, f"tracking error {err * 1e3:.2f} mm after settling"
    hb = run.record.controller_hb
    assert np.all(hb["checksum_ok"] == 1) and hb["t_s"].size >= 20
    assert "ACTIVE" in {CTRL_STATES[int(v)] for v in hb["state"]}
    db = cantools.database.load_file(str(tmp_path / "vendor_status.dbc"))
    seen: Counter[str] = Counter()
    for line in dump.lines():
        _, _, frame = line.split()
        ident, data = frame.split("#")
        frame_id = int(ident, 16)
        if frame_id in (PROBE_ID, END_ID):
            continue
        seen[db.get_message_by_frame_id(frame_id).name] += 1
        db.decode_message(frame_id, bytes.fromhex(data))  # every frame decodes
    sent = int(run.record.summary["commands"])
    assert seen["VALVE_CMD_AX1"] + seen["VALVE_CMD_AX2"] >= sent, (seen, sent)
    assert seen["POS_AX1"] > 0 and seen["VENDOR_HB"] > 0 and seen["CTRL_HB"] > 0, seen
    assert run.metrics is not None
    timing = run.metrics["timing"]
    sync = float(run.metrics["sync_error"]["max_abs_m"])
    report("vendor_rig_vcan", {"tracking_error_mm": round(err * 1e3, 3),
                               "sync_error_max_mm": round(sync * 1e3, 3),
                               "frames": dict(seen), "missed_periods": timing["missed_periods"],
                               "stale_periods": timing["stale_periods"],
                               "lateness_p99_ms": ms(timing["lateness_s"]).get("p99")})


@pytest.mark.timeout(200)
def test_the_canopen_master_drives_the_canopen_rig_as_candump_sees_it(
        vcan: str, tmp_path: Path) -> None:
    """`twinrig experiment` with ``[canopen] enabled``: the controller as the CANopen
    master of the emulator's devices on vcan0, lockstep (SYNC = tick); candump sees
    the NMT commands, the boot-ups and heartbeats (0x700 + id), the SDO set-up, the
    SYNC (0x080) of every period, each device's TPDOs and the valves' RPDOs."""
    need_tools("candump", "stdbuf")
    cfg = tmp_path / "canopen.toml"
    # (one guest CPU for both processes and candump: their start-up takes seconds)
    cfg.write_text("[canopen]\nenabled = true\nboot_timeout_s = 15.0\n"
                   "[timing]\nready_timeout_s = 60.0\n")
    ident = tmp_path / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    out = tmp_path / "exp"
    with open_bus(URL) as tx:
        dump = Candump(vcan, tmp_path / "candump.log", tx)
        try:
            proc = subprocess.run(
                [sys.executable, "-m", "twinrig.cli", "experiment", "step", "--config",
                 str(cfg), "--ident", str(ident), "--transport", URL, "--clock", "lockstep",
                 "--duration", "0.5", "--out", str(out)],
                cwd=ROOT, capture_output=True, text=True, timeout=170, check=False)
            dump.wait_for(tx, END_ID, resend=True)
        finally:
            dump.stop()
    logs = "".join(f"\n--- {name}\n" + (out / name).read_text()[-1500:]
                   for name in ("emulator.log", "controller.log") if (out / name).exists())
    assert proc.returncode == 0, proc.stderr[-2000:] + logs
    frames: list[tuple[int, str]] = []
    for line in dump.lines():
        ident_s, data = line.split()[2].split("#")
        frames.append((int(ident_s, 16), data))
    seen = Counter(fid for fid, _ in frames)
    periods = 100  # 0.5 s of 5 ms periods
    assert seen[0x080] >= periods  # SYNC, no data
    assert {d for fid, d in frames if fid == 0x080} == {""}
    for cob in (0x211, 0x212, 0x230, 0x191, 0x192, 0x1A1, 0x1A2, 0x1B0, 0x2B0):
        assert seen[cob] >= periods, (hex(cob), seen[cob])  # RPDOs, TPDOs of every SYNC
    nodes = (0x11, 0x12, 0x21, 0x22, 0x30)
    for nid in nodes:
        beats = {d for fid, d in frames if fid == 0x700 + nid}
        assert {"00", "7F"} <= beats, (hex(nid), beats)  # boot-up, PRE-OPERATIONAL
        assert seen[0x600 + nid] > 0 and seen[0x580 + nid] > 0  # the SDO set-up
    nmt = [d for fid, d in frames if fid == 0x000]
    assert nmt[0] == "8200" and "0100" in nmt and nmt[-1] == "8000"  # reset, start, pre-op
    assert seen[0x701] > 0  # the master's own heartbeat
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] and m["canopen"]["syncs"] == m["timing"]["ticks"] == periods
    report("canopen_vcan", {"frames": {f"0x{k:03X}": v for k, v in sorted(seen.items())},
                            "sync_error_max_mm": round(m["sync_error"]["max_abs_m"] * 1e3, 3)})


def test_our_recording_replays_with_canplayer(vcan: str, tmp_path: Path) -> None:
    need_tools("canplayer")
    codec = Codec()
    sent = traffic(codec)
    log = tmp_path / "run.log"
    recorder = open_recorder(log, bus=open_bus(URL), own_bus=True)
    try:
        with open_bus(URL) as tx:
            for msg in sent:
                tx.send(msg)
            deadline = time.monotonic() + 15
            while recorder.frames < len(sent) and time.monotonic() < deadline:
                time.sleep(0.02)
    finally:
        recorder.stop()
    assert recorder.frames == len(sent)
    assert all(f" {vcan} " in line for line in log.read_text().splitlines())

    with open_bus(URL) as rx:
        player = subprocess.run(
            ["canplayer", "-I", str(log)], capture_output=True, text=True, timeout=30, check=False
        )
        assert player.returncode == 0, player.stderr
        got = receive(rx, len(sent), timeout_s=10)
    assert [key(m) for m in got] == [key(m) for m in sent], "canplayer replayed our log as is"
    decoded = [codec.try_decode(m) for m in got]
    assert all(d is not None for d in decoded)
    assert Counter(d.name for d in decoded if d) == Counter(
        codec.name_of(m.arbitration_id) for m in sent
    )
    assert codec.stats.malformed == 0 and codec.stats.unknown == 0
    report("canplayer_replay", {"frames": len(got)})


# cangen runs: (arguments, frames). -g 1: 1 ms apart, so our receive queue
# never overflows and every frame sent is counted.
CANGEN_RUNS = (
    (["-I", "r", "-L", "r", "-D", "r"], 150),  # random 11-bit ids: mostly unknown
    (["-e", "-I", "r", "-L", "r", "-D", "r"], 50),  # 29-bit ids
    (["-I", "20", "-L", "r", "-D", "r"], 100),  # DAC_CMD_AX1 id, random payload
    (["-I", "30", "-L", "7", "-D", "r"], 100),  # ADC_AX1 id, right DLC, random payload
    (["-R", "-I", "21", "-L", "6"], 20),  # remote frames on a command id
)


def test_cangen_noise_is_counted_not_fatal(vcan: str) -> None:
    need_tools("cangen")
    codec = Codec()
    received = 0
    with open_bus(URL) as rx:
        for args, n in CANGEN_RUNS:
            gen = subprocess.Popen(
                ["cangen", vcan, "-g", "1", "-n", str(n), *args],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                text=True,
            )
            got = receive(rx, n, timeout_s=20)
            _, err = gen.communicate(timeout=10)
            assert gen.returncode == 0, err
            assert len(got) == n, f"cangen {' '.join(args)}: {len(got)} of {n} received"
            for msg in got:
                codec.try_decode(msg)  # must never raise
            received += n
    stats = codec.stats
    assert stats.decoded + stats.unknown + stats.malformed == received, stats
    assert stats.unknown > 0 and stats.bad_checksum > 0 and stats.wrong_dlc > 0
    assert stats.bad_frame_type >= 20  # the remote frames
    # a random payload passes CRC-8 about once in 256 (with the right DLC)
    assert stats.decoded < 0.05 * received, stats
    report(
        "cangen_noise",
        {
            "received": received,
            "decoded": stats.decoded,
            "unknown": stats.unknown,
            "bad_checksum": stats.bad_checksum,
            "wrong_dlc": stats.wrong_dlc,
            "bad_frame_type": stats.bad_frame_type,
            "out_of_range": stats.out_of_range,
        },
    )


@pytest.fixture
def vcan1(vcan: str) -> str:
    reason = native_vcan("vcan1")
    if reason is not None:
        pytest.skip(f"a second vcan interface is needed (cangw, the canplayer replay): {reason}")
    return "vcan1"


def test_cangw_bit_flip_is_caught_by_the_crc(vcan: str, vcan1: str) -> None:
    need_tools("cangw")
    codec = Codec()
    # DAC_CMD_AX1 (0x020) goes through with bit 0 of byte 2 (SEQ) flipped;
    # DAC_CMD_AX2 (0x021) goes through untouched, as the control group.
    flip = ["-s", vcan, "-d", vcan1, "-e", "-f", "020:7FF", "-m", "XOR:D:0.0.0000010000000000"]
    plain = ["-s", vcan, "-d", vcan1, "-e", "-f", "021:7FF"]
    rules = [flip, plain]
    for rule in rules:
        added = subprocess.run(["cangw", "-A", *rule], capture_output=True, text=True, timeout=10)
        if added.returncode != 0:
            pytest.skip(f"cangw -A failed (can-gw module, root?): {added.stderr.strip()}")
    try:
        n = 50
        sent = [
            DacCommand(1 + i % 2, 32768 + 100 * i, i, i).to_message(codec) for i in range(2 * n)
        ]
        with open_bus(URL) as tx, open_bus(f"socketcan:{vcan1}") as rx:
            for msg in sent:
                tx.send(msg)
            got = receive(rx, len(sent), timeout_s=10)
        listing = subprocess.run(["cangw", "-L"], capture_output=True, text=True, timeout=10)
    finally:
        for rule in rules:
            subprocess.run(["cangw", "-D", *rule], capture_output=True, timeout=10)
    assert len(got) == len(sent), listing.stdout
    failures: Counter[str] = Counter()
    for before, after in zip(sent, got, strict=True):
        assert after.arbitration_id == before.arbitration_id
        if before.arbitration_id == 0x020:
            diff = bytes(a ^ b for a, b in zip(before.data, after.data, strict=True))
            assert diff == bytes([0, 0, 1, 0, 0, 0]), "cangw flipped exactly one bit"
            with pytest.raises(DecodeError) as caught:
                codec.decode(after)
            assert caught.value.failure is DecodeFailure.BAD_CHECKSUM
            failures[caught.value.failure.value] += 1
        else:
            assert key(after) == key(before)
            assert codec.decode(after).raw["SEQ"] == before.data[2]
    assert failures == {"bad_checksum": n}
    assert codec.stats.bad_checksum == n
    report("cangw_flip", {"flipped": n, "caught": failures["bad_checksum"], "untouched_ok": n})


# ------------------------------------------------------------------ the three-process runtime

#: Lockstep run length (s). The default covers the step at 1 s; 12 s (the
#: whole scenario) also compares metrics.json as a whole, but takes minutes in
#: the guest.
EXPERIMENT_S = float(os.environ.get("TWINRIG_SOCKETCAN_EXPERIMENT_S", "2.0"))
PERIOD_S = 0.005


def twinrig(*args: str, timeout_s: float) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "twinrig.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )


@pytest.fixture(scope="module")
def runtime(vcan: str) -> None:
    """Skip until `twinrig experiment` (twinrig/orchestration) exists."""
    probe = twinrig("experiment", "--help", timeout_s=60)
    if probe.returncode != 0 or "--transport" not in probe.stdout:
        pytest.skip("`twinrig experiment` is not available (twinrig/orchestration not there yet)")


@pytest.mark.timeout(400)
def test_lockstep_experiment_over_vcan_equals_simulate(runtime: None, tmp_path: Path) -> None:
    import numpy as np

    from controller.metrics import error_metrics
    from runtime.output import read_csv
    from twinrig.closedloop import INPROCESS_COLUMNS

    ref_dir, exp_dir = tmp_path / "simulate", tmp_path / "experiment"
    sim = twinrig("simulate", "step", "--seed", "0", "--out", str(ref_dir), timeout_s=300)
    assert sim.returncode == 0, sim.stderr
    ref_m = json.loads((ref_dir / "metrics.json").read_text())
    ident = tmp_path / "ident.json"  # the models simulate identified: no second FFRLS run
    ident.write_text(json.dumps(ref_m["identified"]))
    t0 = time.monotonic()
    exp = twinrig(
        *f"experiment step --transport {URL} --clock lockstep --seed 0".split(),
        *f"--duration {EXPERIMENT_S} --ident {ident} --out {exp_dir}".split(),
        timeout_s=300,
    )
    wall_s = time.monotonic() - t0
    assert exp.returncode == 0, exp.stdout + exp.stderr
    m = json.loads((exp_dir / "metrics.json").read_text())
    same = ("scenario", "sync", "plant", "inverse", "seed", "param_set")
    assert {k: m[k] for k in same} == {k: ref_m[k] for k in same}
    assert (m["transport"], m["clock"]) == (URL, "lockstep")
    t = m["timing"]
    n = round(EXPERIMENT_S / PERIOD_S)
    assert t["ticks"] == n and t["missed_periods"] == 0 and t["unanswered_commands"] == 0

    ref, got = read_csv(ref_dir / "trace.csv"), read_csv(exp_dir / "trace.csv")
    assert len(got["t_s"]) == n <= len(ref["t_s"])
    for col in INPROCESS_COLUMNS:  # period for period, bit for bit
        np.testing.assert_array_equal(got[col], ref[col][:n], err_msg=col)
    assert m["sync_error"] == error_metrics(ref["sync_error_m"][:n])
    for axis in (1, 2):
        assert m["tracking_error"][f"axis{axis}"] == error_metrics(ref[f"track_error{axis}_m"][:n])
    if n == len(ref["t_s"]):  # the whole scenario: metrics.json as simulate wrote it
        for k in ("sync_error", "tracking_error", "deadzone_estimate"):
            assert m[k] == ref_m[k], k
    rtt = t["round_trip_s"]
    report(
        "lockstep_experiment",
        {
            "duration_s": EXPERIMENT_S,
            "ticks": n,
            "x_realtime": round(t["x_realtime"], 3),
            "round_trip_p50_ms": round(rtt["p50"] * 1e3, 3),
            "round_trip_p99_ms": round(rtt["p99"] * 1e3, 3),
            "wall_s": round(wall_s, 1),
        },
    )


class Child:
    """A ``twinrig`` process with stdout and stderr in files (no pipe to fill)."""

    def __init__(self, name: str, folder: Path, args: list[str]) -> None:
        self.name = name
        self.out, self.err = folder / f"{name}.out", folder / f"{name}.err"
        with self.out.open("w") as out, self.err.open("w") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "twinrig.cli", *args],
                cwd=ROOT,
                stdout=out,
                stderr=err,
                start_new_session=True,
            )

    def lines(self, prefix: str, stream: str = "out") -> list[str]:
        path = self.out if stream == "out" else self.err
        return [ln for ln in path.read_text().splitlines() if ln.startswith(prefix)]

    def wait_for(self, what: str, done: Callable[[], bool], timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            if self.proc.poll() is not None:
                raise AssertionError(
                    f"{self.name} exited {self.proc.returncode} before {what}:\n"
                    + self.err.read_text()[-3000:]
                )
            if time.monotonic() > deadline:
                raise TimeoutError(f"{self.name}: no {what} within {timeout_s} s")
            time.sleep(0.05)

    def kill(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=10)


def emulator_heartbeats(bus: can.BusABC, codec: Codec, seconds: float) -> list[Heartbeat]:
    out: list[Heartbeat] = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(timeout=min(left, 0.05))
        if msg is not None and (d := codec.try_decode(msg)) is not None:
            rec = from_decoded(d)
            if isinstance(rec, Heartbeat) and rec.process is Process.EMULATOR:
                out.append(rec)
    return out


TIMEOUT_LINE = "emulator: command timeout axis"


@pytest.mark.timeout(120)
def test_killed_controller_leaves_the_valves_centred(runtime: None, tmp_path: Path) -> None:
    """Command timeout over vcan: SIGKILL the controller mid-run (no last 0 V);
    the emulator's amplifier watchdog centres both spools and says so."""
    codec = Codec()
    ident = tmp_path / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    hb_id = codec.frame_id("HB_EMULATOR")
    # a watchdog of 50 ms: scheduling jitter in the guest reaches tens of ms
    emu = Child(
        "emulator",
        tmp_path,
        f"emulator --transport {URL} --clock realtime --start-mm 20 --command-timeout 0.05".split(),
    )
    ctl: Child | None = None
    try:
        emu.wait_for("READY", lambda: bool(emu.lines("READY")), 60)
        # heartbeats only: 10 frames/s cannot overflow the socket while we wait elsewhere
        with open_bus(URL, can_filters=[{"can_id": hb_id, "can_mask": 0x7FF}]) as obs:
            ctl = Child(
                "controller",
                tmp_path,
                f"controller --transport {URL} --clock realtime --scenario sine --duration 60"
                f" --ident {ident} --out {tmp_path / 'ctl'}".split(),
            )
            ctl.wait_for("READY", lambda: bool(ctl.lines("READY")), 60)
            for _ in range(20):  # commands flowing: RUNNING with no axis timed out
                seen = emulator_heartbeats(obs, codec, 0.3)
                if any(h.state is ProcessState.RUNNING and h.fault_code == 0 for h in seen):
                    break
            else:
                pytest.fail("the emulator never ran with valid commands:\n" + emu.err.read_text())
            before = len(emu.lines(TIMEOUT_LINE, "err"))  # jitter may have tripped it already
            ctl.kill()

            def new_trips() -> dict[str, str]:
                return {
                    ln.split("axis ")[1][0]: ln for ln in emu.lines(TIMEOUT_LINE, "err")[before:]
                }

            emu.wait_for("a command timeout on both axes", lambda: len(new_trips()) == 2, 10)
            trips = new_trips()
            assert all("valve input 0.000 V" in ln for ln in trips.values()), trips
            centred: list[Heartbeat] = []
            deadline = time.monotonic() + 5
            while not centred and time.monotonic() < deadline:
                centred = [h for h in emulator_heartbeats(obs, codec, 0.3) if h.fault_code == 0b11]
        assert centred, "the emulator reports both axes timed out"
        assert centred[-1].state is ProcessState.READY
        emu.proc.send_signal(signal.SIGTERM)
        assert emu.proc.wait(timeout=20) == 0, emu.err.read_text()[-3000:]
    finally:
        for child in (ctl, emu):
            if child is not None:
                child.kill()
    report("command_timeout", {"axes_centred": sorted(trips), "fault_code": centred[-1].fault_code})


# ------------------------------------------------------------------ realtime over vcan

#: Realtime run length (s) of the realtime tests: the step of the step
#: scenario (at 1 s) and two seconds of holding it.
REALTIME_S = 3.0
TIMING_KEYS = ("lateness_s", "compute_s", "round_trip_s", "sensor_age_s")


def table1_ident(folder: Path) -> Path:
    """The paper's Table 1 models as an --ident file: no identification run."""
    ident = folder / "ident.json"
    ident.write_text(json.dumps({"theta1": list(TABLE1_G1), "theta2": list(TABLE1_G2)}))
    return ident


def ms(p: dict[str, float | None]) -> dict[str, float | None]:
    return {k: None if v is None else round(v * 1e3, 3) for k, v in p.items()}


def check_timing_block(m: dict[str, object], ticks: int) -> dict[str, object]:
    """metrics.json's timing block is complete and finite; returns it.

    Only completeness is asserted: the guest is one slow CPU shared by every
    process, so lateness, round trip and missed periods are measurements
    (reported), not targets."""
    t = m["timing"]
    assert isinstance(t, dict)
    assert t["clock"] == "realtime" and t["period_s"] == PERIOD_S
    # every grid period ran or is counted missed -- except those skipped by
    # the expiry that ends the run (the controller stops there without
    # adding them): a short count is reported, not failed; the stop hold's
    # 0 V periods (timing.stop_hold_s) follow the profile's
    counted = t["ticks"] + t["missed_periods"]
    hold = round(TimingConfig().stop_hold_s / PERIOD_S)
    assert 0.9 * ticks <= counted <= ticks + hold, t
    assert t["ticks"] > 0, t
    for name in ("missed_periods", "stale_periods", "unanswered_commands"):
        assert isinstance(t[name], int) and t[name] >= 0, name
    for name in TIMING_KEYS:
        p = t[name]
        assert set(p) == {"p50", "p99", "max"}, name
        assert all(isinstance(v, float) and 0.0 <= v < 10.0 for v in p.values()), (name, p)
        assert p["p50"] <= p["p99"] <= p["max"], (name, p)
    assert t["wall_s"] > 0 and t["x_realtime"] > 0
    return t


def unsupervised() -> list[str]:
    """``--no-supervisor`` where `twinrig experiment` has the option (a
    realtime experiment may be sequenced by a supervisor by default; the
    supervised sequence over vcan is a test of its own below)."""
    probe = twinrig("experiment", "--help", timeout_s=60)
    return ["--no-supervisor"] if "--no-supervisor" in probe.stdout else []


@pytest.mark.timeout(150)
def test_realtime_experiment_over_vcan_reports_its_timing(runtime: None, tmp_path: Path) -> None:
    out = tmp_path / "run"
    t0 = time.monotonic()
    exp = twinrig(
        *f"experiment step --transport {URL} --clock realtime --duration {REALTIME_S}".split(),
        *f"--ident {table1_ident(tmp_path)} --out {out}".split(),
        *unsupervised(),
        timeout_s=120,
    )
    wall_s = time.monotonic() - t0
    assert exp.returncode == 0, exp.stdout + exp.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert (m["transport"], m["clock"], m["completed"]) == (URL, "realtime", True)
    n = round(REALTIME_S / PERIOD_S)
    t = check_timing_block(m, n)
    e = m["emulator"]
    assert e["ticks"] > 0 and e["frames_in"] > 0 and e["rejected"] == 0, e
    assert math.isfinite(m["sync_error"]["max_abs_m"])
    report(
        "realtime_experiment",
        {
            "duration_s": REALTIME_S,
            "ticks": t["ticks"],
            "missed_periods": t["missed_periods"],
            "uncounted_periods": n - t["ticks"] - t["missed_periods"],
            "stale_periods": t["stale_periods"],
            "unanswered_commands": t["unanswered_commands"],
            **{f"{k[:-2]}_ms": ms(t[k]) for k in TIMING_KEYS},
            "emulator_missed_ticks": e.get("missed_ticks"),
            "emulator_watchdog_trips": e.get("watchdog_trips"),
            "sync_error_max_mm": round(m["sync_error"]["max_abs_m"] * 1e3, 3),
            "wall_s": round(wall_s, 1),
        },
    )


def stopped_counters(child: Child) -> dict[str, int]:
    """The counters of an emulator's ``STOPPED`` line (``key=value`` items)."""
    lines = child.lines("STOPPED")
    assert lines, f"{child.name} printed no STOPPED line:\n" + child.err.read_text()[-3000:]
    out = {}
    for item in lines[-1].split()[2:]:
        k, _, v = item.partition("=")
        with contextlib.suppress(ValueError):
            out[k] = int(v)
    return out


#: Both rods start where the step's reference starts (r(0) = 0, on the
#: min end stop), as `twinrig experiment step` starts them.
START_MM = "0.0"


class RigPair:
    """`twinrig emulator` + `twinrig controller` on vcan0, a step of
    :data:`REALTIME_S` -- the two processes `twinrig experiment` runs, by
    hand (their command lines are the stable interface; the orchestrator's
    defaults may add a supervisor). The watchdog is 50 ms: scheduling
    jitter in the guest reaches tens of ms."""

    def __init__(self, folder: Path, ident: Path, clock: str = "realtime") -> None:
        folder.mkdir()
        self.folder = folder
        self.clock = clock
        self.truth = folder / "emulator_trace.csv"
        self.emulator = Child(
            "emulator",
            folder,
            f"emulator --transport {URL} --clock {clock} --start-mm {START_MM}"
            f" --command-timeout 0.05 --trace {self.truth}".split(),
        )
        self.controller: Child | None = None
        self.ident = ident

    def run(self, timeout_s: float = 90) -> tuple[dict[str, object], dict[str, int]]:
        """Controller start to exit; then the emulator is stopped.
        Returns (controller metrics.json, emulator counters)."""
        emu = self.emulator
        try:
            emu.wait_for("READY", lambda: bool(emu.lines("READY")), 60)
            extra = []
            if self.clock == "realtime":
                # the guest's allowance for the samples' age (its one CPU, with cangen on
                # the bus and a loaded host, stalls the loops for more than the default
                # 20 ms + 100 ms): what such a run checks is the bus, not the timing
                allowance = self.folder / "guest_timing.toml"
                allowance.write_text(f"[timing]\nmax_sample_age_s = {GUEST_MAX_SAMPLE_AGE_S}\n")
                extra = ["--config", str(allowance)]
            ctl = self.controller = Child(
                "controller",
                self.folder,
                f"controller --transport {URL} --clock {self.clock} --scenario step"
                f" --duration {REALTIME_S} --ident {self.ident}"
                f" --out {self.folder / 'ctl'}".split() + extra,
            )
            ctl.wait_for("READY", lambda: bool(ctl.lines("READY")), 60)
            code = ctl.proc.wait(timeout=timeout_s)
            assert code == 0, f"controller exited {code}:\n" + ctl.err.read_text()[-3000:]
            emu.proc.send_signal(signal.SIGTERM)
            assert emu.proc.wait(timeout=20) == 0, emu.err.read_text()[-3000:]
        finally:
            self.kill()
        m = json.loads((self.folder / "ctl" / "metrics.json").read_text())
        return m, stopped_counters(emu)

    def kill(self) -> None:
        for child in (self.controller, self.emulator):
            if child is not None:
                child.kill()


def log_frame_id(line: str) -> int:
    """The id of a candump -L line: ``(1700000000.123456) vcan0 020#0080...``."""
    return int(line.split()[2].split("#", 1)[0], 16)


def controller_frame_ids() -> set[int]:
    """The ids the DBC says the controller sends (TICK, DAC_CMD_AXn, HB, status)."""
    import cantools

    db = cantools.database.load_file(str(DBC_PATH))
    return {m.frame_id for m in db.messages if "CONTROLLER" in m.senders}


#: Periods per canplayer run in the replay (see the test).
REPLAY_CHUNK = 30


def line_message(line: str) -> can.Message:
    """A candump -L line as a frame (classical, 11-bit, data)."""
    arb, _, data = line.split()[2].partition("#")
    return can.Message(arbitration_id=int(arb, 16), data=bytes.fromhex(data), is_extended_id=False)


def wait_for_answer(bus: can.BusABC, codec: Codec, tick_lo: int, emu: Child) -> None:
    """Until an ADC_AX1 sample answering ``tick_lo`` arrives."""
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=0.2)
        if msg is not None and codec.decode(msg).raw["TICK_LO"] == tick_lo:
            return
        if emu.proc.poll() is not None:
            break
    raise AssertionError(
        f"the emulator did not answer tick {tick_lo}:\n{emu.err.read_text()[-3000:]}"
    )


@pytest.mark.timeout(150)
def test_recorded_commands_replayed_by_canplayer_drive_the_emulator(
    runtime: None, vcan1: str, tmp_path: Path
) -> None:
    """Record a step run's bus with ``candump -L``, keep the controller's
    frames, ``canplayer`` them (onto vcan1) into a fresh emulator started
    where the run started: it moves the rods exactly as in the run.

    Lockstep, not realtime: a lockstep emulator advances one period per TICK
    once both DAC commands of that tick are in, so what the replay must get
    right is the frames and their order, not canplayer's timing. (Realtime
    was tried: the open-loop replay follows the run within ~1.5 mm on a
    quiet host, but a loaded guest's emulator loses plant time in stalls
    longer than it catches up, differently in the run and the replay, and
    the rods then part by 20 mm and more; no tolerance is both tight and
    safe there.) So the replay's truth trace -- positions, pressures, valve
    inputs, period by period -- must equal the run's exactly."""
    import numpy as np

    from runtime.output import read_csv

    need_tools("canplayer")
    log = tmp_path / "run.log"
    # The replay's emulator waits on vcan1 from the start (its start-up, seconds
    # in the guest, overlaps the run's); canplayer maps vcan0's log onto vcan1.
    truth = tmp_path / "replay_truth.csv"
    emu = Child(
        "emulator",
        tmp_path,
        f"emulator --transport socketcan:{vcan1} --clock lockstep --start-mm {START_MM}"
        f" --command-timeout 0.05 --trace {truth}".split(),
    )
    pair = RigPair(tmp_path / "run", table1_ident(tmp_path), clock="lockstep")
    # Only what the emulator acts on: TICK, DAC_CMD_AXn, HB_CONTROLLER (and
    # 0x7FF, candump's readiness probe): candump's own filters, so it keeps
    # up (every frame costs the one guest CPU system calls that UML traps).
    try:
        with open_bus(URL) as tx:
            dump = Candump(f"{IFACE},010:7FF,020:7FE,301:7FF,7FF:7FF", log, tx)
        try:
            m, run_emu = pair.run()
        finally:
            dump.stop()
    finally:
        pair.kill()
        if sys.exc_info()[0] is not None:
            emu.kill()
    n = round(REALTIME_S / PERIOD_S)
    assert m["completed"] and m["timing"]["ticks"] == n, m["timing"]

    ours = controller_frame_ids()
    lines = [ln for ln in dump.lines() if "#" in ln and log_frame_id(ln) in ours]
    assert all(f" {IFACE} " in ln for ln in lines)
    # from the first TICK on (before it: the controller's start-up heartbeats)
    first = next(i for i, ln in enumerate(lines) if log_frame_id(ln) == 0x010)
    replay = lines[first:]
    kinds = Counter(log_frame_id(ln) for ln in replay)
    assert kinds[0x010] >= n and kinds[0x020] >= n and kinds[0x021] >= n, kinds

    # canplayer replays the log in chunks of REPLAY_CHUNK periods, the next
    # one once the emulator has answered the last TICK of the previous one.
    # Why: canplayer keeps the log's time stamps and catches up on any delay
    # with a burst, and when the host deschedules the guest (a UML guest is
    # one host process) the burst overruns the emulator's socket queue
    # (~290 frames at the default rmem): frames lost, and one lost command
    # stalls a lockstep emulator for good. A chunk (~3 x 30 frames) always
    # fits. Within a chunk the frames go 2 ms apart (the run's own spacing
    # is bursty too); in lockstep it is their order that counts.
    codec = Codec()
    tick_at = [i for i, ln in enumerate(replay) if log_frame_id(ln) == 0x010]
    starts = tick_at[::REPLAY_CHUNK]
    adc1 = codec.frame_id("ADC_AX1")
    try:
        emu.wait_for("READY", lambda: bool(emu.lines("READY")), 60)
        t0 = time.monotonic()
        with open_bus(
            f"socketcan:{vcan1}", can_filters=[{"can_id": adc1, "can_mask": 0x7FF}]
        ) as answers:
            for c, lo in enumerate(starts):
                hi = starts[c + 1] if c + 1 < len(starts) else len(replay)
                chunk = tmp_path / f"chunk{c:03d}.log"
                chunk.write_text(
                    "".join(
                        f"({0.002 * i:.6f}) {ln.split(None, 1)[1]}\n"
                        for i, ln in enumerate(replay[lo:hi])
                    )
                )
                player = subprocess.run(
                    ["canplayer", f"{vcan1}={IFACE}", "-I", str(chunk)],
                    capture_output=True,
                    text=True,
                    timeout=30,
                )
                assert player.returncode == 0, player.stderr
                last = max(i for i in tick_at if lo <= i < hi)
                tick = codec.decode(line_message(replay[last])).raw["TICK_CNT"] & 0xFFFF
                wait_for_answer(answers, codec, tick, emu)
        replay_s = time.monotonic() - t0
        # the trace's next flush (every 0.1 s) and the frames after the last
        # TICK (the controller's final 0 V commands and STOPPED heartbeat)
        time.sleep(0.3)
        deadline = time.monotonic() + 10
        while len(truth.read_text().splitlines()) <= n and time.monotonic() < deadline:
            time.sleep(0.05)
        emu.proc.send_signal(signal.SIGTERM)
        assert emu.proc.wait(timeout=20) == 0, emu.err.read_text()[-3000:]
    finally:
        emu.kill()
    counters = stopped_counters(emu)
    ref, got = read_csv(pair.truth), read_csv(truth)
    y = {a: ref[f"y{a}_true_m"] for a in (1, 2)}
    report(
        "canplayer_into_emulator",
        {
            "clock": "lockstep",
            "replayed_frames": len(replay),
            "received_frames": counters["frames_in"],
            "canplayer_runs": len(starts),
            "ticks": kinds[0x010],
            "periods": {"run": len(ref["tick"]), "replay": len(got["tick"])},
            "travel_mm": {a: round(float(np.ptp(v)) * 1e3, 2) for a, v in y.items()},
            "emulator_periods": {"run": run_emu["periods"], "replay": counters["periods"]},
            "rejected": counters["rejected"],
            "watchdog_trips": counters["watchdog_trips"],
            "repeated_ticks": counters["repeated_ticks"],
            "replay_s": round(replay_s, 2),
            "run_s": round(float(m["timing"]["wall_s"]), 2),
        },
    )
    # every frame arrived (those after the last TICK's commands: if not yet read)
    assert len(replay) - counters["frames_in"] <= len(replay) - (tick_at[-1] + 3), counters
    assert counters["rejected"] == 0 and counters["watchdog_trips"] == 0, counters
    assert counters["periods"] == n, counters
    assert min(float(np.ptp(v)) for v in y.values()) > 0.02, "the run made the step"
    assert len(got["tick"]) == len(ref["tick"]) == n
    for col in ref:  # period for period, bit for bit
        np.testing.assert_array_equal(got[col], ref[col], err_msg=col)


#: cangen streams against the running pair, ~300 frames/s in all (the
#: guest's one CPU pays a few trapped system calls per frame and receiver;
#: 1400/s starved the controller's start-up there), each deterministic in how
#: it is rejected: no random id or DLC that could make a valid frame of the
#: DBC. (arguments, what it is)
CANGEN_NOISE = (
    # an id not in the DBC, random DLC and payload; 29-bit ids: unknown to all
    (["-I", "123", "-L", "r", "-D", "r", "-g", "10"], "unknown 11-bit id"),
    (["-e", "-I", "r", "-L", "r", "-D", "r", "-g", "20"], "29-bit ids"),
    # the emulator's command ids: a wrong DLC and remote frames never pass
    # (a random payload with the right DLC would, once in 256: the CRC-8)
    (["-I", "20", "-L", "2", "-D", "r", "-g", "20"], "DAC_CMD_AX1, DLC 2 of 6"),
    (["-R", "-I", "21", "-L", "6", "-g", "40"], "DAC_CMD_AX2, remote frames"),
    # ids the controller reads, wrong DLC: it decodes the newest frame of each
    # id per period, so these reach its `rejected` count -- at 50 + 25/s,
    # under its FAULT_DECODE threshold (200/s) -- and neither feeds the law
    # (ADC_P_AX1: chamber pressures, traced only; HB_SUPERVISOR: no
    # supervisor here, start = at_once)
    (["-I", "40", "-L", "3", "-D", "r", "-g", "20"], "ADC_P_AX1, DLC 3 of 7"),
    (["-I", "302", "-L", "2", "-D", "r", "-g", "40"], "HB_SUPERVISOR, DLC 2 of 5"),
)


def _noisy_run(pair: RigPair) -> tuple[dict[str, object], dict[str, int]]:
    """``pair``'s run with every :data:`CANGEN_NOISE` stream on the bus throughout."""
    gens: list[subprocess.Popen[bytes]] = []
    try:
        for args, _ in CANGEN_NOISE:  # before the controller starts: the whole run
            gens.append(
                subprocess.Popen(
                    ["cangen", IFACE, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
                )
            )
        time.sleep(0.2)
        dead = [(g.args, g.stderr.read()) for g in gens if g.poll() is not None and g.stderr]
        assert not dead, dead
        return pair.run()
    finally:
        for g in gens:
            if g.poll() is None:
                g.terminate()
            g.wait(timeout=5)
            if g.stderr:
                g.stderr.close()
        pair.kill()


@pytest.mark.timeout(300)
def test_cangen_noise_does_not_disturb_a_running_rig(runtime: None, tmp_path: Path) -> None:
    """cangen streams on the bus for a whole run. Lockstep, a clean step and the
    same step with the noise: the noisy run's synchronisation and tracking
    errors are the clean run's to the bit (the noise is counted and rejected,
    never fed to the law). Realtime, the step with the noise: it completes,
    both processes count the noise, and the controller raises no decode fault
    (its rate threshold runs on wall time).

    The errors of realtime runs are not compared: in a guest on a loaded host
    they measure the scheduling (missed periods), not the noise."""
    need_tools("cangen")
    ident = table1_ident(tmp_path)
    clean, clean_emu = RigPair(tmp_path / "clean", ident, clock="lockstep").run()
    same, same_emu = _noisy_run(RigPair(tmp_path / "noisy_lockstep", ident, clock="lockstep"))
    m, emu = _noisy_run(RigPair(tmp_path / "noisy_realtime", ident))

    n = round(REALTIME_S / PERIOD_S)
    check_timing_block(m, n)
    se_clean, se = clean["sync_error"], same["sync_error"]
    report(
        "cangen_running_rig",
        {
            "streams": len(CANGEN_NOISE),
            "lockstep_rejected": {"emulator": same_emu["rejected"],
                                  "controller": same["bus"]["rejected"]},
            "realtime_rejected": {"emulator": emu["rejected"],
                                  "controller": m["bus"]["rejected"]},
            "realtime_frames_in": {"emulator": emu["frames_in"],
                                   "controller": m["bus"]["frames_in"]},
            "fault_bits": m.get("fault_bits"),
            "lockstep_sync_max_mm": {
                "clean": round(se_clean["max_abs_m"] * 1e3, 3),
                "noisy": round(se["max_abs_m"] * 1e3, 3),
            },
            "realtime_sync_max_mm": round(m["sync_error"]["max_abs_m"] * 1e3, 3),
            "realtime_missed_periods": m["timing"]["missed_periods"],
            "realtime_stale_periods": m["timing"]["stale_periods"],
            "lockstep_timing": {
                run: {k: t["timing"].get(k) for k in (
                    "stale_periods", "missed_periods", "unanswered_commands", "resent_ticks")}
                for run, t in (("clean", clean), ("noisy", same))},
            "lockstep_bus": {"clean": clean["bus"], "noisy": same["bus"]},
        },
    )
    assert clean["completed"] and same["completed"] and m["completed"], m["timing"]
    assert clean_emu["rejected"] == 0 and clean["bus"]["rejected"] == 0
    for counters, metrics in ((same_emu, same), (emu, m)):
        assert counters["rejected"] > 0, counters
        assert metrics["bus"]["rejected"] > 0, metrics["bus"]
    assert not int(m.get("fault_bits", 0)) & 2, "FAULT_DECODE: foreign frames held the rig at 0 V"
    assert same["sync_error"] == clean["sync_error"], (same["sync_error"], clean["sync_error"])
    assert same["tracking_error"] == clean["tracking_error"]


# ------------------------------------------------------------------ the supervisor over vcan

OPC_USER, OPC_PASSWORD = "operator", "guest-rig"
#: Guest allowances, several times the defaults. The guest's one (UML-slow)
#: CPU runs the emulator, the controller, the supervisor (its OPC UA
#: publishing alone takes ~30 % of it at the default 10 ms scan) and the
#: client; on a loaded host it stalls any of them for up to ~2 s (measured:
#: HB_SUPERVISOR gaps of 1.8 s, half the controller's periods missed, the
#: amplifier watchdog tripping and the sync error passing 10 mm). What is
#: tested is the sequence and its interlocks over vcan, not control quality.
GUEST_HEARTBEAT_TIMEOUT_S = 2.0  # supervisor: heartbeat loss (default 0.3 s)
GUEST_SUPERVISOR_TIMEOUT_S = 4.0  # controller: HB_SUPERVISOR silence (default 0.5 s)
GUEST_MAX_SAMPLE_AGE_S = 0.5  # controller: stale samples -> 0 V, FAULT (default 0.02 s)
GUEST_SCAN_S = 0.05  # supervisor scan (default 0.01 s): a fifth of its CPU
GUEST_SYNC_LIMIT_M = 0.05  # SYNC_ERROR interlock and the controller's limit (default 0.01 m)
GUEST_FOLLOWING_LIMIT_M = 0.05  # the controller's following-error limit (default 0.02 m)
GUEST_COMMAND_TIMEOUT_S = 0.2  # amplifier watchdog (default 0.015 s)


def supervised_rig_config(folder: Path, port: int, events: Path,
                          start_mm: str = START_MM) -> Path:
    """One deployment file for the three processes: an unpressurised
    emulator, a controller waiting for the supervisor, a supervisor with OPC
    UA on 127.0.0.1 and an operator account."""
    cfg = folder / "rig.toml"
    cfg.write_text(
        f"""
[emulator]
transport = "{URL}"
clock = "realtime"
pressurised = false
start_mm = {start_mm}
command_timeout_s = {GUEST_COMMAND_TIMEOUT_S}

[controller]
transport = "{URL}"
clock = "realtime"
scenario = "step"
start = "supervisor"
supervisor_timeout_s = {GUEST_SUPERVISOR_TIMEOUT_S}
# the starved guest's errors (as the supervisor's SYNC_ERROR limit below)
sync_error_max_m = {GUEST_SYNC_LIMIT_M}
following_error_max_m = {GUEST_FOLLOWING_LIMIT_M}

[timing]
max_sample_age_s = {GUEST_MAX_SAMPLE_AGE_S}
# Normal priority: under SCHED_FIFO (the default where allowed, and the guest
# runs as root) the emulator's and controller's loops take the guest's one
# CPU whenever they overrun it, and the supervisor, at normal priority,
# starved for seconds: silent to the controller, which stopped the run.
rt_priority = 0

[supervisor]
transport = "{URL}"
# the PLC scan (and its OPC UA server) keeps SCHED_FIFO 15: at normal priority
# next to the rig's loops on the guest's one CPU, OPC reads timed out
rt_priority = 15
events = "{events}"
scan_s = {GUEST_SCAN_S}
amp_enable_timeout_s = 0.5
# the sequence, not its timing, is under test: the guest's emulator loses plant
# time when its one CPU is busy, and the pumps run up late by the wall clock
pump_start_timeout_s = 10.0
pressurise_timeout_s = 20.0
stop_timeout_s = 10.0

[supervisor.interlocks]
heartbeat_timeout_s = {GUEST_HEARTBEAT_TIMEOUT_S}
sync_error_limit_m = {GUEST_SYNC_LIMIT_M}

[supervisor.opcua]
host = "127.0.0.1"
port = {port}

[[supervisor.opcua.users]]
name = "{OPC_USER}"
password = "{OPC_PASSWORD}"
"""
    )
    return cfg


class Operator:
    """An asyncua client calling the supervisor's methods and polling its state
    (as tests/integration/test_supervisor_opcua.py does, over the process)."""

    def __init__(self, client: object, idx: int) -> None:
        self.c = client
        self.idx = idx

    def node(self, path: str) -> object:
        from asyncua import ua

        return self.c.get_node(ua.NodeId(path, self.idx))  # type: ignore[attr-defined]

    async def read(self, path: str) -> object:
        return await self.node(path).read_value()  # type: ignore[attr-defined]

    async def call(self, method: str, *args: object) -> object:
        from asyncua import ua

        sup = self.node("Supervisor")
        return await sup.call_method(ua.NodeId(f"Supervisor.{method}", self.idx), *args)  # type: ignore[attr-defined]

    async def state(self) -> str:
        from bus.messages import SupervisorState

        return SupervisorState(await self.read("Supervisor.State")).name

    async def wait(self, state: str, timeout_s: float) -> float:
        """Until the state is ``state``; returns the wall time it was seen."""
        import asyncio

        deadline = time.monotonic() + timeout_s
        while (now := await self.state()) != state:
            if time.monotonic() > deadline:
                phase = await self.read("Supervisor.Phase")
                alarms = await self.read("Alarms.Active")
                raise TimeoutError(f"supervisor {now} ({phase}; alarms {alarms}), not {state}")
            await asyncio.sleep(0.05)  # the guest's one CPU runs the rig too
        return time.time()

    async def heartbeats(self, timeout_s: float) -> None:
        import asyncio

        deadline = time.monotonic() + timeout_s
        while True:
            ages = [
                await self.read(f"Timing.HeartbeatAge{p}_s") for p in ("Emulator", "Controller")
            ]
            if all(isinstance(a, float) and a < 0.5 for a in ages):
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"heartbeat ages (emulator, controller) {ages}")
            await asyncio.sleep(0.05)

    async def up_to_running(self, profile: str = "step") -> float:
        """START through the sequence; returns when RUNNING was seen."""
        assert await self.call("Start") == "starting pumps"
        await self.wait("PRESSURISED", 15)
        assert await self.call("Start") == "enabling amplifiers"
        await self.wait("READY", 5)
        assert await self.call("Start") == f"running {profile}"
        return await self.wait("RUNNING", 5)


def supervisor_states(events: Path) -> list[tuple[float, str, list[str]]]:
    """(wall time, state, alarms) of each state change in the events file."""
    out = []
    for line in events.read_text().splitlines():
        ev = json.loads(line)
        if not out or ev["state"] != out[-1][1]:
            out.append((ev["wall_s"], ev["state"], ev["alarms"]))
    return out


@pytest.mark.timeout(300)
def test_supervisor_sequence_and_heartbeat_loss_over_vcan(runtime: None, tmp_path: Path) -> None:
    """`twinrig emulator` (unpressurised), `twinrig supervisor` (OPC UA on
    127.0.0.1) and `twinrig controller` (start = "supervisor") on vcan0, an
    operator's asyncua client driving them:

    1. START x3 -> RUNNING; kill -9 the controller: ESTOP with
       HEARTBEAT_CONTROLLER within the heartbeat timeout (+ a scan + slack);
       RESET is refused until a controller is back, then OFF.
    2. START x3 -> RUNNING: the controller runs the sine profile (the rods
       move: the supervisor pressurised the rig); the profile ends -> READY;
       STOP -> OFF. The rods start at 20 mm and both parts run the sine
       (50..150 mm), so no run goes near the min end switches (1 mm): from
       near them the synchronisation loop can pull a rod into one, which the
       supervisor rightly trips on (LIMIT_MIN_AXn, seen under a loaded
       `make test`; the supervisor has no homing move).
    """
    import asyncio

    import numpy as np

    from runtime.output import read_csv

    events = tmp_path / "events.jsonl"
    port = free_port()
    # rods at 20 mm, clear of the min end switches (1 mm): the kill leaves them
    # in stroke, and no profile here drives them back towards the switch
    cfg = supervised_rig_config(tmp_path, port, events, start_mm="20.0")
    ident = table1_ident(tmp_path)

    def controller(name: str, scenario: str) -> Child:
        return Child(
            name,
            tmp_path,
            f"controller --config {cfg} --ident {ident} --scenario {scenario} "
            f"--out {tmp_path / name}".split(),
        )

    children: list[Child] = []
    try:
        # all three at once: their start-ups (seconds each here) overlap
        emu = Child("emulator", tmp_path, f"emulator --config {cfg}".split())
        sup = Child("supervisor", tmp_path, f"supervisor --config {cfg}".split())
        ctl1 = controller("controller1", "sine")
        children += [emu, sup, ctl1]
        for child in children:
            child.wait_for("READY", lambda c=child: bool(c.lines("READY")), 90)
        assert f"opc.tcp://127.0.0.1:{port}" in sup.lines("READY")[0]

        result: dict[str, float] = {}

        async def operate() -> None:
            from asyncua import Client, ua

            # the client's watchdog reads the server state every interval and
            # drops the session if the answer takes longer than that (1 s by
            # default): a starved guest takes longer now and then
            client = Client(f"opc.tcp://127.0.0.1:{port}", timeout=10, watchdog_intervall=10.0)
            client.set_user(OPC_USER)
            client.set_password(OPC_PASSWORD)
            async with client:
                op = Operator(client, await client.get_namespace_index("urn:twinrig:supervisor"))
                assert await op.state() == "OFF"
                await op.heartbeats(30)
                assert await op.call("SelectProfile", "sine") == "profile sine"

                # 1. heartbeat loss
                await op.up_to_running("sine")
                # (blocking waits in a thread: the client's loop must keep its session alive)
                await asyncio.to_thread(
                    ctl1.wait_for,
                    "the sine's start",
                    lambda: bool(ctl1.lines("controller: supervisor RUNNING", "err")),
                    10,
                )
                result["kill"] = time.time()
                await asyncio.to_thread(ctl1.kill)
                result["estop_seen"] = await op.wait("ESTOP", 10)
                assert await op.read("Alarms.Active") == ["HEARTBEAT_CONTROLLER"]
                with pytest.raises(ua.uaerrors.BadInvalidState):
                    await op.call("Reset")  # the cause is still there
                ctl2 = controller("controller2", "sine")
                children.append(ctl2)
                await asyncio.to_thread(
                    ctl2.wait_for, "READY", lambda: bool(ctl2.lines("READY")), 90
                )
                await op.heartbeats(30)
                assert await op.call("Reset") == "reset"
                await op.wait("OFF", 5)

                # 2. the profile
                assert await op.call("SelectProfile", "sine") == "profile sine"
                result["running"] = await op.up_to_running("sine")
                result["ready"] = await op.wait("READY", 40)
                assert await op.call("Stop") == "stopping"
                result["off"] = await op.wait("OFF", 10)

        try:
            asyncio.run(operate())
        except TimeoutError as exc:  # say what the supervisor saw
            said = [ln for ln in sup.err.read_text().splitlines() if "supervisor:" in ln]
            raise TimeoutError(f"{exc}; supervisor's log: {said[-6:]}") from None
        ctl2 = children[-1]
        assert ctl2.proc.wait(timeout=30) == 0, ctl2.err.read_text()[-3000:]
        for child in (sup, emu):
            child.proc.send_signal(signal.SIGTERM)
            assert child.proc.wait(timeout=20) == 0, child.err.read_text()[-3000:]
    finally:
        for child in reversed(children):
            child.kill()

    states = supervisor_states(events)
    names = [s for _, s, _ in states]
    estop = next((t, a) for t, s, a in states if s == "ESTOP")
    latency_s = estop[0] - result["kill"]
    m = json.loads((tmp_path / "controller2" / "metrics.json").read_text())
    trace = read_csv(tmp_path / "controller2" / "trace.csv")
    rise_m = float(np.nanmax(trace["y1_m"]) - np.nanmin(trace["y1_m"]))
    t = m["timing"]
    report(
        "supervisor_over_vcan",
        {
            "states": names,
            "estop_after_kill_s": round(latency_s, 3),
            "heartbeat_timeout_s": GUEST_HEARTBEAT_TIMEOUT_S,
            "estop_alarms": estop[1],
            "profile_s": round(result["ready"] - result["running"], 2),
            "stop_to_off_s": round(result["off"] - result["ready"], 2),
            "controller_ticks": t["ticks"],
            "controller_missed": t["missed_periods"],
            "controller_completed": m["completed"],
            "rod1_travel_mm": round(rise_m * 1e3, 1),
            "sync_error_max_mm": round(m["sync_error"]["max_abs_m"] * 1e3, 3),
        },
    )
    assert names == [
        "OFF", "PUMP_STARTING", "PRESSURISED", "READY", "RUNNING", "ESTOP", "OFF",
        "PUMP_STARTING", "PRESSURISED", "READY", "RUNNING", "READY", "STOPPING", "OFF",
    ]  # fmt: skip
    assert estop[1] == ["HEARTBEAT_CONTROLLER"]
    # the last heartbeat is 100 ms before the kill, more when the guest's
    # loaded CPU makes the controller miss periods (a heartbeat goes out in the
    # first period that runs after 100 ms: measured 0.19 s once); the trip
    # within a scan of the timeout; the rest is the guest's scheduling (generous)
    low = GUEST_HEARTBEAT_TIMEOUT_S - 0.3 - GUEST_SCAN_S
    assert low < latency_s < GUEST_HEARTBEAT_TIMEOUT_S + GUEST_SCAN_S + 1.5
    # the controller ran the sine for the profile's 20 s (grid periods, run or missed)
    assert t["ticks"] + t["missed_periods"] >= 0.9 * 20.0 / PERIOD_S, t
    assert rise_m > 0.02, "the rods moved: the supervisor pressurised the rig"
    assert 19.0 < result["ready"] - result["running"] < 22.0
