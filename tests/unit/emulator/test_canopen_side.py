"""The emulator as a CANopen rig, against an independent master: canopen's own
``RemoteNode`` built from our EDS files on a python-can ``virtual`` bus (SDO client,
NMT master, SYNC producer, PDO maps, EMCY consumer), the emulator's lockstep loop in
a thread of the test. Lockstep: the SYNC is the tick."""

from __future__ import annotations

import io
import itertools
import queue
import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import can
import canopen
import numpy as np
import pytest
import scipy.stats
from canopen.sdo import SdoAbortedError

from bus.canopen import dictionary as cd
from emulator.daq import dac_code
from emulator.process.core import station_for
from emulator.process.driver import EmulatorNode, run_lockstep, run_realtime
from runtime.config import Config, load_config

pytestmark = pytest.mark.timeout(30)

VALVE1, VALVE2, ENC1, ENC2, IO = 0x11, 0x12, 0x21, 0x22, 0x30
ALL = (VALVE1, VALVE2, ENC1, ENC2, IO)
KIND = {VALVE1: "valve", VALVE2: "valve", ENC1: "encoder", ENC2: "encoder", IO: "io"}
ENABLE = cd.CW_ENABLE | cd.CW_HOLD | cd.CW_ACTIVE


class Sniffer(can.Listener):
    """Every frame the master's bus sees, with its arrival time."""

    def __init__(self) -> None:
        self.frames: queue.Queue[can.Message] = queue.Queue()
        self.log: list[tuple[float, can.Message]] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.log.append((time.monotonic(), msg))
        self.frames.put(msg)

    def ids(self) -> list[int]:
        return [m.arbitration_id for _, m in self.log]

    def since(self, t: float) -> list[can.Message]:
        return [m for ts, m in self.log if ts >= t]


@dataclass
class Rig:
    node: EmulatorNode
    net: canopen.Network
    nodes: dict[int, canopen.RemoteNode]
    sniff: Sniffer
    log: io.StringIO

    def sync(self, tpdos: int) -> list[can.Message]:
        """One SYNC; the TPDOs (0x180..0x4FF) it brings, ``tpdos`` of them expected."""
        self.sniff.frames = queue.Queue()
        self.net.sync.transmit()
        got: list[can.Message] = []
        deadline = time.monotonic() + 2.0
        while len(got) < tpdos:
            msg = self.sniff.frames.get(timeout=max(0.01, deadline - time.monotonic()))
            if 0x180 <= msg.arbitration_id < 0x500:
                got.append(msg)
        return got

    def start(self, *ids: int) -> None:
        for i in ids:
            self.nodes[i].nmt.state = "OPERATIONAL"
        wait_for(lambda: all(self.nmt(i) == "OPERATIONAL" for i in ids))

    def nmt(self, node_id: int) -> str:
        return next(d for d in self.node.side.devices if d.id == node_id).nmt.name.replace(
            "_", "-")

    def command(self, node_id: int, cw: int, setpoint: int) -> None:
        rpdo = self.nodes[node_id].rpdo[1]
        rpdo["Control word"].raw = cw
        rpdo["Spool position setpoint.Setpoint"].raw = setpoint
        rpdo.transmit()


def emcy(node: canopen.RemoteNode, code: int) -> Any:
    """The first EMCY of ``code`` canopen's EmcyConsumer logged (waited for: its own
    ``wait`` misses one that came before it was called)."""
    wait_for(lambda: any(e.code == code for e in node.emcy.log))
    return next(e for e in node.emcy.log if e.code == code)


