"""The excitation of `twinrig excite`: what it contains, and that it keeps the rods in stroke."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.config import load_config
from twinrig.cli import main
from twinrig.twin.excitation import Excitation, ExcitationSpec
from twinrig.twin.hidden import perturbed
from twinrig.twin.recording import read_recording, record_emulated


def test_segments_without_a_rig() -> None:
    """Held at mid-stroke (no recentring), the policy plays its segments in order."""
    spec = ExcitationSpec()
    e = Excitation(spec, 0.005, seed=3)
    v = []
    while not e.done:
        v.append(e.command(spec.mid_m))
    v = np.array(v[:-1])
    hold = round(spec.stair_s / 0.005)
    stairs = v[: 2 * hold * len(spec.stair_v)].reshape(-1, hold)
    assert (stairs == stairs[:, :1]).all()  # each level held
    np.testing.assert_allclose(stairs[::2, 0], spec.stair_v)  # extending, rising
    np.testing.assert_allclose(stairs[1::2, 0], -np.array(spec.stair_v))  # then retracting
    relay = v[-round(spec.relay_s / 0.005):]
    assert (np.abs(relay) >= spec.relay_v[0]).all() and (np.abs(relay) <= spec.relay_v[1]).all()
    assert (relay > 0).any() and (relay < 0).any()
    assert len(v) == pytest.approx(spec.nominal_s() / 0.005, abs=2)


@pytest.mark.parametrize("seed", [0, 5])
def test_the_rods_stay_in_stroke_on_a_perturbed_rig(seed: int, tmp_path: Path) -> None:
    rig, _ = perturbed(seed)
    path, periods = record_emulated(load_config(None), tmp_path / "x.blf", rig, seed=seed)
    rec = read_recording(path, load_config(None))
    # lockstep: timed by the ticks, a sample after every period
    assert rec.lockstep and rec.n == 5 * periods + 1 and rec.gaps == 0
    for axis in (1, 2):
        assert np.isfinite(rec.axes[axis].pos_m).sum() == periods + 1
    for axis in (1, 2):
        ax = rec.axes[axis]
        assert np.nanmin(ax.pos_m) > 0.04 and np.nanmax(ax.pos_m) < 0.16
        assert ax.has_pressures
        dz = rig.axis(axis).deadzone
        # commands inside and beyond the dead-zone on both sides
        for inside in (ax.volts[(ax.volts > 0) & (ax.volts < dz.b_r_v)],
                       ax.volts[(ax.volts < 0) & (ax.volts > dz.b_l_v)]):
            assert len(inside) > 20
        assert ax.volts.max() > 9.9 and ax.volts.min() < -9.9


def test_excite_command_writes_a_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = tmp_path / "rig.toml"
    rig.write_text("[axis1]\nmass_kg = 70\n")
    out = tmp_path / "e.log"
    assert main(["excite", "--out", str(out), "--rig", str(rig), "--scale", "0.5"]) == 0
    assert "wrote" in capsys.readouterr().out
    rec = read_recording(out, load_config(None))
    assert rec.n * rec.tick_s > 3.0
    plain = tmp_path / "plain.log"
    assert main(["excite", "--out", str(plain), "--scale", "0.5"]) == 0
    other = read_recording(plain, load_config(None))
    # the heavier rod of the rig file moves otherwise; axis 2 is the same rig
    assert not np.array_equal(rec.axes[1].pos_m[:2500], other.axes[1].pos_m[:2500])
    np.testing.assert_array_equal(rec.axes[2].pos_m[:2500], other.axes[2].pos_m[:2500])
