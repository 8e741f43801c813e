"""The bus reference in the controller process (scenario "bus"): frames of a vendor DBC
encoded by cantools here, decoded and converted by the bus side, taken each period; a
stale reference holds its last value, then latches FAULT_REFERENCE_STALE; one outside
the stroke latches FAULT_REFERENCE_RANGE. No bus, no clock: periods stepped by hand with
the frames' arrival times set."""

from __future__ import annotations

import io as text_io
import math
import time
from pathlib import Path

import can
import cantools
import pytest

from controller.process.session import (
    FAULT_NAMES,
    FAULT_REFERENCE_RANGE,
    FAULT_REFERENCE_STALE,
    STALE_FAULT_PERIODS,
    Session,
)
from paper.arx import TABLE1_G1, TABLE1_G2
from runtime.config import load_config
from tests.unit.processes.test_controller_checks import BurstBus, samples

ROOT = Path(__file__).resolve().parents[3]
DBC = ROOT / "tests" / "integration" / "vendor_dbc" / "vendor_reference.dbc"
DB = cantools.database.load_file(str(DBC))
T = 0.005


def session(tmp_path: Path, roles: str) -> Session:
    path = tmp_path / "rig.toml"
    path.write_text(
        f'[bus]\ndbc = "{DBC}"\n[controller]\nclock = "realtime"\nscenario = "bus"\n'
        f"duration_s = 1.0\ntheta1 = {list(TABLE1_G1)}\ntheta2 = {list(TABLE1_G2)}\n"
        '[signals]\nposition_ax1 = "POS_AX1.POSITION"\nposition_ax2 = "POS_AX2.POSITION"\n'
        'command_ax1 = "VALVE_CMD_AX1.SETPOINT"\ncommand_ax2 = "VALVE_CMD_AX2.SETPOINT"\n'
        f'command_seq = "ALIVE"\n{roles}')
    return Session(load_config(path), tmp_path, BurstBus(), text_io.StringIO())


def frame(name: str, at: float, **values: float) -> can.Message:
    m = DB.get_message_by_name(name)
    return can.Message(arbitration_id=m.frame_id, data=m.encode(values), is_extended_id=False,
                       timestamp=at)


def feed(s: Session, at: float, y_m: float = 0.05, ref_mm: tuple[float, float] | None = None,
         ) -> None:
    for axis in (1, 2):
        s.io.receive(frame(f"POS_AX{axis}", at, POSITION=y_m, SAMPLE_CNT=0))
    if ref_mm is not None:
        s.io.receive(frame("REF_POS", at, REF_AX1=ref_mm[0], REF_AX2=ref_mm[1]))


PER_AXIS = 'reference_ax1 = "REF_POS.REF_AX1"\nreference_ax2 = "REF_POS.REF_AX2"\n'


def test_the_reference_frame_is_decoded_in_mm_and_taken_in_metres(tmp_path: Path) -> None:
    s = session(tmp_path, PER_AXIS)
    assert s.io.reference() is None
    now = time.time()
    feed(s, now, ref_mm=(80.0, 70.0))
    refs = s.io.reference()
    assert refs is not None
    assert (refs[0].value, refs[1].value) == pytest.approx((0.080, 0.070))
    s.period(0, time.monotonic(), None)
    assert s.core.per_axis
    a = s.core.approach  # from 50 mm to (80, 70): the way of axis 1 at 20 mm/s
    assert (a.target_m, a.target2_m) == pytest.approx((0.080, 0.070))
    assert a.periods == 300
    k = a.periods + 3
    feed(s, time.time(), ref_mm=(90.0, 60.0))
    s.period(k, time.monotonic(), None)
    cols = s.core.cols
    assert (cols["r_m"][k], cols["r2_m"][k]) == pytest.approx((0.090, 0.060))
    assert s.fault_bits == 0
    s.trace.close()


def test_one_signal_is_both_axes_reference(tmp_path: Path) -> None:
    s = session(tmp_path, 'reference = "REF_POS.REF_AX2"\n')
    feed(s, time.time(), ref_mm=(80.0, 55.0))
    s.period(0, time.monotonic(), None)
    assert not s.core.per_axis
    assert s.core.cols["r_m"][0] == s.core.cols["r2_m"][0]
    assert s.core.approach.target_m == pytest.approx(0.055)
    s.trace.close()


