"""BusSupervisor.drain reads the newest valid frame of each latest-value id and
every heartbeat: the state a scan latches is the one handling every frame in
order gives, with fewer frames decoded."""

from __future__ import annotations

import math

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.codec import Codec
from bus.messages import (
    HOLD_TICK,
    NO_TICK,
    AdcPressures,
    AdcSample,
    CtrlStatus,
    DacCommand,
    Heartbeat,
    PlcInputs,
    Process,
    ProcessState,
    SyncMode,
    Tick,
)
from supervisor.process.bus_side import BusSupervisor
from supervisor.process.config import SupervisorProcessConfig

CODEC = Codec()
counts = st.integers(0, 4095)
byte = st.integers(0, 255)
word = st.integers(0, 0xFFFF)
axis = st.sampled_from([1, 2])
records = st.one_of(
    st.builds(AdcSample, axis, counts, counts, byte, word),
    st.builds(AdcPressures, axis, counts, counts, byte, word),
    st.builds(PlcInputs, *[st.booleans()] * 11, byte),
    st.builds(Heartbeat, st.sampled_from([Process.EMULATOR, Process.CONTROLLER]),
              st.sampled_from(list(ProcessState)), byte, st.sampled_from([0, 0, 3])),
    st.builds(CtrlStatus, st.sampled_from(list(SyncMode)),
              st.integers(-5000, 5000).map(lambda um: um * 1e-6), word),
    st.builds(DacCommand, axis, word, byte, word),
    st.builds(Tick, word, st.just(5000)),
)


def _frame(rec: object, corrupt: bool) -> can.Message:
    msg = rec.to_message(CODEC)  # type: ignore[attr-defined]
    if corrupt:  # a bit flipped on the wire: the CRC refuses it
        data = bytearray(msg.data)
        data[0] ^= 0x01
        msg.data = data
    return msg


def _node(frames: list[can.Message], counter_check: bool = False) -> BusSupervisor:
    # the counters off by default here: random records carry random counters, and a
    # superseded frame is one the counter never sees (the newest must move on from the
    # last one taken, not from the one before it): test_counters_below has them on
    pending = list(reversed(frames))
    cfg = SupervisorProcessConfig(opcua_enabled=False, counter_check=counter_check)
    return BusSupervisor(cfg, CODEC,
                         lambda: pending.pop() if pending else None, lambda m: None,
                         lambda: 1.0)


def _state(node: BusSupervisor) -> tuple[object, ...]:
    hb = tuple(s.t_s for s in node._hb.values())
    return (node.di, node._axis[1], node._axis[2], node.sync_error_m, node.controller_state,
            node.controller_fault_code, node._fault_in_scan, hb, node.position_m)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(records, st.sampled_from([False, False, False, True])),
                max_size=40))
def test_drain_latches_what_handling_every_frame_does(items) -> None:
    frames = [_frame(rec, corrupt) for rec, corrupt in items]
    every = _node([])
    for msg in frames:  # the reference: every frame decoded and applied, in order
        every.handle(msg, 1.0)
    drained = _node(frames)
    drained.drain()
    assert _state(drained) == _state(every)
    # every frame is counted once, and only the ones read are decoded
    ignored = sum(isinstance(r, Tick) for r, _ in items)
    assert drained.ignored == ignored
    assert drained.frames_in + drained.rejected + drained.superseded + drained.ignored \
        == len(frames)
    assert drained.frames_in <= every.frames_in


def test_newest_valid_frame_wins_and_a_refused_newer_one_does_not_hide_it() -> None:
    old = AdcSample(1, 100, 200, 1, 1)
    new = AdcSample(1, 300, 400, 2, 2)
    frames = [_frame(old, False), _frame(new, False), _frame(AdcSample(1, 9, 9, 3, 3), True)]
    node = _node(frames)
    node.drain()
    assert node.rejected == 1 and node.superseded == 1 and node.frames_in == 1
    assert node._axis[1].pos_m == CODEC.decode(frames[1]).values["POS_COUNTS"]
    assert math.isnan(node._axis[2].pos_m)


def test_a_fault_heartbeat_cleared_within_the_scan_still_counts() -> None:
    frames = [_frame(Heartbeat(Process.CONTROLLER, ProcessState.FAULT, 1, 7), False),
              _frame(Heartbeat(Process.CONTROLLER, ProcessState.RUNNING, 2, 0), False)]
    node = _node(frames)
    node.drain()
    assert node._fault_in_scan and node.controller_state is ProcessState.RUNNING
    assert node.frames_in == 2 and node.superseded == 0


def test_the_run_clock_anchors_once_on_the_controllers_first_period() -> None:
    """A fault run's supervisor clock: the first CTRL_STATUS with a period counter
    (not the hold's or the no-command tick) gives run time; later ones change nothing."""
    def status(tick: int) -> can.Message:
        return CtrlStatus(SyncMode.LADRC, 0.0, tick).to_message(CODEC)

    got: list[int] = []
    node = _node([status(NO_TICK), status(HOLD_TICK)])
    node.on_run_tick = got.append
    node.drain()
    assert got == [] and node.on_run_tick is not None
    for tick in (7, 8):
        node._recv = iter([status(tick), None]).__next__
        node.drain()
    assert got == [7] and node.on_run_tick is None


def test_counters_frames_the_interlocks_act_on_are_taken_only_when_they_move_on() -> None:
    """PLC_DI, HB_CONTROLLER and CTRL_STATUS with a valid CRC but a counter that does
    not move on change nothing and are counted; the hold's CTRL_STATUS carries none."""
    di_on = PlcInputs(pump_running_ax1=True, scan_cnt=11)
    frames = [_frame(PlcInputs(scan_cnt=10), False),
              _frame(Heartbeat(Process.CONTROLLER, ProcessState.RUNNING, 5, 0), False),
              _frame(CtrlStatus(SyncMode.LADRC, 0.001, 100), False)]
    node = _node(frames, counter_check=True)
    node.drain()
    assert node.refused_counter == 0 and node.frames_in == 3
    replayed = [_frame(PlcInputs(estop_pressed=True, scan_cnt=10), False),  # stuck
                _frame(Heartbeat(Process.CONTROLLER, ProcessState.FAULT, 200, 9), False),
                _frame(CtrlStatus(SyncMode.LADRC, 0.05, 99), False)]  # older
    node._recv = lambda: replayed.pop() if replayed else None  # type: ignore[method-assign]
    node.drain()
    assert node.refused_counter == 3 and node.rejected == 3
    assert node.di == PlcInputs(scan_cnt=10) and node.controller_state is ProcessState.RUNNING
    assert node.controller_fault_code == 0 and node.sync_error_m == 0.001
    good = [_frame(di_on, False), _frame(CtrlStatus(SyncMode.LADRC, 0.002, HOLD_TICK), False),
            _frame(CtrlStatus(SyncMode.LADRC, 0.003, HOLD_TICK), False)]
    node._recv = lambda: good.pop(0) if good else None  # type: ignore[method-assign]
    node.drain()
    assert node.di == di_on and node.refused_counter == 3
    assert node.sync_error_m == 0.003  # the hold's frames: no count to move on
