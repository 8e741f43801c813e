"""ZenohBus in one process: delivery, ordering, own frames, filters, shutdown."""

from __future__ import annotations

import importlib.metadata
import threading
import time
from collections.abc import Callable

import can
import pytest

from bus import zenoh_bus
from bus.zenoh_bus import CLOSE_TIMEOUT_S, FLUSHER_JOIN_S, ZenohBus
from bus.zenoh_wire import frame_key, pack_frame, unpack_frame

pytestmark = pytest.mark.timeout(30)

#: "Shutdown does not hang": the bound the bus itself promises, plus scheduling
#: slack. Quiet, a shutdown takes 5-50 ms; on a loaded machine Zenoh's own close
#: has taken 2.5 s. How fast it is belongs in the bench, not here.
SHUTDOWN_BOUND_S = CLOSE_TIMEOUT_S + FLUSHER_JOIN_S + 1.0

Make = Callable[..., ZenohBus]


def pair(make: Make, port: int, channel: str = "t", **kw: object) -> tuple[ZenohBus, ZenohBus]:
    a = make(channel=channel, listen=[f"tcp/127.0.0.1:{port}"], **kw)
    b = make(channel=channel, connect=[f"tcp/127.0.0.1:{port}"], **kw)
    assert a.wait_for_peers(1, timeout=5) and b.wait_for_peers(1, timeout=5)
    return a, b


def std(arb_id: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=arb_id, is_extended_id=False, data=data)


def drain(bus: can.BusABC, n: int, timeout: float = 5.0) -> list[can.Message]:
    out: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while len(out) < n and time.monotonic() < deadline:
        msg = bus.recv(timeout=0.2)
        if msg is not None:
            out.append(msg)
    return out


def test_entry_point_registered() -> None:
    eps = importlib.metadata.entry_points(group="can.interface")
    assert {ep.name: ep.value for ep in eps}["zenoh"] == "bus.zenoh_bus:ZenohBus"


def test_can_bus_finds_plugin_by_name(port: int) -> None:
    with can.Bus(interface="zenoh", channel="ep", listen=[f"tcp/127.0.0.1:{port}"]) as bus:
        assert isinstance(bus, ZenohBus)
        assert bus.channel_name == "ep" and "127.0.0.1" in bus.channel_info


def test_thousand_frames_in_order_without_loss(make_bus: Make, port: int) -> None:
    a, b = pair(make_bus, port)
    for i in range(1000):
        a.send(std(0x020 + i % 3, i.to_bytes(2, "little")))
    got = drain(b, 1000)
    assert [int.from_bytes(m.data, "little") for m in got] == list(range(1000))
    assert [m.arbitration_id for m in got] == [0x020 + i % 3 for i in range(1000)]
    assert all(m.is_rx and m.channel == "t" and not m.is_extended_id for m in got)
    assert a.recv(timeout=0.1) is None, "a bus does not receive its own frames"
    assert a.stats.sent == 1000 and b.stats.received == 1000


def test_both_directions(make_bus: Make, port: int) -> None:
    a, b = pair(make_bus, port)
    a.send(std(0x10, b"\x01"))
    b.send(std(0x11, b"\x02"))
    assert drain(b, 1)[0].data == b"\x01"
    assert drain(a, 1)[0].data == b"\x02"


def test_receive_own_messages(make_bus: Make, port: int) -> None:
    a, b = pair(make_bus, port, receive_own_messages=True)
    a.send(std(0x123, b"xy"))
    own = a.recv(timeout=1)
    assert own is not None and own.arbitration_id == 0x123 and not own.is_rx
    other = b.recv(timeout=2)
    assert other is not None and other.data == b"xy" and other.is_rx


def test_can_filters_through_base_class(make_bus: Make, port: int) -> None:
    a = make_bus(channel="f", listen=[f"tcp/127.0.0.1:{port}"])
    b = make_bus(
        channel="f",
        connect=[f"tcp/127.0.0.1:{port}"],
        can_filters=[{"can_id": 0x030, "can_mask": 0x7F0, "extended": False}],
    )
    assert a.wait_for_peers(1, timeout=5)
    for arb_id in (0x020, 0x030, 0x031, 0x040, 0x035):
        a.send(std(arb_id))
    got = drain(b, 3)
    assert [m.arbitration_id for m in got] == [0x030, 0x031, 0x035]
    assert b.recv(timeout=0.2) is None