def test_a_stale_reference_holds_the_last_value_then_latches(tmp_path: Path) -> None:
    s = session(tmp_path, PER_AXIS)
    feed(s, time.time(), y_m=0.08, ref_mm=(80.0, 80.0))
    s.period(0, time.monotonic(), None)
    assert s.core.approach.periods == 0
    feed(s, time.time(), y_m=0.08, ref_mm=(82.0, 81.0))
    s.period(1, time.monotonic(), None)
    assert s.core.cols["r_m"][1] == pytest.approx(0.082)
    time.sleep(0.025)  # the reference frame is now older than max_sample_age_s (20 ms)
    stale_from = k = 2
    while k < 2 + STALE_FAULT_PERIODS + 5 and not s.fault_bits:
        feed(s, time.time(), y_m=0.08)  # the positions stay fresh
        s.period(k, time.monotonic(), None)
        k += 1
    assert k - stale_from == STALE_FAULT_PERIODS  # the 20th stale period latched it
    cols = s.core.cols
    assert s.fault_bits == FAULT_REFERENCE_STALE
    assert FAULT_NAMES[FAULT_REFERENCE_STALE] == "reference stale"
    held = cols["r_m"][stale_from:k - 1]
    assert len(held) >= STALE_FAULT_PERIODS - 1
    assert list(held) == pytest.approx([0.082] * len(held))  # the last value
    assert list(cols["r2_m"][stale_from:k - 1]) == pytest.approx([0.081] * len(held))
    assert list(cols["v1_v"][stale_from:k - 2]) != [0.0] * (k - 2 - stale_from)  # still driving
    assert cols["v1_v"][k - 1] == 0.0 and cols["v2_v"][k - 1] == 0.0  # the fault: 0 V
    feed(s, time.time(), y_m=0.08, ref_mm=(82.0, 81.0))  # the reference returns
    s.period(k, time.monotonic(), None)
    assert s.fault_bits == FAULT_REFERENCE_STALE and cols["v1_v"][k] == 0.0  # latched
    assert "no fresh reference" in s.log.getvalue()  # type: ignore[attr-defined]
    s.trace.close()


def test_the_reference_age_uses_the_frames_arrival(tmp_path: Path) -> None:
    s = session(tmp_path, PER_AXIS)
    feed(s, time.time(), ref_mm=(50.0, 50.0))
    s.period(0, time.monotonic(), None)
    feed(s, time.time() - 0.05, ref_mm=(60.0, 60.0))  # a frame that arrived 50 ms ago
    s.take_reference(1, time.time())
    assert s.core.bus_r == pytest.approx((0.05, 0.05))  # not taken: stale
    s.take_reference(2, time.time() - 0.045)  # as seen 45 ms earlier: 5 ms old
    assert s.core.bus_r == pytest.approx((0.06, 0.06))
    s.trace.close()


def test_a_reference_outside_the_stroke_is_never_used(tmp_path: Path) -> None:
    s = session(tmp_path, PER_AXIS)
    feed(s, time.time(), ref_mm=(50.0, 50.0))
    s.period(0, time.monotonic(), None)
    feed(s, time.time(), ref_mm=(50.0, 230.0))  # the DBC holds it, the stroke (200 mm) not
    s.period(1, time.monotonic(), None)
    assert s.fault_bits == FAULT_REFERENCE_RANGE
    assert s.core.cols["r2_m"][1] == pytest.approx(0.05)  # the value before, never 230 mm
    assert s.core.cols["v1_v"][1] == 0.0 and s.core.cols["v2_v"][1] == 0.0
    assert "reference 230.0 mm at period 1 is outside 0..200 mm" in \
        s.log.getvalue()  # type: ignore[attr-defined]
    s.completed = True
    m = s.finish()
    assert m["completed"] is False and m["fault_bits"] == FAULT_REFERENCE_RANGE
    assert m["stop_reason"] == "fault at period 1: reference out of range"


