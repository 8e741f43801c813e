"""The controller's signal map and the emulator node, without a bus or a clock."""

from __future__ import annotations

import math
from pathlib import Path

import can
import numpy as np
import pytest

from bus.messages import NO_TICK, AdcPressures, AdcSample, DacCommand, Heartbeat, Tick, from_message
from controller.process.bus_side import ControllerIO
from emulator.daq import dac_code, position_from_counts
from emulator.process.driver import EmulatorNode
from emulator.station import Station, StationParams
from runtime.config import load_config


class ListBus(can.BusABC):
    """A bus that records what is sent (nothing is received)."""

    def __init__(self) -> None:
        self.sent: list[can.Message] = []
        super().__init__(channel="list")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


@pytest.fixture
def io() -> ControllerIO:
    cfg = load_config(None)
    return ControllerIO(cfg, cfg.codec())


@pytest.mark.parametrize("volts", [-12.0, -10.0, -3.3001, -1e-6, 0.0, 1e-5, 0.000152587890625,
                                   4.2, 9.9996, 9.99999, 10.0, 11.0, math.nan])
def test_command_codes_are_the_daq_models(io: ControllerIO, volts: float) -> None:
    m1, m2 = io.command_messages(volts, -volts, 7)
    c1 = from_message(io.codec, m1)
    c2 = from_message(io.codec, m2)
    assert isinstance(c1, DacCommand) and isinstance(c2, DacCommand)
    assert c1.dac_code == dac_code(volts) and c2.dac_code == dac_code(-volts)
    assert c1.tick_lo == c2.tick_lo == 7


def test_positions_are_the_daq_models(io: ControllerIO) -> None:
    codec = io.codec
    for counts in (0, 1, 2047, 4094, 4095):
        io.handle(AdcSample(1, counts, 0, 0, 5).to_message(codec))
        r = io.position(1)
        assert r is not None and r.value == position_from_counts(counts) and r.echo == 5


def test_answered_needs_both_axes_and_pressures(io: ControllerIO) -> None:
    codec = io.codec
    io.handle(AdcSample(1, 10, 0, 0, 3).to_message(codec))
    io.handle(AdcSample(2, 10, 0, 0, 3).to_message(codec))
    assert not io.answered(3)
    io.handle(AdcPressures(1, 1, 2, 0, 3).to_message(codec))
    io.handle(AdcPressures(2, 1, 2, 0, 3).to_message(codec))
    assert io.answered(3) and not io.answered(4)
    assert io.answer_arrival(3) is not None


def test_garbage_never_raises(io: ControllerIO) -> None:
    rng = np.random.default_rng(1)
    for _ in range(500):
        n = int(rng.integers(0, 9))
        io.handle(can.Message(arbitration_id=int(rng.choice([0x30, 0x31, 0x40, 0x300, 0x7FF])),
                              is_extended_id=False, data=bytes(rng.integers(0, 256, n).tolist())))
    assert io.rejected > 400


def test_foreign_traffic_is_ignored_not_rejected(io: ControllerIO) -> None:
    """Frames of ids the controller does not read (unknown ids, the emulator's
    command ids, 29-bit ids) never count as decode errors, whatever their
    payload; a bad frame of an id it reads does."""
    codec = io.codec
    foreign = [
        can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02"),
        can.Message(arbitration_id=codec.frame_id("DAC_CMD_AX1"), is_extended_id=False,
                    data=b"\x00\x00"),  # wrong DLC for a command: the emulator's problem
        can.Message(arbitration_id=codec.frame_id("ADC_AX1"), is_extended_id=True,
                    data=AdcSample(1, 10, 0, 0, 3).to_message(codec).data),
    ]
    for msg in foreign * 100:
        assert not io.receive(msg)
    assert io.rejected == 0 and io.ignored == 300 and io.position(1) is None
    bad = can.Message(arbitration_id=codec.frame_id("ADC_P_AX1"), is_extended_id=False,
                      data=b"\x00\x00\x00")
    assert not io.receive(bad) and io.rejected == 1
    assert io.receive(AdcSample(1, 10, 0, 0, 3).to_message(codec)) and io.position(1) is not None


def _node(**over: object) -> tuple[EmulatorNode, ListBus]:
    cfg = load_config(None, {"emulator.start_mm": 20.0, **over})
    bus = ListBus()
    return EmulatorNode(cfg, bus, cfg.codec()), bus


