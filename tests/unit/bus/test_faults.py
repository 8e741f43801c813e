"""Seeded fault wrapper: deterministic, and the codec catches what it injects."""

from __future__ import annotations

import dataclasses
import itertools
import time
from typing import Any

import can
import pytest

from bus.codec import Codec
from bus.decoded import DecodeFailure
from bus.faults import (
    Babble,
    BurstLoss,
    Corrupt,
    Delay,
    Duplicate,
    FaultConfig,
    FaultCounts,
    FaultyBus,
    Forge,
    Freeze,
    Garbage,
    Reorder,
    Silence,
    counts_dict,
)
from bus.messages import AdcSample, DacCommand

pytestmark = pytest.mark.timeout(30)

_channels = itertools.count()


def run(config: FaultConfig, frames: list[can.Message]) -> tuple[list[can.Message], FaultyBus]:
    channel = f"faults-{next(_channels)}"
    with can.Bus(interface="virtual", channel=channel) as tx:
        rx = FaultyBus(can.Bus(interface="virtual", channel=channel), config)
        for m in frames:
            tx.send(m)
        out = []
        while (m := rx.recv(timeout=0.05)) is not None:
            out.append(m)
        rx.shutdown()
    return out, rx


def frames(codec: Codec, n: int = 200) -> list[can.Message]:
    return [
        (
            DacCommand(1, 100 * k, k % 256, k) if k % 2 else AdcSample(2, k, k, k % 256, k)
        ).to_message(codec)
        for k in range(n)
    ]


def key(msgs: list[can.Message]) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in msgs]


def test_same_seed_same_faults() -> None:
    codec = Codec()
    cfg = FaultConfig(drop=0.1, corrupt=0.1, duplicate=0.1, garbage=0.1, seed=7)
    a, _ = run(cfg, frames(codec))
    b, _ = run(cfg, frames(codec))
    c, _ = run(
        FaultConfig(drop=0.1, corrupt=0.1, duplicate=0.1, garbage=0.1, seed=8), frames(codec)
    )
    assert key(a) == key(b) and key(a) != key(c)


def test_no_faults_is_transparent() -> None:
    codec = Codec()
    sent = frames(codec, 50)
    got, rx = run(FaultConfig(), sent)
    assert key(got) == key(sent) and rx.counts.dropped == 0


def test_every_single_bit_flip_is_caught_by_the_crc() -> None:
    codec = Codec()
    got, rx = run(FaultConfig(corrupt=1.0, seed=1), frames(codec))
    assert rx.counts.corrupted == len(got) == 200
    for m in got:
        assert codec.try_decode(m) is None
    assert codec.stats.bad_checksum == 200


def test_drops_and_duplicates_counted() -> None:
    codec = Codec()
    got, rx = run(FaultConfig(drop=0.3, duplicate=0.2, seed=3), frames(codec))
    assert len(got) == 200 - rx.counts.dropped + rx.counts.duplicated
    assert rx.counts.dropped > 0 and rx.counts.duplicated > 0


def test_garbage_never_escapes_a_receive_loop() -> None:
    codec = Codec()
    got, rx = run(FaultConfig(garbage=0.5, seed=5), frames(codec))
    decoded = [d for m in got if (d := codec.try_decode(m)) is not None]
    assert len(decoded) == 200
    s = codec.stats
    assert s.unknown + s.malformed == rx.counts.garbage > 0


def test_faults_on_send() -> None:
    codec = Codec()
    with (
        can.Bus(interface="virtual", channel="faults-send") as rx,
        FaultyBus(
            can.Bus(interface="virtual", channel="faults-send"), FaultConfig(drop=1.0, on_send=True)
        ) as tx,
    ):
        tx.send(frames(codec, 1)[0])
        assert rx.recv(timeout=0.05) is None and tx.counts.dropped == 1


@pytest.mark.parametrize("field", ["drop", "corrupt", "duplicate", "garbage"])
def test_probabilities_validated(field: str) -> None:
    with pytest.raises(ValueError, match=field):
        FaultConfig(**{field: 1.5})  # type: ignore[arg-type]


