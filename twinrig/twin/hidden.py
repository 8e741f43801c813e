"""The hidden-truth check of the twin: a rig whose parameters only the check knows.

1. The truth: every estimated quantity (`twinrig.twin.fit.PARAMS`) of each axis
   of the default rig scaled by a seeded random factor within 1 +- ``spread``.
2. The excitation recorded from that rig (`twinrig.twin.recording.record_emulated`:
   the bus sides' frames, DAQ noise and quantisation included), fitted.
3. Each parameter the fit calls identifiable against its truth; the held-out
   position fit.
4. The controller tuned on the fitted twin as twinrig tunes it (FFRLS on the
   7 V step of each axis, `twinrig.identification.identify_both`, then the
   parameter set, `controller.paramsets.law_base`), run on the perturbed rig
   and on the twin itself (LADRC-SC, the tuned set): the sync mu_e of the two runs,
   per scenario.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller.paramsets import law_base
from emulator.params import RigParams
from emulator.station import StationParams
from runtime.config import Config, load_config
from twinrig.closedloop import RunSpec, run
from twinrig.identification import identify_both
from twinrig.twin.excitation import ExcitationSpec
from twinrig.twin.fit import PARAMS, FitSettings, Progress, apply_factors, physical
from twinrig.twin.recording import read_recording, record_emulated
from twinrig.twin.run import fit_recording


def perturbed(seed: int, spread: float = 0.3, base: RigParams | None = None
              ) -> tuple[RigParams, dict[int, dict[str, float]]]:
    """The hidden rig and its factors per axis (uniform within 1 +- spread, seeded)."""
    rng = np.random.default_rng(seed)
    base = base or RigParams()
    rig = base
    factors: dict[int, dict[str, float]] = {}
    for axis in (1, 2):
        f = {name: float(rng.uniform(1.0 - spread, 1.0 + spread)) for name in PARAMS}
        factors[axis] = f
        rig = rig.with_axis(axis, apply_factors(base.axis(axis), f))
    return rig, factors


@dataclass
class HiddenTruth:
    seed: int
    params: dict[int, dict[str, dict[str, Any]]]
    """axis -> parameter -> truth, fitted, error (fraction), identifiable."""
    held_out_percent: dict[int, float]
    fit_percent: dict[int, float]
    mu_e_rig_m: dict[str, float]
    """Scenario -> sync mu_e of the controller tuned on the twin, on the hidden rig."""
    mu_e_twin_m: dict[str, float]
    """... and on the twin itself."""
    seconds_fit: float

    @property
    def worst_identifiable_error(self) -> float:
        errs = [abs(p["error"]) for ax in self.params.values() for p in ax.values()
                if p["identifiable"]]
        return max(errs) if errs else math.nan

    def mu_e_difference(self, scenario: str) -> float:
        """|mu_e on the rig - mu_e on the twin| / mu_e on the twin."""
        rig, twin = self.mu_e_rig_m[scenario], self.mu_e_twin_m[scenario]
        return abs(rig - twin) / twin

    @property
    def worst_mu_e_difference(self) -> float:
        return max(self.mu_e_difference(sc) for sc in self.mu_e_rig_m)

    def as_json(self) -> dict[str, Any]:
        return {"seed": self.seed, "params": {
            f"axis{a}": v for a, v in self.params.items()},
            "held_out_percent": {f"axis{a}": v for a, v in self.held_out_percent.items()},
            "fit_percent": {f"axis{a}": v for a, v in self.fit_percent.items()},
            "worst_identifiable_error": self.worst_identifiable_error,
            "mu_e_rig_m": self.mu_e_rig_m, "mu_e_twin_m": self.mu_e_twin_m,
            "mu_e_difference": {sc: self.mu_e_difference(sc) for sc in self.mu_e_rig_m},
            "seconds_fit": self.seconds_fit}


def hidden_truth(seed: int, *, spread: float = 0.3, scale: float = 1.0,
                 settings: FitSettings | None = None,
                 scenarios: tuple[str, ...] = ("step",),
                 cfg: Config | None = None, out: Path | None = None,
                 progress: Progress | None = None) -> HiddenTruth:
    cfg = cfg or load_config(None)
    truth, _ = perturbed(seed, spread)
    with tempfile.TemporaryDirectory(prefix="twinrig-hidden-") as tmp:
        folder = out or Path(tmp)
        rec_path, _ = record_emulated(cfg, folder / "excite.blf", truth,
                                      ExcitationSpec().scaled(scale), seed)
        res = fit_recording(rec_path, cfg, folder / "fit", settings=settings,
                            progress=progress)
        read_recording(rec_path, cfg)  # the same file reads back (what `twinrig fit` reads)
    params: dict[int, dict[str, dict[str, Any]]] = {}
    for axis, f in res.fits.items():
        true = physical(truth.axis(axis))
        params[axis] = {r.name: {"truth": true[r.name], "fitted": r.value,
                                 "prior": r.prior,
                                 "error": r.value / true[r.name] - 1.0,
                                 "identifiable": r.identifiable} for r in f.results}
    twin = res.params
    ident = identify_both("physics", seed, station=StationParams(rig=twin))
    th1, th2 = ident[1].theta, ident[2].theta
    mu: dict[str, dict[str, float]] = {"rig": {}, "twin": {}}
    for scenario in scenarios:
        spec = RunSpec(scenario, sync="ladrc", seed=seed, param_set="tuned",
                       law=law_base("tuned", th1, th2))
        for name, rig in (("rig", truth), ("twin", twin)):
            r = run(replace(spec, station=StationParams(rig=rig)), th1, th2)
            mu[name][scenario] = float(r.metrics["sync_error"]["mean_abs_m"])
    return HiddenTruth(seed, params,
                       {a: f.held_out_percent for a, f in res.fits.items()},
                       {a: f.fit_percent for a, f in res.fits.items()},
                       mu["rig"], mu["twin"], sum(f.seconds for f in res.fits.values()))
