"""What `twinrig fit` writes: the rig file, ``fit.md``, ``fit.json`` and ``fit.png``."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from emulator.params import RigParams
from emulator.rigfile import dump_rig
from runtime.output import write_json
from twinrig.twin.fit import KEYS, PARAMS, UNITS, AxisFit
from twinrig.twin.recording import Recording

LABELS = {"gain_r": "valve gain extending (k_valve m_r)",
          "gain_l": "valve gain retracting (k_valve m_l)",
          "b_r_v": "break-point, positive", "b_l_v": "break-point, negative",
          "spool_tau_s": "spool time constant", "mass_kg": "moving mass",
          "viscous_n_s_m": "viscous friction", "coulomb_n": "Coulomb friction",
          "leakage": "internal leakage"}


def notes(fits: Mapping[int, AxisFit]) -> dict[str, str]:
    """The rig file's comments: each estimated key, fitted or kept at its prior."""
    out: dict[str, str] = {}
    for axis, f in fits.items():
        for r in f.results:
            key = f"axis{axis}.{KEYS[r.name]}"
            if r.identifiable and r.ci95 is not None:
                lo, hi = r.ci95
                out[key] = (f"fitted: {LABELS[r.name]} {_num(r.value)} {UNITS[r.name]}, "
                            f"95 % {_num(lo)}..{_num(hi)}")
            else:
                out[key] = f"not identifiable: the prior kept ({r.why})"
        out.setdefault(f"axis{axis}.stribeck_n", "follows coulomb_n at its prior ratio")
        out[f"axis{axis}.k_valve_m3_s_sqrtpa"] = ("the prior: only k_valve m_r and "
                                                  "k_valve m_l are seen (the slopes carry them)")
    return out


def _num(v: float) -> str:
    return f"{v:.4g}"


def write_all(out: Path, rec: Recording, fits: Mapping[int, AxisFit], params: RigParams,
              rig_name: str = "rig.toml") -> dict[str, Path]:
    header = (f"Rig parameters fitted by `twinrig fit` to {rec.source}\n"
              f"({rec.n * rec.tick_s:.1f} s, commands every {rec.period_s * 1e3:g} ms; SI "
              f"units, key names as emulator.params). Load with --rig.")
    paths = {"rig": dump_rig(params, out / rig_name, header, notes(fits))}
    paths["json"] = write_json(out / "fit.json", as_json(rec, fits))
    paths["png"] = plot(out / "fit.png", rec, fits)
    paths["md"] = out / "fit.md"
    paths["md"].write_text(markdown(rec, fits, rig_name))
    return paths


def as_json(rec: Recording, fits: Mapping[int, AxisFit]) -> dict[str, Any]:
    def clean(v: float) -> float | None:
        return None if v is None or not math.isfinite(v) else v

    doc: dict[str, Any] = {"recording": rec.source, "period_s": rec.period_s,
                           "duration_s": rec.n * rec.tick_s, "gap_periods": rec.gaps,
                           "lockstep": rec.lockstep}
    for axis, f in fits.items():
        doc[f"axis{axis}"] = {
            "fit_percent": clean(f.fit_percent), "held_out_percent": clean(f.held_out_percent),
            "pressure_fit_percent": clean(f.pressure_fit_percent),
            "samples_fit": f.n_fit, "samples_held_out": f.n_held_out,
            "start_costs": f.starts, "cost": f.cost, "simulations": f.evaluations,
            "seconds": f.seconds, "singular_values": f.singular_values,
            "correlated": [list(c) for c in f.correlated],
            "parameters": {r.name: {"value": r.value, "prior": r.prior,
                                    "ci95": list(r.ci95) if r.ci95 else None,
                                    "identifiable": r.identifiable, "why": r.why,
                                    "unit": UNITS[r.name]} for r in f.results}}
    return doc


