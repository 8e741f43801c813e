"""Transport URLs, open_bus and the recorder."""

from __future__ import annotations

import os
import time
from pathlib import Path

import can
import pytest

from bus.codec import Codec
from bus.messages import AdcSample, DacCommand, from_message
from bus.transport import BusSpec, open_bus, open_recorder, parse_bus_url, replay
from bus.zenoh_bus import ZenohBus

pytestmark = pytest.mark.timeout(30)


@pytest.mark.parametrize(
    ("url", "spec"),
    [
        ("zenoh", BusSpec("zenoh", "twinrig", {})),
        ("zenoh:rig1", BusSpec("zenoh", "rig1", {})),
        ("zenoh:lab/rig1", BusSpec("zenoh", "lab/rig1", {})),
        (
            "zenoh:rig?listen=tcp/127.0.0.1:7450",
            BusSpec("zenoh", "rig", {"listen": ["tcp/127.0.0.1:7450"]}),
        ),
        (
            "zenoh?connect=tcp/127.0.0.1:7450,tcp/127.0.0.1:7451&connect=tcp/127.0.0.1:7452",
            BusSpec(
                "zenoh",
                "twinrig",
                {"connect": ["tcp/127.0.0.1:7450", "tcp/127.0.0.1:7451", "tcp/127.0.0.1:7452"]},
            ),
        ),
        (
            "zenoh:rig?mode=client&connect=tcp/127.0.0.1:7447",
            BusSpec("zenoh", "rig", {"mode": "client", "connect": ["tcp/127.0.0.1:7447"]}),
        ),
        (
            "zenoh:rig?mode=client&connect=tcp/10.0.0.1:7447&auth=/etc/twinrig/zenoh.auth",
            BusSpec("zenoh", "rig", {"mode": "client", "connect": ["tcp/10.0.0.1:7447"],
                                     "auth": "/etc/twinrig/zenoh.auth"}),
        ),
        (
            "zenoh:rig?mode=client&connect=tls/10.0.0.1:7447&tls_ca=/etc/twinrig/ca.pem",
            BusSpec("zenoh", "rig", {"mode": "client", "connect": ["tls/10.0.0.1:7447"],
                                     "tls_ca": "/etc/twinrig/ca.pem"}),
        ),
        (
            "zenoh:rig?mode=client&connect=tls/10.0.0.1:7447&tls_ca=/ca.pem&tls_cert=/c.pem"
            "&tls_key=/c.key",
            BusSpec("zenoh", "rig", {"mode": "client", "connect": ["tls/10.0.0.1:7447"],
                                     "tls_ca": "/ca.pem", "tls_cert": "/c.pem",
                                     "tls_key": "/c.key"}),
        ),
        ("socketcan:vcan0", BusSpec("socketcan", "vcan0")),
        ("socketcan:can0", BusSpec("socketcan", "can0")),
        ("virtual", BusSpec("virtual", "twinrig")),
        ("virtual:test-1", BusSpec("virtual", "test-1")),
        ("  ZENOH:rig  ", BusSpec("zenoh", "rig", {})),
    ],
)
def test_parse(url: str, spec: BusSpec) -> None:
    assert parse_bus_url(url) == spec


@pytest.mark.parametrize(
    ("url", "why"),
    [
        ("", "empty transport"),
        ("udp_multicast", "unknown transport 'udp_multicast'"),
        ("pcan:PCAN_USBBUS1", "unknown transport 'pcan'"),
        ("socketcan", "interface name"),
        ("socketcan:", "interface name"),
        ("socketcan:this-name-is-too-long0", "interface name"),
        ("socketcan:vcan0?x=1", "no parameters"),
        ("virtual:a?b=c", "no parameters"),
        ("zenoh:a*b", "bad channel"),
        ("zenoh:rig?listen=", "empty zenoh parameter"),
        ("zenoh:rig?port=7450", "unknown or empty zenoh parameter 'port=7450'"),
        ("zenoh:rig?mode=router", "mode must be peer or client"),
        ("zenoh:rig?listen=127.0.0.1:7450", "tcp/127.0.0.1:7450"),
    ],
)
def test_parse_errors_are_one_line_and_list_valid_forms(url: str, why: str) -> None:
    with pytest.raises(ValueError) as info:
        parse_bus_url(url)
    text = str(info.value)
    assert why in text and "\n" not in text
    assert "socketcan:<ifname>" in text and "virtual:<channel>" in text


