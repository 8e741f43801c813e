"""ScanLoop: commands reach the next scan and get its result; timerfd pacing; clean stop."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence

import pytest

from bus.messages import SupervisorState as S
from supervisor.process.scan_loop import ScanLoop
from supervisor.state_machine import Command, SupervisorOutputs, SupervisorStateMachine
from tests.unit.supervisor.helpers import healthy

pytestmark = pytest.mark.timeout(20)


class Clocked:
    """A state machine scanned at 10 ms steps of its own clock, recording the commands."""

    def __init__(self) -> None:
        self.sm = SupervisorStateMachine()
        self.t_s = 0.0
        self.seen: list[tuple[Command, ...]] = []

    def scan(self, cmds: Sequence[Command]) -> SupervisorOutputs:
        self.seen.append(tuple(cmds))
        out = self.sm.step(self.t_s, healthy(), cmds)
        self.t_s += 0.01
        return out


async def test_commands_are_applied_at_the_next_scan_and_resolved() -> None:
    plant = Clocked()
    loop = ScanLoop(plant.scan, 0.01, speed=None)
    stop = asyncio.Event()
    task = asyncio.create_task(loop.run(stop))
    r1, r2 = await asyncio.gather(loop.submit(Command.select_profile("sine")),
                                  loop.submit(Command.select_profile("x")))
    assert r1.accepted and not r2.accepted
    assert (Command.select_profile("sine"), Command.select_profile("x")) in plant.seen
    res = await loop.submit(Command.start())
    assert res.accepted and res.state is S.PUMP_STARTING
    stop.set()
    await task
    assert loop.scans == len(plant.seen) and loop.last is not None


async def test_timed_loop_scans_on_the_timer_and_reports_lateness() -> None:
    plant = Clocked()
    published: list[int] = []

    async def on_scan(out: SupervisorOutputs) -> None:
        published.append(out.scan_cnt)

    loop = ScanLoop(plant.scan, 0.01, speed=2.0, on_scan=on_scan)  # a 5 ms wall period
    stop = asyncio.Event()
    task = asyncio.create_task(loop.run(stop))
    await asyncio.sleep(0.2)
    res = await loop.submit(Command.estop())
    stop.set()
    await task
    assert res.state is S.ESTOP
    assert 10 <= loop.scans + loop.missed <= 60  # ~40 periods in 0.2 s
    assert published == list(range(1, loop.scans + 1))
    t = loop.timing()
    assert t.scan_period_s == 0.01 and 0.0 <= t.scan_lateness_p50_s <= t.scan_lateness_max_s


async def test_stop_cancels_commands_that_never_got_a_scan() -> None:
    def never(cmds: Sequence[Command]) -> SupervisorOutputs:
        raise AssertionError("no scan expected")

    loop = ScanLoop(never, 10.0, speed=1.0)  # first deadline far away
    stop = asyncio.Event()
    task = asyncio.create_task(loop.run(stop))
    pending = asyncio.create_task(loop.submit(Command.start()))
    await asyncio.sleep(0.02)
    stop.set()
    await task
    with pytest.raises(asyncio.CancelledError):
        await pending


@pytest.mark.parametrize(("kw", "match"), [({"scan_s": 0.0}, "scan_s"),
                                           ({"scan_s": 0.01, "speed": 0.0}, "speed")])
def test_parameters_validated(kw: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ScanLoop(lambda c: None, **kw)  # type: ignore[arg-type, return-value]
