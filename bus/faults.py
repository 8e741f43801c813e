"""Seeded fault and latency injection as a wrapper around any python-can bus.

``FaultyBus(inner, FaultConfig(...), clock=...)`` is itself a
:class:`can.BusABC` (it overrides only ``_recv_internal``, ``send`` and
``shutdown``, like a python-can backend), so a controller or emulator cannot
tell it from the bus it wraps: Zenoh, vcan or a real bus alike.

Frame faults (the original set) apply to received frames and, if
``on_send``, to sent frames too:

- ``drop``: the frame is lost;
- ``corrupt``: one random data bit is flipped (the codec's CRC or range
  checks must catch it: an undetected flip is what the CRC8 is for);
- ``duplicate``: the frame is delivered twice;
- ``garbage``: before a received frame, a random frame (random id, length,
  payload) is delivered.

Rules (``FaultConfig.rules``), each for one direction (``"recv"``, ``"send"``
or ``"both"``), for a set of frame ids (``ids=None``: all ids) and active on
the clock window ``t0_s <= now < t1_s``:

- :class:`BurstLoss`: Gilbert-Elliott two-state chain (good/bad). Every
  matching frame in the window first steps the chain (good -> bad with
  ``p_good_to_bad``, bad -> good with ``p_bad_to_good``), then is lost with
  ``loss_good`` or ``loss_bad`` of the new state. One chain per rule and
  direction (a burst on a line hits every frame on it, not one id); the mean
  bad-state sojourn is ``1 / p_bad_to_good`` frames.
- :class:`Delay`: each matching frame is held for ``delay_s`` plus a uniform
  jitter in ``[-jitter_s, +jitter_s]`` (clipped at 0) and released *not before*
  its due time. Release order is due time, then arrival (so jitter may reorder).
- :class:`Reorder`: with probability ``p`` a matching frame is held and
  delivered right after the next frame of the same direction (any id); if the
  window closes first, it is released at the next call.
- :class:`Freeze`: while active, a matching frame is replaced by a copy of the
  last frame of its id seen before (stamped with the new frame's timestamp);
  an id never seen before is passed and becomes the frozen frame.
- :class:`Silence`: bus-off. Nothing in or out: received frames are read and
  discarded, sent frames are discarded (no exception: a node sees silence),
  and held frames falling due in the window are discarded too.
- :class:`Babble`: a babbling node on the segment, sending ``babble_id`` with
  ``load`` of the bus's time (see "Arbitration" below).
- :class:`Forge`: one frame of each of a list of ids, of the id's own length
  and random data (a stream of its own, seeded by the rule: every process
  given the same rule gets the same frames, as every node of a segment sees
  the same frame), the k-th received at or after ``t0_s + k spacing_s``,
  when no other frame is waiting (so it is the last a receiver drains: the
  newest of its id, decoded, not replaced unread by a newer one); with
  ``valid_crc`` its CRC-8 byte is made right, so
  that only what else a receiver checks (a counter, a range) stands in the way.
- :class:`Corrupt`, :class:`Duplicate`, :class:`Garbage`: the frame faults
  above as rules (a window, a direction and ids of their own): one random
  data bit flipped with probability ``p``; the frame delivered twice; a random
  frame delivered before it. A windowed drop is ``BurstLoss(loss_good=p)``.

Pipeline per frame and direction: silence, frame faults, garbage, corrupt,
duplicate, burst loss, freeze, reorder, delay, babble. The rules of a kind
apply in the order given.

Arbitration (:class:`Babble`): classical CAN gives the bus to the lowest id
among the frames pending when it falls idle. The babbler sends frames of
``dlc`` bytes (worst-case stuffed length, :func:`bus.load.frame_bits_worst_case`,
at ``bitrate``) back to back at ``load`` = 1, or one every ``T_b / load`` (T_b:
its frame time) below that. A matching frame with an id below ``babble_id``
wins and passes as before. Any other waits in its sender's transmit queue
(one FIFO, like SocketCAN's default qdisc) until the bus is idle: at
``load`` < 1 the end of the babbler's current frame (the babbler's next one
is not pending yet, so the queued frame wins that arbitration and is sent
whole), at ``load`` = 1 the end of the babbling (``t1_s``); the frames
queued behind it follow one frame time each, so a backlog drains after the
window too. The queue holds ``queue`` frames (10: SocketCAN's default
``txqueuelen``); a frame finding it full is lost (``babble_lost``), one that
waits is ``babble_delayed``. The model is for the sending side
(``direction = "send"`` on every node of the segment: each node's queue is
where its frames wait); on the receiving side it stands for the queues of
the nodes that send to this one. The babbler's own frames are not delivered
(7000 frames/s of an id no twinrig node knows; ``garbage`` exercises that
path), and the babbler does not yield to the frames it lets through (they
are few beside it).

Held frames: one heap per direction, no thread. Received frames are returned
from ``recv`` when due (``recv`` waits on the inner bus at most until the next
due time). Frames held on send go out on the next ``send`` or ``recv`` call on
this bus once due: never early, and late by at most the caller's call interval
(every twinrig node sends and receives each period). A timer thread would not
work with an injected test clock and would make replay depend on scheduling.

Every decision comes from ``random.Random(seed)`` for received frames and a
second stream derived from the same seed for sent frames (so a sender thread
and a receiver thread cannot perturb each other's draws). Given the same frame
sequence and the same clock readings, a scenario replays exactly.
``counts`` totals what was done; ``counts_rx`` / ``counts_tx`` split it by
direction.
"""

