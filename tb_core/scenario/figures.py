"""Figures of headless runs, laid out like the papers' (set-based paper Figs. 3-5, TPM paper Figs. 4-7)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: no display on servers and in CI
import matplotlib.pyplot as plt
import numpy as np

from tb_core.scenario.simulation import Simulation
from tb_core.scenario.trace import Trace

# joint speeds beyond this (five times the LWR's limits of about 2 rad/s) mean the run has diverged
UNSTABLE_QDOT = 10.0


def plot_trace(sim: Simulation, trace: Trace, path: str | Path) -> None:
    """Write the scenario's figure as PNG."""
    fig = _usm_figure(sim, trace) if "x_b" in trace.columns else _lwr_figure(sim, trace)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _shade(ax: plt.Axes, t: np.ndarray, on: np.ndarray, color: str, label: str) -> None:
    """Shade the time spans where `on` is true."""
    edges = np.flatnonzero(np.diff(np.concatenate(([0], on.astype(int), [0]))))
    for i, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
        ax.axvspan(t[a], t[min(b, len(t) - 1)], color=color, alpha=0.25, lw=0, label=label if i == 0 else None)


def _usm_figure(sim: Simulation, tr: Trace) -> plt.Figure:
    t = tr.column("t")
    fig, axes = plt.subplots(5, 1, figsize=(9, 12), sharex=True, height_ratios=(3, 1, 3, 3, 2))
    fig.suptitle(f"{sim.name}: {sim.description}", fontsize=9, wrap=True)
    ax = axes[0]
    ax.plot(t, tr.column("manipulability"), "k", lw=1.2, label=r"$\sigma = \det(J_M J_M^T)$")
    colors = iter(("tab:red", "tab:orange", "tab:brown", "tab:pink"))
    for entry in sim.controller.config.stack:
        if entry.kind == "manipulability" and entry.enabled:
            ax.axhline(entry.lower, color=next(colors), ls="--", lw=1, label=f"{entry.name} >= {entry.lower}")
    ax.set_ylabel("manipulability")
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.step(t, tr.column("mode") + 1, where="post", color="tab:blue", lw=1)
    ax.set_ylabel("mode")
    ax.set_yticks([1, 2, 3, 4])
    ax.set_title(f"mode switches: {int(tr.column('mode_switches')[-1])}", fontsize=8, loc="right")
    ax.grid(alpha=0.3)
    ax = axes[2]
    for i in range(1, 5):
        ax.plot(t, tr.column(f"q{i}"), lw=1, label=f"$q_{i}$")
    ax.set_ylabel("joint angle [rad]")
    ax.legend(loc="upper right", fontsize=8, ncol=4)
    ax.grid(alpha=0.3)
    ax = axes[3]
    ax.plot(t, tr.column("e_pos"), lw=1, label="|EE position error| [m]")
    ax.plot(t, tr.column("e_heading"), lw=1, label="EE heading error [rad]")
    ax.set_ylabel("EE errors")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[4]
    ax.plot(t, tr.column("x_b"), lw=1, label="$x_b$")
    ax.plot(t, tr.column("y_b"), lw=1, label="$y_b$")
    ax.set_ylabel("base [m]")
    ax.set_xlabel("t [s]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _lwr_figure(sim: Simulation, tr: Trace) -> plt.Figure:
    t = tr.column("t")
    fig, axes = plt.subplots(5, 1, figsize=(9, 13), sharex=True, height_ratios=(2, 3, 2, 2, 3))
    title = f"{sim.name}: {sim.description}"
    qd_max = max(float(np.nanmax(np.abs(tr.column(f"qd{i}")))) for i in range(1, 8))
    if qd_max > UNSTABLE_QDOT:
        title = f"UNSTABLE AS SPECIFIED (max |qdot| = {qd_max:.0f} rad/s) - " + title
    fig.suptitle(title, fontsize=9, wrap=True)
    avoid = sim.controller.avoidance
    eps1, eps2, eps_ee = (np.nan,) * 3 if avoid is None else (avoid.entry.eps1, avoid.entry.eps2, avoid.entry.eps_ee)
    ax = axes[0]
    ax.plot(t, tr.column("d_min_ee"), "tab:purple", lw=1.2, label=r"$D_{min}(p_{c_{ee}})$")
    ax.axhline(eps_ee, color="k", ls="--", lw=1, label=rf"$\epsilon_{{ee}} = {eps_ee}$")
    ax.set_ylabel("EE distance [m]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[1]
    ax.plot(t, tr.column("d_minimal"), "tab:green", lw=1.2, label=r"$D_{minimal}$")
    ax.axhline(eps1, color="tab:red", ls="--", lw=1, label=rf"$\epsilon_1 = {eps1}$")
    ax.axhline(eps2, color="tab:orange", ls="--", lw=1, label=rf"$\epsilon_2 = {eps2}$")
    ax.set_ylabel(r"$D_{minimal}$ [m]")
    cp_ax = ax.twinx()
    cp = tr.column("active_cp")
    cp_ax.plot(t, np.where(cp > 0, cp, np.nan), ".", ms=1, color="tab:blue", label="active control point")
    cp_ax.set_ylim(0, 9)
    cp_ax.set_ylabel("active control point", color="tab:blue")
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[2]
    ax.plot(t, tr.column("e_norm") * 1e3, "k", lw=1)
    ax.set_ylabel("|position error| [mm]")
    ax.grid(alpha=0.3)
    ax = axes[3]
    alpha = tr.column("alpha_deg")
    ax.plot(t, alpha, "k", lw=1, label=r"$\alpha$ (angle of $z_e$ to $z_d$)")
    on = tr.column("point_active") > 0
    ax.plot(t, np.where(on, alpha, np.nan), "r", lw=1.5, label="pointing task in the stack")
    pointing = next((e for e in sim.controller.config.stack if e.kind == "pointing"), None)
    if pointing is not None:
        ax.axhline(pointing.half_angle_deg, color="tab:red", ls="--", lw=1, label=r"$\alpha_d$")
    ax.set_ylabel("pointing [deg]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[4]
    for i in range(1, 8):
        ax.plot(t, tr.column(f"qd{i}"), lw=0.9, label=rf"$\dot q_{i}$")
    _shade(ax, t, tr.column("ee_rep_active") > 0, "tab:purple", "EE repulsion on")
    ax.set_ylabel("joint velocity [rad/s]")
    ax.set_xlabel("t [s]")
    ax.legend(loc="upper right", fontsize=7, ncol=4)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
