"""PNG plots of runs (matplotlib, Agg backend: no screen needed)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Protocol

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


class StepRecord(Protocol):
    """An open-loop step's trace (``emulator.openloop.StepTrace`` is one), SI units."""

    @property
    def p1_pa(self) -> np.ndarray: ...
    @property
    def p2_pa(self) -> np.ndarray: ...
    @property
    def pos_m(self) -> np.ndarray: ...
    @property
    def ps_pa(self) -> np.ndarray: ...
    @property
    def t_s(self) -> np.ndarray: ...
    @property
    def vel_m_s(self) -> np.ndarray: ...


def plot_step(trace: StepRecord, arx_pos_m: np.ndarray, title: str, path: Path) -> Path:
    fig, axs = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    axs[0].plot(trace.t_s, trace.pos_m * 1e3, label="emulated rig")
    axs[0].plot(trace.t_s, arx_pos_m * 1e3, "--", label="Table 1 ARX model")
    axs[0].set_ylabel("position [mm]")
    axs[0].legend()
    axs[1].plot(trace.t_s, trace.vel_m_s, label="velocity")
    axs[1].set_ylabel("velocity [m/s]")
    for col, name in (
        (trace.p1_pa, "p1 (cap side)"),
        (trace.p2_pa, "p2 (rod side)"),
        (trace.ps_pa, "p_s (supply)"),
    ):
        if not np.all(np.isnan(col)):
            axs[2].plot(trace.t_s, col / 1e5, label=name)
    axs[2].set_ylabel("pressure [bar]")
    axs[2].set_xlabel("time [s]")
    if axs[2].lines:
        axs[2].legend()
    else:
        axs[2].text(
            0.5,
            0.5,
            "pressures not modelled by the arx plant",
            ha="center",
            transform=axs[2].transAxes,
        )
    for a in axs:
        a.grid(True, alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


_SYNC_LABEL = {
    "none": "W-SC",
    "pid": "PID-SC",
    "ladrc": "LADRC-SC",
    "pid_paper": "PID-SC (paper gains)",
}


_RUN_GRID = {"left": 0.09, "right": 0.98, "top": 0.95, "bottom": 0.05, "hspace": 0.1}
_DEADZONE_GRID = {"left": 0.07, "right": 0.99, "top": 0.86, "bottom": 0.11, "wspace": 0.04}


def plot_run(trace: dict[str, np.ndarray], title: str, path: Path) -> Path:
    """One closed-loop run: positions, tracking errors, synchronisation error, commands."""
    t = trace["t_s"]
    # fixed margins, not tight_layout: that lays the figure out by drawing it once
    # more (a third of the time of a plot drawn after every run over the bus)
    fig, axs = plt.subplots(4, 1, figsize=(9, 10), sharex=True, gridspec_kw=_RUN_GRID)
    r2 = trace.get("r2_m")
    per_axis = r2 is not None and not np.allclose(trace["r_m"], r2, equal_nan=True)
    axs[0].plot(t, trace["r_m"] * 1e3, color="0.6", lw=1, label="r1" if per_axis else "r")
    if per_axis:  # a reference per axis (a profile file's r1, r2; the bus's)
        axs[0].plot(t, trace["r2_m"] * 1e3, color="0.75", lw=1, label="r2")
    if not np.allclose(trace["r_m"], trace["r_ref_m"]):
        axs[0].plot(t, trace["r_ref_m"] * 1e3, "k--", lw=1, label="r1 (TD)" if per_axis
                    else "r (TD)")
    if per_axis and "r2_ref_m" in trace:
        axs[0].plot(t, trace["r2_ref_m"] * 1e3, "k:", lw=1, label="r2 (TD)")
    axs[0].plot(t, trace["y1_m"] * 1e3, lw=1, label="y1")
    axs[0].plot(t, trace["y2_m"] * 1e3, lw=1, label="y2")
    axs[0].set_ylabel("position [mm]")
    axs[1].plot(t, trace["track_error1_m"] * 1e3, lw=0.8, label="axis 1")
    axs[1].plot(t, trace["track_error2_m"] * 1e3, lw=0.8, label="axis 2")
    axs[1].set_ylabel("tracking error [mm]")
    axs[2].plot(t, trace["sync_error_m"] * 1e3, lw=0.8, color="C3",
                label="(y1 - y2) - (r1 - r2)" if per_axis else "y1 - y2")
    axs[2].set_ylabel("sync error [mm]")
    axs[3].plot(t, trace["v1_v"], lw=0.6, label="v1")
    axs[3].plot(t, trace["v2_v"], lw=0.6, label="v2")
    axs[3].plot(t, trace["u_e_v"], lw=1, label="u_e")
    axs[3].set_ylabel("valve input [V]")
    axs[3].set_xlabel("time [s]")
    for a in axs:
        a.grid(True, alpha=0.3)
        a.legend(loc="upper right", fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_deadzone(
    trace: dict[str, np.ndarray], truth: Mapping[int, tuple[float, ...]], title: str, path: Path
) -> Path:
    """Dead-zone parameter estimates over time (the paper's Figure 8), with the true values."""
    t = trace["t_s"]
    names = ("m_r", "m_r b_r", "m_l", "m_l b_l")
    keys = ("mr", "mrbr", "ml", "mlbl")
    fig, axs = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True, gridspec_kw=_DEADZONE_GRID)
    for a, ax in zip((1, 2), axs, strict=True):
        for j, (n, k) in enumerate(zip(names, keys, strict=True)):
            ax.plot(t, trace[f"d{a}_{k}"], color=f"C{j}", label=f"{n} estimate")
            ax.axhline(truth[a][j], color=f"C{j}", ls=":", lw=1)
        ax.set_title(f"axis {a} (dotted: true, relative to the identified model)")
        ax.set_xlabel("time [s]")
        ax.grid(True, alpha=0.3)
    axs[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_sync_overlay(traces: dict[str, dict[str, np.ndarray]], title: str, path: Path) -> Path:
    """Synchronisation error of the controllers overlaid (the paper's Figures 12 and 14)."""
    fig, ax = plt.subplots(figsize=(9, 4))
    for sync, tr in traces.items():
        ax.plot(tr["t_s"], tr["sync_error_m"] * 1e3, lw=0.8, label=_SYNC_LABEL.get(sync, sync))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("y1 - y2 [mm]")
    ax.grid(True, alpha=0.3)
    ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_indexes(table: dict[str, dict[str, dict[str, float]]], title: str, path: Path) -> Path:
    """M_e, mu_e, sigma_e per scenario and controller (the paper's Figure 15)."""
    scenarios = list(table)
    fig, axs = plt.subplots(1, len(scenarios), figsize=(5 * len(scenarios), 4))
    axs = np.atleast_1d(axs)
    idx = ("max_abs_m", "mean_abs_m", "std_abs_m")
    labels = ("M_e", "mu_e", "sigma_e")
    for ax, scen in zip(axs, scenarios, strict=True):
        syncs = list(table[scen])
        x = np.arange(len(idx))
        w = 0.8 / len(syncs)
        for j, s in enumerate(syncs):
            ax.bar(
                x + j * w, [table[scen][s][k] * 1e3 for k in idx], w, label=_SYNC_LABEL.get(s, s)
            )
        ax.set_xticks(x + w * (len(syncs) - 1) / 2, labels)
        ax.set_ylabel("sync error [mm]")
        ax.set_title(scen)
        ax.grid(True, axis="y", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_fronts(fronts: dict[str, dict[str, list[dict[str, float]]]], title: str,
                path: Path, price: str = "reversals_per_s",
                price_label: str = "valve reversals [1/s] (the price)") -> Path:
    """Each sync-error index against the price (the row key ``price``: valve
    reversals per second by default), one curve per controller along its
    bandwidth knob, one row per scenario."""
    scenarios = list(fronts)
    idx = (("max_abs_m", "M_e"), ("mean_abs_m", "mu_e"), ("std_abs_m", "sigma_e"))
    fig, axs = plt.subplots(len(scenarios), 3, figsize=(13, 3.6 * len(scenarios)),
                            squeeze=False)
    for i, scen in enumerate(scenarios):
        for j, (key, lab) in enumerate(idx):
            ax = axs[i][j]
            for label, rows in fronts[scen].items():
                ax.plot([r[price] for r in rows], [r[key] * 1e3 for r in rows],
                        "o-", label=label)
                for r in rows:
                    ax.annotate(f"{r['l_e']:g}", (r[price], r[key] * 1e3),
                                fontsize=7, textcoords="offset points", xytext=(3, 3))
            ax.set_xlabel(price_label)
            ax.set_ylabel(f"{lab} [mm]")
            ax.set_title(f"{scen}: {lab}")
            ax.grid(True, alpha=0.3)
            ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