def wait_for(cond: Any, timeout: float = 2.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("condition not met in time")
        time.sleep(0.005)


@pytest.fixture
def make_rig() -> Iterator[Any]:
    made: list[tuple[threading.Event, threading.Thread, EmulatorNode, canopen.Network,
                     can.BusABC]] = []

    def make(**overrides: Any) -> Rig:
        cfg: Config = load_config(overrides={"canopen.enabled": True,
                                             "canopen.encoder_noise_um": 0.0, **overrides})
        channel = f"co-{uuid.uuid4().hex[:8]}"
        net = canopen.Network()
        net.NOTIFIER_CYCLE = 0.05  # (its bus.recv timeout: how long disconnect takes)
        net.connect(interface="virtual", channel=channel)
        sniff = Sniffer()
        net.listeners.append(sniff)
        assert net.notifier is not None
        net.notifier.add_listener(sniff)
        nodes = {i: net.add_node(i, str(cd.eds_path(KIND[i]))) for i in ALL}
        bus = can.Bus(interface="virtual", channel=channel)
        log = io.StringIO()
        node = EmulatorNode(cfg, bus, cfg.codec(), log)
        stop = threading.Event()
        node.side.start()
        th = threading.Thread(target=run_lockstep, args=(node, stop), daemon=True)
        th.start()
        made.append((stop, th, node, net, bus))
        return Rig(node, net, nodes, sniff, log)

    yield make
    for stop, th, node, net, bus in made:
        stop.set()
        th.join(5)
        node.close()
        net.disconnect()
        bus.shutdown()


def test_boot_up_then_heartbeats_of_every_node(make_rig: Any) -> None:
    rig = make_rig()
    wait_for(lambda: all(rig.sniff.ids().count(0x700 + i) >= 3 for i in ALL))
    for i in ALL:
        frames = [m for _, m in rig.sniff.log if m.arbitration_id == 0x700 + i]
        assert bytes(frames[0].data) == b"\x00"  # the boot-up first
        assert all(bytes(m.data) == b"\x7f" for m in frames[1:])  # then PRE-OPERATIONAL
    assert rig.nodes[VALVE1].nmt.wait_for_heartbeat(1) == "PRE-OPERATIONAL"
    # 0x1017 by SDO: 0 stops the producer, a time starts it again
    rig.nodes[ENC1].sdo[0x1017].raw = 0
    t0 = time.monotonic() + 0.02
    time.sleep(0.25)
    assert not [m for m in rig.sniff.since(t0) if m.arbitration_id == 0x700 + ENC1]
    assert [m for m in rig.sniff.since(t0) if m.arbitration_id == 0x700 + ENC2]
    rig.nodes[ENC1].sdo[0x1017].raw = 20
    assert rig.nodes[ENC1].nmt.wait_for_heartbeat(1) == "PRE-OPERATIONAL"


def test_remote_node_reads_and_writes_by_sdo(make_rig: Any) -> None:
    rig = make_rig()
    v = rig.nodes[VALVE1]
    assert [v.sdo[0x1018][s].raw for s in (1, 2, 3, 4)] == [0xA3F, 0x408, 1, VALVE1]
    assert rig.nodes[ENC2].sdo[0x1018][4].raw == ENC2
    assert rig.nodes[IO].sdo[0x1018][2].raw == 0x401
    assert v.sdo[0x1008].raw == cd.DEVICE_NAMES["valve"]  # a segmented upload
    status = v.sdo[0x6041].raw
    assert status >> cd.SW_STATE_SHIFT == cd.ValveState.DISABLED
    assert status & cd.SW_READY and not status & cd.SW_ACTIVE
    v.sdo[0x6300][1].raw = -5000  # expedited
    assert v.sdo[0x6300][1].raw == -5000
    v.sdo.download(0x6300, 1, (4321).to_bytes(2, "little"), force_segment=True)  # segmented
    assert v.sdo[0x6300][1].raw == 4321
    with pytest.raises(SdoAbortedError) as exc:
        v.sdo[0x6041].raw = 0
    assert exc.value.code == 0x06010002  # read-only
    with pytest.raises(SdoAbortedError) as exc:
        v.sdo.upload(0x5FFF, 0)
    assert exc.value.code == 0x06020000  # no such object
    # the control word by SDO runs the CiA 408 state machine
    v.sdo[0x6040].raw = cd.CW_ENABLE | cd.CW_HOLD
    assert v.sdo[0x6041].raw >> cd.SW_STATE_SHIFT == cd.ValveState.HOLD
    v.sdo[0x6040].raw = ENABLE
    assert v.sdo[0x6041].raw >> cd.SW_STATE_SHIFT == cd.ValveState.DEVICE_MODE_ACTIVE
    v.sdo[0x6040].raw = 0
    assert v.sdo[0x6041].raw >> cd.SW_STATE_SHIFT == cd.ValveState.DISABLED


def test_a_tpdo_configured_by_sdo_comes_on_sync(make_rig: Any) -> None:
    rig = make_rig()
    v = rig.nodes[VALVE1]
    v.tpdo.read()
    t2 = v.tpdo[2]
    t2.clear()
    t2.add_variable(0x6301, 1)
    t2.add_variable(0x6041)
    t2.add_variable(0x1001)
    t2.cob_id = 0x280 + VALVE1
    t2.trans_type = 1
    t2.enabled = True
    t2.save()  # in PRE-OPERATIONAL, canopen's own procedure
    assert v.sdo[0x1A01][0].raw == 3 and v.sdo[0x1801][1].raw == 0x280 + VALVE1
    # a mapping is refused in OPERATIONAL, and of an object that cannot be mapped
    with pytest.raises(SdoAbortedError) as exc:
        v.sdo[0x1A01][1].raw = 0x10080008
    assert exc.value.code == 0x06040041
    rig.start(VALVE1)
    with pytest.raises(SdoAbortedError) as exc:
        v.sdo[0x1A01][0].raw = 0
    assert exc.value.code == 0x08000022
    tpdos = rig.sync(2)  # its TPDO1 and the new TPDO2
    by_id = {m.arbitration_id: bytes(m.data) for m in tpdos}
    assert set(by_id) == {0x180 + VALVE1, 0x280 + VALVE1}
    t1 = by_id[0x180 + VALVE1]
    assert by_id[0x280 + VALVE1] == t1[2:4] + t1[0:2] + b"\x00"  # actual, status, errors


def test_tpdos_follow_the_plant_and_stop_with_nmt_stop(make_rig: Any) -> None:
    rig = make_rig()
    for i in (VALVE1, ENC1):
        rig.nodes[i].tpdo.read()
        rig.nodes[i].rpdo.read()
    rig.start(VALVE1, ENC1)
    enc, valve = rig.nodes[ENC1].tpdo[1], rig.nodes[VALVE1].tpdo[1]
    positions, spools = [], []
    for k in range(40):
        rig.command(VALVE1, ENABLE, 8192 if k >= 2 else 0)  # +5 V from the third period
        tpdos = {m.arbitration_id: m for m in rig.sync(2)}
        enc.data = tpdos[0x180 + ENC1].data
        valve.data = tpdos[0x180 + VALVE1].data
        positions.append(enc["Position value"].raw)
        spools.append(valve["Spool position actual value.Actual value"].raw)
    assert valve["Status word"].raw >> cd.SW_STATE_SHIFT == cd.ValveState.DEVICE_MODE_ACTIVE
    assert spools[0] == 0 and spools[-1] > 0
    assert positions[-1] - positions[0] > 5000  # um: the rod moved out, 5 mm and more
    assert all(b >= a for a, b in itertools.pairwise(positions[10:]))
    assert abs(rig.node.station.truth(1).pos_m * 1e6 - positions[-1]) <= 0.5 + 1e-6
    # NMT stop: no more TPDOs on SYNC (heartbeats go on, saying STOPPED)
    rig.nodes[ENC1].nmt.state = "STOPPED"
    rig.nodes[VALVE1].nmt.state = "STOPPED"
    wait_for(lambda: rig.nmt(ENC1) == rig.nmt(VALVE1) == "STOPPED")
    t0 = time.monotonic()
    for _ in range(3):
        rig.net.sync.transmit()
    wait_for(lambda: rig.node.side.counts.syncs == 43)
    time.sleep(0.1)
    assert not [m for m in rig.sniff.since(t0) if 0x180 <= m.arbitration_id < 0x500]
    assert rig.nodes[ENC1].nmt.wait_for_heartbeat(1) == "STOPPED"
    rig.nodes[ENC1].sdo.RESPONSE_TIMEOUT = 0.2
    with pytest.raises(canopen.SdoCommunicationError):  # no SDO in STOPPED
        rig.nodes[ENC1].sdo.upload(0x1018, 1)
    rig.nodes[ENC1].nmt.state = "PRE-OPERATIONAL"
    wait_for(lambda: rig.nmt(ENC1) == "PRE-OPERATIONAL")
    assert rig.nodes[ENC1].sdo[0x1018][1].raw == cd.VENDOR_ID
    assert rig.nodes[ENC1].nmt.wait_for_heartbeat(1) == "PRE-OPERATIONAL"


def test_command_timeout_is_emcy_8250_and_fault_reset_clears_it(make_rig: Any) -> None:
    rig = make_rig()
    v = rig.nodes[VALVE1]
    v.rpdo.read()
    v.tpdo.read()
    rig.start(VALVE1)
    for _ in range(5):
        rig.command(VALVE1, ENABLE, 8192)
        rig.sync(1)
    assert rig.node.station.valve_input_v(1) == pytest.approx(5.0, abs=1e-3)
    for _ in range(3):  # SYNCs without RPDOs: 15 ms (RPDO1's event timer) on the third
        tpdo = rig.sync(1)[0]
    assert emcy(v, cd.EMCY_RPDO_TIMEOUT).register & cd.ERR_COMMUNICATION
    v.tpdo[1].data = tpdo.data
    status = v.tpdo[1]["Status word"].raw
    assert status >> cd.SW_STATE_SHIFT == cd.ValveState.FAULT_HOLD
    assert status & cd.SW_FAULT and status & cd.SW_COMMAND_TIMEOUT
    rig.command(VALVE1, ENABLE, 8192)  # a command again: the fault holds the spool centred
    rig.sync(1)
    assert rig.node.station.valve_input_v(1) == 0.0
    assert v.sdo[0x1003][1].raw == cd.EMCY_RPDO_TIMEOUT and v.sdo[0x1001].raw
    assert v.sdo[0x1003][0].raw == 1
    rig.command(VALVE1, ENABLE | cd.CW_FAULT_RESET, 0)  # fault reset (rising edge)
    rig.sync(1)
    wait_for(lambda: v.emcy.log and v.emcy.log[-1].code == cd.EMCY_NO_ERROR)
    assert not v.emcy.active
    assert v.sdo[0x6041].raw >> cd.SW_STATE_SHIFT == cd.ValveState.DISABLED
    assert v.sdo[0x1001].raw == 0
    assert v.sdo[0x1003][1].raw == cd.EMCY_RPDO_TIMEOUT  # the history stays
    with pytest.raises(SdoAbortedError):
        v.sdo[0x1003][0].raw = 2
    v.sdo[0x1003][0].raw = 0  # cleared by the master
    assert v.sdo[0x1003][1].raw == 0


def test_supply_pressure_low_is_emcy_3100(make_rig: Any) -> None:
    rig = make_rig(**{"emulator.pressurised": False})
    v = rig.nodes[VALVE2]
    v.rpdo.read()
    rig.start(VALVE2)
    rig.command(VALVE2, ENABLE, 0)
    rig.sync(1)
    assert emcy(v, cd.EMCY_SUPPLY_LOW).register & cd.ERR_VOLTAGE
    assert v.sdo[0x6041].raw & cd.SW_SUPPLY_LOW
    assert not rig.nodes[VALVE1].emcy.log  # axis 1's valve is not enabled: no warning


def test_reset_node_reboots_with_the_defaults(make_rig: Any) -> None:
    rig = make_rig()
    v = rig.nodes[VALVE1]
    v.sdo[0x1017].raw = 20
    v.sdo[0x6300][1].raw = 1000
    rig.start(VALVE1)
    t0 = time.monotonic()
    v.nmt.send_command(0x81)  # reset node
    wait_for(lambda: any(m.arbitration_id == 0x700 + VALVE1 and bytes(m.data) == b"\x00"
                         for m in rig.sniff.since(t0)))
    wait_for(lambda: rig.nmt(VALVE1) == "PRE-OPERATIONAL")
    assert v.sdo[0x1017].raw == 50 and v.sdo[0x6300][1].raw == 0
    v.sdo[0x6300][1].raw = 1000
    v.sdo[0x1017].raw = 30
    v.nmt.send_command(0x82)  # reset communication: 0x1000..0x1FFF only
    wait_for(lambda: v.sdo[0x1017].raw == 50)
    assert v.sdo[0x6300][1].raw == 1000


def test_heartbeat_consumer_loses_the_master(make_rig: Any) -> None:
    rig = make_rig()
    v = rig.nodes[VALVE1]
    v.sdo[0x1016][1].raw = (0x01 << 16) | 100  # consume node 1's heartbeat, 100 ms
    rig.start(VALVE1)
    task = rig.net.send_periodic(0x701, [0x05], 0.02)  # the master's heartbeat
    time.sleep(0.2)
    assert rig.nmt(VALVE1) == "OPERATIONAL" and not v.emcy.log
    task.stop()
    assert emcy(v, cd.EMCY_HEARTBEAT).register & cd.ERR_COMMUNICATION
    wait_for(lambda: rig.nmt(VALVE1) == "PRE-OPERATIONAL")  # 0x1029.1 = 0


def test_io_node_carries_the_plc_image_and_the_pressures(make_rig: Any) -> None:
    rig = make_rig()
    n = rig.nodes[IO]
    n.tpdo.read()
    n.rpdo.read()
    rig.start(IO)
    tpdos = {m.arbitration_id: bytes(m.data) for m in rig.sync(2)}
    st = rig.node.station
    for cob, axis in ((0x180 + IO, 1), (0x280 + IO, 2)):
        data = tpdos[cob]
        ps = int.from_bytes(data[0:2], "little", signed=True)
        p1 = int.from_bytes(data[2:4], "little", signed=True)
        s = st.truth(axis)
        assert ps == round(s.ps_pa / 10e6 * 0x7FFF) and ps > 0
        assert p1 == round(s.p1_pa / 10e6 * 0x7FFF)
    di1 = tpdos[0x180 + IO][6]
    assert di1 & 0b11 == 0b11  # both pumps running (pressurised start)
    # the PLC outputs by RPDO: everything off but axis 2's amplifier
    rpdo = n.rpdo[1]
    rpdo["Write output 8-bit.Digital outputs 1-8"].raw = 1 << cd.DO_BITS.index("amp_enable_2")
    rpdo.transmit()
    for _ in range(10):
        tpdos = {m.arbitration_id: bytes(m.data) for m in rig.sync(2)}
    inputs = st.read_inputs()
    assert not inputs.pump_running_1 and not inputs.amp_enabled_1 and inputs.amp_enabled_2
    di2 = tpdos[0x280 + IO][6]
    assert di2 == 1 << cd.DI2_BITS.index("amp_enabled_2")


def test_lockstep_over_canopen_is_the_in_process_plant_run(make_rig: Any) -> None:
    """A test-written master closes a P loop on both axes through the encoders' TPDOs
    (a step of the reference at period 20); the plant in process (the emulator's
    Station, no bus), fed the same commands at the same periods, is where the encoders
    say, to their 1 um resolution, period by period."""
    rig = make_rig()
    for i in (VALVE1, VALVE2, ENC1, ENC2):
        rig.nodes[i].tpdo.read()
    for i in (VALVE1, VALVE2):
        rig.nodes[i].rpdo.read()
    rig.start(*ALL)
    enc = {1: rig.nodes[ENC1].tpdo[1], 2: rig.nodes[ENC2].tpdo[1]}
    commands: list[tuple[int, int]] = []  # the setpoints the SYNC of each period applies
    bus_um: list[tuple[int, int]] = []
    sp = (0, 0)
    for k in range(120):
        commands.append(sp)
        tpdos = {m.arbitration_id: m for m in rig.sync(6)}
        for axis, node_id in ((1, ENC1), (2, ENC2)):
            enc[axis].data = tpdos[0x180 + node_id].data
        y = (enc[1]["Position value"].raw, enc[2]["Position value"].raw)
        bus_um.append(y)
        r_um = 10_000 if k < 20 else 40_000
        sp = tuple(max(-16384, min(16384, round(4.0 * (r_um - yi)))) for yi in y)  # type: ignore[assignment]
        rig.command(VALVE1, ENABLE, sp[0])
        rig.command(VALVE2, ENABLE, sp[1])
    ref = station_for(rig.node.cfg)
    for k, (s1, s2) in enumerate(commands):
        for axis, s in ((1, s1), (2, s2)):
            ref.write_dac(axis, dac_code(s * 10.0 / 16384))
        ref.advance_ticks(5)
        for axis in (1, 2):
            assert abs(ref.truth(axis).pos_m * 1e6 - bus_um[k][axis - 1]) <= 0.5 + 1e-6, k
    assert bus_um[-1][0] > 35_000 and bus_um[-1][1] > 35_000  # both rods made the step


def test_realtime_the_tpdos_carry_the_newest_sample_at_each_sync() -> None:
    """Realtime: the plant on its 1 ms clock; a master's SYNC every 5 ms (canopen's
    SyncProducer) is answered by the TPDOs at once; RPDOs sent on each answer (inside
    the synchronous window) drive the valve; the encoder's TPDOs follow the rod."""
    cfg = load_config(overrides={"canopen.enabled": True, "canopen.encoder_noise_um": 0.0,
                                 "emulator.clock": "realtime",
                                 "controller.clock": "realtime", "timing.rt_priority": 0})
    channel = f"co-{uuid.uuid4().hex[:8]}"
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.05
    net.connect(interface="virtual", channel=channel)
    v = net.add_node(VALVE1, str(cd.eds_path("valve")))
    e = net.add_node(ENC1, str(cd.eds_path("encoder")))
    bus = can.Bus(interface="virtual", channel=channel)
    log = io.StringIO()
    node = EmulatorNode(cfg, bus, cfg.codec(), log)
    stop = threading.Event()
    node.side.start()
    th = threading.Thread(target=run_realtime, args=(node, stop), daemon=True)
    th.start()
    try:
        v.rpdo.read()
        e.tpdo.read()
        v.nmt.state = e.nmt.state = "OPERATIONAL"
        positions: list[tuple[float, int]] = []

        def answer(pdo: Any) -> None:
            positions.append((time.monotonic(), pdo["Position value"].raw))
            rpdo = v.rpdo[1]
            rpdo["Control word"].raw = ENABLE
            rpdo["Spool position setpoint.Setpoint"].raw = 9000
            rpdo.transmit()

        time.sleep(0.05)
        e.tpdo[1].add_callback(answer)
        net.sync.start(0.005)
        time.sleep(0.6)
        net.sync.stop()
        time.sleep(0.05)
    finally:
        stop.set()
        th.join(5)
        node.close()
        net.disconnect()
        bus.shutdown()
    syncs = node.side.counts.syncs
    assert syncs >= 60 and len(positions) == syncs  # every SYNC answered
    # the rod ran out (how far depends on how the shared host kept the 1 ms clock)
    assert positions[-1][1] - positions[0][1] > 1000  # um
    assert all(b[1] >= a[1] for a, b in itertools.pairwise(positions[5:]))


def test_encoder_out_of_range_is_emcy_ff01(make_rig: Any) -> None:
    rig = make_rig()
    e = rig.nodes[ENC1]
    e.tpdo.read()
    rig.start(ENC1)
    rig.sync(1)
    rig.node.station.set_position_fault(1, lambda t, y: 0.25)  # a wire break: 250 mm
    tpdo = rig.sync(1)[0]
    assert emcy(e, cd.EMCY_POSITION_RANGE).register & cd.ERR_MANUFACTURER
    e.tpdo[1].data = tpdo.data
    assert e.tpdo[1]["Position value"].raw == cd.ENCODER_MAX_NM // 1000  # clamped
    assert e.sdo[0x6503].raw & 1
    rig.node.station.set_position_fault(1, None)
    rig.sync(1)
    wait_for(lambda: e.emcy.log[-1].code == cd.EMCY_NO_ERROR)
    assert e.sdo[0x6503].raw == 0


def test_encoder_noise_is_seeded_gaussian_of_the_set_size(make_rig: Any) -> None:
    positions = {}
    for seed in (0, 0, 1):
        rig = make_rig(**{"canopen.encoder_noise_um": 2.0, "emulator.seed": seed})
        enc = rig.node.side.encoders[0]
        truth = rig.node.station.truth(1).pos_m
        draws = np.array([enc.position_m() - truth for _ in range(4000)])
        positions.setdefault(seed, []).append(draws)
    a, b = positions[0]
    assert np.array_equal(a, b) and not np.array_equal(a, positions[1][0])
    assert abs(a.mean()) < 4 * 2e-6 / np.sqrt(a.size)
    assert a.std() == pytest.approx(2e-6, rel=0.05)
    assert scipy.stats.kstest(a / 2e-6, "norm").pvalue > 0.01  # Gaussian (seeded: no flake)