def test_lockstep_node_is_the_station_period_for_period() -> None:
    node, bus = _node()
    codec = node.codec
    ref = Station(StationParams(), plant="physics", seed=0, start_pos_m=(0.02, 0.02),
                  pressurised=True)
    for k, (c1, c2) in enumerate([(40000, 30000), (32768, 32768), (50000, 20000)]):
        node.handle(Tick(k, 5000).to_message(codec))
        assert not node.lockstep_ready()
        node.handle(DacCommand(1, c1, k, k).to_message(codec))
        node.handle(DacCommand(2, c2, k, k).to_message(codec))
        assert node.lockstep_ready()
        node.lockstep_advance()
        ref.write_dac(1, c1)
        ref.write_dac(2, c2)
        for _ in range(5):
            ref.tick()
        sent = [from_message(codec, m) for m in bus.sent]
        adc = {f.axis: f for f in sent if isinstance(f, AdcSample)}
        assert adc[1].pos_counts == ref.read_adc(1).pos_counts
        assert adc[2].pos_counts == ref.read_adc(2).pos_counts
        assert adc[1].tick_lo == adc[2].tick_lo == k
        bus.sent.clear()


def test_lockstep_repeated_tick_is_answered_again_and_stale_commands_ignored() -> None:
    node, bus = _node()
    codec = node.codec
    for m in (Tick(0, 5000), DacCommand(1, 40000, 0, 0), DacCommand(2, 40000, 0, 0)):
        node.handle(m.to_message(codec))
    node.lockstep_advance()
    bus.sent.clear()
    node.handle(Tick(0, 5000).to_message(codec))  # the controller did not get the answer
    node.handle(DacCommand(1, 1, 0, 0).to_message(codec))
    assert not node.lockstep_ready() and node.stats.stale_commands == 1
    assert node.stats.repeated_ticks == 1 and node.station.ticks == 5
    assert {f.tick_lo for f in map(lambda m: from_message(codec, m), bus.sent)
            if isinstance(f, AdcSample)} == {0}
    node.handle(Tick(5, 5000).to_message(codec))  # out of sequence
    assert node.stats.rejected == 1


def test_realtime_watchdog_centres_the_valves_and_says_so() -> None:
    import io as _io

    log = _io.StringIO()
    cfg = load_config(None, {"emulator.clock": "realtime", "emulator.command_timeout_s": 0.003})
    bus = ListBus()
    node = EmulatorNode(cfg, bus, cfg.codec(), log)
    node.handle(DacCommand(1, 45000, 0, 0).to_message(node.codec))
    node.handle(DacCommand(2, 45000, 0, 0).to_message(node.codec))
    node.realtime_tick(1)
    assert node.station.valve_input_v(1) > 1.0
    for _ in range(5):
        node.realtime_tick(1)
    assert node.station.valve_input_v(1) == 0.0 == node.station.valve_input_v(2)
    assert "command timeout axis 1" in log.getvalue()
    node.heartbeat()
    hb = from_message(node.codec, bus.sent[-1])
    assert isinstance(hb, Heartbeat) and hb.fault_code == 0b11
    adc = [from_message(node.codec, m) for m in bus.sent]
    assert {a.tick_lo for a in adc if isinstance(a, AdcSample)} == {0}
    assert NO_TICK == 0xFFFF


def test_emulator_node_survives_garbage_and_counts_it() -> None:
    node, _ = _node()
    rng = np.random.default_rng(2)
    ids = [0x10, 0x20, 0x21, 0x100, 0x301, 0x123, 0x7FF]
    for _ in range(500):
        n = int(rng.integers(0, 9))
        node.handle(can.Message(arbitration_id=int(rng.choice(ids)), is_extended_id=False,
                                data=bytes(rng.integers(0, 256, n).tolist())))
    assert node.stats.rejected > 400 and node.station.ticks == 0  # nothing moved the plant


def test_commands_ready_means_a_new_period_for_both_axes() -> None:
    cfg = load_config(None, {"emulator.clock": "realtime"})
    node = EmulatorNode(cfg, ListBus(), cfg.codec())
    codec = node.codec
    assert not node.commands_ready()
    node.handle(DacCommand(1, 40000, 0, 7).to_message(codec))
    assert not node.commands_ready()  # one axis
    node.handle(DacCommand(2, 40000, 0, 8).to_message(codec))
    assert not node.commands_ready()  # two periods' halves
    node.handle(DacCommand(2, 40000, 0, 7).to_message(codec))
    assert node.commands_ready()
    node.realtime_tick(1)
    assert not node.commands_ready()  # applied
    node.handle(DacCommand(1, 40000, 0, 7).to_message(codec))
    node.handle(DacCommand(2, 40000, 0, 7).to_message(codec))
    assert not node.commands_ready()  # the same period again (a repeat)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("act", ["at_arrival", "next_tick"])
