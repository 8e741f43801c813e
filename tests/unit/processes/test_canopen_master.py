"""The controller's CANopen master against a rig double of the test's own
(``canopen_double``: canopen's LocalNode and python-can on a virtual bus)."""

from __future__ import annotations

import csv
import io as io_module
import itertools
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from controller.process.canopen_master import (
    CW_ACTIVE,
    CW_DISABLED,
    CanopenIO,
    CanopenMaster,
    MasterSettings,
    setpoint_code,
)
from runtime.common import RuntimeFailure
from tests.unit.processes.canopen_double import ACTIVE, DISABLED, IDS, RigDouble

pytestmark = pytest.mark.timeout(30)


class Clock:
    """The master's monotonic clock, moved by the test (heartbeat timeouts)."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _master(channel: str, clock: Clock | None = None, **kw: object
            ) -> tuple[CanopenIO, CanopenMaster, can.BusABC]:
    bus = can.Bus(interface="virtual", channel=channel)
    settings = MasterSettings(nodes=IDS, boot_timeout_s=1.0, **kw)  # type: ignore[arg-type]
    io = CanopenIO(settings, bus, clock=clock or time.monotonic)
    return io, CanopenMaster(io), bus


@pytest.fixture
def channel() -> str:
    return f"canopen-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def rig(channel: str) -> Iterator[RigDouble]:
    r = RigDouble(channel)
    yield r
    r.close()


@pytest.fixture
def started(rig: RigDouble, channel: str) -> Iterator[tuple[CanopenIO, CanopenMaster, can.BusABC]]:
    io, master, bus = _master(channel)
    master.start()
    yield io, master, bus
    bus.shutdown()


def _wait(pred: object, timeout: float = 2.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():  # type: ignore[operator]
            return True
        time.sleep(0.005)
    return False


def test_start_configures_every_node_by_sdo(rig: RigDouble, started: tuple) -> None:
    io, _, _ = started
    for role, node in rig.nodes.items():
        nid = IDS[role]
        assert node.sdo[0x1017].raw == 50, role  # heartbeat producer
        assert node.sdo[0x1800][2].raw == 1, role  # TPDO1 synchronous, every SYNC
        assert node.sdo[0x1800][1].raw & 0x7FF == 0x180 + nid
        assert node.sdo[0x1007].raw == 4000
        assert node.sdo[0x1006].raw == 5000
    valve = rig.nodes["valve_ax1"].sdo
    assert [valve[0x1A00][i].raw for i in (0, 1, 2)] == [2, 0x60410010, 0x63010110]
    assert [valve[0x1600][i].raw for i in (1, 2)] == [0x60400010, 0x63000110]
    assert rig.nodes["encoder_ax2"].sdo[0x1A00][1].raw == 0x60040020
    io_node = rig.nodes["io"].sdo  # two TPDOs: six inputs and two bytes of DI
    assert io_node[0x1801][1].raw == 0x280 + 0x30 and io_node[0x1A01][0].raw == 4
    assert io_node[0x1801][2].raw == 1
    # the CiA 408 enable sequence ran, each step checked: both valves active ...
    assert rig.status(1) == rig.status(2) == 0x7 | 0x8 | ACTIVE << 8
    # ... and every node still pre-operational: NMT start comes with the first SYNC
    assert {rig.nmt_state(r) for r in rig.nodes} == {"PRE-OPERATIONAL"}
    assert io.resolution_m == pytest.approx(1e-6)  # 0x6005 sub 1 read: 1000 nm


def test_a_period_syncs_reads_tpdos_and_writes_rpdos(rig: RigDouble, started: tuple) -> None:
    io, _, bus = started
    io.cycle_start(bus, 0.5)
    assert {rig.nmt_state(r) for r in rig.nodes} == {"OPERATIONAL"}
    assert io.answered()
    assert io.position(1).value == pytest.approx(0.05, abs=1e-6)
    assert io.position(2).value == pytest.approx(0.06, abs=1e-6)
    assert io.pressure("p2_ax2") == pytest.approx(6000 / 0x7FFF * 10e6)  # 0x2401.6: 10 MPa
    assert io.pressure("p1_ax1") == pytest.approx(2000 / 0x7FFF * 10e6)
    io.driving = True
    for m in io.command_messages(5.0, -2.5, 0):
        bus.send(m)
    assert _wait(lambda: len(rig.rpdos) == 2)
    assert sorted(rig.rpdos) == [(0x11, CW_ACTIVE, 8192), (0x12, CW_ACTIVE, -4096)]
    io.cycle_start(bus, 0.5)  # the double moves the rods 10 mm/s per volt over 5 ms
    assert io.position(1).value == pytest.approx(0.05 + 5.0 * 0.01 * 0.005, abs=1e-6)
    assert io.position(2).value == pytest.approx(0.06 - 2.5 * 0.01 * 0.005, abs=1e-6)
    assert io.fault is None  # (the window on a wall clock: test_rpdo_after_the_window...)
    assert io.summary()["nodes"]["valve_ax1"]["device_state"] == "DEVICE_MODE_ACTIVE"


def test_setpoint_scale() -> None:
    assert [setpoint_code(v) for v in (10.0, -10.0, 12.0, 0.0, 5.0, float("nan"))] == [
        16384, -16384, 16384, 0, 8192, 0]


def test_a_node_missing_at_boot_is_named(channel: str) -> None:
    rig = RigDouble(channel, absent=("encoder_ax2",))
    try:
        _, master, bus = _master(channel)
        t0 = time.monotonic()
        with pytest.raises(RuntimeFailure, match=r"no boot-up from node 0x22 \(encoder_ax2\)"):
            master.start()
        assert 0.9 < time.monotonic() - t0 < 2.5
        bus.shutdown()
    finally:
        rig.close()


def test_identity_against_the_eds(channel: str) -> None:
    rig = RigDouble(channel, product_override={"valve_ax2": 0x999})
    try:
        _, master, bus = _master(channel)
        with pytest.raises(RuntimeFailure, match=r"node 0x12 \(valve_ax2\): identity product "
                                                 r"code 0x999, its EDS says 0x408"):
            master.start()
        bus.shutdown()
    finally:
        rig.close()


def test_emcy_latches_a_fault_with_node_and_code(rig: RigDouble, started: tuple) -> None:
    io, _, bus = started
    io.cycle_start(bus, 0.5)
    rig.emcy("valve_ax2", 0x8250)
    assert _wait(lambda: (io.cycle_start(bus, 0.5), io.fault)[1] is not None)
    assert io.fault == "node 0x12 (valve_ax2): EMCY 0x8250 (error register 0x01)"
    assert io.summary()["fault"]["code"] == 0x8250
    rig.emcy("valve_ax2", 0x0000)  # the device's error reset does not clear the latch
    io.cycle_start(bus, 0.5)
    assert io.fault is not None
    io.driving = True
    for m in io.command_messages(5.0, 5.0, 0):  # latched: disable, setpoint 0
        bus.send(m)
    assert _wait(lambda: len(rig.rpdos) == 2)
    assert sorted(rig.rpdos) == [(0x11, CW_DISABLED, 0), (0x12, CW_DISABLED, 0)]


def test_heartbeat_loss_after_its_timeout(rig: RigDouble, channel: str) -> None:
    clock = Clock()
    io, master, bus = _master(channel, clock)
    master.start()
    io.cycle_start(bus, 0.5)
    for _ in range(3):  # heartbeats every 50 ms: the consumer is content
        time.sleep(0.06)
        clock.t += 0.06
        io.cycle_start(bus, 0.5)
        io.check_heartbeats()
    assert io.fault is None
    rig.silence("valve_ax1")
    for _ in range(2):
        time.sleep(0.06)
        clock.t += 0.06
        io.cycle_start(bus, 0.5)
        io.check_heartbeats()
    assert io.fault is None  # 120 ms: within 150 ms
    time.sleep(0.06)
    clock.t += 0.06
    io.cycle_start(bus, 0.5)
    io.check_heartbeats()
    assert io.fault is not None and io.fault.startswith(
        "node 0x11 (valve_ax1): heartbeat lost (")
    bus.shutdown()


def test_rpdo_after_the_window_is_counted(rig: RigDouble, channel: str) -> None:
    clock = Clock()
    io, master, bus = _master(channel, clock)
    master.start()
    io.cycle_start(bus, 0.5)
    io.command_messages(0.0, 0.0, 0)
    clock.t += 0.0039
    io.command_messages(0.0, 0.0, 0)
    assert io.late_rpdos == 0
    clock.t += 0.0002  # 4.1 ms after the SYNC, window 4 ms
    io.command_messages(0.0, 0.0, 0)
    assert io.late_rpdos == 1
    assert io.summary()["rpdo_delay_max_s"] == pytest.approx(0.0041)
    bus.shutdown()


def test_a_reboot_during_the_run_is_a_fault(rig: RigDouble, started: tuple) -> None:
    io, _, bus = started
    io.cycle_start(bus, 0.5)
    rig.nodes["encoder_ax1"].nmt.send_command(0x82)  # boot-up: it restarted
    assert _wait(lambda: (io.cycle_start(bus, 0.1), io.fault)[1] is not None)
    assert io.fault == "node 0x21 (encoder_ax1): boot-up (it restarted) during the run"


def test_stop_disables_and_leaves_operational(rig: RigDouble, started: tuple) -> None:
    io, master, bus = started
    io.driving = True
    io.cycle_start(bus, 0.5)
    for m in io.command_messages(3.0, 3.0, 0):
        bus.send(m)
    master.stop()
    assert _wait(lambda: rig.nmt_state("io") == "PRE-OPERATIONAL")
    assert rig.axes[1].state == rig.axes[2].state == DISABLED
    assert rig.axes[1].setpoint == 0


# ------------------------------------------------------------ the controller process


def _serve(tmp_path: Path, channel: str, **over: object) -> tuple[dict, str]:
    from controller.process.driver import serve
    from paper.arx import TABLE1_G1, TABLE1_G2
    from runtime.config import load_config

    cfg = load_config(None, {"canopen.enabled": True, "controller.clock": "lockstep",
                             "controller.transport": f"virtual:{channel}",
                             "controller.scenario": "step", "controller.duration_s": 0.25,
                             "controller.plots": False, "controller.out": str(tmp_path),
                             "controller.approach_tolerance_m": 0.1,  # no approach,
                             "controller.following_error_max_m": 0.19,  # and the double's
                             "controller.sync_error_max_m": 0.19,  # toy rods not limits
                             "controller.theta1": list(TABLE1_G1),
                             "controller.theta2": list(TABLE1_G2), **over})
    log, out = io_module.StringIO(), io_module.StringIO()
    m = serve(cfg, out=out, log=log)
    return m, log.getvalue()


def test_the_controller_drives_the_network_one_sync_per_period(
        rig: RigDouble, channel: str, tmp_path: Path) -> None:
    m, log = _serve(tmp_path, channel)
    assert m["completed"] is True, log
    n = m["timing"]["ticks"]
    assert n == 50
    co = m["canopen"]
    assert co["syncs"] == n and rig.syncs >= n  # (+ the stop's SYNCs)
    assert co["late_rpdos"] == 0 and co["fault"] is None and co["missing_tpdos"] == 0
    # every period's RPDO pair went out between its SYNC and the next
    frames = [f.arbitration_id for f in rig.frames]
    syncs = [i for i, fid in enumerate(frames) if fid == 0x080]
    assert frames[syncs[0] - 1] == 0x000  # NMT start right before the first SYNC
    for a, b in itertools.pairwise(syncs[:n]):
        between = frames[a + 1:b]
        assert between.count(0x211) == 1 and between.count(0x212) == 1, between
    # the trace has the encoders' positions: the double's rods at 50 / 60 mm moved
    with open(tmp_path / "trace.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == n
    assert float(rows[0]["y1_m"]) == pytest.approx(0.05, abs=2e-6)
    assert float(rows[0]["y2_m"]) == pytest.approx(0.06, abs=2e-6)
    assert rig.rpdos[0][1] == CW_ACTIVE
    assert _wait(lambda: rig.nmt_state("valve_ax1") == "PRE-OPERATIONAL")  # the stop
    assert _wait(lambda: rig.axes[1].state == rig.axes[2].state == DISABLED)


def test_an_emcy_mid_run_is_a_latched_device_fault(
        rig: RigDouble, channel: str, tmp_path: Path) -> None:
    import threading

    def fire() -> None:
        _wait(lambda: rig.syncs >= 20, 10.0)
        rig.emcy("valve_ax1", 0x8250)

    t = threading.Thread(target=fire)
    t.start()
    m, log = _serve(tmp_path, channel, **{"controller.duration_s": 1.0})
    t.join()
    from controller.process.session import FAULT_DEVICE

    assert m["completed"] is False
    assert m["fault_bits"] & FAULT_DEVICE
    assert m["fault"]["detail"] == ["node 0x11 (valve_ax1): EMCY 0x8250 (error register 0x01)"]
    assert m["canopen"]["fault"]["code"] == 0x8250
    assert "canopen: node 0x11 (valve_ax1): EMCY 0x8250" in log
    last = [r for r in rig.rpdos if r[0] == 0x11][-1]
    assert last[1:] == (CW_DISABLED, 0)


def test_a_missing_node_is_one_line_and_no_run(channel: str, tmp_path: Path) -> None:
    rig = RigDouble(channel, absent=("valve_ax2",))
    try:
        with pytest.raises(RuntimeFailure, match=r"^canopen: no boot-up from node 0x12 "
                                                 r"\(valve_ax2\) within 0.5 s"):
            _serve(tmp_path, channel, **{"canopen.boot_timeout_s": 0.5})
    finally:
        rig.close()
    assert rig.syncs == 0


def test_a_lost_sync_is_sent_again_in_lockstep(rig: RigDouble, channel: str,
                                               tmp_path: Path) -> None:
    rig.lose_sync = 10
    m, log = _serve(tmp_path, channel)
    assert m["completed"] is True, log
    assert m["timing"]["resent_ticks"] == 1  # nobody answered SYNC 10: it went again
    assert m["canopen"]["syncs"] == 50 and m["canopen"]["missing_tpdos"] == 0  # periods
    assert rig.syncs >= 50  # the double advanced once per period
