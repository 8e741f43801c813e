"""Sending on any python-can bus: a period's frames as one burst, and now."""

from __future__ import annotations

from collections.abc import Sequence

import can


def send_now(bus: can.BusABC) -> None:
    """Publish what ``bus`` holds back now (the Zenoh plugin queues a burst until
    the next ``recv``): a node that works between its sends and its wait for the
    answer calls this first, so the peer works at the same time. A no-op for
    buses that send at once (SocketCAN, virtual)."""
    flush = getattr(bus, "flush", None)
    if callable(flush):
        flush()


def send_all(bus: can.BusABC, msgs: Sequence[can.Message]) -> None:
    """Send ``msgs`` in order, as one burst where the transport has one (the
    Zenoh plugin's ``send_many``: one message on the wire instead of one per
    frame), else frame by frame. Raises what ``send`` raises."""
    many = getattr(bus, "send_many", None)
    if callable(many) and len(msgs) > 1:
        many(msgs)
        return
    for msg in msgs:
        bus.send(msg)
