"""Figures of a plan: the eight thrusts with their bounds (like the paper's Fig. 2/3/5) and the
predicted trajectory (position and attitude against time).

Figures are built with :class:`matplotlib.figure.Figure` directly, not pyplot: no GUI backend,
no global figure state, so it works headless (servers, CI) and never changes the caller's backend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from odin_fc.model.params import N_THRUSTERS, VehicleParams, default_params
from odin_fc.plan import Plan


def _title(plan: Plan) -> str:
    parts = [plan.criterion, f"T = {plan.duration:.3f} s"]
    if plan.c_t is not None:
        parts.append(f"cT = {plan.c_t:g}")
    if plan.p is not None:
        parts.append(f"p = {plan.p}")
    parts.append(f"failed: {', '.join(map(str, plan.failed)) or 'none'}")
    if plan.predicted_consumption is not None:
        parts.append(f"C = {plan.predicted_consumption:.2f} A·s")
    return "   ".join(parts)


def plot_thrusts(plan: Plan, path: str | Path, params: VehicleParams | None = None) -> Path:
    """Write a PNG with one subplot per thruster: γ_i(t) (linear between knots) and its bounds."""
    params = params or default_params()
    fig = Figure(figsize=(11, 9))
    axes = fig.subplots(4, 2, sharex=True)
    t = plan.knot_times
    for i, ax in enumerate(axes.flat[:N_THRUSTERS]):
        lo, hi = float(params.thrust_min[i]), float(params.thrust_max[i])
        failed = (i + 1) in plan.failed
        ax.axhline(lo, color="0.5", ls="--", lw=0.8)
        ax.axhline(hi, color="0.5", ls="--", lw=0.8)
        ax.axhline(0.0, color="0.8", lw=0.6)
        # Knots are joined by straight lines: exactly what the flight controller plays back.
        ax.plot(t, plan.knot_thrusts[:, i], color="tab:red" if failed else "tab:blue", lw=1.2)
        ax.set_ylim(lo * 1.15, hi * 1.4)
        ax.set_ylabel(f"γ{i + 1} [N]")
        ax.set_title(f"thruster {i + 1}" + (" (failed)" if failed else ""), fontsize=9)
        ax.grid(True, alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(_title(plan), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def plot_trajectory(plan: Plan, path: str | Path) -> Path:
    """Write a PNG of the predicted position (x, y, z) and attitude (φ, θ, ψ in degrees) vs time."""
    fig = Figure(figsize=(10, 7))
    ax_pos, ax_att = fig.subplots(2, 1, sharex=True)
    t, x = plan.predicted_times, plan.predicted_states
    if t.size:
        for j, name in enumerate(("x", "y", "z (down)")):
            line = ax_pos.plot(t, x[:, j], label=name)[0]
            ax_pos.axhline(plan.xT[j], color=line.get_color(), ls=":", lw=0.8)
        for j, name in enumerate(("φ roll", "θ pitch", "ψ yaw")):
            ax_att.plot(t, np.degrees(x[:, 3 + j]), label=name)
    else:
        for ax in (ax_pos, ax_att):
            ax.text(0.5, 0.5, "no predicted trajectory in this plan", ha="center", transform=ax.transAxes)
    ax_pos.set_ylabel("position [m]")
    ax_att.set_ylabel("attitude [deg]")
    ax_att.set_xlabel("t [s]")
    for ax in (ax_pos, ax_att):
        ax.grid(True, alpha=0.3)
        if t.size:
            ax.legend(loc="best", fontsize=8)
    fig.suptitle("predicted trajectory — " + _title(plan), fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path
