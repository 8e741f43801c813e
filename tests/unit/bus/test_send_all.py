"""bus.send.send_all / send_now: a period's burst as one Zenoh message, in order,
and the fault wrapper still acting on every frame of it when it has send rules."""

from __future__ import annotations

import can
import pytest

from bus.faults import Delay, FaultConfig, FaultyBus
from bus.send import send_all, send_now
from tests.unit.bus.conftest import free_port
from tests.unit.bus.test_zenoh_bus import Make, drain, pair, std

pytestmark = pytest.mark.timeout(60)


def test_a_burst_is_one_put_and_arrives_in_order(make_bus: Make) -> None:
    a, b = pair(make_bus, free_port(), batch=False)  # frame by frame otherwise
    before = a.stats.tx_puts
    send_all(a, [std(0x10 + i, bytes([i])) for i in range(4)])
    assert a.stats.tx_puts - before == 1
    got = drain(b, 4)
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (0x10 + i, bytes([i])) for i in range(4)]


def test_send_now_publishes_a_queued_burst_before_any_recv(make_bus: Make) -> None:
    a, b = pair(make_bus, free_port())  # batching: sends wait for the next recv
    a.send(std(0x20, b"\x01"))
    a.send(std(0x21, b"\x02"))
    assert a.stats.tx_puts == 0
    send_now(a)
    assert a.stats.tx_puts == 1
    assert [m.arbitration_id for m in drain(b, 2)] == [0x20, 0x21]


def test_plain_buses_send_frame_by_frame() -> None:
    tx = can.Bus(interface="virtual", channel="send_all_plain")
    rx = can.Bus(interface="virtual", channel="send_all_plain")
    try:
        send_all(tx, [std(0x30), std(0x31), std(0x32)])
        send_now(tx)  # no queue: nothing to do, no error
        assert [rx.recv(1).arbitration_id for _ in range(3)] == [0x30, 0x31, 0x32]
    finally:
        tx.shutdown()
        rx.shutdown()


def test_faulty_bus_passes_a_burst_through_only_without_send_rules(make_bus: Make) -> None:
    a, b = pair(make_bus, free_port(), batch=False)
    clean = FaultyBus(a, FaultConfig())
    before = a.stats.tx_puts
    send_all(clean, [std(0x40), std(0x41)])
    assert a.stats.tx_puts - before == 1
    assert len(drain(b, 2)) == 2
    # a send rule on one id: every frame goes through the rules (the delayed one later)
    now = [0.0]
    delayed = FaultyBus(a, FaultConfig(rules=(Delay(direction="send", ids={0x42},
                                                    delay_s=1.0),)), clock=lambda: now[0])
    send_all(delayed, [std(0x42), std(0x43)])
    assert [m.arbitration_id for m in drain(b, 1, timeout=1.0)] == [0x43]
    now[0] = 2.0
    delayed.flush()  # due now: out
    assert [m.arbitration_id for m in drain(b, 1)] == [0x42]
