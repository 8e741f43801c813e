"""The PLC I/O modules' communication watchdog: substitute values (all off) when
the DO images stop, the images again once an all-off image acknowledges; unarmed
it never acts."""

from __future__ import annotations

from dataclasses import replace

import pytest

from emulator.plc import AxisReading, Plc, PlcOutputs, PlcParams, all_on
from emulator.station import Station, StationParams

SCAN_S = PlcParams().scan_s


def _station(io_timeout_s: float | None, pressurised: bool = False) -> Station:
    base = StationParams()
    return Station(replace(base, plc=replace(base.plc, io_timeout_s=io_timeout_s)),
                   pressurised=pressurised)


def test_outputs_off_after_the_timeout_and_back_when_images_return() -> None:
    st = _station(0.1)
    st.write_outputs(all_on())  # a valid PLC_DO at t = 0: armed
    # the supervisor's 20 ms cycle keeps it fed
    for _ in range(20):
        st.run(0.02)
        assert st.plc.applied == all_on() and not st.plc.io_timed_out
        st.write_outputs(all_on())
    t_last = st.t_s
    # the images stop: outputs stay on up to the timeout, off at the first scan after it
    off_at = None
    while st.t_s < t_last + 0.2:
        st.tick()
        if st.plc.applied == PlcOutputs():
            off_at = st.t_s - t_last
            break
        assert st.plc.applied == all_on()
    # (seen at the end of the 1 ms tick whose start ran the scan)
    assert off_at is not None and 0.1 < off_at <= 0.1 + SCAN_S + 0.001 + 1e-9
    assert st.plc.io_timed_out and not st.read_inputs().amp_enabled_1
    assert not st.amps[0].enabled and not st.amps[1].enabled
    # substitute values hold while nothing comes
    st.run(0.5)
    assert st.plc.applied == PlcOutputs()
    # a valid image again (one queued before the outage): the outputs stay off
    st.write_outputs(all_on())
    st.run(5 * SCAN_S)
    assert st.plc.applied == PlcOutputs() and st.plc.io_timed_out
    # the master acknowledges with the safe image; from then on they follow
    st.write_outputs(PlcOutputs())
    st.run(SCAN_S + 0.001)
    assert not st.plc.io_timed_out
    st.write_outputs(all_on())
    st.run(SCAN_S + 0.001)
    assert st.plc.applied == all_on()


def test_supply_vents_and_valves_close_after_the_timeout() -> None:
    st = _station(0.1, pressurised=False)
    for _ in range(100):  # 2 s of a supervisor pressurising the rig
        st.write_outputs(all_on())
        st.run(0.02)
    assert st.truth(1).ps_pa > 5e6 and st.truth(2).ps_pa > 5e6
    st.write_dac(1, 65535)
    st.run(0.45)  # the supervisor is gone
    assert st.truth(1).ps_pa < 1e6 and st.truth(2).ps_pa < 1e6
    assert st.valve_input_v(1) == 0.0


@pytest.mark.parametrize("io_timeout_s", [None, 0.1])
def test_never_armed_without_a_timed_image(io_timeout_s: float | None) -> None:
    """Lockstep without a supervisor: the pressurised start (no image over the bus)
    does not arm it; no watchdog at all (None) never acts either."""
    st = _station(io_timeout_s, pressurised=True)
    st.run(2.0)
    assert st.plc.applied == all_on() and not st.plc.io_timed_out
    if io_timeout_s is None:
        st.write_outputs(all_on())
        st.run(2.0)
        assert st.plc.applied == all_on()


def test_plc_alone_and_its_parameter() -> None:
    plc = Plc(PlcParams(io_timeout_s=0.05))
    r = AxisReading(pos_m=0.1, ps_pa=5e6, motor_speed=1.0, stroke_m=0.2)
    plc.write_outputs(all_on(), t_s=0.0)
    assert plc.scan(0.05, r, r) == all_on()  # exactly the timeout: still fed
    assert plc.scan(0.06, r, r) == PlcOutputs() and plc.io_timed_out
    assert not plc.inputs.amp_enabled_1
    plc.write_outputs(all_on(), t_s=0.07)  # not an acknowledgement: still off
    assert plc.scan(0.07, r, r) == PlcOutputs() and plc.io_timed_out
    plc.write_outputs(PlcOutputs(), t_s=0.08)  # the safe image acknowledges
    assert plc.scan(0.08, r, r) == PlcOutputs() and not plc.io_timed_out
    plc.estop_pressed = True
    plc.write_outputs(all_on(), t_s=0.09)
    assert plc.scan(0.09, r, r) == PlcOutputs() and not plc.io_timed_out  # the e-stop wins
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="io_timeout_s"):
            PlcParams(io_timeout_s=bad)
