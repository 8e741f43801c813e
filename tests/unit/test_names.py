"""The experiments' names are defined once (paper.names); the bus's number for
the synchronisation mode names the same modes."""

from __future__ import annotations

from typing import get_args

from bus.messages import SyncMode
from controller.law import InverseMode
from controller.law import SyncMode as LawSync
from paper.names import INVERSES, SYNCS


def test_the_bus_sync_mode_names_the_same_modes() -> None:
    assert [m.name.lower() for m in SyncMode] == list(SYNCS)


def test_the_law_takes_the_same_names() -> None:
    assert get_args(LawSync) == SYNCS and get_args(InverseMode) == INVERSES
