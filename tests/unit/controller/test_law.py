"""The composed control law (Sections 3-4): TD -> PI -> +-u_e -> inverse -> clamp."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from controller.deadzone_inverse import deadzone, inverse
from controller.law import LawParams, SyncLaw
from controller.metrics import error_metrics
from controller.mradic import DELTA10, DELTA20, MRADICParams
from controller.trajectories import by_name
from paper.arx import TABLE1_G1, TABLE1_G2, Theta

T_S = 0.005
SYNCS = ("none", "pid", "ladrc")
INVERSES = ("adaptive", "fixed", "none")
DZ1 = (1.0, 2.8, 1.1, -3.0)
DZ2 = (1.1, 3.1, 1.0, -3.4)


class ArxAxis:
    """Table 1 ARX behind a dead-zone, input gain so the 7 V response is unchanged."""

    def __init__(self, theta: Theta, dz: tuple[float, ...], y0: float) -> None:
        g = 7.0 / deadzone(7.0, *dz)
        self.a = theta[:4]
        self.b = [g * x for x in theta[4:]]
        self.dz = dz
        self.ys = [y0] * 4
        self.us = [0.0] * 4
        self.y = y0

    def step(self, v: float) -> None:
        self.us = [deadzone(v, *self.dz), *self.us[:3]]
        y = sum(-self.a[i] * self.ys[i] + self.b[i] * self.us[i] for i in range(4))
        self.y = min(max(y, 0.0), 0.2)  # end stops
        self.ys = [self.y, *self.ys[:3]]


def run_rig(law: SyncLaw, scenario: str) -> dict[str, np.ndarray]:
    traj = by_name(scenario)
    y0 = traj(0.0)
    ax1, ax2 = ArxAxis(TABLE1_G1, DZ1, y0), ArxAxis(TABLE1_G2, DZ2, y0)
    rec: dict[str, list[float]] = {"ye": [], "e1": [], "e2": [], "v1": [], "v2": [], "ue": []}
    for k in range(round(traj.duration_s / T_S)):
        v1, v2 = law.step(traj(k * T_S), ax1.y, ax2.y, T_S)
        snap = law.snapshot()
        rec["ye"].append(ax1.y - ax2.y)
        rec["e1"].append(snap.r_td_m - ax1.y)
        rec["e2"].append(snap.r_td_m - ax2.y)
        rec["v1"].append(v1)
        rec["v2"].append(v2)
        rec["ue"].append(snap.u_e_v)
        ax1.step(v1)
        ax2.step(v2)
    return {k: np.asarray(v) for k, v in rec.items()}


@pytest.mark.parametrize(("sync", "inv"), list(itertools.product(SYNCS, INVERSES)))
def test_outputs_within_valve_range_for_wild_measurements(sync: str, inv: str) -> None:
    law = SyncLaw(LawParams(sync=sync, inverse=inv))  # type: ignore[arg-type]
    rng = np.random.default_rng(0)
    for _ in range(2000):
        v1, v2 = law.step(*rng.uniform(-0.5, 0.5, size=3), T_S)
        assert -10.0 <= v1 <= 10.0
        assert -10.0 <= v2 <= 10.0


def test_sync_none_gives_zero_ue() -> None:
    run = run_rig(SyncLaw(LawParams(sync="none")), "step")
    assert np.all(run["ue"] == 0.0)


@pytest.mark.parametrize("sync", ["pid", "ladrc"])
@pytest.mark.parametrize("inv", INVERSES)
def test_positive_ye_reduces_axis1_relative_to_axis2(sync: str, inv: str) -> None:
    """Same inputs with and without sync: y1 ahead of y2 must lower v1 and raise v2."""
    # Adaptation frozen so both laws use the same inverse.
    common = {"inverse": inv, "use_td": False, "mradic": MRADICParams(gamma=1e-12)}
    with_sync = SyncLaw(LawParams(sync=sync, **common))  # type: ignore[arg-type]
    without = SyncLaw(LawParams(sync="none", **common))  # type: ignore[arg-type]
    r = 0.1
    for k in range(200):
        y1 = r - 0.003 + 0.002 * min(1.0, k / 50)  # axis 1 drifts 2 mm ahead of axis 2
        y2 = r - 0.003
        a1, a2 = with_sync.step(r, y1, y2, T_S)
        b1, b2 = without.step(r, y1, y2, T_S)
    assert with_sync.snapshot().u_e_v < 0.0
    assert a1 - a2 < b1 - b2
    assert a1 < b1
    assert a2 > b2


def test_composition_with_fixed_inverse() -> None:
    law = SyncLaw(LawParams(sync="pid", inverse="fixed", use_td=False))
    for k in range(20):
        v1, v2 = law.step(0.1, 0.095 + 0.0001 * k, 0.094, T_S)
    s = law.snapshot()
    assert s.r_td_m == 0.1
    assert v1 == pytest.approx(inverse(s.u_c1_v + s.u_e_v, DELTA10))
    assert v2 == pytest.approx(inverse(s.u_c2_v - s.u_e_v, DELTA20))
    assert s.delta1 == DELTA10
    assert s.delta2 == DELTA20
    assert s.y_e_m == pytest.approx(0.0951 + 0.0018 - 0.094)


def test_no_inverse_passes_pi_plus_ue() -> None:
    law = SyncLaw(LawParams(sync="ladrc", inverse="none", use_td=False))
    for _ in range(30):
        v1, v2 = law.step(0.1, 0.099, 0.0985, T_S)
    s = law.snapshot()
    assert v1 == pytest.approx(s.u_c1_v + s.u_e_v)
    assert v2 == pytest.approx(s.u_c2_v - s.u_e_v)
    assert s.delta1 == (0.0, 0.0, 0.0, 0.0)


def test_td_smooths_the_step_reference() -> None:
    law = SyncLaw(LawParams())
    law.step(0.0, 0.0, 0.0, T_S)
    for _ in range(3):
        law.step(0.1, 0.0, 0.0, T_S)
    s = law.snapshot()
    assert s.r_m == 0.1
    assert 0.0 < s.r_td_m < 1e-5  # r0 h^2 = 1.25e-6 per tick^2
    assert s.rd_td_m_s > 0.0
    raw = SyncLaw(LawParams(use_td=False))
    raw.step(0.1, 0.0, 0.0, T_S)
    assert raw.snapshot().r_td_m == 0.1


def test_pi_is_held_at_what_the_inverse_and_valve_can_deliver() -> None:
    """No TD: a 0.1 m error saturates the valve; u_c stays at DZ_hat(10 V) - u_e."""
    law = SyncLaw(LawParams(use_td=False))
    d = law.snapshot().delta1  # the estimate the next tick's range is built from
    for _ in range(100):
        law.step(0.1, 0.0, 0.0, T_S)
        s = law.snapshot()
        assert s.u_c1_v + s.u_e_v <= d[0] * 10.0 - d[1] + 1e-9
        d = s.delta1
    assert s.v1_v == 10.0
    assert law._pi1.state.integral_v == 0.0


@pytest.mark.parametrize("inv", INVERSES)
def test_reset_reproduces_a_fresh_run(inv: str) -> None:
    law = SyncLaw(LawParams(inverse=inv))  # type: ignore[arg-type]
    seq = [(0.1 * (k > 10), 0.001 * k, 0.0009 * k) for k in range(300)]
    first = [law.step(r, y1, y2, T_S) for r, y1, y2 in seq]
    law.reset()
    second = [law.step(r, y1, y2, T_S) for r, y1, y2 in seq]
    assert first == second


def test_safe_output() -> None:
    assert SyncLaw().safe_output() == (0.0, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sync": "cross-coupled"}, "sync"),
        ({"inverse": "magic"}, "inverse"),
        ({"period_s": 0.0}, "period_s"),
        ({"v_limit_v": -1.0}, "v_limit_v"),
        ({"delta10": (1.0, -1.0, 1.0, -1.0)}, "delta0"),
    ],
)
def test_params_validation_names_the_value(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        LawParams(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("sync", SYNCS)
@pytest.mark.parametrize("scenario", ["step", "slope", "sine"])
def test_closed_loop_on_arx_rig(sync: str, scenario: str) -> None:
    run = run_rig(SyncLaw(LawParams(sync=sync)), scenario)  # type: ignore[arg-type]
    assert np.all(np.isfinite(run["v1"]))
    sync_m = error_metrics(run["ye"])
    assert sync_m["max_abs_m"] < 0.003  # paper: within +-3 mm
    for key in ("e1", "e2"):
        # Against the smoothed reference: the PI's velocity lag stays below ~6 mm.
        assert error_metrics(run[key])["max_abs_m"] < 0.006


def test_adaptive_estimates_move_in_the_loop() -> None:
    law = SyncLaw(LawParams(sync="ladrc"))
    run_rig(law, "sine")
    s = law.snapshot()
    assert s.delta1 != DELTA10
    assert s.delta2 != DELTA20
    assert math.isfinite(s.e1_1_m) and math.isfinite(s.e1_2_m)


def test_hold_band_centres_the_valve_for_tiny_commands() -> None:
    """Without the band a 0.05 mm error jumps the valve to a break-point; with it, 0 V."""
    from dataclasses import replace as _replace

    for band, expect_zero in ((0.0, False), (0.1, True)):
        law = SyncLaw(_replace(LawParams(sync="none", inverse="fixed", use_td=False),
                               hold_band_v=band))
        v1, v2 = law.step(0.1, 0.1 - 0.05e-3, 0.1 + 0.05e-3, 0.005)  # |u| = 0.045 V
        if expect_zero:
            assert (v1, v2) == (0.0, 0.0)
        else:
            assert v1 > 3.0 and v2 < -3.0  # the fixed inverse's +-3.3 V break-points
    with pytest.raises(ValueError, match="hold_band_v"):
        LawParams(hold_band_v=-0.1)


# --------------------------------------------------------------------------- a reference per axis


@pytest.mark.parametrize("sync", SYNCS)
@pytest.mark.parametrize("feedforward", [False, True])
@pytest.mark.parametrize("use_td", [False, True])
def test_the_same_reference_per_axis_is_the_common_reference_bit_for_bit(
        sync: str, feedforward: bool, use_td: bool) -> None:
    p = LawParams(sync=sync, feedforward=feedforward, use_td=use_td)  # type: ignore[arg-type]
    common, per_axis = SyncLaw(p), SyncLaw(p)
    traj = by_name("step")
    ax_c = (ArxAxis(TABLE1_G1, DZ1, 0.0), ArxAxis(TABLE1_G2, DZ2, 0.0))
    ax_p = (ArxAxis(TABLE1_G1, DZ1, 0.0), ArxAxis(TABLE1_G2, DZ2, 0.0))
    for k in range(1200):
        r = traj(k * T_S)
        vc = common.step(r, ax_c[0].y, ax_c[1].y, T_S)
        vp = per_axis.step(r, ax_p[0].y, ax_p[1].y, T_S, r2_m=r)
        assert vc == vp, k
        assert common.trace_values() == per_axis.trace_values()
        for ax, v in zip(ax_c, vc, strict=True):
            ax.step(v)
        for ax, v in zip(ax_p, vp, strict=True):
            ax.step(v)
    assert per_axis.reference2() == common.reference2()


@pytest.mark.parametrize("sync", ["pid", "ladrc"])
def test_a_reference_per_axis_tracks_each_and_holds_the_difference(sync: str) -> None:
    # axis 1 to 100 mm, axis 2 to 80 mm at 1 s: each settles on its own level, and
    # the sync loop holds y1 - y2 at the commanded 20 mm rather than pulling it to 0
    law = SyncLaw(LawParams(sync=sync))  # type: ignore[arg-type]
    ax1, ax2 = ArxAxis(TABLE1_G1, DZ1, 0.02), ArxAxis(TABLE1_G2, DZ2, 0.02)
    dev = []
    for k in range(round(8.0 / T_S)):
        r1, r2 = (0.02, 0.02) if k * T_S < 1.0 else (0.10, 0.08)
        v1, v2 = law.step(r1, ax1.y, ax2.y, T_S, r2_m=r2)
        snap = law.snapshot()
        r2_td = law.reference2()[1]
        assert snap.y_e_m == pytest.approx((ax1.y - ax2.y) - (snap.r_td_m - r2_td), abs=1e-15)
        dev.append(snap.y_e_m)
        ax1.step(v1)
        ax2.step(v2)
    assert ax1.y == pytest.approx(0.10, abs=5e-4) and ax2.y == pytest.approx(0.08, abs=5e-4)
    assert law.reference2() == (0.08, pytest.approx(0.08, abs=1e-6))
    assert max(abs(d) for d in dev) < 2e-3  # the deviation from the commanded difference