from __future__ import annotations

import heapq
import math
import random
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from typing import Literal

import can
from can.typechecking import CanFilters

from bus.crc import frame_crc
from bus.load import DEFAULT_BITRATE, frame_bits_worst_case
from bus.send import send_all, send_now

Direction = Literal["recv", "send", "both"]
_DIRECTIONS = ("recv", "send", "both")
_MAX_INGEST_PER_CALL = 1000  # bounds one recv call on a flooded line


def _check_probability(owner: str, name: str, p: float) -> None:
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"{owner}.{name} must be a probability in [0, 1], got {p}")


@dataclass(frozen=True)
class _Rule:
    direction: Direction = "recv"
    ids: frozenset[int] | None = None
    t0_s: float = -math.inf
    t1_s: float = math.inf

    def __post_init__(self) -> None:
        owner = type(self).__name__
        if self.direction not in _DIRECTIONS:
            raise ValueError(
                f"{owner}.direction must be one of {_DIRECTIONS}, got {self.direction!r}"
            )
        if not self.t0_s <= self.t1_s:
            raise ValueError(f"{owner}.t0_s must be <= t1_s, got {self.t0_s} > {self.t1_s}")
        if self.ids is not None:
            object.__setattr__(self, "ids", frozenset(self.ids))

    def applies(self, incoming: bool) -> bool:
        return self.direction == "both" or self.direction == ("recv" if incoming else "send")

    def active(self, now_s: float) -> bool:
        return self.t0_s <= now_s < self.t1_s

    def matches(self, msg: can.Message, now_s: float) -> bool:
        return self.active(now_s) and (self.ids is None or msg.arbitration_id in self.ids)


@dataclass(frozen=True)
class BurstLoss(_Rule):
    p_good_to_bad: float = 0.0
    p_bad_to_good: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad"):
            _check_probability("BurstLoss", name, getattr(self, name))


@dataclass(frozen=True)
class Delay(_Rule):
    delay_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.delay_s < 0 or self.jitter_s < 0:
            raise ValueError(
                f"Delay.delay_s and Delay.jitter_s must be >= 0, "
                f"got {self.delay_s}, {self.jitter_s}"
            )


@dataclass(frozen=True)
class Reorder(_Rule):
    p: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_probability("Reorder", "p", self.p)


@dataclass(frozen=True)
class Freeze(_Rule):
    pass


@dataclass(frozen=True)
class Silence(_Rule):
    direction: Direction = "both"


