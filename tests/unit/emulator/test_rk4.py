"""The fixed RK4 step is inside the stability region over the rig's operating envelope."""

from __future__ import annotations

import itertools

import numpy as np

from emulator import hydraulics as hy
from emulator.params import RigParams, pack


def _jacobian(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    scale = np.array([1e-6, 1e-5, 1e2, 1e2, 1e-6, 1e2, 1e-6, 1e-9] * 2)
    jac = np.empty((hy.N_X, hy.N_X))
    for j in range(hy.N_X):
        dx = np.zeros(hy.N_X)
        dx[j] = scale[j]
        jac[:, j] = (hy.rhs(x + dx, u, p) - hy.rhs(x - dx, u, p)) / (2 * scale[j])
    return jac


def _rk4_amplification(z: np.ndarray) -> np.ndarray:
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


def test_rk4_step_is_stable_over_operating_envelope() -> None:
    params = RigParams()
    p = pack(params)
    h = 1e-3 / params.substeps_per_ms
    stroke = params.axis1.stroke_m
    p_max = params.supply1.p_max_pa
    worst = 0.0
    for y, v, xs, ps, (p1f, p2f), unload in itertools.product(
        (-1e-4, 0.0005, 0.1, stroke - 0.0005, stroke + 1e-4),
        (-0.17, -1e-4, 0.0, 1e-4, 0.17),
        (-1.0, -0.3, 0.0, 0.3, 1.0),
        (0.0, 2.0e6, p_max),
        ((0.0, 0.0), (0.5, 0.5), (0.999, 0.0), (0.0, 0.999), (0.3, 0.6)),
        (0.0, 1.0),
    ):
        x = np.zeros(hy.N_X)
        for o in (0, hy.N_AXIS_X):
            x[o + hy.Y], x[o + hy.V], x[o + hy.XS], x[o + hy.PS] = y, v, xs, ps
            x[o + hy.P1], x[o + hy.P2] = p1f * ps + 1e3, p2f * ps + 1e3
            x[o + hy.WM] = 1.0
            x[o + hy.Z] = 0.5 * 200.0 / params.axis1.bristle_stiffness_n_m * np.sign(v)
        u = np.array([xs, 1.0, unload, 0.0] * 2)
        lam = np.linalg.eigvals(_jacobian(x, u, p))
        # decaying modes must decay numerically too; growing ones are physical and slow
        decaying = lam[lam.real < 0.0]
        amp = _rk4_amplification(decaying * h).max()
        assert amp <= 1.0 + 1e-9, (y, v, xs, ps, p1f, p2f, unload, decaying)
        assert np.all(lam.real < 50.0), lam
        worst = max(worst, float(np.abs(decaying * h).max()))
    # the step is not absurdly small either: the stiffest mode uses a good part of the region
    print(f"stiffest decaying mode: |lambda h| = {worst:.2f}")
    assert 0.5 < worst < 2.78
