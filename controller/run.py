"""A closed-loop run as the controller sees it: what it runs, its law's
parameters, and the metrics it reports (the keys of ``metrics.json``).

The same for every way a run is driven (one process, the controller process
over a bus in lockstep or realtime): :class:`ControlSpec` names the
scenario, the synchronisation mode, the dead-zone inverse and the law's base
parameters; :func:`law_params` completes them with the identified models;
:func:`summarise` turns a run's per-period columns into the metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, cast

import numpy as np

from controller.law import InverseMode, LawParams, SyncMode
from controller.metrics import error_metrics
from paper.arx import PAPER_PERIOD_S, Theta
from paper.names import INVERSES, REFERENCES, SYNCS, plant_error


@dataclass(frozen=True)
class ControlSpec:
    """What the controller runs; ``plant`` and ``seed`` are labels of the rig it
    runs against (reported in metrics.json)."""

    scenario: str
    sync: str = "ladrc"
    plant: str = "physics"
    seed: int = 0
    inverse: str = "adaptive"
    use_td: bool | None = None  # None: the paper's choice (TD on the step only)
    law: LawParams | None = None  # base law parameters (thetas filled in by identification)
    param_set: str = "tuned"  # label only, reported in metrics.json
    profile: str = ""
    """scenario ``file``: the profile file (``runtime.profile``)."""

    def __post_init__(self) -> None:
        for name, value, allowed in (
            ("scenario", self.scenario, REFERENCES),
            ("sync", self.sync, SYNCS),
            ("inverse", self.inverse, INVERSES),
        ):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}; got {value!r}")
        bad_plant = plant_error(self.plant)
        if bad_plant:
            raise ValueError(bad_plant)
        if (self.scenario == "file") != bool(self.profile):
            raise ValueError(f"scenario {self.scenario!r} with profile {self.profile!r}: a "
                             f"profile file goes with scenario 'file' only, and it needs one")

    @property
    def td(self) -> bool:
        """The tracking differentiator: the paper's choice for its scenarios (on the
        step only); on for a profile file and the bus reference, whose steps and
        jumps it smooths."""
        if self.use_td is not None:
            return self.use_td
        return self.scenario in ("step", "file", "bus")


def law_params(
    spec: ControlSpec, theta1: tuple[float, ...], theta2: tuple[float, ...],
    period_s: float | None = None,
) -> LawParams:
    """The law of ``spec`` with the identified models, both at the control period
    ``period_s`` (None: the base law's). A base law built for another period is a
    ``ValueError``: its gains (b0, the equivalent PI) were derived at that period."""
    base = spec.law or LawParams(period_s=period_s or PAPER_PERIOD_S,
                                 theta_period_s=period_s or PAPER_PERIOD_S)
    if period_s is not None and abs(base.period_s - period_s) > 1e-9:
        raise ValueError(f"the law was built for a period of {base.period_s} s, the run's "
                         f"is {period_s} s")
    # ControlSpec checked sync and inverse; LawParams checks all four (thetas: 8 finite numbers)
    return replace(
        base,
        sync=cast(SyncMode, spec.sync),
        inverse=cast(InverseMode, spec.inverse),
        use_td=spec.td,
        theta1=cast(Theta, tuple(theta1)),
        theta2=cast(Theta, tuple(theta2)),
        theta_period_s=base.period_s,
    )


def reversals(v: np.ndarray, band_v: float = 0.5) -> int:
    """Sign changes of a valve command beyond +-band_v (what the price of a controller is
    counted in: each one reverses the spool)."""
    s = np.sign(np.where(np.abs(v) > band_v, v, 0.0))
    s = s[s != 0.0]
    return int(np.count_nonzero(np.diff(s)))


def summarise(spec: ControlSpec, cols: dict[str, np.ndarray], duration_s: float) -> dict[str, Any]:
    last = {a: [float(cols[f"d{a}_{k}"][-1]) for k in ("mr", "mrbr", "ml", "mlbl")] for a in (1, 2)}
    out: dict[str, Any] = {
        "scenario": spec.scenario,
        "sync": spec.sync,
        "plant": spec.plant,
        "inverse": spec.inverse,
        "transport": "inprocess",
        "clock": "none",
        "seed": spec.seed,
        "duration_s": duration_s,
        "td": spec.td,
        "param_set": spec.param_set,
        "sync_error": error_metrics(cols["sync_error_m"]),
        "tracking_error": {
            "axis1": error_metrics(cols["track_error1_m"]),
            "axis2": error_metrics(cols["track_error2_m"]),
        },
        "deadzone_estimate": {"axis1": last[1], "axis2": last[2]},
    }
    # valve reversals: sign changes of the command beyond +-0.5 V (what the stepped
    # update mode of the adaptive law is meant to reduce, Section 5.2)
    out["valve_reversals"] = {f"axis{a}": reversals(cols[f"v{a}_v"]) for a in (1, 2)}
    if spec.scenario == "sine":  # the paper's criterion: error within +-2.5 mm after 15 s
        late = cols["t_s"] >= 15.0
        out["tracking_error_after_15s_max_abs_m"] = {
            f"axis{a}": float(np.max(np.abs(cols[f"track_error{a}_m"][late]))) for a in (1, 2)
        }
    for v in out["sync_error"].values():
        if not math.isfinite(v):
            raise RuntimeError("closed loop produced non-finite errors")
    return out