def markdown(rec: Recording, fits: Mapping[int, AxisFit], rig_name: str) -> str:
    lines = [f"# Twin fit: {Path(rec.source).name}", "",
             f"{rec.n * rec.tick_s:.1f} s, commands every {rec.period_s * 1e3:g} ms"
             f"{' (lockstep: frames timed by their ticks)' if rec.lockstep else ''}, "
             f"{rec.gaps} control periods without a position sample; parameters in "
             f"[`{rig_name}`]({rig_name}); measured against fitted in [fit.png](fit.png).", "",
             "Fit % = 100 (1 - ||y - yhat|| / ||y - mean y||) over the recorded samples, the "
             "fitted plant simulated on the recorded commands (1 ms ticks) from the first "
             "sample.", ""]
    lines += ["| axis | position fit % | held-out position fit % | pressure fit % | "
              "s fit / held out | simulations | s |", "|---|---|---|---|---|---|---|"]
    for axis, f in fits.items():
        pfit = "-" if math.isnan(f.pressure_fit_percent) else f"{f.pressure_fit_percent:.2f}"
        lines.append(f"| {axis} | {f.fit_percent:.2f} | {f.held_out_percent:.2f} | {pfit}"
                     f" | {f.n_fit * rec.tick_s:.1f} / {f.n_held_out * rec.tick_s:.1f} | "
                     f"{f.evaluations} | {f.seconds:.1f} |")
    for axis, f in fits.items():
        lines += ["", f"## Axis {axis}", "",
                  "| parameter | unit | prior | fitted | 95 % interval | |",
                  "|---|---|---|---|---|---|"]
        for r in f.results:
            ci = "" if r.ci95 is None else f"{_num(r.ci95[0])} .. {_num(r.ci95[1])}"
            state = "fitted" if r.identifiable else f"**not identifiable**: {r.why}"
            lines.append(f"| {LABELS[r.name]} | {UNITS[r.name]} | {_num(r.prior)} | "
                         f"{_num(r.value)} | {ci} | {state} |")
        sv = ", ".join(f"{v:.3g}" for v in f.singular_values)
        lines += ["", f"Starts' costs: {', '.join(f'{c:.3g}' for c in f.starts)}; final "
                  f"{f.cost:.3g}. Singular values of the Jacobian (free parameters, as "
                  f"factors on their priors): {sv}."]
        if f.correlated:
            lines.append("Strongly correlated (|r| > 0.9): " + ", ".join(
                f"{a} / {b} ({c:+.2f})" for a, b, c in f.correlated) + ".")
    lines += ["", "The valve's k_valve keeps its prior: a flow is k_valve m (v - b) sqrt(dp), "
              "so only k_valve m_r and k_valve m_l are determined; the slopes carry them. "
              "Static friction follows Coulomb friction at its prior ratio.", ""]
    return "\n".join(lines)


def plot(path: Path, rec: Recording, fits: Mapping[int, AxisFit]) -> Path:
    # imported here: matplotlib costs start-up time the fit itself does not need
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen (no screen needed)

    axes_n = len(fits)
    fig, axs = plt.subplots(2, axes_n, figsize=(7 * axes_n, 6.5), squeeze=False,
                            sharex="col")
    for col, (axis, f) in enumerate(fits.items()):
        tr = f.traces
        t = np.arange(len(tr["pos_m"])) * rec.tick_s
        ok = np.isfinite(tr["pos_m"])
        ax = axs[0][col]
        ax.plot(t[ok], tr["pos_m"][ok] * 1e3, lw=1.0, label="measured")
        ax.plot(t, tr["pos_fit_m"] * 1e3, lw=0.9, ls="--", label="fitted twin")
        ax.axvline(f.n_fit * rec.tick_s, color="k", lw=0.8, ls=":")
        ax.set_title(f"axis {axis}: fit {f.fit_percent:.1f} %, held out "
                     f"{f.held_out_percent:.1f} % (right of the dotted line)")
        ax.set_ylabel("position [mm]")
        ax.legend(loc="best", fontsize=8)
        ax = axs[1][col]
        ax.plot(t, tr["volts"], lw=0.8, color="tab:gray")
        ax.set_ylabel("command [V]")
        ax.set_xlabel("t [s]")
        if np.isfinite(tr["p1_pa"]).any():
            ax2 = ax.twinx()
            okp = np.isfinite(tr["p1_pa"])
            ax2.plot(t[okp], tr["p1_pa"][okp] / 1e5, lw=0.6, color="tab:red",
                     label="p1 measured")
            ax2.plot(t, tr["p1_fit_pa"] / 1e5, lw=0.6, ls="--", color="darkred",
                     label="p1 fitted")
            ax2.set_ylabel("p1 [bar]")
            ax2.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


__all__ = ["PARAMS", "as_json", "markdown", "notes", "plot", "write_all"]