def test_open_virtual_with_overrides() -> None:
    with open_bus("virtual:t-open", receive_own_messages=True) as bus:
        bus.send(can.Message(arbitration_id=0x10, is_extended_id=False))
        assert bus.recv(timeout=1) is not None


def test_open_zenoh(port: int) -> None:
    with open_bus(f"zenoh:t-open?listen=tcp/127.0.0.1:{port}") as a:
        assert isinstance(a, ZenohBus) and a.channel_name == "t-open"
        with open_bus(f"zenoh:t-open?connect=tcp/127.0.0.1:{port}") as b:
            assert isinstance(b, ZenohBus) and b.wait_for_peers(1, timeout=5)
            b.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=b"z"))
            got = a.recv(timeout=2)
            assert got is not None and got.data == b"z"


@pytest.mark.skipif(os.path.exists("/sys/class/net/vcan0"), reason="vcan0 exists here")
def test_socketcan_without_interface_is_a_clear_init_error() -> None:
    with pytest.raises(can.CanInitializationError) as info:
        open_bus("socketcan:vcan0")
    assert str(info.value).startswith("socketcan:vcan0: ")


@pytest.mark.skipif(not os.path.exists("/sys/class/net/vcan0"), reason="no vcan0 on this machine")
def test_socketcan_vcan0_exchange() -> None:
    with open_bus("socketcan:vcan0") as a, open_bus("socketcan:vcan0") as b:
        a.send(can.Message(arbitration_id=0x20, is_extended_id=False, data=b"v"))
        got = b.recv(timeout=2)
        assert got is not None and got.data == b"v"


def _traffic(codec: Codec) -> list[can.Message]:
    frames = []
    for k in range(20):
        frames.append(DacCommand(1, 1000 * k, k, k).to_message(codec))
        frames.append(AdcSample(2, 200 * k, 4095 - k, k, k).to_message(codec))
    return frames


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_recorder_flushes_within_100ms_and_replays(tmp_path: Path, suffix: str) -> None:
    codec = Codec()
    path = tmp_path / f"run{suffix}"
    header = 0
    with (
        can.Bus(interface="virtual", channel="rec-" + suffix) as tx,
        can.Bus(interface="virtual", channel="rec-" + suffix) as rx,
    ):
        recorder = open_recorder(path, bus=rx)
        header = path.stat().st_size
        sent = _traffic(codec)
        for m in sent:
            tx.send(m)
        time.sleep(0.25)  # > 100 ms flush bound + notifier poll
        assert recorder.frames == len(sent)
        assert path.stat().st_size > header, "frames reached the file before stop()"
        recorder.stop()
        recorder.stop()  # idempotent
    with (
        can.Bus(interface="virtual", channel="replay-" + suffix) as src,
        can.Bus(interface="virtual", channel="replay-" + suffix) as dst,
    ):
        assert replay(path, src, realtime=False) == len(sent)
        back = [dst.recv(timeout=1) for _ in sent]
    assert [from_message(codec, m) for m in back if m] == [from_message(codec, m) for m in sent]


def test_recorder_rejects_slow_flush(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="flush_interval_s"):
        open_recorder(tmp_path / "x.log", flush_interval_s=1.0)


def test_open_bus_wraps_any_transport_in_the_fault_injector() -> None:
    from bus.faults import BurstLoss, FaultConfig, FaultyBus

    clock = [0.0]
    cfg = FaultConfig(rules=(BurstLoss(loss_good=1.0, t0_s=1.0, t1_s=2.0),))
    rx = open_bus("virtual:open-bus-faults", faults=cfg, fault_clock=lambda: clock[0])
    tx = open_bus("virtual:open-bus-faults")
    try:
        assert isinstance(rx, FaultyBus)
        got = []
        for t in (0.5, 1.5, 2.5):  # the middle frame falls in the loss window
            clock[0] = t
            tx.send(can.Message(arbitration_id=0x20, is_extended_id=False, data=[int(t * 10)]))
            msg = rx.recv(timeout=0.5)
            got.append(None if msg is None else msg.data[0])
        assert got == [5, None, 25] and rx.counts.burst_lost == 1
    finally:
        rx.shutdown()
        tx.shutdown()
