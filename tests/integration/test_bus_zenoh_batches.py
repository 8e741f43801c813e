"""ZenohBus batches between two processes: every frame, in order, ids, flags and data intact.

The sender (a child process) uses every way a burst leaves the bus: the
lockstep pattern (sends, then ``recv``), ``send_many``, the linger timer (a
burst nobody receives after; the bus then sends frame by frame), a burst
longer than ``MAX_BATCH``, and plain ``can.Bus(interface="zenoh")`` sends.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from bus.zenoh_bus import MAX_BATCH, ZenohBus
from bus.zenoh_wire import pack_batch, pack_frame, unpack_batch
from tests.integration.runtime_helpers import free_port

pytestmark = pytest.mark.timeout(60)

ROOT = Path(__file__).resolve().parents[2]

SENDER = r"""
import json, sys, time
import can
from bus.zenoh_bus import ZenohBus
port = int(sys.argv[1])
bus = can.Bus(interface="zenoh", channel="batches", connect=[f"tcp/127.0.0.1:{port}"])
assert isinstance(bus, ZenohBus) and bus.wait_for_peers(1, timeout=10)
time.sleep(0.2)
n = 0
def frame(arb, ext=False, fd=False, size=8):
    global n
    n += 1
    data = bytes([(n + i) & 0xFF for i in range(size)])
    return can.Message(arbitration_id=arb, is_extended_id=ext, is_fd=fd, data=data,
                       bitrate_switch=fd)
for period in range(50):                           # lockstep: a burst, then recv
    for arb in (0x010, 0x020, 0x021):
        bus.send(frame(arb))
    bus.recv(timeout=0.001)
bus.send_many([frame(0x030), frame(0x18FF0001, ext=True), frame(0x031, fd=True, size=64)])
for _ in range(40):                                # more than MAX_BATCH in one burst
    bus.send(frame(0x040, size=n % 9))
bus.recv(timeout=0)
mode_before = bus._batching
for arb in (0x050, 0x051, 0x052):                  # nobody receives: the linger sends it
    bus.send(frame(arb))
time.sleep(0.05)
for i in range(20):                                # now frame by frame
    bus.send(frame(0x060 + i % 4))
    time.sleep(0.002)
st = bus.stats
print(json.dumps({"sent": st.sent, "puts": st.tx_puts, "batches": st.tx_batches,
                  "linger": st.tx_linger_flushes, "batching_before": mode_before,
                  "batching_after": bus._batching}), flush=True)
bus.recv(timeout=1.0)                              # until the receiver says it has all
bus.shutdown()
"""


def _expected() -> list[tuple[int, bool, bool, bytes]]:
    out: list[tuple[int, bool, bool, bytes]] = []
    n = 0

    def add(arb: int, ext: bool = False, fd: bool = False, size: int = 8) -> None:
        nonlocal n
        n += 1
        out.append((arb, ext, fd, bytes([(n + i) & 0xFF for i in range(size)])))

    for _ in range(50):
        for arb in (0x010, 0x020, 0x021):
            add(arb)
    add(0x030)
    add(0x18FF0001, ext=True)
    add(0x031, fd=True, size=64)
    for _ in range(40):
        add(0x040, size=n % 9)  # n before the frame is counted, as in the sender
    for arb in (0x050, 0x051, 0x052):
        add(arb)
    for i in range(20):
        add(0x060 + i % 4)
    return out


def test_batches_across_processes_keep_order_ids_flags_data() -> None:
    port = free_port()
    rx = ZenohBus(channel="batches", listen=[f"tcp/127.0.0.1:{port}"])
    proc = subprocess.Popen([sys.executable, "-c", SENDER, str(port)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        want = _expected()
        got: list[can.Message] = []
        deadline = time.monotonic() + 30
        while len(got) < len(want) and time.monotonic() < deadline:
            msg = rx.recv(timeout=0.5)
            if msg is not None:
                got.append(msg)
        rx.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))  # done
        assert proc.stdout is not None
        report = json.loads(proc.stdout.readline())
        assert proc.wait(timeout=20) == 0, proc.stderr.read() if proc.stderr else ""
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
        rx.shutdown()
    assert [(m.arbitration_id, m.is_extended_id, m.is_fd, bytes(m.data)) for m in got] == want
    assert all(m.is_rx and m.dlc == len(m.data) for m in got if not m.is_fd)
    assert report["sent"] == len(want)
    # 50 lockstep bursts + send_many + 2 chunks of the long burst + the lingered burst
    assert report["batches"] >= 50 + 1 + 2 + 1
    assert report["linger"] == 1, "the burst nobody received after went out by the timer"
    assert report["batching_before"] and not report["batching_after"]
    assert report["puts"] <= report["batches"] + 1 + 20 + 2


def test_batch_wire_format_round_trip_and_garbage() -> None:
    msgs = [can.Message(arbitration_id=0x10 + i, is_extended_id=False, data=bytes([i] * i))
            for i in range(5)]
    payload = pack_batch([pack_frame(m, 1.5) for m in msgs])
    back = unpack_batch(payload, "ch")
    assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in back] == [
        (m.arbitration_id, bytes(m.data), 1.5) for m in msgs]
    for bad in (b"", b"\x02", b"\x02\x01" + bytes([15]) + pack_frame(msgs[0], 0.0),
                payload[:-1], payload + b"\x00", b"\x01" + payload[1:],
                b"\x02\x02\x05" + bytes(5) + b"\x00"):
        with pytest.raises(ValueError):
            unpack_batch(bad)
    with pytest.raises(ValueError):
        pack_batch([pack_frame(msgs[0], 0.0)])
    assert MAX_BATCH < 256