@dataclass(frozen=True)
class Babble(_Rule):
    """A node babbling ``babble_id`` for ``load`` of the bus time (module docstring)."""

    babble_id: int = 0x000
    load: float = 1.0
    dlc: int = 8
    queue: int = 10
    bitrate: int = DEFAULT_BITRATE

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 <= self.babble_id < 1 << 11:
            raise ValueError(f"Babble.babble_id must be an 11-bit id, got {self.babble_id}")
        if not 0.0 < self.load <= 1.0:
            raise ValueError(f"Babble.load must be in (0, 1], got {self.load}")
        if not 0 <= self.dlc <= 8:
            raise ValueError(f"Babble.dlc must be 0..8, got {self.dlc}")
        if self.queue < 1:
            raise ValueError(f"Babble.queue must be >= 1, got {self.queue}")
        if self.bitrate <= 0:
            raise ValueError(f"Babble.bitrate must be > 0, got {self.bitrate}")

    def frame_s(self, n_data_bytes: int, extended_id: bool = False) -> float:
        """Time on the wire of a frame of ``n_data_bytes`` (worst-case stuffing)."""
        return frame_bits_worst_case(min(n_data_bytes, 8), extended_id) / self.bitrate

    def blocks(self, msg: can.Message) -> bool:
        """Whether ``msg`` loses arbitration to the babbler (ids, if given, and priority)."""
        return ((self.ids is None or msg.arbitration_id in self.ids)
                and (msg.is_extended_id or msg.arbitration_id >= self.babble_id))

    def idle_from(self, t: float) -> float:
        """The first instant at or after ``t`` a frame that loses to the babbler gets the bus."""
        if not self.t0_s <= t < self.t1_s:
            return t
        if self.load >= 1.0:
            return self.t1_s
        busy = self.frame_s(self.dlc)
        period = busy / self.load
        k = math.floor((t - self.t0_s) / period)
        start = self.t0_s + k * period
        return start + busy if t - start < busy else t


@dataclass(frozen=True)
class _FrameRule(_Rule):
    """A frame fault as a rule: acts on a matching frame with probability ``p``."""

    p: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_probability(type(self).__name__, "p", self.p)


@dataclass(frozen=True)
class Corrupt(_FrameRule):
    pass


@dataclass(frozen=True)
class Duplicate(_FrameRule):
    pass


@dataclass(frozen=True)
class Garbage(_FrameRule):
    pass


@dataclass(frozen=True)
class Forge(_Rule):
    """One frame of each of ``frames`` (id, data length, index of its CRC-8 byte or -1),
    random data (module docstring)."""

    frames: tuple[tuple[int, int, int], ...] = ()
    spacing_s: float = 0.1
    valid_crc: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "frames", tuple(tuple(f) for f in self.frames))
        for fid, length, crc in self.frames:
            if not (0 <= fid < 1 << 11 and 0 <= length <= 8 and -1 <= crc < length):
                raise ValueError(f"Forge.frames: (id, length, crc byte) {(fid, length, crc)} "
                                 f"is not a classical standard frame")
        if not (math.isfinite(self.spacing_s) and self.spacing_s >= 0.0):
            raise ValueError(f"Forge.spacing_s must be >= 0, got {self.spacing_s}")

    def frame(self, k: int, timestamp: float) -> can.Message:
        """The k-th forged frame: the same for every bus given this rule."""
        fid, length, crc = self.frames[k]
        rng = random.Random(f"twinrig.faults.forge:{self.seed}:{k}")
        data = bytearray(rng.randbytes(length))
        if self.valid_crc and crc >= 0:
            data[crc] = frame_crc(fid, data[:crc])
        return can.Message(timestamp=timestamp, arbitration_id=fid, is_extended_id=False,
                           data=bytes(data))


FaultRule = (BurstLoss | Delay | Reorder | Freeze | Silence | Corrupt | Duplicate | Garbage
             | Babble | Forge)
RULE_TYPES = (BurstLoss, Delay, Reorder, Freeze, Silence, Corrupt, Duplicate, Garbage, Babble,
              Forge)


@dataclass(frozen=True)
class FaultConfig:
    drop: float = 0.0
    corrupt: float = 0.0
    duplicate: float = 0.0
    garbage: float = 0.0
    on_send: bool = False
    seed: int = 0
    rules: tuple[FaultRule, ...] = ()

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt", "duplicate", "garbage"):
            _check_probability("FaultConfig", name, getattr(self, name))
        object.__setattr__(self, "rules", tuple(self.rules))
        for rule in self.rules:
            if not isinstance(rule, RULE_TYPES):
                raise ValueError(f"FaultConfig.rules: not a fault rule: {rule!r}")


