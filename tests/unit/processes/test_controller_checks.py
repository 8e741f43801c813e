"""The controller's checks of what it sends and who else sends it: a non-finite
law output (``FAULT_LAW``), frames of its own ids from the bus
(``FAULT_OWN_IDS``), the latched stale fault; and the faults a scenario injects
inside its loop (:class:`runtime.faults.CommandFault`). No bus, no clock: a
:class:`Session` over a bus that records the bursts, periods stepped by hand."""

from __future__ import annotations

import io as text_io
import math
from pathlib import Path
from typing import Any

import can
import pytest

from bus.messages import NO_TICK, AdcPressures, AdcSample, DacCommand, Heartbeat, from_message
from controller.limits import Limits
from controller.process.bus_side import ControllerIO
from controller.process.core import checked_command
from controller.process.session import (
    FAULT_FOLLOWING_AX1,
    FAULT_FOLLOWING_AX2,
    FAULT_LAW,
    FAULT_OWN_IDS,
    FAULT_STALE,
    FAULT_SYNC,
    OWN_ID_FRAMES_FAULT,
    STALE_FAULT_PERIODS,
    Session,
)
from emulator.daq import dac_code
from paper.arx import TABLE1_G1, TABLE1_G2
from runtime.config import load_config
from runtime.faults import CommandFault, ProcessFaults, RunClock


@pytest.mark.parametrize(("v", "out"), [
    ((1.5, -2.0), (1.5, -2.0, False)),
    ((0.0, 10.0), (0.0, 10.0, False)),
    ((math.nan, 1.0), (0.0, 0.0, True)),
    ((1.0, math.nan), (0.0, 0.0, True)),
    ((math.inf, 1.0), (0.0, 0.0, True)),
    ((1.0, -math.inf), (0.0, 0.0, True)),
])
def test_checked_command_passes_finite_outputs_and_zeroes_both_otherwise(
        v: tuple[float, float], out: tuple[float, float, bool]) -> None:
    assert checked_command(*v) == out


def test_command_stuck_holds_the_value_of_its_first_period() -> None:
    f = CommandFault("command_stuck", 1, at_s=0.5)
    assert f.apply(0.495, 3.0, 4.0) == (3.0, 4.0) and not f.on
    assert f.apply(0.5, 4.2, 4.1) == (4.2, 4.1) and f.on
    assert f.apply(0.505, -7.0, 1.0) == (4.2, 1.0)  # axis 2 goes on
    assert f.apply(2.0, 0.0, 0.0) == (4.2, 0.0)


def test_law_nan_makes_its_axis_nan_from_at_s() -> None:
    f = CommandFault("law_nan", 2, at_s=1.0)
    assert f.apply(0.995, 1.0, 2.0) == (1.0, 2.0)
    v1, v2 = f.apply(1.0, 1.0, 2.0)
    assert v1 == 1.0 and math.isnan(v2)


@pytest.mark.parametrize(("kind", "axis", "word"), [("stuck", 1, "kind"),
                                                     ("law_nan", 0, "axis")])
