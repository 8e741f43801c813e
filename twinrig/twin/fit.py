"""`twinrig fit`: the physics plant's parameters of one axis from a recording.

The plant is the emulator's own (:func:`emulator.openloop.run_commands`: the
:class:`emulator.rig.Rig` and its numba right-hand side, end stops included),
driven by the recorded commands held over each period from rest at the first
recorded position. ``scipy.optimize.least_squares`` (trust-region
reflective, bounded) minimises the error on the recorded positions, and on
the chamber pressures where they were recorded, over the first part of the
recording (the rest is held out); each channel's residual is divided by its
signal's spread and the square root of its samples, and gaps carry none.

The estimated quantities, each as a factor on its prior (the defaults, or a
rig file given as the prior) so that one trust region fits them all:

=================  ==========================================  ==================
name               what                                        rig file key(s)
=================  ==========================================  ==================
``gain_r``         valve gain extending, k_valve m_r           ``deadzone.m_r``
``gain_l``         valve gain retracting, k_valve m_l          ``deadzone.m_l``
``b_r_v``          dead-zone break-point, positive side        ``deadzone.b_r_v``
``b_l_v``          dead-zone break-point, negative side        ``deadzone.b_l_v``
``spool_tau_s``    spool time constant, Eq. (18)               ``spool_tau_s``
``mass_kg``        moving mass (sets omega_h)                  ``mass_kg``
``viscous_n_s_m``  viscous friction                            ``viscous_n_s_m``
``coulomb_n``      Coulomb friction (static friction follows   ``coulomb_n``,
                   at its prior ratio)                         ``stribeck_n``
``leakage``        internal leakage C_i                        ``leakage_m3_s_pa``
=================  ==========================================  ==================

A flow through the valve is k_valve m (v - b) sqrt(dp): only the products
k_valve m_r and k_valve m_l are seen by any recording, so k_valve keeps its
prior and the slopes carry the gains.

Several starts (the prior, then seeded random factors within 0.6..1.6) are
fitted to convergence, the lowest cost kept; a parameter that another start's
minimum, nearly as low (within 1.25 x the cost), puts more than
``max_rel_ci`` away is not identifiable (the data do not decide between
them). Which parameters the data determine is read
from the Jacobian at the optimum: the covariance s^2 (J^T J)^-1 (s^2 the
residual variance, corrected for the residuals' lag-1 autocorrelation as
(1 + rho) / (1 - rho): they need not be white) gives each a 95 % interval;
one whose interval is wider than ``max_rel_ci`` of its value, or that sits on a bound, is not
identifiable: it is put back to its prior and the others fitted again
(until the set is stable). The report keeps the singular values of J and
the strongly correlated pairs, so the reason can be read.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import OptimizeResult, least_squares

from emulator.openloop import run_commands
from emulator.params import AxisParams, RigParams
from twinrig.twin.recording import AxisRecord

PARAMS = ("gain_r", "gain_l", "b_r_v", "b_l_v", "spool_tau_s", "mass_kg", "viscous_n_s_m",
          "coulomb_n", "leakage")
#: Bounds of each factor on its prior.
BOUNDS = {"gain_r": (0.2, 5.0), "gain_l": (0.2, 5.0), "b_r_v": (0.02, 3.0),
          "b_l_v": (0.02, 3.0), "spool_tau_s": (0.1, 10.0), "mass_kg": (0.05, 20.0),
          "viscous_n_s_m": (0.0, 10.0), "coulomb_n": (0.0, 10.0), "leakage": (0.0, 20.0)}
UNITS = {"gain_r": "m^3/(s sqrt(Pa))", "gain_l": "m^3/(s sqrt(Pa))", "b_r_v": "V",
         "b_l_v": "V", "spool_tau_s": "s", "mass_kg": "kg", "viscous_n_s_m": "N s/m",
         "coulomb_n": "N", "leakage": "m^3/(s Pa)"}
#: The rig file's keys each parameter sets (within the axis table).
KEYS = {"gain_r": "deadzone.m_r", "gain_l": "deadzone.m_l", "b_r_v": "deadzone.b_r_v",
        "b_l_v": "deadzone.b_l_v", "spool_tau_s": "spool_tau_s", "mass_kg": "mass_kg",
        "viscous_n_s_m": "viscous_n_s_m", "coulomb_n": "coulomb_n",
        "leakage": "leakage_m3_s_pa"}
Progress = Callable[[str], None]
#: Another start's minimum within this factor of the best cost is a rival.
RIVAL_COST = 1.25
#: The plant stands this long at 0 V before the record (its chambers settle).
SETTLE_S = 1.0


def physical(ax: AxisParams) -> dict[str, float]:
    """The estimated quantities' values on an axis."""
    dz = ax.deadzone
    return {"gain_r": ax.k_valve_m3_s_sqrtpa * dz.m_r, "gain_l": ax.k_valve_m3_s_sqrtpa * dz.m_l,
            "b_r_v": dz.b_r_v, "b_l_v": dz.b_l_v, "spool_tau_s": ax.spool_tau_s,
            "mass_kg": ax.mass_kg, "viscous_n_s_m": ax.viscous_n_s_m,
            "coulomb_n": ax.coulomb_n, "leakage": ax.leakage_m3_s_pa}


