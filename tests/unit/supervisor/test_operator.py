"""The ``auto`` operator script and the event log, against an in-process station."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from emulator.station import Station
from supervisor.process.config import SupervisorConfigError, _with_auto_profile, load_process_config
from supervisor.process.driver import EventWriter, operate
from supervisor.process.scan_loop import ScanLoop
from supervisor.state_machine import SupervisorParams, SupervisorStateMachine
from twinrig.station_link import StationLink

pytestmark = pytest.mark.timeout(60)


async def _operate(link: StationLink, events: Path, profile: str = "step",
                   kill_at_s: float | None = None) -> str:
    writer = EventWriter(str(events))

    async def on_scan(out: object) -> None:
        writer.on_scan(out)  # type: ignore[arg-type]
        if kill_at_s is not None and link.station.t_s >= kill_at_s:
            link.kill("controller")

    loop = ScanLoop(link.scan, 0.01, speed=None, on_scan=on_scan)  # station time, back to back
    stop = asyncio.Event()
    task = asyncio.create_task(loop.run(stop))
    try:
        # the operator polls every scan_s of wall time; scans run back to back meanwhile
        loop.scan_s = 0.001
        result = await asyncio.wait_for(operate(loop, profile, stop), timeout=50)
    finally:
        stop.set()
        await task
        writer.close()
    return result


def _states(events: Path) -> list[str]:
    return [json.loads(line)["state"] for line in events.read_text().splitlines()]


def test_operator_runs_the_whole_sequence_and_exits_at_off(tmp_path: Path) -> None:
    seq = _with_auto_profile(SupervisorParams(), "step:0.5")
    link = StationLink(Station(pressurised=False), SupervisorStateMachine(seq))
    events = tmp_path / "events.jsonl"
    assert asyncio.run(_operate(link, events)) == "done"
    assert _states(events) == ["OFF", "PUMP_STARTING", "PRESSURISED", "READY", "RUNNING",
                               "READY", "STOPPING", "OFF"]
    rows = [json.loads(line) for line in events.read_text().splitlines()]
    assert all(r["tripped"] == [] for r in rows)
    assert [r["wall_s"] for r in rows] == sorted(r["wall_s"] for r in rows)


def test_operator_stops_on_estop_and_leaves_the_alarm_latched(tmp_path: Path) -> None:
    seq = _with_auto_profile(SupervisorParams(), "sine:5")
    link = StationLink(Station(pressurised=False), SupervisorStateMachine(seq))
    events = tmp_path / "events.jsonl"
    assert asyncio.run(_operate(link, events, "sine", kill_at_s=2.5)) == "ESTOP"
    states = _states(events)
    assert states[-1] == "ESTOP" and "RUNNING" in states
    last = json.loads(events.read_text().splitlines()[-1])
    assert last["tripped"] == ["HEARTBEAT_CONTROLLER"]


def test_auto_profile_duration_and_errors(tmp_path: Path) -> None:
    seq = _with_auto_profile(SupervisorParams(), "slope:7.5")
    assert seq.profile("slope").duration_s == 7.5  # type: ignore[union-attr]
    assert seq.profile("step") == SupervisorParams().profile("step")
    cfg = tmp_path / "s.toml"
    cfg.write_text('[supervisor]\nauto = "nope:3"\n')
    with pytest.raises(SupervisorConfigError, match=r"auto: no profile 'nope'"):
        load_process_config(cfg)
    cfg.write_text('[supervisor]\nauto = "step:soon"\n')
    with pytest.raises(SupervisorConfigError, match=r"the duration must be seconds"):
        load_process_config(cfg)
    cfg.write_text('[supervisor]\nauto = "step:2"\nevents = "ev.jsonl"\n')
    c = load_process_config(cfg)
    assert c.auto == "step" and c.events == str(tmp_path / "ev.jsonl")


def test_a_fault_heartbeat_cleared_within_one_scan_still_counts() -> None:
    """FAULT then RUNNING heartbeats of the controller between two scans: the scan's
    input image says controller fault (the supervisor must not miss a short fault)."""
    from bus.codec import Codec
    from bus.messages import Heartbeat, Process, ProcessState
    from supervisor.process.bus_side import BusSupervisor
    from supervisor.process.config import SupervisorProcessConfig

    codec = Codec()

    alive = iter(range(1, 10))  # the controller counts its heartbeats

    def hb(state: ProcessState, code: int) -> object:
        return Heartbeat(Process.CONTROLLER, state, next(alive), code).to_message(codec)

    queue = [hb(ProcessState.RUNNING, 0), hb(ProcessState.FAULT, 1), hb(ProcessState.RUNNING, 0)]
    node = BusSupervisor(SupervisorProcessConfig(opcua_enabled=False), codec,
                         lambda: queue.pop(0) if queue else None, lambda m: None, lambda: 1.0)
    node.scan()
    assert node.inputs.controller_fault is True
    assert node.controller_state is ProcessState.RUNNING  # the newest heartbeat
    node.scan()  # nothing new: the fault was latched by the scan that saw it, not kept
    assert node.inputs.controller_fault is False


def test_scan_priority_follows_the_deployment_timing_table(tmp_path: Path) -> None:
    cfg = tmp_path / "d.toml"
    cfg.write_text("[supervisor]\nopcua_enabled = false\n")
    assert load_process_config(cfg).rt_priority == 15  # below the loops' default 20
    cfg.write_text("[timing]\nrt_priority = 0\n[supervisor]\n")
    assert load_process_config(cfg).rt_priority == 0  # off for the loops: off here too
    cfg.write_text("[timing]\nrt_priority = 50\n")
    assert load_process_config(cfg).rt_priority == 45
    cfg.write_text("[timing]\nrt_priority = 0\n[supervisor]\nrt_priority = 12\n")
    assert load_process_config(cfg).rt_priority == 12  # its own key wins
    cfg.write_text("[timing]\nrt_priority = 200\n")
    with pytest.raises(SupervisorConfigError, match=r"\[timing\] rt_priority must be an integer"):
        load_process_config(cfg)