def test_command_fault_validates(kind: str, axis: int, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        CommandFault(kind, axis, 1.0)


class BurstBus(can.BusABC):
    def __init__(self) -> None:
        self.bursts: list[list[can.Message]] = []
        super().__init__(channel="bursts")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.bursts.append([msg])

    def send_many(self, msgs: list[can.Message]) -> None:
        self.bursts.append(list(msgs))

    def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
        return None, False


def session(tmp_path: Path, commands: tuple[CommandFault, ...] = (),
            checks_off: frozenset[str] = frozenset()) -> tuple[Session, BurstBus]:
    cfg = load_config(None, {"controller.clock": "lockstep", "controller.scenario": "sine",
                             "controller.theta1": list(TABLE1_G1),
                             "controller.theta2": list(TABLE1_G2)})
    clock = RunClock(lambda: 0.0)
    clock.anchor(0.0)
    faults = ProcessFaults("controller", clock, commands=list(commands), checks_off=checks_off)
    bus = BurstBus()
    s = Session(cfg, tmp_path, bus, text_io.StringIO(), faults)
    samples(s)
    return s, bus


def samples(s: Session, counts: int = 2048) -> None:
    for axis in (1, 2):  # mid-stroke, where the sine starts
        s.io.handle(AdcSample(axis, counts, 3000, 0, NO_TICK).to_message(s.codec))
        s.io.handle(AdcPressures(axis, 1500, 1500, 0, NO_TICK).to_message(s.codec))


def sent(s: Session, burst: list[can.Message]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for m in burst:
        f = from_message(s.codec, m)
        if isinstance(f, DacCommand):
            out[f"ax{f.axis}"] = f.dac_code
        elif isinstance(f, Heartbeat):
            out["hb"] = f
    return out


ZERO = dac_code(0.0)


def test_a_nan_law_output_is_a_latched_fault_and_0_v_from_that_period(tmp_path: Path) -> None:
    s, bus = session(tmp_path, (CommandFault("law_nan", 1, at_s=0.05),))  # period 10
    for k in range(10):
        s.period(k, 0.0, None)
    assert s.fault_bits == 0
    assert sent(s, bus.bursts[-1])["ax2"] != ZERO  # the sine's start: both driven
    n = len(bus.bursts)
    s.period(10, 0.0, None)
    assert s.fault_bits == FAULT_LAW
    hb = [sent(s, b)["hb"] for b in bus.bursts[n:] if "hb" in sent(s, b)]
    assert hb and hb[0].fault_code == FAULT_LAW  # reported at once, before the commands
    last = sent(s, bus.bursts[-1])
    assert (last["ax1"], last["ax2"]) == (ZERO, ZERO)
    s.faults.commands.clear()  # type: ignore[union-attr]  # the law finite again: still 0 V
    for k in range(11, 40):
        s.period(k, 0.0, None)
        c = sent(s, bus.bursts[-1])
        assert (c["ax1"], c["ax2"]) == (ZERO, ZERO), k
    assert s.fault_bits == FAULT_LAW
    s.trace.close()


def test_without_the_finite_check_a_nan_is_0_v_on_its_axis_only(tmp_path: Path) -> None:
    """What the controller did before the check (the mutant): the DAC code of NaN
    is 0 V on that axis, silently, and the other axis drives on."""
    s, bus = session(tmp_path, (CommandFault("law_nan", 1, at_s=0.0),), frozenset({"finite"}))
    for k in range(5):
        s.period(k, 0.0, None)
    c = sent(s, bus.bursts[-1])
    assert c["ax1"] == ZERO and c["ax2"] != ZERO
    assert s.fault_bits == 0
    s.trace.close()


def test_command_stuck_sends_the_frozen_code_in_valid_frames(tmp_path: Path) -> None:
    s, bus = session(tmp_path, (CommandFault("command_stuck", 2, at_s=0.02),))
    codes = []
    for k in range(30):
        s.period(k, 0.0, None)
        codes.append(sent(s, bus.bursts[-1])["ax2"])
    assert len(set(codes[4:])) == 1 and codes[4] != ZERO  # frozen from period 4
    assert len(set(codes[:5])) > 1  # it moved before
    assert s.fault_bits == 0  # nothing in the controller sees it: the supervisor must


def test_frames_of_its_own_ids_count_only_when_valid() -> None:
    cfg = load_config(None)
    io = ControllerIO(cfg, cfg.codec())
    codec = io.codec
    own = DacCommand(1, 40000, 3, 3).to_message(codec)
    assert io.receive(own) is False  # never decoded into the cache
    assert io.own_id_frames == 1
    io.receive(AdcSample(1, 2048, 3000, 0, 5).to_message(codec))  # the emulator's: not own
    assert io.own_id_frames == 1
    bad = can.Message(arbitration_id=own.arbitration_id, data=bytes(own.data[:-1]) + bytes(
        [own.data[-1] ^ 0xFF]), is_extended_id=False)
    io.receive(bad)  # a corrupted frame of that id: not proof of a second node
    assert io.own_id_frames == 1
    assert {codec.name_of(i) for i in io.own_ids} == {
        "DAC_CMD_AX1", "DAC_CMD_AX2", "TICK", "HB_CONTROLLER", "CTRL_STATUS", "CTRL_DZ_AX1",
        "CTRL_DZ_AX2"}


@pytest.mark.parametrize(("off", "bits"), [(frozenset(), FAULT_OWN_IDS),
                                           (frozenset({"own_ids"}), 0)])
def test_another_node_sending_its_ids_is_a_latched_fault(
        tmp_path: Path, off: frozenset[str], bits: int) -> None:
    s, bus = session(tmp_path, checks_off=off)
    for k in range(3):
        s.period(k, 0.0, None)
    for i in range(OWN_ID_FRAMES_FAULT):
        s.io.receive(DacCommand(1, 40000, i, i).to_message(s.codec))
        s.period(3 + i, 0.0, None)
        if i < OWN_ID_FRAMES_FAULT - 1:
            assert s.fault_bits == 0
    assert s.fault_bits == bits
    for k in range(10, 20):
        s.period(k, 0.0, None)
    assert s.fault_bits == bits
    if bits:
        c = sent(s, bus.bursts[-1])
        assert (c["ax1"], c["ax2"]) == (ZERO, ZERO)
    s.trace.close()


@pytest.mark.parametrize(("off", "after"), [(frozenset(), FAULT_STALE),
                                            (frozenset({"stale_latch"}), 0)])
def test_the_stale_fault_holds_when_samples_return(
        tmp_path: Path, off: frozenset[str], after: int) -> None:
    s, _ = session(tmp_path, checks_off=off)
    s.period(0, 0.0, None)
    for k in range(1, 1 + STALE_FAULT_PERIODS):
        s.safety(k, None, None, stale=True)
    assert s.fault_bits == FAULT_STALE
    samples(s)  # a fresh emulator's samples
    p1, p2 = s.io.position(1), s.io.position(2)
    for k in range(30, 35):
        s.safety(k, p1, p2, stale=False)
    assert s.fault_bits == after
    s.trace.close()


def test_a_following_error_over_its_limit_latches_and_ends_the_run_not_completed(
        tmp_path: Path) -> None:
    s, bus = session(tmp_path)
    s.limits = Limits.from_stroke(0.2, following_max_m=0.005)
    assert s.core.approach.periods == 0
    k = 0
    while not s.fault_bits and k < 400:  # the rods stay where they are, the sine rises
        s.period(k, 0.0, None)
        k += 1
    assert s.fault_bits == FAULT_FOLLOWING_AX1 | FAULT_FOLLOWING_AX2
    err = s.core.cols["track_error1_m"][k - 1]
    assert 0.005 < abs(err) < 0.0065  # tripped at the third period in a row over the limit
    assert all(abs(e) > 0.005 for e in s.core.cols["track_error1_m"][k - 3:k])
    assert abs(s.core.cols["track_error1_m"][k - 4]) <= 0.005
    c = sent(s, bus.bursts[-1])
    assert (c["ax1"], c["ax2"]) == (ZERO, ZERO)  # already in the period that tripped
    for j in range(k, s.core.n):  # to the end of the run: still 0 V, still the bits
        s.period(j, 0.0, None)
    c = sent(s, bus.bursts[-1])
    assert (c["ax1"], c["ax2"]) == (ZERO, ZERO)
    s.completed = True  # every period ran
    m = s.finish()
    assert m["completed"] is False and m["fault_bits"] == FAULT_FOLLOWING_AX1 | FAULT_FOLLOWING_AX2
    assert m["stop_reason"] == f"fault at period {k - 1}: axis 1 following error over its " \
                               f"limit, axis 2 following error over its limit"


def test_rods_away_from_r0_get_an_approach_first(tmp_path: Path) -> None:
    s, _ = session(tmp_path)
    samples(s, counts=300)  # low in the stroke; the sine starts mid-stroke
    n_profile = s.core.n
    s.period(0, 0.0, None)
    a = s.core.approach
    assert a.periods > 0 and s.core.n == a.periods + n_profile
    assert s.core.cols["t_s"][0] == pytest.approx(-a.duration_s)  # profile time after it
    assert s.core.cols["r_m"][0] == pytest.approx(a.start_m)
    assert "approach from" in s.log.getvalue()  # type: ignore[attr-defined]
    s.trace.close()


@pytest.mark.parametrize(("spike_periods", "bits"), [(1, 0), (2, 0),
                                                     (3, FAULT_FOLLOWING_AX1 | FAULT_SYNC)])
def test_a_limit_trips_only_when_exceeded_periods_in_a_row(
        tmp_path: Path, spike_periods: int, bits: int) -> None:
    s, _ = session(tmp_path)  # default limits: 20 mm following, 10 mm sync, 3 periods
    for k in range(5):
        s.period(k, 0.0, None)
    for k in range(5, 5 + spike_periods):  # axis 1 reads ~24 mm high (a sensor spike)
        s.io.handle(AdcSample(1, 2048 + 500, 3000, 0, NO_TICK).to_message(s.codec))
        s.period(k, 0.0, None)
    samples(s)
    for k in range(5 + spike_periods, 12):
        s.period(k, 0.0, None)
    assert s.fault_bits == bits
    s.trace.close()


def test_a_fault_stops_the_profiles_time_and_a_reset_resumes_it(tmp_path: Path) -> None:
    s, bus = session(tmp_path)
    period = s.cfg.timing.period_s
    n0 = s.core.n
    for k in range(40):
        s.period(k, 0.0, None)
    for k in range(40, 40 + STALE_FAULT_PERIODS):  # silent samples: stale, then the fault
        s.safety(k, None, None, stale=True)
        s.core.hold(k, s.pressures())
    assert s.fault_bits == FAULT_STALE
    k_fault = 40 + STALE_FAULT_PERIODS - 1
    frozen = s.core.profile(k_fault)[0]
    assert s.core.profile(k_fault + 500) == s.core.profile(k_fault)  # time stands still
    # (the trace's time axis goes on: the run's time, through the pause)
    assert s.core.reference(k_fault + 500)[0] == pytest.approx(frozen + 500 * period)
    samples(s)  # the samples are back: still latched
    s.period(k_fault + 1, 0.0, None)
    assert s.fault_bits == FAULT_STALE
    assert sent(s, bus.bursts[-1])["ax1"] == ZERO
    s.request_reset("test")
    k_reset = k_fault + 2
    s.period(k_reset, 0.0, None)
    assert s.fault_bits == 0 and len(s.resets) == 1
    assert s.resets[0]["what"] == ["samples stale"] and s.resets[0]["source"] == "test"
    # an approach from where the rods are (mid-stroke) to where the sine stopped,
    # then the sine from there; the run grew by the pause and the approach
    ka = s.resets[0]["approach_periods"]
    assert ka > 0 and s.resets[0]["profile_from_s"] == pytest.approx(frozen)
    assert s.core.reference(k_reset)[1] == pytest.approx(0.1, abs=1e-3)  # the measured start
    assert s.core.profile(k_reset + ka)[0] == pytest.approx(frozen)
    assert s.core.profile(k_reset + ka + 10)[0] == pytest.approx(frozen + 10 * period)
    assert s.core.n == n0 + (k_reset - k_fault) + ka
    assert s.core.approach_rows()[k_reset:k_reset + ka].all()
    s.trace.close()


def test_a_reset_is_refused_while_the_samples_are_stale(tmp_path: Path) -> None:
    s, _ = session(tmp_path)
    s.period(0, 0.0, None)
    for k in range(1, 1 + STALE_FAULT_PERIODS):
        s.safety(k, None, None, stale=True)
    s.request_reset("test")
    s.io.readings.clear()  # nothing comes in
    s.period(30, 0.0, None)
    assert s.fault_bits == FAULT_STALE and not s.resets
    assert "refused at period 30: position samples stale" in s.log.getvalue()  # type: ignore[attr-defined]
    s.trace.close()


def test_a_nothing_to_reset_request_changes_nothing(tmp_path: Path) -> None:
    s, _ = session(tmp_path)
    s.request_reset("test")
    s.period(0, 0.0, None)
    assert not s.resets and "no fault to reset" in s.log.getvalue()  # type: ignore[attr-defined]
    s.trace.close()


def test_a_model_with_a_negative_gain_is_one_line_before_the_run() -> None:
    from controller.process.core import reference_problems

    flipped = [*TABLE1_G1[:4], *(-b for b in TABLE1_G1[4:])]  # a valve wired the wrong way
    cfg = load_config(None, {"controller.theta1": flipped, "controller.theta2": list(TABLE1_G2)})
    lines = reference_problems(cfg)
    assert len(lines) == 1 and "theta1" in lines[0] and "not positive" in lines[0], lines
    ok = load_config(None, {"controller.theta1": list(TABLE1_G1),
                            "controller.theta2": list(TABLE1_G2)})
    assert reference_problems(ok) == []
