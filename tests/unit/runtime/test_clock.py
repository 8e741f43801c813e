"""timerfd periodic timer: absolute grid, missed periods counted, no catch-up burst."""

from __future__ import annotations

import asyncio
import time

import pytest

from runtime.clock import PeriodicTimer, timerfd_available
from runtime.stats import Percentiles

pytestmark = [pytest.mark.timeout(30),
              pytest.mark.skipif(not timerfd_available(), reason="no timerfd (not Linux)")]


def test_deadlines_are_an_absolute_grid() -> None:
    with PeriodicTimer(0.002) as timer:
        t0 = timer.start()
        seen = [timer.wait() for _ in range(20)]
    assert all(e is not None for e in seen)
    total = sum(1 + e.missed for e in seen if e is not None)
    last = seen[-1]
    assert last is not None and last.index == total - 1
    assert last.deadline == pytest.approx(t0 + last.index * 0.002, abs=1e-9)
    for e in seen:
        assert e is not None and e.woke >= e.deadline  # never early


def test_missed_periods_are_counted_and_not_replayed() -> None:
    with PeriodicTimer(0.002) as timer:
        timer.start()
        first = timer.wait()
        time.sleep(0.0105)  # busy elsewhere: about five deadlines pass
        late = timer.wait()
        nxt = timer.wait()
    assert first is not None and late is not None and nxt is not None
    assert late.missed >= 4 and late.index == first.index + 1 + late.missed
    assert nxt.index == late.index + 1 + nxt.missed
    # no burst: the wake-up after the late one waits for the next deadline
    assert nxt.woke >= late.deadline + 0.002 * (1 + nxt.missed)


def test_nonblocking_read_without_expiry_is_none() -> None:
    with PeriodicTimer(1.0, nonblocking=True) as timer:
        timer.start(time.monotonic() + 10.0)
        assert timer.read() is None


def test_asyncio_reader_runs_on_each_expiry() -> None:
    got: list[int] = []

    async def go() -> None:
        loop = asyncio.get_running_loop()
        done = asyncio.Event()
        timer = PeriodicTimer(0.005, nonblocking=True)

        def on_expiry(e: object) -> None:
            got.append(e.index)  # type: ignore[attr-defined]
            if len(got) == 10:
                done.set()

        timer.attach(loop, on_expiry)
        timer.start()
        try:
            await asyncio.wait_for(done.wait(), 5.0)
        finally:
            timer.close()

    asyncio.run(go())
    assert got == sorted(got) and len(set(got)) == 10


def test_bad_period() -> None:
    with pytest.raises(ValueError, match="period_s"):
        PeriodicTimer(0.0)


@pytest.mark.parametrize(("values", "p50", "p99", "mx"), [
    ([], None, None, None),
    ([3.0], 3.0, 3.0, 3.0),
    ([1.0, 2.0], 1.5, 2.0, 2.0),
    (list(range(1, 101)), 50.5, 99, 100),
])
def test_percentiles(values: list[float], p50: float | None, p99: float | None,
                     mx: float | None) -> None:
    p = Percentiles()
    for v in values:
        p.add(float(v))
    assert p.summary() == {"p50": p50, "p99": p99, "max": mx}


def test_gc_watch_freezes_the_start_up_heap_and_times_collections() -> None:
    import gc

    from runtime.clock import GcWatch

    junk = [[i] for i in range(50_000)]  # a start-up heap
    w = GcWatch().start()
    try:
        assert gc.get_freeze_count() >= len(junk)  # out of every later collection
        cycle: list[object] = []
        cycle.append(cycle)
        del cycle
        gc.collect()
        s = w.summary()
        assert s["collections"] >= 1 and s["full"] >= 1
        assert 0.0 < s["max_pause_s"] <= s["total_s"]
    finally:
        w.stop()
        gc.unfreeze()
    n = w.collections
    gc.collect()
    assert w.collections == n  # stopped: no longer counting


def test_stopwatch_tells_its_thread_from_the_others() -> None:
    """``elapsed`` counts every thread's CPU; ``thread_cpu_s`` only the one that made
    the stopwatch (a report splits the run loop from the bus's threads with it)."""
    import threading

    from runtime.clock import Stopwatch

    def burn(seconds: float) -> None:
        start = time.thread_time()
        while time.thread_time() - start < seconds:
            pass

    watch = Stopwatch()
    worker = threading.Thread(target=burn, args=(0.2,))
    worker.start()
    worker.join()  # this thread sleeps meanwhile
    burn(0.05)
    wall_s, cpu_s = watch.elapsed()
    own = watch.thread_cpu_s()
    assert cpu_s >= 0.24
    assert 0.05 <= own < 0.15
    assert wall_s >= 0.2


def test_gc_watch_keeps_each_long_pause_with_its_time_generation_and_thread() -> None:
    """A pause over ``long_s`` is kept with when it came, its generation, what it
    collected and the thread it ran in (a report tells the run's phases apart by it)."""
    import gc
    import threading

    from runtime.clock import GcWatch

    w = GcWatch(long_s=0.0, keep=3).start()
    try:
        def collect() -> None:
            cycle: list[object] = []
            cycle.append(cycle)
            del cycle
            gc.collect(1)

        t = threading.Thread(target=collect, name="allocator")
        t.start()
        t.join()
        for _ in range(4):
            gc.collect()
    finally:
        w.stop()
    first = w.long_pauses[0]
    assert first["thread"] == "allocator" and first["generation"] == 1
    assert int(first["collected"]) >= 1  # the cycle
    assert 0.0 <= float(first["at_s"]) < 5.0 and float(first["pause_s"]) > 0.0
    assert len(w.long_pauses) == 3 and w.long_count == w.collections >= 5  # kept: the first 3
    assert w.summary()["long"] == w.long_count