def test_failure_kind_is_bad_checksum_not_dlc() -> None:
    codec = Codec()
    got, _ = run(FaultConfig(corrupt=1.0, seed=2), frames(codec, 4))
    from bus.decoded import DecodeError

    for m in got:
        with pytest.raises(DecodeError) as info:
            codec.decode(m)
        assert info.value.failure is DecodeFailure.BAD_CHECKSUM


# --- rules: burst loss, delay, reorder, freeze, silence (fake clock, virtual bus) ---

TICK_S = 0.001


class FakeClock:
    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


def numbered(k: int, arbitration_id: int = 0x020) -> can.Message:
    return can.Message(
        arbitration_id=arbitration_id, is_extended_id=False, data=k.to_bytes(4, "little")
    )


def number(msg: can.Message) -> int:
    return int.from_bytes(msg.data[:4], "little")


Released = list[tuple[float, int, int]]  # (release time, id, frame number)


def stream(
    config: FaultConfig,
    frames: list[tuple[float, can.Message]],
    direction: str = "recv",
    tail_s: float = 0.05,
) -> tuple[Released, FaultyBus]:
    """Offer ``frames`` (arrival time, frame) on one direction of a FaultyBus.

    The fake clock advances in TICK_S steps; at each step the wrapper is polled,
    so a release time is known to within TICK_S.
    """
    channel = f"faults-{next(_channels)}"
    clock = FakeClock()
    out: Released = []
    with can.Bus(interface="virtual", channel=channel) as peer:
        fb = FaultyBus(can.Bus(interface="virtual", channel=channel), config, clock=clock)
        k, end_s = 0, (frames[-1][0] if frames else 0.0) + tail_s
        step = 0
        while clock.t_s <= end_s:
            while k < len(frames) and frames[k][0] <= clock.t_s + 1e-12:
                (peer.send if direction == "recv" else fb.send)(frames[k][1])
                k += 1
            src = fb if direction == "recv" else peer
            if direction == "send":
                fb.recv(timeout=0)  # a node's receive call flushes its held sends
            while (m := src.recv(timeout=0)) is not None:
                out.append((clock.t_s, m.arbitration_id, number(m)))
            step += 1
            clock.t_s = step * TICK_S
        fb.shutdown()
    return out, fb


def periodic(n: int, period_s: float = 0.01, ids: tuple[int, ...] = (0x020,)) -> list:
    return [(k * period_s, numbered(k, ids[k % len(ids)])) for k in range(n)]


def test_gilbert_elliott_statistics() -> None:
    p_gb, p_bg = 0.05, 0.25
    n = 20000
    cfg = FaultConfig(seed=11, rules=(BurstLoss(p_good_to_bad=p_gb, p_bad_to_good=p_bg),))
    frames = [numbered(k) for k in range(n)]
    got, rx = run(cfg, frames)
    seen = {number(m) for m in got}
    lost = [k not in seen for k in range(n)]
    bursts = [len(list(g)) for is_lost, g in itertools.groupby(lost) if is_lost]
    assert rx.counts.burst_lost == rx.counts_rx.burst_lost == n - len(got)
    assert sum(bursts) / len(bursts) == pytest.approx(1 / p_bg, rel=0.1)
    assert sum(lost) / n == pytest.approx(p_gb / (p_gb + p_bg), rel=0.1)


def scenario() -> FaultConfig:
    return FaultConfig(
        drop=0.05,
        corrupt=0.05,
        duplicate=0.05,
        garbage=0.05,
        on_send=True,
        seed=42,
        rules=(
            BurstLoss(direction="both", p_good_to_bad=0.1, p_bad_to_good=0.5, t0_s=0.1),
            Delay(direction="both", delay_s=0.004, jitter_s=0.003, ids=frozenset({0x020})),
            Reorder(direction="both", p=0.2),
            Freeze(direction="both", ids=frozenset({0x030}), t0_s=0.3, t1_s=0.4),
            Silence(t0_s=0.6, t1_s=0.65),
            Babble(direction="both", load=1.0, t0_s=0.7, t1_s=0.75, queue=2),
            Forge(frames=((0x101, 4, 3), (0x100, 3, 2)), t0_s=0.2, spacing_s=0.05),
        ),
    )