@dataclass
class FaultCounts:
    dropped: int = 0
    corrupted: int = 0
    duplicated: int = 0
    garbage: int = 0
    burst_lost: int = 0
    delayed: int = 0
    reordered: int = 0
    frozen: int = 0
    silenced: int = 0
    babble_delayed: int = 0
    babble_lost: int = 0
    forged: int = 0


@dataclass
class _Side:
    """State of one direction: its random stream, held frames and rule state."""

    rng: random.Random
    counts: FaultCounts
    heap: list[tuple[float, int, can.Message]] = field(default_factory=list)
    ge_bad: dict[int, bool] = field(default_factory=dict)  # rule index -> in bad state
    last: dict[tuple[int, int], can.Message] = field(default_factory=dict)  # (rule, id) -> frame
    held: dict[int, can.Message] = field(default_factory=dict)  # rule index -> reordered frame
    # Babble: rule index -> when the queue's last frame is through; its frames' release times
    queue_free: dict[int, float] = field(default_factory=dict)
    queued: dict[int, list[float]] = field(default_factory=dict)
    forged: dict[int, int] = field(default_factory=dict)  # Forge rule index -> frames made


class FaultyBus(can.BusABC):
    """Wrap ``inner`` and inject the faults of ``config``; shuts ``inner`` down too.

    ``clock`` (seconds, monotonic) times the rule windows and delays; inject a
    fake one in tests.
    """

    def __init__(
        self,
        inner: can.BusABC,
        config: FaultConfig,
        can_filters: CanFilters | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.inner = inner
        self.config = config
        self.clock = clock
        self.counts = FaultCounts()
        self.counts_rx = FaultCounts()
        self.counts_tx = FaultCounts()
        self.channel_info = f"faults({config}) over {inner.channel_info}"
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._seq = 0
        self._rx = _Side(random.Random(config.seed), self.counts_rx)
        self._tx = _Side(random.Random(f"twinrig.faults.send:{config.seed}"), self.counts_tx)
        self._rules_rx = [(i, r) for i, r in enumerate(config.rules) if r.applies(True)]
        self._rules_tx = [(i, r) for i, r in enumerate(config.rules) if r.applies(False)]
        self._frame_rules = any(isinstance(r, _FrameRule) for r in config.rules)
        self._forge_rx = [(i, r) for i, r in self._rules_rx if isinstance(r, Forge)]
        super().__init__(channel=str(getattr(inner, "channel_info", "")), can_filters=can_filters)

    # python-can backend interface

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._flush_send()
        with self._lock:
            now = self.clock()
            self._release_closed_reorders(self._rx, self._rules_rx, now)
            msg = self._pop_due(self._rx, self._rules_rx, now)
            if msg is not None:
                return msg, False
            wait = timeout
            if self._rx.heap:
                until_due = max(self._rx.heap[0][0] - now, 0.0)
                wait = until_due if timeout is None else min(timeout, until_due)
        got = self.inner.recv(wait)
        # Take in every frame already waiting, so a held or lost frame does not
        # leave the next one queued (and timed late) until the following call.
        for _ in range(_MAX_INGEST_PER_CALL):
            if got is None:
                return self._forged(), False
            with self._lock:
                now = self.clock()
                self._ingest(self._rx, self._rules_rx, got, now, incoming=True)
                msg = self._pop_due(self._rx, self._rules_rx, now)
            if msg is not None:
                return msg, False
            got = self.inner.recv(0.0)
        return None, False

    def _forged(self) -> can.Message | None:
        """A forged frame that is due (:class:`Forge`), when nothing else is waiting: the
        last of what a receiver drains, so it is the newest of its id, decoded and judged
        (not replaced unread by a newer frame of its id)."""
        if not self._forge_rx:
            return None
        with self._lock:
            now = self.clock()
            side = self._rx
            for i, rule in self._forge_rx:
                k = side.forged.get(i, 0)
                if (rule.active(now) and k < len(rule.frames)
                        and now >= rule.t0_s + k * rule.spacing_s):
                    side.forged[i] = k + 1
                    self._count(side, "forged")
                    return rule.frame(k, time.time())
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self.config.on_send and not self._rules_tx:
            self.inner.send(msg, timeout)
            return
        with self._lock:
            now = self.clock()
            self._release_closed_reorders(self._tx, self._rules_tx, now)
            self._ingest(self._tx, self._rules_tx, msg, now, incoming=False)
        self._flush_send(timeout)

    def send_many(self, msgs: Sequence[can.Message]) -> None:
        """A burst: passed through as one when no rule acts on sends, else frame by frame."""
        if not self.config.on_send and not self._rules_tx:
            send_all(self.inner, msgs)
            return
        for msg in msgs:
            self.send(msg)

    def flush(self) -> None:
        """Send what is due now, and have ``inner`` publish what it queues
        (:func:`bus.send.send_now`)."""
        self._flush_send()
        send_now(self.inner)

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        self.inner.shutdown()

    # pipeline

    def _count(self, side: _Side, name: str, n: int = 1) -> None:
        setattr(side.counts, name, getattr(side.counts, name) + n)
        setattr(self.counts, name, getattr(self.counts, name) + n)

    def _silenced(self, rules: list[tuple[int, FaultRule]], now: float) -> bool:
        return any(isinstance(r, Silence) and r.active(now) for _, r in rules)

    def _push(self, side: _Side, due: float, msg: can.Message) -> None:
        self._seq += 1
        heapq.heappush(side.heap, (due, self._seq, msg))

    def _pop_due(
        self, side: _Side, rules: list[tuple[int, FaultRule]], now: float
    ) -> can.Message | None:
        while side.heap and side.heap[0][0] <= now:
            msg = heapq.heappop(side.heap)[2]
            if self._silenced(rules, now):
                self._count(side, "silenced")
                continue
            return msg
        return None

    def _flush_send(self, timeout: float | None = None) -> None:
        if not self._tx.heap:
            return
        with self._send_lock:
            while True:
                with self._lock:
                    msg = self._pop_due(self._tx, self._rules_tx, self.clock())
                if msg is None:
                    return
                self.inner.send(msg, timeout)

    def _release_closed_reorders(
        self, side: _Side, rules: list[tuple[int, FaultRule]], now: float
    ) -> None:
        for i, rule in rules:
            if i in side.held and not rule.active(now):
                self._push(side, now, side.held.pop(i))

    def _ingest(
        self,
        side: _Side,
        rules: list[tuple[int, FaultRule]],
        msg: can.Message,
        now: float,
        incoming: bool,
    ) -> None:
        if self._silenced(rules, now):
            self._count(side, "silenced")
            return
        out = self._apply(side, msg, incoming) if incoming or self.config.on_send else [msg]
        if self._frame_rules:
            out = [f for m in out for f in self._frame_rule_stage(side, rules, m, now)]
        for m in out:
            self._rules_stage(side, rules, m, now)

    def _frame_rule_stage(
        self, side: _Side, rules: list[tuple[int, FaultRule]], msg: can.Message, now: float
    ) -> list[can.Message]:
        """Garbage, Corrupt, Duplicate rules (in that order, each in the order given)."""
        rng = side.rng
        out: list[can.Message] = []
        for _, rule in rules:
            if isinstance(rule, Garbage) and rule.matches(msg, now) and rng.random() < rule.p:
                self._count(side, "garbage")
                out.append(self._random_frame(rng, msg.timestamp))
        for _, rule in rules:
            if (isinstance(rule, Corrupt) and msg.data and rule.matches(msg, now)
                    and rng.random() < rule.p):
                self._count(side, "corrupted")
                data = bytearray(msg.data)
                bit = rng.randrange(8 * len(data))
                data[bit // 8] ^= 1 << (bit % 8)
                msg = _copy(msg, data=bytes(data))
        out.append(msg)
        for _, rule in rules:
            if isinstance(rule, Duplicate) and rule.matches(msg, now) and rng.random() < rule.p:
                self._count(side, "duplicated")
                out.append(_copy(msg))
        return out

    def _rules_stage(
        self, side: _Side, rules: list[tuple[int, FaultRule]], msg: can.Message, now: float
    ) -> None:
        rng = side.rng
        for i, rule in rules:
            if isinstance(rule, BurstLoss) and rule.matches(msg, now):
                bad = side.ge_bad.get(i, False)
                bad = (
                    rng.random() >= rule.p_bad_to_good if bad else rng.random() < rule.p_good_to_bad
                )
                side.ge_bad[i] = bad
                if rng.random() < (rule.loss_bad if bad else rule.loss_good):
                    self._count(side, "burst_lost")
                    return
        for i, rule in rules:
            if isinstance(rule, Freeze):
                key = (i, msg.arbitration_id)
                if rule.matches(msg, now) and key in side.last:
                    self._count(side, "frozen")
                    msg = _copy(side.last[key], timestamp=msg.timestamp)
                elif rule.ids is None or msg.arbitration_id in rule.ids:
                    side.last[key] = _copy(msg)  # a sender may reuse its Message
        # Reorder: hold this frame until the next one of this direction (any id).
        hold = False
        for i, rule in rules:
            if (
                isinstance(rule, Reorder)
                and i not in side.held
                and rule.matches(msg, now)
                and rng.random() < rule.p
            ):
                self._count(side, "reordered")
                side.held[i] = msg
                hold = True
                break
        batch = [] if hold else [msg]
        for i in [i for i, m in side.held.items() if m is not msg]:
            batch.append(side.held.pop(i))
        for m in batch:
            due = now
            for _, rule in rules:
                if isinstance(rule, Delay) and rule.matches(m, now):
                    jitter = rng.uniform(-rule.jitter_s, rule.jitter_s) if rule.jitter_s else 0.0
                    d = max(rule.delay_s + jitter, 0.0)
                    if d > 0:
                        self._count(side, "delayed")
                    due += d
            for i, rule in rules:
                if isinstance(rule, Babble) and rule.blocks(m):
                    released = self._arbitrate(side, i, rule, m, due)
                    if released is None:
                        break
                    due = released
            else:
                self._push(side, due, m)

    def _arbitrate(self, side: _Side, i: int, rule: Babble, msg: can.Message,
                   t: float) -> float | None:
        """When ``msg``, queued at ``t``, is through the bus past babbler ``i``
        (None: its queue is full, the frame is lost)."""
        free = side.queue_free.get(i, -math.inf)
        if not rule.active(t) and free <= t:
            return t  # no babbling and no backlog: the frame goes as before
        queued = [r for r in side.queued.get(i, ()) if r > t]
        if len(queued) >= rule.queue:
            side.queued[i] = queued
            self._count(side, "babble_lost")
            return None
        done = rule.idle_from(max(t, free)) + rule.frame_s(len(msg.data), msg.is_extended_id)
        side.queue_free[i] = done
        side.queued[i] = [*queued, done]
        self._count(side, "babble_delayed")
        return done

    def _apply(self, side: _Side, msg: can.Message, incoming: bool) -> list[can.Message]:
        rng, cfg = side.rng, self.config
        out: list[can.Message] = []
        if incoming and rng.random() < cfg.garbage:
            self._count(side, "garbage")
            out.append(self._random_frame(rng, msg.timestamp))
        if rng.random() < cfg.drop:
            self._count(side, "dropped")
            return out
        if rng.random() < cfg.corrupt and msg.data:
            self._count(side, "corrupted")
            data = bytearray(msg.data)
            bit = rng.randrange(8 * len(data))
            data[bit // 8] ^= 1 << (bit % 8)
            msg = _copy(msg, data=bytes(data))
        out.append(msg)
        if rng.random() < cfg.duplicate:
            self._count(side, "duplicated")
            out.append(_copy(msg))
        return out

    @staticmethod
    def _random_frame(rng: random.Random, timestamp: float) -> can.Message:
        extended = rng.random() < 0.2
        return can.Message(
            timestamp=timestamp,
            arbitration_id=rng.randrange(1 << 29 if extended else 1 << 11),
            is_extended_id=extended,
            data=rng.randbytes(rng.randrange(9)),
        )


def counts_dict(counts: FaultCounts) -> dict[str, int]:
    """The non-zero counters, for reports."""
    return {f.name: v for f in fields(counts) if (v := getattr(counts, f.name))}


def _copy(
    msg: can.Message, data: bytes | None = None, timestamp: float | None = None
) -> can.Message:
    return can.Message(
        timestamp=msg.timestamp if timestamp is None else timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        is_error_frame=msg.is_error_frame,
        is_fd=msg.is_fd,
        is_rx=msg.is_rx,
        bitrate_switch=msg.bitrate_switch,
        error_state_indicator=msg.error_state_indicator,
        channel=msg.channel,
        dlc=msg.dlc,
        data=msg.data if data is None else data,
        check=False,
    )
