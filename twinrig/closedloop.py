"""The closed loop in one process: controller law against the emulated station, DAQ in the loop.

Every 5 ms period: read the held ADC counts of both axes (what the PCI-1710
delivers), convert to metres on the controller side, run the law, write the
valve commands as DAC codes (PCI-1723), then advance the station five 1 ms
I/O ticks. No bus, no clock: as fast as the CPU allows.

The caller passes the identified models (twinrig.experiments identifies each
axis first: FFRLS on the paper's 7 V step, through the same DAQ); the MRADIC
reference model and filter are built from them, as in the paper.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, cast

import numpy as np

from controller.law import InverseMode, LawParams, SyncLaw, SyncMode
from controller.metrics import error_metrics
from controller.trajectories import Trajectory, by_name
from emulator.daq import dac_code, position_from_counts
from emulator.station import Station, StationParams
from paper.arx import PAPER_PERIOD_S, Theta

PERIOD_S = PAPER_PERIOD_S  # the control period: the paper's (its models are discrete at it)
TICKS_PER_PERIOD = 5
SCENARIOS = ("sine", "step", "slope")
SYNCS = ("none", "pid", "ladrc")
INVERSES = ("adaptive", "fixed", "none")


@dataclass(frozen=True)
class RunSpec:
    scenario: str
    sync: str = "ladrc"
    plant: str = "physics"
    seed: int = 0
    inverse: str = "adaptive"
    use_td: bool | None = None  # None: the paper's choice (TD on the step only)
    station: StationParams = field(default_factory=StationParams)
    law: LawParams | None = None  # base law parameters (thetas filled in by identification)
    param_set: str = "tuned"  # label only, reported in metrics.json

    def __post_init__(self) -> None:
        for name, value, allowed in (
            ("scenario", self.scenario, SCENARIOS),
            ("sync", self.sync, SYNCS),
            ("plant", self.plant, ("physics", "arx")),
            ("inverse", self.inverse, INVERSES),
        ):
            if value not in allowed:
                raise ValueError(f"{name} must be one of {', '.join(allowed)}; got {value!r}")

    @property
    def td(self) -> bool:
        return self.scenario == "step" if self.use_td is None else self.use_td


@dataclass
class RunResult:
    spec: RunSpec
    trace: dict[str, np.ndarray]
    metrics: dict[str, Any]


def law_params(spec: RunSpec, theta1: tuple[float, ...], theta2: tuple[float, ...]) -> LawParams:
    base = spec.law or LawParams()
    # RunSpec checked sync and inverse; LawParams checks all four (thetas: 8 finite numbers)
    return replace(
        base,
        sync=cast(SyncMode, spec.sync),
        inverse=cast(InverseMode, spec.inverse),
        use_td=spec.td,
        theta1=cast(Theta, tuple(theta1)),
        theta2=cast(Theta, tuple(theta2)),
    )


def run(
    spec: RunSpec,
    theta1: tuple[float, ...],
    theta2: tuple[float, ...],
    progress: Callable[[float], None] | None = None,
) -> RunResult:
    traj: Trajectory = by_name(spec.scenario)
    params = law_params(spec, theta1, theta2)
    law = SyncLaw(params)
    r0 = traj(0.0)
    st = Station(
        spec.station, plant=spec.plant, seed=spec.seed, start_pos_m=(r0, r0), pressurised=True
    )
    n = round(traj.duration_s / PERIOD_S)
    names = (
        "t_s",
        "r_m",
        "r_ref_m",
        "y1_m",
        "y2_m",
        "y1_true_m",
        "y2_true_m",
        "v1_v",
        "v2_v",
        "u_e_v",
        "u_c1_v",
        "u_c2_v",
        "sync_error_m",
        "track_error1_m",
        "track_error2_m",
        "d1_mr",
        "d1_mrbr",
        "d1_ml",
        "d1_mlbl",
        "d2_mr",
        "d2_mrbr",
        "d2_ml",
        "d2_mlbl",
        "p1_ax1_pa",
        "p2_ax1_pa",
        "p1_ax2_pa",
        "p2_ax2_pa",
    )
    rows: list[tuple[float, ...]] = []
    every = max(1, n // 20)
    for k in range(n):
        t = k * PERIOD_S
        y1 = position_from_counts(st.read_adc(1).pos_counts)
        y2 = position_from_counts(st.read_adc(2).pos_counts)
        r = traj(t)
        v1, v2 = law.step(r, y1, y2, PERIOD_S)
        st.write_dac(1, dac_code(v1))
        st.write_dac(2, dac_code(v2))
        r_ref, u_e, u_c1, u_c2, *deltas = law.trace_values()
        x1, p11, p21, _ = st.rig.sensed(1)
        x2, p12, p22, _ = st.rig.sensed(2)
        rows.append(
            (
                t,
                r,
                r_ref,
                y1,
                y2,
                x1,
                x2,
                v1,
                v2,
                u_e,
                u_c1,
                u_c2,
                y1 - y2,
                r_ref - y1,
                r_ref - y2,
                *deltas,
                p11,
                p21,
                p12,
                p22,
            )
        )
        st.advance_ticks(TICKS_PER_PERIOD)
        if progress is not None and (k + 1) % every == 0:
            progress((k + 1) / n)
    table = np.asarray(rows, dtype=float).reshape(n, len(names))
    cols = {name: table[:, j].copy() for j, name in enumerate(names)}
    metrics = summarise(spec, cols, traj.duration_s)
    return RunResult(spec, cols, metrics)


def _reversals(v: np.ndarray, band_v: float = 0.5) -> int:
    s = np.sign(np.where(np.abs(v) > band_v, v, 0.0))
    s = s[s != 0.0]
    return int(np.count_nonzero(np.diff(s)))


def summarise(spec: RunSpec, cols: dict[str, np.ndarray], duration_s: float) -> dict[str, Any]:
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
    out["valve_reversals"] = {f"axis{a}": _reversals(cols[f"v{a}_v"]) for a in (1, 2)}
    if spec.scenario == "sine":  # the paper's criterion: error within +-2.5 mm after 15 s
        late = cols["t_s"] >= 15.0
        out["tracking_error_after_15s_max_abs_m"] = {
            f"axis{a}": float(np.max(np.abs(cols[f"track_error{a}_m"][late]))) for a in (1, 2)
        }
    for v in out["sync_error"].values():
        if not math.isfinite(v):
            raise RuntimeError("closed loop produced non-finite errors")
    return out