def test_flags_extended_remote_fd_survive(make_bus: Make, port: int) -> None:
    a, b = pair(make_bus, port)
    sent = [
        can.Message(arbitration_id=0x18FF0001, is_extended_id=True, data=b"\x01\x02"),
        can.Message(arbitration_id=0x7FF, is_extended_id=False, is_remote_frame=True, dlc=4),
        can.Message(
            arbitration_id=0x100,
            is_extended_id=False,
            is_fd=True,
            bitrate_switch=True,
            data=bytes(range(12)),
        ),
    ]
    for m in sent:
        a.send(m)
    got = drain(b, 3)
    for s, g in zip(sent, got, strict=True):
        assert s.equals(g, timestamp_delta=None, check_channel=False, check_direction=False)


def test_channels_are_isolated(make_bus: Make, port: int) -> None:
    a = make_bus(channel="one", listen=[f"tcp/127.0.0.1:{port}"])
    b = make_bus(channel="two", connect=[f"tcp/127.0.0.1:{port}"])
    c = make_bus(channel="one/sub", connect=[f"tcp/127.0.0.1:{port}"])
    time.sleep(0.3)
    a.send(std(0x1))
    assert b.recv(timeout=0.3) is None and c.recv(timeout=0.1) is None


def test_three_buses_by_loopback_rendezvous(
    make_bus: Make, port: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(zenoh_bus, "RENDEZVOUS_ENDPOINT", f"tcp/127.0.0.1:{port}")
    buses = [make_bus(channel="rv") for _ in range(3)]
    assert all(bus.wait_for_peers(2, timeout=10) for bus in buses)
    for i, bus in enumerate(buses):
        bus.send(std(0x100 + i))
    for i, bus in enumerate(buses):
        ids = sorted(m.arbitration_id for m in drain(bus, 2))
        assert ids == sorted(0x100 + j for j in range(3) if j != i)


def test_client_mode_through_a_peer(make_bus: Make, port: int) -> None:
    a = make_bus(channel="c", listen=[f"tcp/127.0.0.1:{port}"])
    b = make_bus(channel="c", mode="client", connect=[f"tcp/127.0.0.1:{port}"])
    assert b.wait_for_peers(1, timeout=5)
    b.send(std(0x42, b"c"))
    got = a.recv(timeout=2)
    assert got is not None and got.data == b"c"


def test_port_in_use_is_a_one_line_init_error(make_bus: Make, port: int) -> None:
    make_bus(channel="p", listen=[f"tcp/127.0.0.1:{port}"])
    with pytest.raises(can.CanInitializationError) as info:
        ZenohBus(channel="p", listen=[f"tcp/127.0.0.1:{port}"])
    text = str(info.value)
    assert "Address already in use" in text and "\n" not in text and ".rs:" not in text


def test_client_without_router_fails_fast(port: int) -> None:
    t0 = time.monotonic()
    with pytest.raises(can.CanInitializationError, match="Unable to connect"):
        ZenohBus(channel="x", mode="client", connect=[f"tcp/127.0.0.1:{port}"])
    assert time.monotonic() - t0 < 5


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"channel": "a/*"}, "wildcards"),
        ({"mode": "router"}, "peer"),
        ({"mode": "client", "listen": ["tcp/127.0.0.1:1"]}, "does not listen"),
        ({"listen": ["127.0.0.1:7450"]}, "tcp/"),
    ],
)
def test_constructor_validation(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ZenohBus(**kw)  # type: ignore[arg-type]


def test_send_rejects_out_of_range(make_bus: Make, port: int) -> None:
    a = make_bus(channel="r", listen=[f"tcp/127.0.0.1:{port}"])
    with pytest.raises(can.CanOperationError):
        a.send(can.Message(arbitration_id=0x800, is_extended_id=False, check=False))


def test_shutdown_is_idempotent_fast_and_final(make_bus: Make, port: int) -> None:
    a, b = pair(make_bus, port)
    for i in range(100):
        a.send(std(0x1, bytes([i])))
    t0 = time.monotonic()
    b.shutdown()  # frames still queued, subscriber still fed
    b.shutdown()
    a.shutdown()
    assert time.monotonic() - t0 < SHUTDOWN_BOUND_S
    with pytest.raises(can.CanOperationError):
        b.recv(timeout=0)
    with pytest.raises(can.CanOperationError):
        a.send(std(0x1))


def test_shutdown_wakes_a_blocked_reader(make_bus: Make, port: int) -> None:
    a = make_bus(channel="w", listen=[f"tcp/127.0.0.1:{port}"])
    errors: list[BaseException] = []

    def reader() -> None:
        try:
            a.recv(timeout=None)
        except can.CanOperationError as exc:
            errors.append(exc)

    t = threading.Thread(target=reader)
    t.start()
    time.sleep(0.1)
    a.shutdown()
    t.join(timeout=2)
    assert not t.is_alive() and len(errors) == 1


def test_shutdown_while_peer_floods(make_bus: Make, port: int) -> None:
    a, b = pair(make_bus, port)
    stop = threading.Event()

    def flood() -> None:
        i = 0
        while not stop.is_set():
            try:
                a.send(std(0x2, (i % 65536).to_bytes(2, "little")))
            except can.CanOperationError:
                return
            i += 1

    t = threading.Thread(target=flood)
    t.start()
    time.sleep(0.2)
    t0 = time.monotonic()
    b.shutdown()
    assert time.monotonic() - t0 < SHUTDOWN_BOUND_S
    stop.set()
    t.join(timeout=2)
    a.shutdown()
    assert not t.is_alive()


def test_bounded_queue_drops_oldest(make_bus: Make, port: int) -> None:
    a = make_bus(channel="q", listen=[f"tcp/127.0.0.1:{port}"])
    b = make_bus(channel="q", connect=[f"tcp/127.0.0.1:{port}"], rx_queue_size=10)
    assert a.wait_for_peers(1, timeout=5)
    for i in range(50):
        a.send(std(0x3, bytes([i])))
    deadline = time.monotonic() + 3
    while b.stats.received < 50 and time.monotonic() < deadline:
        time.sleep(0.01)
    got = drain(b, 10, timeout=1)
    assert [m.data[0] for m in got] == list(range(40, 50))
    assert b.stats.rx_overruns == 40
    for i in range(20):  # fill the queue again: shutdown must still work
        a.send(std(0x3, bytes([i])))
    time.sleep(0.2)
    b.shutdown()
    with pytest.raises(can.CanOperationError):
        b.recv(timeout=0)


def test_wire_format_round_trip() -> None:
    msg = can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x00\xff", dlc=2)
    payload = pack_frame(msg, 12.25)
    assert len(payload) == 15 + 2
    back = unpack_frame(payload, "ch")
    assert back.timestamp == 12.25 and back.channel == "ch"
    assert back.equals(msg, timestamp_delta=None, check_channel=False)
    assert frame_key("tw", 0x20, False) == "tw/020"
    assert frame_key("tw", 0x20, True) == "tw/00000020"


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\x01" * 14,
        b"\x02" + bytes(14),  # wire version 2
        pack_frame(std(0x1), 0.0)[:14],
        bytes.fromhex("01" + "00" * 8 + "00080000" + "00" + "00"),  # 11-bit id 0x800
        pack_frame(std(0x1, bytes(8)), 0.0) + b"\x00",  # 9 data bytes, not FD
    ],
)
def test_wire_format_rejects_garbage(payload: bytes) -> None:
    with pytest.raises(ValueError):
        unpack_frame(payload)