def apply_factors(prior: AxisParams, factors: dict[str, float]) -> AxisParams:
    """``prior`` with each named quantity scaled by its factor."""
    f = {name: 1.0 for name in PARAMS} | factors
    dz = prior.deadzone
    dz = replace(dz, m_r=dz.m_r * f["gain_r"], m_l=dz.m_l * f["gain_l"],
                 b_r_v=dz.b_r_v * f["b_r_v"], b_l_v=dz.b_l_v * f["b_l_v"])
    return replace(prior, deadzone=dz, spool_tau_s=prior.spool_tau_s * f["spool_tau_s"],
                   mass_kg=prior.mass_kg * f["mass_kg"],
                   viscous_n_s_m=prior.viscous_n_s_m * f["viscous_n_s_m"],
                   coulomb_n=prior.coulomb_n * f["coulomb_n"],
                   stribeck_n=prior.stribeck_n * f["coulomb_n"],
                   leakage_m3_s_pa=prior.leakage_m3_s_pa * f["leakage"])


def fit_percent(y: np.ndarray, yhat: np.ndarray) -> float:
    """100 (1 - ||y - yhat|| / ||y - mean y||) over the samples both have."""
    ok = np.isfinite(y) & np.isfinite(yhat)
    if ok.sum() < 2:
        return math.nan
    dev = np.linalg.norm(y[ok] - y[ok].mean())
    if dev == 0.0:
        return math.nan
    return float(100.0 * (1.0 - np.linalg.norm(y[ok] - yhat[ok]) / dev))