@pytest.mark.parametrize("direction", ["recv", "send"])
def test_same_seed_replays_exactly(direction: str) -> None:
    frames = periodic(100, 0.008, ids=(0x020, 0x030, 0x101))
    a, fa = stream(scenario(), frames, direction)
    b, fb = stream(scenario(), frames, direction)
    c, _ = stream(FaultConfig(**{**scenario().__dict__, "seed": 43}), frames, direction)
    assert a == b and fa.counts == fb.counts
    assert a != c
    assert all(counts_dict(fa.counts).get(k, 0) > 0 for k in ("burst_lost", "delayed", "frozen"))


def test_every_kind_done_in_scenario_is_counted() -> None:
    frames = periodic(100, 0.008, ids=(0x020, 0x030, 0x101))
    _, fb = stream(scenario(), frames, "recv")
    assert set(counts_dict(fb.counts)) == {f.name for f in dataclasses.fields(FaultCounts)}
    assert fb.counts == fb.counts_rx and counts_dict(fb.counts_tx) == {}


W0, W1 = 0.1, 0.2  # every windowed rule below is active on [W0, W1)

# rule, counter, expected count for 30 frames 10 ms apart, 10 of them in the window
WINDOWED = [
    (BurstLoss(p_good_to_bad=1.0, p_bad_to_good=0.0, t0_s=W0, t1_s=W1), "burst_lost", 10),
    (Delay(delay_s=0.005, t0_s=W0, t1_s=W1), "delayed", 10),
    (Reorder(p=1.0, t0_s=W0, t1_s=W1), "reordered", 5),
    (Freeze(t0_s=W0, t1_s=W1), "frozen", 10),
    (Silence(t0_s=W0, t1_s=W1), "silenced", 10),
]


@pytest.mark.parametrize("direction", ["recv", "send"])
@pytest.mark.parametrize(("rule", "counter", "expected"), WINDOWED)
def test_windows_respected_and_counted(
    rule: Any, counter: str, expected: int, direction: str
) -> None:
    rule = dataclasses.replace(rule, direction=direction)
    frames = periodic(30)
    got, fb = stream(FaultConfig(rules=(rule,)), frames, direction)
    outside = [(t, n) for t, _, n in got if not W0 <= t < W1 and not W0 <= n / 100 < W1]
    # Outside the window every frame arrives on time, untouched and in order.
    assert outside == [(n / 100, n) for n in range(30) if not W0 <= n / 100 < W1]
    inside = [(round(t - n / 100, 6), n) for t, _, n in got if W0 <= n / 100 < W1]
    if counter == "delayed":
        assert [n for _, n in inside] == list(range(10, 20))
        assert all(0.005 <= lag_s <= 0.005 + TICK_S for lag_s, _ in inside)  # float ticks
    else:
        assert [n for _, n in inside] != list(range(10, 20))
    assert counts_dict(fb.counts) == {counter: expected}
    side = fb.counts_rx if direction == "recv" else fb.counts_tx
    assert side == fb.counts


def test_rule_effects_exactly() -> None:
    def numbers(rule: Any) -> list[int]:
        got, _ = stream(FaultConfig(rules=(rule,)), periodic(30))
        return [n for _, _, n in got]

    assert numbers(BurstLoss(p_good_to_bad=1.0, p_bad_to_good=0.0, t0_s=W0, t1_s=W1)) == [
        *range(10),
        *range(20, 30),
    ]
    assert numbers(Reorder(p=1.0, t0_s=W0, t1_s=W1)) == [
        *range(10),
        *[k ^ 1 for k in range(10, 20)],
        *range(20, 30),
    ]
    assert numbers(Freeze(t0_s=W0, t1_s=W1)) == [*range(10), *[9] * 10, *range(20, 30)]
    assert numbers(Silence(t0_s=W0, t1_s=W1)) == [*range(10), *range(20, 30)]


