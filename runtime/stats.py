"""Summaries of measured durations (pure: no clock)."""

from __future__ import annotations

import math


class Percentiles:
    """Running sample of a duration, summarised as p50 / p99 / max (seconds)."""

    def __init__(self) -> None:
        self.values: list[float] = []

    def add(self, v: float) -> None:
        self.values.append(v)

    def summary(self) -> dict[str, float | None]:
        if not self.values:
            return {"p50": None, "p99": None, "max": None}
        s = sorted(self.values)
        n = len(s)
        return {"p50": s[(n - 1) // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2]),
                "p99": s[min(n - 1, math.ceil(0.99 * n) - 1)], "max": s[-1]}