@dataclass(frozen=True)
class FitSettings:
    holdout: float = 0.25
    starts: int = 3
    seed: int = 0
    max_rel_ci: float = 0.10
    """A parameter whose 95 % interval's half-width exceeds this fraction of its value
    is not identifiable."""
    pressure_weight: float = 1.0
    max_nfev: int = 60
    """Iterations (residuals besides the Jacobian's) of each start's fit and refit."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.holdout < 0.9:
            raise ValueError(f"holdout must be within [0, 0.9), got {self.holdout!r}")
        if self.starts < 1:
            raise ValueError(f"starts must be >= 1, got {self.starts!r}")


@dataclass
class ParamResult:
    name: str
    prior: float
    value: float
    ci95: tuple[float, float] | None
    identifiable: bool
    why: str = ""


@dataclass
class AxisFit:
    axis: int
    params: AxisParams
    results: list[ParamResult]
    fit_percent: float
    held_out_percent: float
    pressure_fit_percent: float
    n_fit: int
    n_held_out: int
    cost: float
    starts: list[float]
    singular_values: list[float]
    correlated: list[tuple[str, str, float]]
    evaluations: int
    seconds: float
    traces: dict[str, np.ndarray] = field(default_factory=dict)

    def result(self, name: str) -> ParamResult:
        return next(r for r in self.results if r.name == name)

    def identifiable(self) -> list[str]:
        return [r.name for r in self.results if r.identifiable]


class _Problem:
    """One axis' residual over the fit part, in the factors of the free parameters."""

    def __init__(self, prior: RigParams, axis: int, rec: AxisRecord, period_s: float,
                 n_fit: int, settings: FitSettings, progress: Progress | None,
                 label: str) -> None:
        self.prior, self.axis, self.rec, self.period_s = prior, axis, rec, period_s
        self.n_fit = n_fit
        first = np.flatnonzero(np.isfinite(rec.pos_m))
        self.start_pos = float(np.clip(rec.pos_m[first[0]], 0.0, prior.axis(axis).stroke_m))
        p1 = np.flatnonzero(np.isfinite(rec.p1_pa) & np.isfinite(rec.p2_pa))
        # the rig stood still before the record: its chambers settled, or as recorded
        self.start_pressures = (float(rec.p1_pa[p1[0]]), float(rec.p2_pa[p1[0]])) \
            if len(p1) and p1[0] <= first[0] + 10 else None
        self.channels: list[tuple[str, np.ndarray, float]] = []
        for name, y, w in (("pos_m", rec.pos_m, 1.0), ("p1_pa", rec.p1_pa,
                                                       settings.pressure_weight),
                           ("p2_pa", rec.p2_pa, settings.pressure_weight)):
            part = y[:n_fit]
            ok = np.isfinite(part)
            if ok.sum() < 10 or w == 0.0:
                continue
            spread = float(np.std(part[ok]))
            if spread <= 0.0:
                continue
            self.channels.append((name, part, w / spread / math.sqrt(ok.sum())))
        self.free: list[str] = list(PARAMS)
        self.fixed: dict[str, float] = {}
        self.evaluations = 0
        self.progress = progress
        self.label = label
        self._last_say = time.monotonic()
        self.best = math.inf

    def rig(self, factors: dict[str, float]) -> RigParams:
        return self.prior.with_axis(self.axis, apply_factors(self.prior.axis(self.axis),
                                                             factors))

    def simulate(self, factors: dict[str, float], n: int) -> dict[str, np.ndarray]:
        pos, p1, p2 = run_commands(self.rig(factors), self.axis, self.rec.volts[:n - 1],
                                   self.period_s, self.start_pos, SETTLE_S,
                                   self.start_pressures)
        return {"pos_m": pos, "p1_pa": p1, "p2_pa": p2}

    def factors(self, x: np.ndarray) -> dict[str, float]:
        return {**self.fixed, **dict(zip(self.free, (float(v) for v in x), strict=True))}

    def residual(self, x: np.ndarray) -> np.ndarray:
        self.evaluations += 1
        try:
            sim = self.simulate(self.factors(x), self.n_fit)
        except ValueError:  # a factor outside what the dataclasses accept: far from a fit
            return np.full(sum(int(np.isfinite(y).sum()) for _, y, _ in self.channels), 1e3)
        parts = []
        for name, y, w in self.channels:
            ok = np.isfinite(y)
            parts.append(w * (sim[name][ok] - y[ok]))
        r = np.concatenate(parts)
        r[~np.isfinite(r)] = 1e3
        np.clip(r, -1e3, 1e3, out=r)  # a run that went wild: far from a fit, no overflow
        cost = 0.5 * float(r @ r)
        self.best = min(self.best, cost)
        now = time.monotonic()
        if self.progress is not None and now - self._last_say > 2.0:
            self._last_say = now
            self.progress(f"[fit] {self.label}: {self.evaluations} simulations, "
                          f"cost {self.best:.3e}")
        return r

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = np.array([BOUNDS[n][0] for n in self.free])
        hi = np.array([BOUNDS[n][1] for n in self.free])
        return lo, hi