@pytest.mark.parametrize("direction", ["recv", "send"])
def test_windowed_frame_fault_rules(direction: str) -> None:
    """Corrupt, Duplicate, Garbage as rules: only in their window, only on their ids."""
    frames = periodic(30, ids=(0x020, 0x030))
    ids = frozenset({0x020})

    def numbers(rule: Any) -> tuple[Released, FaultyBus]:
        return stream(FaultConfig(rules=(dataclasses.replace(rule, direction=direction),)),
                      frames, direction)

    got, fb = numbers(Duplicate(p=1.0, ids=ids, t0_s=W0, t1_s=W1))
    expected = [n for n in range(30) for _ in range(2 if W0 <= n / 100 < W1 and n % 2 == 0
                                                    else 1)]
    assert [n for _, _, n in got] == expected
    assert counts_dict(fb.counts) == {"duplicated": 5}

    got, fb = numbers(Corrupt(p=1.0, ids=ids, t0_s=W0, t1_s=W1))
    flipped = [n for _, _, n in got if n not in range(30)]
    assert len(got) == 30 and len(flipped) <= 5
    assert counts_dict(fb.counts) == {"corrupted": 5}
    changed = [k for k, (_, _, n) in enumerate(got) if n != k]
    # a flip in bytes 0..3 changes the number; one in the untouched bytes cannot exist (4 bytes)
    assert changed == [k for k in range(10, 20) if k % 2 == 0]

    got, fb = numbers(Garbage(p=1.0, ids=ids, t0_s=W0, t1_s=W1))
    assert counts_dict(fb.counts) == {"garbage": 5}
    assert len(got) == 35
    # the real frames all arrive, in order, each garbage frame right before one on 0x020
    real = [k for k, (_, i, n) in enumerate(got) if (i, n) in {(0x020 + 0x10 * (n % 2), n)
                                                             for n in range(30)}]
    assert [got[k][2] for k in real] == list(range(30))
    garbage_at = sorted(set(range(35)) - set(real))
    assert [got[k + 1][2] for k in garbage_at] == [10, 12, 14, 16, 18]


def test_reorder_held_frame_released_when_window_closes() -> None:
    # Frame 1 is held at 0.01 s; the window closes at 0.015 s, before frame 2.
    got, fb = stream(FaultConfig(rules=(Reorder(p=1.0, t0_s=0.01, t1_s=0.015),)), periodic(3))
    assert [(round(t, 3), n) for t, _, n in got] == [(0.0, 0), (0.015, 1), (0.02, 2)]
    assert fb.counts.reordered == 1


