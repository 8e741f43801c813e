"""The processes at another control period: the emulator's ticks per period (lockstep:
the TICK's PERIOD_US; realtime: the phased ADC schedule), the controller's counts in
periods (heartbeat, status, stale fault), and the models' period."""

from __future__ import annotations

import io as text_io
from pathlib import Path

import pytest

from bus.messages import NO_TICK, AdcPressures, AdcSample, DacCommand, Tick
from controller.process.core import ControllerCore
from controller.process.session import FAULT_STALE, Session
from emulator.process.core import PHASED_TICKS, EmulatorCore, phased_ticks
from emulator.station import IO_TICK_S
from paper.arx import TABLE1_G1, TABLE1_G2, resample_arx
from runtime.config import PLANT_TICK_S, load_config
from tests.unit.processes.test_controller_checks import BurstBus


def test_the_config_tick_is_the_stations() -> None:
    assert PLANT_TICK_S == IO_TICK_S


@pytest.mark.parametrize(("ticks", "phased"), [(1, (0,)), (2, (0,)), (3, (0, 1)),
                                               (4, (0, 1, 2)), (5, (0, 2, 3)),
                                               (10, (0, 7, 8)), (20, (0, 17, 18))])
def test_the_phased_adc_schedule_answers_and_comes_fresh_before_the_next_period(
        ticks: int, phased: tuple[int, ...]) -> None:
    assert phased_ticks(ticks) == phased
    assert PHASED_TICKS == (0, 2, 3)


def _core(**over: object) -> tuple[EmulatorCore, text_io.StringIO]:
    log = text_io.StringIO()
    cfg = load_config(None, {"emulator.clock": "lockstep", "emulator.start_mm": 20.0, **over})
    return EmulatorCore(cfg, log=log), log


@pytest.mark.parametrize("period_ms", [1, 2, 10, 20])
def test_the_lockstep_advance_is_the_ticks_the_tick_frame_states(period_ms: int) -> None:
    core, log = _core()  # its own config says 5 ms: the controller's TICK wins
    for k in range(3):
        core.on_frame(DacCommand(1, 40000, 0, k))
        core.on_frame(DacCommand(2, 30000, 0, k))
        core.on_frame(Tick(k, period_ms * 1000))
        assert core.lockstep_ready()
        core.lockstep_advance()
        assert core.station.ticks == (k + 1) * period_ms
    assert core.stats.ticks == 3 * period_ms and core.stats.periods == 3
    assert log.getvalue().count("lockstep follows the TICK") == 1


def test_a_tick_frame_with_the_configs_period_says_nothing() -> None:
    core, log = _core(**{"timing.period_s": 0.002})
    assert core.ticks_per_period == 2
    core.on_frame(DacCommand(1, 40000, 0, 0))
    core.on_frame(DacCommand(2, 30000, 0, 0))
    core.on_frame(Tick(0, 2000))
    core.lockstep_advance()
    assert core.station.ticks == 2 and log.getvalue() == ""


@pytest.mark.parametrize("period_us", [2500, 500, 25000])
def test_a_tick_of_a_period_the_plant_cannot_run_is_refused(period_us: int) -> None:
    core, log = _core()
    core.on_frame(DacCommand(1, 40000, 0, 0))
    core.on_frame(DacCommand(2, 30000, 0, 0))
    core.on_frame(Tick(0, period_us))
    assert not core.lockstep_ready() and core.stats.rejected == 1
    assert f"TICK PERIOD_US {period_us}: the period must be" in log.getvalue()


def _session(tmp_path: Path, period_s: float) -> tuple[Session, BurstBus]:
    # what is counted does not depend on the models: Table 1's numbers, stated at the period
    cfg = load_config(None, {"controller.clock": "lockstep", "controller.scenario": "sine",
                             "timing.period_s": period_s, "controller.theta1": list(TABLE1_G1),
                             "controller.theta2": list(TABLE1_G2),
                             "controller.theta_period_s": period_s})
    bus = BurstBus()
    s = Session(cfg, tmp_path, bus, text_io.StringIO())
    for axis in (1, 2):  # mid-stroke, where the sine starts
        s.io.handle(AdcSample(axis, 2048, 3000, 0, NO_TICK).to_message(s.codec))
        s.io.handle(AdcPressures(axis, 1500, 1500, 0, NO_TICK).to_message(s.codec))
    return s, bus


@pytest.mark.parametrize(("period_s", "hb", "status", "stale"), [
    (0.002, 50, 5, 50), (0.005, 20, 2, 20), (0.010, 10, 1, 10)])
def test_what_the_controller_counts_in_periods_stays_the_same_time(
        tmp_path: Path, period_s: float, hb: int, status: int, stale: int) -> None:
    """Heartbeat every 100 ms, CTRL_STATUS every 10 ms, the stale fault after 100 ms."""
    s, bus = _session(tmp_path, period_s)
    assert (s.hb_periods, s.status_every, s.stale_fault_periods) == (hb, status, stale)
    n = 2 * hb + 1
    for k in range(n):
        s.period(k, 0.0, None)
    names = [[s.codec.name_of(m.arbitration_id) for m in b] for b in bus.bursts]
    assert [k for k, b in enumerate(names) if "HB_CONTROLLER" in b] == [0, hb, 2 * hb]
    assert [k for k, b in enumerate(names) if "CTRL_STATUS" in b] == list(range(0, n, status))
    tick = s.io.tick_message(0)
    assert tick is not None and s.codec.decode(tick).raw["PERIOD_US"] == round(period_s * 1e6)
    for k in range(n, n + stale - 1):
        s.safety(k, None, None, stale=True)
    assert s.fault_bits == 0
    s.safety(n + stale, None, None, stale=True)
    assert s.fault_bits == FAULT_STALE
    s.trace.close()


def test_models_of_another_period_are_resampled_and_recorded() -> None:
    cfg = load_config(None, {"timing.period_s": 0.010, "controller.resample_models": True,
                             "controller.theta1": list(TABLE1_G1),
                             "controller.theta2": list(TABLE1_G2)})
    core = ControllerCore.from_config(cfg, cfg.controller.theta1, cfg.controller.theta2)
    assert core.models["resampled"] and core.models["identified_period_s"] == 0.005
    assert core.theta1 == resample_arx(TABLE1_G1, 0.005, 0.010)
    assert core.law.params.period_s == core.law.params.theta_period_s == 0.010
    assert core.models["identified"]["axis2"] == list(TABLE1_G2)
    same = ControllerCore.from_config(load_config(None), TABLE1_G1, TABLE1_G2)
    assert same.models == {"period_s": 0.005, "identified_period_s": 0.005, "resampled": False}
    assert same.theta1 == TABLE1_G1
