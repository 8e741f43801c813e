"""paper.checks: the one wording of the parameter checks every side runs."""

from __future__ import annotations

import math

import pytest

from paper.checks import require_non_negative, require_positive


@pytest.mark.parametrize("bad", [0.0, -1e-12, -3.0, math.nan, math.inf, -math.inf])
def test_positive_refuses(bad: float) -> None:
    with pytest.raises(ValueError, match=r"^gain must be finite and > 0, got "):
        require_positive("gain", bad)


@pytest.mark.parametrize("bad", [-1e-12, math.nan, math.inf])
def test_non_negative_refuses(bad: float) -> None:
    with pytest.raises(ValueError, match=r"^gain must be finite and >= 0, got "):
        require_non_negative("gain", bad)


def test_good_values_pass() -> None:
    require_positive("gain", 5e-324)
    require_non_negative("gain", 0.0)
