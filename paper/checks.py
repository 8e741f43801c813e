"""The checks every side runs on its parameters' values, with one wording for
the one-line errors (``ValueError``: "<name> must be finite and > 0, got <v>")."""

from __future__ import annotations

import math


def require_positive(name: str, value: float) -> None:
    """``value`` is a finite number > 0."""
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value}")


def require_non_negative(name: str, value: float) -> None:
    """``value`` is a finite number >= 0."""
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value}")
