"""ZenohBus between two processes on loopback: 1000 frames each way, in order."""

from __future__ import annotations

import select
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from bus.zenoh_bus import CLOSE_TIMEOUT_S, FLUSHER_JOIN_S, ZenohBus
from tests.integration.runtime_helpers import free_port

pytestmark = pytest.mark.timeout(60)

ROOT = Path(__file__).resolve().parents[2]
STOP_ID = 0x7FF
#: "Shutdown does not hang": the bus's own bound plus scheduling slack (quiet,
#: a shutdown takes milliseconds; on a loaded machine Zenoh's close, seconds).
SHUTDOWN_BOUND_S = CLOSE_TIMEOUT_S + FLUSHER_JOIN_S + 1.0

# The other process: joins the channel, echoes every frame back until STOP_ID.
ECHO = r"""
import sys, time
from bus.zenoh_bus import ZenohBus
port, channel = int(sys.argv[1]), sys.argv[2]
bus = ZenohBus(channel=channel, connect=[f"tcp/127.0.0.1:{port}"])
if not bus.wait_for_peers(1, timeout=10):
    print("NOPEER", flush=True)
    sys.exit(2)
print("READY", flush=True)
n = 0
while True:
    msg = bus.recv(timeout=10)
    if msg is None:
        print("TIMEOUT", flush=True)
        sys.exit(3)
    if msg.arbitration_id == 0x7FF:
        break
    bus.send(msg)
    n += 1
t0 = time.monotonic()
bus.shutdown()
print(f"DONE {n} {time.monotonic() - t0:.3f}", flush=True)
"""




def read_line(proc: subprocess.Popen[str], timeout: float) -> str:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout)
    if not ready:
        raise TimeoutError(f"no output from child within {timeout} s")
    return proc.stdout.readline().strip()


@pytest.fixture
def echo_peer() -> Iterator[tuple[ZenohBus, subprocess.Popen[str]]]:
    port = free_port()
    bus = ZenohBus(channel="proc", listen=[f"tcp/127.0.0.1:{port}"])
    proc = subprocess.Popen(
        [sys.executable, "-c", ECHO, str(port), "proc"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert read_line(proc, 20) == "READY"
        assert bus.wait_for_peers(1, timeout=10)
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


def test_thousand_frames_round_trip_between_processes(
    echo_peer: tuple[ZenohBus, subprocess.Popen[str]],
) -> None:
    bus, proc = echo_peer
    sent = [frame(i) for i in range(1000)]
    for msg in sent:
        bus.send(msg)
    got: list[can.Message] = []
    deadline = time.monotonic() + 20
    while len(got) < len(sent) and time.monotonic() < deadline:
        msg = bus.recv(timeout=0.5)
        if msg is not None:
            got.append(msg)
    assert len(got) == len(sent), "no frame lost"
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in sent
    ], "same ids, data and order"

    # quick round-trip latency sample (informative; loose bound only)
    rtt = []
    for i in range(200):
        t0 = time.perf_counter()
        bus.send(frame(i))
        echoed = bus.recv(timeout=2)
        rtt.append(time.perf_counter() - t0)
        assert echoed is not None and echoed.data == frame(i).data
    rtt.sort()
    p50, p99 = statistics.median(rtt), rtt[int(0.99 * len(rtt)) - 1]
    print(f"\nzenoh loopback round trip: p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us")
    assert p50 < 0.02

    bus.send(can.Message(arbitration_id=STOP_ID, is_extended_id=False))
    line = read_line(proc, 10)
    assert proc.wait(timeout=10) == 0
    word, count, close_s = line.split()
    assert word == "DONE" and int(count) == 1200
    assert float(close_s) < SHUTDOWN_BOUND_S, "child shutdown did not hang"


def test_child_killed_does_not_hang_the_survivor(
    echo_peer: tuple[ZenohBus, subprocess.Popen[str]],
) -> None:
    bus, proc = echo_peer
    proc.kill()
    proc.wait(timeout=5)
    bus.send(frame(1))  # nobody listens any more: no error, no block
    assert bus.recv(timeout=0.2) is None
    t0 = time.monotonic()
    bus.shutdown()
    assert time.monotonic() - t0 < SHUTDOWN_BOUND_S
