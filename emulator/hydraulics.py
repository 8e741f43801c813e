"""Valve-cylinder-supply physics of both axes: the right-hand side f(x, u, p) -> dx/dt.

Implements, per axis, the paper's Section 2.2 without its linearisation:

* Eq. (1), orifice flow, for both flow directions of the 4/3 valve:
  x_s > 0 (extending): P->A with dp = p_s - p_1, B->T with dp = p_2;
  x_s < 0 (retracting): P->B with dp = p_s - p_2, A->T with dp = p_1.
  Q = k_valve x_s sqrt(dp) with k_valve = C_d w x_v,max sqrt(2/rho). The
  square root is regularised, sqrt(dp) -> dp / (dp^2 + p_tr^2)^(1/4): equal to
  sign(dp) sqrt(|dp|) for |dp| >> p_tr, linear (laminar) near dp = 0, so the
  right-hand side is smooth and flow may reverse when a chamber is above
  supply.
* Eq. (2), continuity with effective bulk modulus, dead volumes V_01, V_02 and
  internal leakage C_i (p_1 - p_2); chamber volumes V_01 + A_1 y and
  V_02 + A_2 (L - y) (the paper writes V_02 - A_2 y with y measured from the
  other end).
* Eq. (12), force balance p_1 A_1 - p_2 A_2 = m y'' + b y' + F with K = 0 (the
  inertia load of the rig), F = smooth Coulomb/Stribeck friction
  (F_c + (F_s - F_c) exp(-(v/v_s)^2)) tanh(v/v_tanh), the external load force
  and the end-stop contact force (stiff spring-damper that only pushes).
  Friction is the LuGre model (Canudas de Wit et al., 1995): bristle state z,
  z' = v - sigma_0 |v| z / g(v), g(v) = F_c + (F_s - F_c) exp(-(v/v_s)^2),
  F = sigma_0 z + sigma_1 exp(-(v/v_s)^2) z' + b v. At steady sliding this is
  the Stribeck curve g(v) sign(v) + b v; below breakaway the rod sticks (a few
  tens of micrometres of presliding) instead of creeping, which a tanh-smoothed
  Coulomb term would do.
* Eq. (18), first-order spool: T x_s' = x_cmd - x_s, where x_cmd is the
  normalised output of the dead-zone Eq. (20) (computed outside, since the
  valve input is held constant over an I/O tick).
* Supply (Fig. 1 items 3-8): pump flow D n eta scaled by the motor speed
  (first-order run-up when the contactor closes), check valve (no reverse
  flow into the pump), relief valve (linear from crack to full-flow
  override), 2/2 unloading valve (open when de-energised: the pump line
  drains to tank and nothing moves), bladder accumulator (polytropic gas,
  adds its fluid compliance above the precharge pressure).
* Optional coupling through a shared load: k_c (y1 - y2) + c_c (v1 - v2)
  acts on rod 1 and, opposite, on rod 2.

Sign conventions: y = 0 fully retracted, y = stroke fully extended; positive
velocity extends the rod; positive valve input extends.

State of one axis (8): y [m], v [m/s], p1 [Pa], p2 [Pa], x_s [-1..1],
p_s [Pa], w_m [0..1 of rated motor speed], z [m] (LuGre bristle deflection).
The rig state is axis 1 then axis 2.
Inputs of one axis (4): x_cmd [-1..1], motor contactor [0/1], unloading valve
energised = closed [0/1], external force on the rod [N] (positive opposes
extension).

The function is compiled with numba (no Python objects inside) because the
emulator integrates it 20 000 times per simulated second; it stays a pure
function and is also what the scipy reference solution integrates.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from emulator.params import N_AXIS_P, N_SUPPLY_P

N_AXIS_X = 8
N_X = 2 * N_AXIS_X
N_AXIS_U = 4
N_U = 2 * N_AXIS_U
# State indices within an axis block.
Y, V, P1, P2, XS, PS, WM, Z = range(8)
# Input indices within an axis block.
U_XCMD, U_MOTOR, U_UNLOAD_CLOSED, U_FORCE = range(4)
_NB = N_AXIS_P + N_SUPPLY_P


@njit(cache=True, error_model="numpy")
def reg_sqrt(dp: float, p_tr: float) -> float:
    """Signed square root, regularised to a straight line for |dp| << p_tr."""
    return dp / math.sqrt(math.sqrt(dp * dp + p_tr * p_tr))


@njit(cache=True, error_model="numpy")
def _axis_rhs(
    x: np.ndarray,
    o: int,
    u: np.ndarray,
    ou: int,
    p: np.ndarray,
    op: int,
    f_couple: float,
    dx: np.ndarray,
) -> None:
    # --- parameters (order = params.AXIS_FIELDS, then SUPPLY_FIELDS) ---
    k_v = p[op + 0]
    tau = p[op + 1]
    a1 = p[op + 2]
    a2 = p[op + 3]
    stroke = p[op + 4]
    v01 = p[op + 5]
    v02 = p[op + 6]
    beta = p[op + 7]
    c_i = p[op + 8]
    mass = p[op + 9]
    b_visc = p[op + 10]
    f_c = p[op + 11]
    f_s = p[op + 12]
    v_s = p[op + 13]
    sigma0 = p[op + 14]
    sigma1 = p[op + 15]
    k_stop = p[op + 16]
    c_stop = p[op + 17]
    p_tr = p[op + 18]
    q = op + N_AXIS_P
    q_pump_rated = p[q + 0]
    motor_tau = p[q + 1]
    p_crack = p[q + 2]
    p_override = p[q + 3]
    unload_dp = p[q + 4]
    v_line = p[q + 5]
    beta_s = p[q + 6]
    v_acc = p[q + 7]
    p_pre = p[q + 8]
    kappa = p[q + 9]
    p_tr_s = p[q + 10]

    y = x[o + Y]
    vel = x[o + V]
    p1 = x[o + P1]
    p2 = x[o + P2]
    xs = x[o + XS]
    ps = x[o + PS]
    wm = x[o + WM]

    # --- valve, Eq. (1) in both directions ---
    if xs >= 0.0:
        qa = k_v * xs * reg_sqrt(ps - p1, p_tr)  # P -> A
        qb = -k_v * xs * reg_sqrt(p2, p_tr)  # B -> T
        q_from_supply = qa
    else:
        qa = k_v * xs * reg_sqrt(p1, p_tr)  # A -> T (xs < 0: outflow)
        qb = -k_v * xs * reg_sqrt(ps - p2, p_tr)  # P -> B
        q_from_supply = qb
    q_leak = c_i * (p1 - p2)

    # --- chambers, Eq. (2) ---
    y_c = min(max(y, 0.0), stroke)  # volumes at the geometric limits during stop contact
    vol_a = v01 + a1 * y_c
    vol_b = v02 + a2 * (stroke - y_c)
    dx[o + P1] = beta / vol_a * (qa - a1 * vel - q_leak)
    dx[o + P2] = beta / vol_b * (qb + a2 * vel + q_leak)

    # --- piston, Eq. (12) ---
    zb = x[o + Z]
    stribeck = math.exp(-((vel / v_s) ** 2))
    g = f_c + (f_s - f_c) * stribeck
    if g > 0.0:
        dz = vel - sigma0 * abs(vel) * zb / g
        f_fric = sigma0 * zb + sigma1 * stribeck * dz + b_visc * vel
    else:  # frictionless apart from viscous (used by the analytic tests)
        dz = 0.0
        f_fric = b_visc * vel
    dx[o + Z] = dz
    f_stop = 0.0
    if y < 0.0:
        f_stop = max(0.0, -k_stop * y - c_stop * vel)  # pushes towards +y only
    elif y > stroke:
        f_stop = min(0.0, -k_stop * (y - stroke) - c_stop * vel)
    f_ext = u[ou + U_FORCE]
    dx[o + Y] = vel
    dx[o + V] = (p1 * a1 - p2 * a2 - f_fric - f_ext + f_stop - f_couple) / mass

    # --- spool, Eq. (18) ---
    dx[o + XS] = (u[ou + U_XCMD] - xs) / tau

    # --- supply ---
    motor_on = u[ou + U_MOTOR]
    dx[o + WM] = (motor_on - wm) / motor_tau
    q_pump = q_pump_rated * min(max(wm, 0.0), 1.0)
    over = ps - p_crack
    q_relief = 0.0
    if over > 0.0:
        q_relief = q_pump_rated * over / p_override
    q_unload = 0.0
    if u[ou + U_UNLOAD_CLOSED] < 0.5:
        q_unload = q_pump_rated * reg_sqrt(ps, p_tr_s) / math.sqrt(unload_dp)
    compliance = v_line / beta_s
    if v_acc > 0.0 and ps > p_pre:
        # fluid volume in a polytropic accumulator: V0 (1 - (p0/p)^(1/kappa))
        compliance += v_acc / kappa * (p_pre / ps) ** (1.0 / kappa) / ps
    dx[o + PS] = (q_pump - q_relief - q_unload - q_from_supply) / compliance


@njit(cache=True, error_model="numpy")
def rig_rhs(x: np.ndarray, u: np.ndarray, p: np.ndarray, dx: np.ndarray) -> None:
    """dx/dt of both axes. x: (14,), u: (8,), p: packed RigParams; writes dx in place."""
    nb = N_AXIS_P + N_SUPPLY_P
    k_c = p[2 * nb]
    c_c = p[2 * nb + 1]
    f_couple = k_c * (x[Y] - x[N_AXIS_X + Y]) + c_c * (x[V] - x[N_AXIS_X + V])
    _axis_rhs(x, 0, u, 0, p, 0, f_couple, dx)
    _axis_rhs(x, N_AXIS_X, u, N_AXIS_U, p, nb, -f_couple, dx)


@njit(cache=True, error_model="numpy")
def _project(x: np.ndarray, p: np.ndarray) -> None:
    """Keep pressures within [0, p_max] of their own supply (cavitation / relief bound)."""
    nb = N_AXIS_P + N_SUPPLY_P
    for i in range(2):
        o = i * N_AXIS_X
        q = i * nb + N_AXIS_P
        p_max = p[q + 2] + p[q + 3]
        for k in (P1, P2, PS):
            if x[o + k] < 0.0:
                x[o + k] = 0.0
            elif x[o + k] > p_max:
                x[o + k] = p_max


@njit(cache=True, error_model="numpy")
def rk4_advance(x: np.ndarray, u: np.ndarray, p: np.ndarray, h: float, n: int) -> None:
    """Advance x in place by n classical RK4 steps of h with the input held (ZOH)."""
    k1 = np.empty_like(x)
    k2 = np.empty_like(x)
    k3 = np.empty_like(x)
    k4 = np.empty_like(x)
    xt = np.empty_like(x)
    m = x.shape[0]
    for _ in range(n):
        rig_rhs(x, u, p, k1)
        for j in range(m):
            xt[j] = x[j] + 0.5 * h * k1[j]
        rig_rhs(xt, u, p, k2)
        for j in range(m):
            xt[j] = x[j] + 0.5 * h * k2[j]
        rig_rhs(xt, u, p, k3)
        for j in range(m):
            xt[j] = x[j] + h * k3[j]
        rig_rhs(xt, u, p, k4)
        for j in range(m):
            x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        _project(x, p)


def rhs(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Allocating wrapper for scipy and tests: returns dx/dt."""
    dx = np.zeros(N_X)
    rig_rhs(np.ascontiguousarray(x, dtype=np.float64), u, p, dx)
    return dx


@njit(cache=True, error_model="numpy")
def rk4_commanded(x: np.ndarray, u: np.ndarray, p: np.ndarray, h: float, n: int,
                  i_cmd: int, x_cmd: np.ndarray, o: int, out: np.ndarray) -> None:
    """:func:`rk4_advance` over len(x_cmd) ticks of n steps, ``u[i_cmd] = x_cmd[i]``
    held over tick i; ``out[i]`` = (y, p1, p2) of the axis at state offset ``o``
    at the end of tick i. One compiled loop for the many runs of a fit."""
    for i in range(x_cmd.shape[0]):
        u[i_cmd] = x_cmd[i]
        rk4_advance(x, u, p, h, n)
        out[i, 0] = x[o + Y]
        out[i, 1] = x[o + P1]
        out[i, 2] = x[o + P2]