@pytest.mark.parametrize("direction", ["recv", "send"])
@pytest.mark.parametrize(("delay_s", "jitter_s"), [(0.002, 0.0), (0.004, 0.003), (0.001, 0.002)])
def test_delay_never_releases_early(direction: str, delay_s: float, jitter_s: float) -> None:
    # Arrivals on poll steps (some steps carry two frames), so a lag is exact.
    frames = [(TICK_S * (k * 7 // 10), numbered(k)) for k in range(200)]
    rule = Delay(direction=direction, delay_s=delay_s, jitter_s=jitter_s)
    got, _ = stream(FaultConfig(seed=3, rules=(rule,)), frames, direction)
    assert sorted(n for _, _, n in got) == list(range(200))
    lag = [t - frames[n][0] for t, _, n in got]
    assert min(lag) >= max(delay_s - jitter_s, 0.0) - 1e-9
    assert max(lag) <= delay_s + jitter_s + TICK_S + 1e-9  # one poll step late at most
    if jitter_s:
        assert len({round(x, 4) for x in lag}) > 3  # the jitter is there


def test_delayed_receive_waits_for_due_frame_within_timeout() -> None:
    # recv(timeout) on a held frame returns it once due, with a real clock.
    channel = f"faults-{next(_channels)}"
    with can.Bus(interface="virtual", channel=channel) as peer:
        fb = FaultyBus(
            can.Bus(interface="virtual", channel=channel),
            FaultConfig(rules=(Delay(delay_s=0.02),)),
        )
        peer.send(numbered(7))
        t0 = time.monotonic()
        m = fb.recv(timeout=1.0)
        fb.shutdown()
    assert m is not None and number(m) == 7 and 0.02 <= time.monotonic() - t0 < 0.5


@pytest.mark.parametrize("direction", ["recv", "send"])
def test_per_id_and_per_direction(direction: str) -> None:
    other = "send" if direction == "recv" else "recv"
    rules = (
        BurstLoss(direction=direction, p_good_to_bad=1.0, p_bad_to_good=0.0, ids=frozenset({0x30})),
        Silence(direction=other),
    )
    got, fb = stream(FaultConfig(rules=rules), periodic(30, ids=(0x20, 0x30, 0x31)), direction)
    assert {i for _, i, _ in got} == {0x20, 0x31} and len(got) == 20
    assert counts_dict(fb.counts) == {"burst_lost": 10}


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: BurstLoss(p_good_to_bad=1.5), "p_good_to_bad"),
        (lambda: BurstLoss(loss_bad=-0.1), "loss_bad"),
        (lambda: Reorder(p=2.0), "Reorder.p"),
        (lambda: Delay(delay_s=-1.0), "delay_s"),
        (lambda: Freeze(t0_s=2.0, t1_s=1.0), "t0_s"),
        (lambda: Silence(direction="sideways"), "direction"),  # type: ignore[arg-type]
        (lambda: FaultConfig(rules=("drop",)), "rules"),  # type: ignore[arg-type]
    ],
)
def test_rules_validated(make: Any, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make()


# --- a babbling node: arbitration by id, the senders' queues -------------------------------


def test_babble_at_full_load_holds_lower_priority_frames_until_it_stops() -> None:
    """At load 1 no frame with a higher id gets the bus: the window's frames wait in
    the sender's queue (FIFO) and go out one frame time apart after it; the rest pass."""
    rule = Babble(direction="send", babble_id=0x000, load=1.0, t0_s=0.1, t1_s=0.195)
    frames = periodic(30, 0.01)
    got, fb = stream(FaultConfig(rules=(rule,)), frames, "send")
    assert [n for _, _, n in got] == list(range(30))  # nothing lost, order kept (FIFO)
    for t, _, n in got:
        if 10 <= n < 20:  # queued at 0.10 .. 0.19: released after 0.195
            assert 0.195 < t <= 0.195 + 2 * TICK_S + 1e-9, (n, t)
        else:
            assert t == pytest.approx(n * 0.01, abs=1e-9), (n, t)
    assert fb.counts.babble_delayed == 10 and fb.counts.babble_lost == 0


def test_babble_overflows_the_senders_queue() -> None:
    """A full queue loses the frame that finds it full, also at the instant the
    babbling stops (its backlog is not through yet): here none, 0.195 + 3 frames < 0.2."""
    rule = Babble(direction="send", load=1.0, t0_s=0.1, t1_s=0.195, queue=3)
    got, fb = stream(FaultConfig(rules=(rule,)), periodic(30, 0.01), "send")
    numbers = [n for _, _, n in got]
    assert numbers == [*range(10), 10, 11, 12, *range(20, 30)]  # the oldest three kept
    assert fb.counts.babble_lost == 7 and fb.counts.babble_delayed == 3


def test_babble_lets_higher_priority_ids_through() -> None:
    rule = Babble(direction="recv", babble_id=0x100, load=1.0, t0_s=0.0, t1_s=0.05)
    frames = [(0.01, numbered(1, 0x020)), (0.02, numbered(2, 0x300)), (0.03, numbered(3, 0x0FF))]
    got, fb = stream(FaultConfig(rules=(rule,)), frames)
    assert [(round(t, 3), n) for t, _, n in got] == [(0.01, 1), (0.03, 3), (0.051, 2)]
    assert fb.counts.babble_delayed == 1


def test_babble_below_full_load_delays_by_at_most_its_frame() -> None:
    """Below load 1 a queued frame wins the bus when the babbler's current frame ends."""
    rule = Babble(load=0.5, t0_s=0.0, t1_s=1.0)
    busy = rule.frame_s(8)
    assert busy == pytest.approx(135e-6)  # an 8-byte standard frame, worst-case stuffing, 1 Mbit/s
    period = busy / 0.5
    assert rule.idle_from(0.3 * busy) == pytest.approx(busy)  # inside the babbler's frame
    assert rule.idle_from(busy + 0.1 * busy) == pytest.approx(busy + 0.1 * busy)  # idle: at once
    assert rule.idle_from(3 * period + 0.5 * busy) == pytest.approx(3 * period + busy)
    assert rule.idle_from(1.5) == 1.5  # after the window
    got, fb = stream(FaultConfig(rules=(rule,)), periodic(50, 0.01))
    assert [n for _, _, n in got] == list(range(50))
    assert all(t - n * 0.01 <= TICK_S + 1e-9 for t, _, n in got)
    assert fb.counts.babble_lost == 0


def test_a_backlog_drains_one_frame_time_apart() -> None:
    rule = Babble(direction="send", load=1.0, t0_s=0.0, t1_s=0.01, queue=100)
    fb = FaultyBus(can.Bus(interface="virtual", channel="babble-drain"),
                   FaultConfig(rules=(rule,)), clock=FakeClock())
    side, i = fb._tx, 0
    releases = [fb._arbitrate(side, i, rule, numbered(k), 0.001 * k) for k in range(5)]
    step = rule.frame_s(4)
    assert releases == pytest.approx([0.01 + step * (k + 1) for k in range(5)])
    # after the window, a new frame still queues behind the backlog
    assert fb._arbitrate(side, i, rule, numbered(9), 0.01) == pytest.approx(0.01 + 6 * step)
    fb.shutdown()


@pytest.mark.parametrize("kwargs, match", [
    ({"load": 0.0}, "load"), ({"load": 1.5}, "load"), ({"babble_id": 1 << 11}, "babble_id"),
    ({"queue": 0}, "queue"), ({"dlc": 9}, "dlc")])
def test_babble_refuses_bad_settings(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Babble(**kwargs)


def test_forge_one_frame_per_id_of_its_length_the_same_on_every_bus() -> None:
    """Forge: one frame per listed id, its DBC length, random data (seeded by the rule:
    two buses given the rule get the same frames), the k-th not before t0 + k spacing,
    each when nothing else waits (the last frame a drain reads); valid_crc makes the
    codec's CRC check pass, leaving its other checks."""
    codec = Codec()
    names = ("PLC_DO", "PLC_DI", "HB_SUPERVISOR", "CTRL_DZ_AX1")
    spec = tuple((codec.frame_id(n), codec.database.get_message_by_name(n).length,
                  -1 if not codec.has_checksum(n) else
                  codec.database.get_message_by_name(n).get_signal_by_name("CRC8").start // 8)
                 for n in names)
    t = [0.0]

    def forged(rule: Forge) -> tuple[list[can.Message], FaultyBus]:
        channel = f"forge-{next(_channels)}"
        with can.Bus(interface="virtual", channel=channel) as tx:
            rx = FaultyBus(can.Bus(interface="virtual", channel=channel),
                           FaultConfig(seed=7, rules=(rule,)), clock=lambda: t[0])
            got = []
            for step in range(12):  # a genuine frame, then a drain, every 0.05 s
                t[0] = 0.05 * step
                tx.send(frames(codec, 1)[0])
                while (m := rx.recv(timeout=0.01)) is not None:
                    got.append((step, m))
            rx.shutdown()
        # each drain reads the genuine frame first, a forged one (at most one) last
        genuine = frames(codec, 1)[0].arbitration_id
        for step in range(12):
            ids = [m.arbitration_id for s, m in got if s == step]
            assert ids[0] == genuine and len(ids) <= 2
        return [m for _, m in got if m.arbitration_id in {f[0] for f in spec}], rx

    rule = Forge(frames=spec, t0_s=0.1, spacing_s=0.1, seed=3)
    a, bus_a = forged(rule)
    b, _ = forged(rule)
    assert key(a) == key(b) and [m.arbitration_id for m in a] == [f[0] for f in spec]
    assert [len(m.data) for m in a] == [f[1] for f in spec]
    assert bus_a.counts.forged == bus_a.counts_rx.forged == len(names)
    assert key(a) != key(forged(dataclasses.replace(rule, seed=4))[0])
    crc_ok, _ = forged(dataclasses.replace(rule, valid_crc=True))
    for m in crc_ok[:3]:  # the codec finds no CRC fault (a range or an enum may still be)
        try:
            codec.decode(m)
        except DecodeFailure as exc:
            assert exc.kind != "bad_checksum", exc
    with pytest.raises(ValueError, match="classical standard"):
        Forge(frames=((0x100, 9, -1),))