def fit_axis(rec: AxisRecord, axis: int, tick_s: float, prior: RigParams | None = None,
             settings: FitSettings | None = None, progress: Progress | None = None
             ) -> AxisFit:
    """Fit one axis (see the module docstring)."""
    t0 = time.monotonic()
    prior = prior or RigParams()
    s = settings or FitSettings()
    n = len(rec.pos_m)
    n_fit = max(2, round(n * (1.0 - s.holdout)))
    prob = _Problem(prior, axis, rec, tick_s, n_fit, s, progress, f"axis {axis}")
    rng = np.random.default_rng(s.seed)
    starts = [np.ones(len(PARAMS))]
    for _ in range(s.starts - 1):
        starts.append(np.exp(rng.uniform(math.log(0.6), math.log(1.6), len(PARAMS))))
    # every start to convergence: the lowest cost is the fit; another minimum
    # nearly as low (RIVAL_COST) shows what the data do not decide between
    best: OptimizeResult | None = None
    costs = []
    minima = []
    for i, x0 in enumerate(starts):
        prob.label = f"axis {axis}, start {i + 1} of {len(starts)}"
        res = _solve(prob, x0, s.max_nfev)
        costs.append(float(res.cost))
        minima.append(res)
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    x = best.x
    why: dict[str, str] = {}
    for res in minima:
        if res is best or res.cost > RIVAL_COST * best.cost:
            continue
        for j, name in enumerate(prob.free):
            off = abs(res.x[j] / x[j] - 1.0) if x[j] else math.inf
            if off > s.max_rel_ci and name not in why:
                why[name] = (f"another start fits as well ({res.cost / best.cost:.2f} x the "
                             f"cost) {100 * off:.0f} % away")
    if why and len(why) < len(prob.free):  # back to their priors, the others fitted again
        prob.fixed.update(dict.fromkeys(why, 1.0))
        keep = [j for j, nm in enumerate(prob.free) if nm not in why]
        prob.free = [prob.free[j] for j in keep]
        prob.label = f"axis {axis}, again without {', '.join(why)}"
        best = _solve(prob, x[keep], s.max_nfev)
        x = best.x
    for _round in range(len(PARAMS)):
        ci, sv, corr = _intervals(best, prob.free)
        out: dict[str, str] = {}
        width: dict[str, float] = {}  # relative 95 % half-width; inf: undetermined
        for j, name in enumerate(prob.free):
            lo_b, hi_b = BOUNDS[name]
            cj = ci[j]
            width[name] = math.inf if cj is None or not math.isfinite(cj) \
                else cj / max(abs(x[j]), 1e-12)
            if min(x[j] - lo_b, hi_b - x[j]) < 1e-3 * max(1.0, abs(x[j])):
                out[name] = "at a bound of its search range"
                width[name] = math.inf
            elif width[name] > s.max_rel_ci:
                text = "undetermined" if math.isinf(width[name]) \
                    else f"95 % interval +-{100 * width[name]:.0f} %"
                out[name] = f"not determined by the data ({text})"
        if not out:
            break
        # the least determined goes back to its prior first: fixing one often
        # determines the others it was traded against
        worst = max(out, key=lambda nm: width[nm])
        why[worst] = out[worst]
        keep = [j for j, nm in enumerate(prob.free) if nm != worst]
        prob.fixed[worst] = 1.0
        prob.free = [prob.free[j] for j in keep]
        if not prob.free:
            break
        prob.label = f"axis {axis}, again without {worst}"
        best = _solve(prob, x[keep], s.max_nfev)
        x = best.x
    ci, sv, corr = _intervals(best, prob.free) if prob.free else ([], [], [])
    factors = prob.factors(x)
    params = apply_factors(prior.axis(axis), factors)
    prior_vals, vals = physical(prior.axis(axis)), physical(params)
    results = []
    for name in PARAMS:
        if name in prob.free:
            j = prob.free.index(name)
            cj = ci[j]
            half = cj * abs(vals[name] / factors[name]) \
                if cj is not None and factors[name] else math.nan
            results.append(ParamResult(name, prior_vals[name], vals[name],
                                       (vals[name] - half, vals[name] + half), True))
        else:
            results.append(ParamResult(name, prior_vals[name], vals[name], None, False,
                                       why.get(name, "")))
    sim = prob.simulate(factors, n)
    traces = {"volts": rec.volts, "pos_m": rec.pos_m, "pos_fit_m": sim["pos_m"],
              "p1_pa": rec.p1_pa, "p1_fit_pa": sim["p1_pa"], "p2_pa": rec.p2_pa,
              "p2_fit_pa": sim["p2_pa"]}
    pfit = math.nan
    if rec.has_pressures:
        pfit = float(np.nanmean([fit_percent(rec.p1_pa[:n_fit], sim["p1_pa"][:n_fit]),
                                 fit_percent(rec.p2_pa[:n_fit], sim["p2_pa"][:n_fit])]))
    names = prob.free
    pairs = [(names[i], names[j], float(corr[i][j])) for i in range(len(names))
             for j in range(i + 1, len(names)) if abs(corr[i][j]) > 0.9]
    return AxisFit(
        axis=axis, params=params, results=results,
        fit_percent=fit_percent(rec.pos_m[:n_fit], sim["pos_m"][:n_fit]),
        held_out_percent=fit_percent(rec.pos_m[n_fit:], sim["pos_m"][n_fit:])
        if n - n_fit >= 2 else math.nan,
        pressure_fit_percent=pfit, n_fit=n_fit, n_held_out=n - n_fit, cost=float(best.cost),
        starts=costs, singular_values=[float(v) for v in sv], correlated=pairs,
        evaluations=prob.evaluations, seconds=time.monotonic() - t0, traces=traces)