def test_every_fault_bit_is_in_the_dbc_comment() -> None:
    twinrig = cantools.database.load_file(str(ROOT / "bus" / "twinrig.dbc"))
    comment = twinrig.get_message_by_name("HB_CONTROLLER").get_signal_by_name(
        "FAULT_CODE").comment
    for bit in FAULT_NAMES:
        assert f" {bit} " in comment, bit
    assert "256 reference stale" in comment and "1024 reference out of range" in comment


def test_the_first_reference_is_the_approach_target_whatever_its_age(tmp_path: Path) -> None:
    s = session(tmp_path, PER_AXIS)
    feed(s, time.time(), ref_mm=(60.0, 60.0))
    s.io.receive(frame("REF_POS", time.time() - 0.05, REF_AX1=70.0, REF_AX2=65.0))
    s.period(0, time.monotonic(), None)  # 50 ms old already at period 0
    assert s.core.approach.target_m == pytest.approx(0.070)
    assert s.core.approach.target2_m == pytest.approx(0.065)
    assert s.fault_bits == 0
    for k in range(1, STALE_FAULT_PERIODS):
        feed(s, time.time())
        s.period(k, time.monotonic(), None)
    assert s.fault_bits == FAULT_REFERENCE_STALE  # it counted from period 0
    s.trace.close()


def test_the_approach_drives_to_the_profile_files_start(tmp_path: Path) -> None:
    # twinrig's own DBC and emulator frames: rods at ~15 mm, the file starts at 60 / 50 mm
    prof = tmp_path / "p.csv"
    prof.write_text("t [s], r1 [mm], r2 [mm]\n0, 60, 50\n2, 80, 70\n")
    cfg = load_config(None, {
        "controller.clock": "lockstep", "controller.scenario": "file",
        "controller.profile": str(prof), "controller.theta1": list(TABLE1_G1),
        "controller.theta2": list(TABLE1_G2)})
    s = Session(cfg, tmp_path, BurstBus(), text_io.StringIO())
    samples(s, counts=300)  # 14.65 mm
    s.period(0, time.monotonic(), None)
    a = s.core.approach
    assert (a.target_m, a.target2_m) == (pytest.approx(0.060), pytest.approx(0.050))
    assert a.periods == math.ceil((0.060 - 300 * 0.2 / 4095) / 0.02 / T)  # the longer way
    assert s.core.n == a.periods + 400  # then the file's 2 s
    assert "to r(0) = 60.0 / 50.0 mm" in s.log.getvalue()  # type: ignore[attr-defined]
    s.trace.close()


def test_a_reset_waits_for_a_fresh_reference_then_approaches_it(tmp_path: Path) -> None:
    s = session(tmp_path, PER_AXIS)
    feed(s, time.time(), y_m=0.05, ref_mm=(50.0, 50.0))
    s.period(0, time.monotonic(), None)
    time.sleep(0.025)  # the reference goes stale
    k = 1
    while not s.fault_bits and k < 40:
        feed(s, time.time(), y_m=0.05)
        s.period(k, time.monotonic(), None)
        k += 1
    assert s.fault_bits == FAULT_REFERENCE_STALE
    s.request_reset("test")
    feed(s, time.time(), y_m=0.05)
    s.period(k, time.monotonic(), None)  # still stale: refused
    assert s.fault_bits == FAULT_REFERENCE_STALE
    assert "refused" in s.log.getvalue() and "reference stale" in \
        s.log.getvalue()  # type: ignore[attr-defined]
    s.request_reset("test")
    feed(s, time.time(), y_m=0.05, ref_mm=(70.0, 60.0))  # the source is back
    s.period(k + 1, time.monotonic(), None)
    assert s.fault_bits == 0 and s.resets and s.resets[-1]["bits"] == FAULT_REFERENCE_STALE
    seg = s.core._segments[-1]  # the approach after the reset: to the reference now
    assert seg[1] is not None and seg[1].target_m == pytest.approx(0.070)
    assert seg[1].target2_m == pytest.approx(0.060)
    s.trace.close()
