"""`twinrig paper --profile canopen` is a bus profile: refused in one line in process."""

from __future__ import annotations

import pytest

from twinrig.cli import main


def test_the_canopen_profile_needs_a_bus(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["paper", "--profile", "canopen", "--transport", "inprocess"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err == ["twinrig: error: --profile canopen is a bus profile: not with --transport "
                   "inprocess"]
