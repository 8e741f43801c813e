"""LADRC-SC as a linear controller: the equivalent PI, against the closed-form
continuous transfer function and against the two controllers' own responses."""

from __future__ import annotations

import numpy as np
import pytest

from controller.ladrc import LADRC, LADRCParams, equivalent_pi
from controller.pid_sync import PIDSync, PIDSyncParams

TUNED = LADRCParams(l_e=10.0, w_o=40.0, b0=0.029)
PAPER = LADRCParams()


def continuous(p: LADRCParams) -> tuple[float, float]:
    """kp = Kc - Ki/p, ki = Ki of C(s) = (Kc + Ki/s) / (1 + s/p) (the docstring's)."""
    b1, b2 = 2.0 * p.w_o, p.w_o**2
    pole = p.l_e + b1
    kc, ki = (p.l_e * b1 + b2) / (p.b0 * pole), b2 * p.l_e / (p.b0 * pole)
    return kc - ki / pole, ki


def step_response(ctrl: LADRC | PIDSync, n: int, dt_s: float, e0: float = 1e-3) -> np.ndarray:
    if isinstance(ctrl, LADRC):
        ctrl.enable(0.0)
    return np.array([ctrl.step(-e0, dt_s) / e0 for _ in range(n)])


@pytest.mark.parametrize("params", [TUNED, PAPER])
def test_fine_steps_give_the_continuous_gains(params: LADRCParams) -> None:
    kp, ki = equivalent_pi(params, 1e-5)
    kp_c, ki_c = continuous(params)
    assert kp == pytest.approx(kp_c, rel=5e-3) and ki == pytest.approx(ki_c, rel=5e-3)


@pytest.mark.parametrize("params", [TUNED, PAPER])
def test_at_5_ms_the_discretisation_moves_the_gains_a_few_percent(params: LADRCParams) -> None:
    kp, ki = equivalent_pi(params, 0.005)
    kp_c, ki_c = continuous(params)
    assert abs(kp / kp_c - 1.0) < 0.03 and 1.0 < ki / ki_c < 1.05


@pytest.mark.parametrize("params", [TUNED, PAPER])
def test_a_pi_with_the_gains_answers_a_step_as_ladrc_does(params: LADRCParams) -> None:
    """Open loop, unclamped: after the lag and the observer settle (0.2 s for
    the tuned set, 0.4 s for the paper's), LADRC-SC's and the PI's step
    responses coincide within 0.2 %; in the first periods LADRC lags."""
    dt = 0.005
    kp, ki = equivalent_pi(params, dt)
    n = 400
    lad = step_response(LADRC(LADRCParams(params.l_e, params.w_o, params.b0, 1e9)), n, dt)
    pi = step_response(PIDSync(PIDSyncParams(kp, ki, 1e9)), n, dt)
    settled = slice(round(0.5 / dt), n)
    np.testing.assert_allclose(lad[settled], pi[settled], rtol=2e-3)
    assert lad[0] < 0.5 * pi[0]  # the lag: LADRC starts well below the PI's kp


def test_the_equal_strength_variant_gets_ladrcs_gains() -> None:
    from controller.paramsets import law_variant
    from paper.arx import TABLE1_G1, TABLE1_G2

    law = law_variant("tuned", TABLE1_G1, TABLE1_G2, pid_gains="ladrc")
    kp, ki = equivalent_pi(law.ladrc, law.period_s)
    assert (law.pid.kps_v_m, law.pid.kis_v_ms) == (kp, ki)
    assert law.pid.u_limit_v == law.ladrc.u_limit_v
    base = law_variant("tuned", TABLE1_G1, TABLE1_G2)
    assert kp > 2 * base.pid.kps_v_m and ki > 5 * base.pid.kis_v_ms  # the set's PID is weaker