def _solve(prob: _Problem, x0: np.ndarray, max_nfev: int) -> OptimizeResult:
    lo, hi = prob.bounds()
    return least_squares(prob.residual, np.clip(x0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi),
                         x_scale=1.0, diff_step=1e-4, max_nfev=max_nfev, method="trf",
                         ftol=1e-7, xtol=1e-7, gtol=1e-8)


def _intervals(res: OptimizeResult, names: list[str]
               ) -> tuple[list[float | None], list[float], list[list[float]]]:
    """95 % half-widths (factor units), singular values and correlations from J."""
    jac = np.asarray(res.jac)
    fun = np.asarray(res.fun)
    m, p = jac.shape
    sv = np.linalg.svd(jac, compute_uv=False)
    dof = max(1, m - p)
    s2 = float(fun @ fun) / dof
    # The residuals are not white (quantisation, what the model lacks, slow
    # drifts): an AR(1) correction of the variance, (1 + rho) / (1 - rho) with
    # rho their lag-1 autocorrelation, keeps the intervals from claiming what
    # independent samples would allow.
    den = float(fun @ fun)
    rho = float(fun[1:] @ fun[:-1]) / den if den > 0.0 else 0.0
    rho = min(max(rho, 0.0), 0.995)
    s2 *= (1.0 + rho) / (1.0 - rho)
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        return [None] * p, list(sv), [[0.0] * p for _ in range(p)]
    d = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    ci: list[float | None] = [float(1.96 * v) if np.isfinite(v) else None for v in d]
    with np.errstate(divide="ignore", invalid="ignore"):
        corr = cov / np.outer(d, d)
    corr = np.nan_to_num(corr)
    return ci, list(sv), corr.tolist()