def test_garbage_on_the_channel_is_counted_not_raised(make_bus: Make, port: int) -> None:
    import zenoh

    b = make_bus(channel="g", listen=[f"tcp/127.0.0.1:{port}"])
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", "[]")
    cfg.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    session = zenoh.open(cfg)
    try:
        pub = session.declare_publisher("g/020")
        deadline = time.monotonic() + 5
        while not pub.matching_status and time.monotonic() < deadline:
            time.sleep(0.01)
        pub.put(b"garbage")
        pub.put(pack_frame(std(0x20, b"ok"), 0.0))
        got = b.recv(timeout=2)
        assert got is not None and got.data == b"ok"
        assert b.stats.rx_malformed == 1
        pub.undeclare()
    finally:
        session.close()


def test_process_exits_even_if_bus_never_shut_down(port: int) -> None:
    import subprocess
    import sys

    script = (
        "import can\n"
        "from bus.zenoh_bus import ZenohBus\n"
        f"a = ZenohBus(channel='x', listen=['tcp/127.0.0.1:{port}'])\n"
        f"b = ZenohBus(channel='x', connect=['tcp/127.0.0.1:{port}'])\n"
        "assert b.wait_for_peers(1, timeout=5)\n"
        "for i in range(100): a.send(can.Message(arbitration_id=1, is_extended_id=False))\n"
        "print('bye', flush=True)\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=20
    )
    assert done.returncode == 0 and "bye" in done.stdout, done.stderr