def test_realtime_commands_act_at_arrival_and_the_plant_keeps_pace(act: str) -> None:
    """at_arrival: the tick after a period's commands is run when they come
    (the answer, its ADC frame, is then out before that tick's deadline), and the
    plant still advances one tick per 1 ms of wall clock; next_tick: never early."""
    import threading
    import time

    from emulator.process.driver import run_realtime

    cfg = load_config(None, {"emulator.clock": "realtime", "emulator.commands_act": act,
                             "emulator.command_timeout_s": 1.0})
    chan = f"commands_act_{act}"
    bus = can.Bus(interface="virtual", channel=chan)
    peer = can.Bus(interface="virtual", channel=chan)
    node = EmulatorNode(cfg, bus, cfg.codec())
    stop = threading.Event()
    t = threading.Thread(target=run_realtime, args=(node, stop))
    periods = 40
    try:
        t0 = time.monotonic()
        t.start()
        answered = set()
        for k in range(periods):
            time.sleep(0.005)
            for axis in (1, 2):
                peer.send(DacCommand(axis, 40000, k, k).to_message(node.codec))  # type: ignore[arg-type]
            deadline = time.monotonic() + 0.5
            while k not in answered and time.monotonic() < deadline:
                msg = peer.recv(timeout=0.05)
                rec = None if msg is None else from_message(node.codec, msg)
                if isinstance(rec, AdcSample) and rec.axis == 2:
                    answered.add(rec.tick_lo)
        elapsed = time.monotonic() - t0
    finally:
        stop.set()
        t.join(timeout=5)
        bus.shutdown()
        peer.shutdown()
    assert not t.is_alive()
    assert answered >= set(range(periods))  # every period's commands were answered
    if act == "at_arrival":
        assert node.stats.early_ticks >= 1
    else:
        assert node.stats.early_ticks == 0
    # one tick per elapsed millisecond (catch-up bounded): early ticks are not extra ones
    assert node.stats.ticks <= round(elapsed * 1e3) + 3
    assert node.stats.ticks >= 0.5 * elapsed * 1e3


class BurstBus(ListBus):
    """Records single sends and bursts (``send_many``, as the Zenoh plugin has) apart."""

    def __init__(self) -> None:
        self.bursts: list[list[can.Message]] = []
        super().__init__()

    def send_many(self, msgs: list[can.Message]) -> None:
        self.bursts.append(list(msgs))


def test_the_heartbeat_and_dead_zone_frames_ride_in_the_period_burst(tmp_path: Path) -> None:
    """Every 20 periods the controller's heartbeat and dead-zone estimates go in that
    period's burst (one Zenoh message), not as three messages of their own."""
    import io as text_io

    from controller.process.session import HEARTBEAT_PERIODS, Session
    from paper.arx import TABLE1_G1, TABLE1_G2

    cfg = load_config(None, {"controller.clock": "lockstep", "controller.scenario": "step",
                             "controller.theta1": list(TABLE1_G1),
                             "controller.theta2": list(TABLE1_G2)})
    bus = BurstBus()
    s = Session(cfg, tmp_path, bus, text_io.StringIO())
    codec = cfg.codec()
    for axis in (1, 2):  # samples in the cache: a nominal run (no fault heartbeats)
        s.io.handle(AdcSample(axis, 400, 3000, 0, NO_TICK).to_message(codec))
        s.io.handle(AdcPressures(axis, 1500, 1500, 0, NO_TICK).to_message(codec))
    n = 2 * HEARTBEAT_PERIODS + 1
    for k in range(n):
        s.period(k, 0.0, None)
    assert s.fault_bits == 0
    assert bus.sent == []  # nothing alone
    assert len(bus.bursts) == n
    for k, burst in enumerate(bus.bursts):
        names = [codec.name_of(m.arbitration_id) for m in burst]
        assert names[:3] == ["TICK", "DAC_CMD_AX1", "DAC_CMD_AX2"]
        extra = ["HB_CONTROLLER", "CTRL_DZ_AX1", "CTRL_DZ_AX2"]
        expected = (["CTRL_STATUS"] if k % 2 == 0 else []) + (
            extra if k % HEARTBEAT_PERIODS == 0 else [])
        assert names[3:] == expected, k
    s.trace.close()
    bus.shutdown()


def test_the_emulator_heartbeat_rides_in_the_lockstep_answer() -> None:
    """Lockstep: every 20th period's answer carries the emulator's heartbeat in its
    burst; nothing goes out on its own."""
    cfg = load_config(None, {"emulator.start_mm": 20.0, "emulator.clock": "lockstep"})
    bus = BurstBus()
    node = EmulatorNode(cfg, bus, cfg.codec())
    codec = node.codec
    for k in range(41):
        for m in (Tick(k, 5000), DacCommand(1, 32768, k, k), DacCommand(2, 32768, k, k)):
            node.handle(m.to_message(codec))
        node.lockstep_advance()
    assert bus.sent == []
    assert len(bus.bursts) == 41
    alive = []
    for k, burst in enumerate(bus.bursts, 1):  # node.stats.periods counts from 1
        hb = [f for f in map(lambda m: from_message(codec, m), burst) if isinstance(f, Heartbeat)]
        assert len(hb) == (1 if k % 20 == 0 else 0), k
        alive += [h.alive_cnt for h in hb]
    assert alive == [0, 1]  # the alive counter steps once a heartbeat
    bus.shutdown()
