"""Small pieces shared by the runtime processes."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import TextIO

#: How the orchestrator starts a child (twinrig.orchestration.launch): a fresh interpreter,
#: or forked from a warm fork server.
LAUNCHERS = ("exec", "fork")


class RuntimeFailure(Exception):
    """The run could not go on (lost peer, no answer, crashed child): one line, exit 1."""


class CsvStream:
    """A CSV file written row by row and flushed at least every ``flush_s``
    (so a crashed run still leaves its rows), floats as ``repr`` (exact), NaN empty."""

    def __init__(self, path: Path, columns: tuple[str, ...], flush_s: float = 0.1) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._fh: TextIO = path.open("w", newline="")
        self._fh.write(",".join(columns) + "\n")
        self._fh.flush()
        self._flush_s = flush_s
        self._last = time.monotonic()
        self.rows = 0

    def write(self, row: Sequence[float]) -> None:
        # repr of a float is digits, ".", "e", signs, "inf" or "nan": only NaN has "nan"
        self._fh.write(",".join(map(repr, map(float, row))).replace("nan", "") + "\n")
        self.rows += 1
        now = time.monotonic()
        if now - self._last >= self._flush_s:
            self._fh.flush()
            self._last = now

    def flush_if_due(self) -> None:
        """For loops that wait between rows: keep the 100 ms promise anyway."""
        now = time.monotonic()
        if now - self._last >= self._flush_s:
            self._fh.flush()
            self._last = now

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()
