"""The controller's decode-error fault, as implemented: ``FAULT_DECODE`` at the first
period whose trailing window of 1.0 s (both ends included: 201 periods) holds more
than ``MAX_BAD_FRAMES_PER_S`` (200) rejected frames of the ids it reads. Once it has
sent a command every position frame of a period is tried (the round trip's pass in
arrival order, then the newest first), so bad position frames count whether they
come before or after the period's valid sample. At a sustained R bad frames per
second that is about 200 / R s after they begin (0.4 s at 500/s; one period later
when they precede the sample); at 200/s (one a period) 1.0 s; below 200/s never.
Simulated time: no bus, no clock."""

from __future__ import annotations

import io as text_io
import types
from collections import deque
from pathlib import Path

import can
import pytest

from bus.messages import NO_TICK, AdcPressures, AdcSample
from controller.process import session as session_module
from controller.process.session import FAULT_DECODE, MAX_BAD_FRAMES_PER_S, Session
from paper.arx import TABLE1_G1, TABLE1_G2
from runtime.config import load_config

PERIOD_S = 0.005


class QueueBus(can.BusABC):
    """Frames the test puts in, received in order; what is sent is dropped."""

    def __init__(self) -> None:
        self.queue: deque[can.Message] = deque()
        super().__init__(channel="queue")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def send_many(self, msgs: list[can.Message]) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.queue.popleft() if self.queue else None), False

    def shutdown(self) -> None:
        super().shutdown()


def corrupted(msg: can.Message) -> can.Message:
    """The frame with its last byte (the CRC8) flipped: the codec refuses it."""
    data = bytearray(msg.data)
    data[-1] ^= 0xA5
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(data),
                       is_extended_id=False)


def first_fault_s(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, bad_per_s: float,
                  bad_first: bool, seconds: float = 3.0) -> float | None:
    """Run periods with ``bad_per_s`` corrupted ADC_AX1 frames (spread evenly) besides
    each period's valid samples; the run time of FAULT_DECODE (None: never)."""
    now = [100.0]
    monkeypatch.setattr(session_module, "time", types.SimpleNamespace(
        monotonic=lambda: now[0], time=lambda: now[0], perf_counter=lambda: now[0]))
    cfg = load_config(None, {"controller.clock": "lockstep", "controller.scenario": "step",
                             "controller.theta1": list(TABLE1_G1),
                             "controller.theta2": list(TABLE1_G2)})
    bus = QueueBus()
    s = Session(cfg, tmp_path, bus, text_io.StringIO(), None)
    owed = 0.0
    try:
        for k in range(round(seconds / PERIOD_S)):
            good = [AdcSample(a, 410, 3000, 0, NO_TICK).to_message(s.codec) for a in (1, 2)]
            good += [AdcPressures(a, 1500, 1500, 0, NO_TICK).to_message(s.codec)
                     for a in (1, 2)]
            owed += bad_per_s * PERIOD_S
            n_bad, owed = int(owed + 1e-9), owed - int(owed + 1e-9)
            bad = [corrupted(good[0]) for _ in range(n_bad)]
            bus.queue.extend(bad + good if bad_first else good + bad)
            s.drain()
            s.period(k, now[0], None)
            if s.fault_bits & FAULT_DECODE:
                return k * PERIOD_S
            now[0] += PERIOD_S
        return None
    finally:
        s.trace.close()
        bus.shutdown()


@pytest.mark.parametrize("bad_first", [False, True])
@pytest.mark.parametrize("rate", [250.0, 500.0, 1000.0, 2000.0])
def test_bad_frames_at_r_per_s_trip_it_after_200_over_r(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, rate: float, bad_first: bool) -> None:
    t = first_fault_s(tmp_path, monkeypatch, rate, bad_first)
    assert t is not None
    bound = MAX_BAD_FRAMES_PER_S / rate
    assert bound - PERIOD_S <= t <= bound + 2 * PERIOD_S, (t, bound)


def test_one_a_period_trips_it_when_the_window_is_full(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    t = first_fault_s(tmp_path, monkeypatch, 200.0, bad_first=False)
    assert t == pytest.approx(1.0)


@pytest.mark.parametrize("rate", [100.0, 199.0])
def test_below_200_per_s_it_never_trips(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                        rate: float) -> None:
    assert first_fault_s(tmp_path, monkeypatch, rate, bad_first=False) is None
    assert first_fault_s(tmp_path, monkeypatch, rate, bad_first=True) is None
