"""The mission report's figures (PNG, matplotlib's object API: no pyplot state, no display).

- :func:`figure_top_view`: x-y from above, the original plan, every replan, the actual path, the target;
- :func:`figure_mission_consumption`: cumulative consumption over the whole mission, planned per segment;
- :func:`figure_pose`, :func:`figure_thrusts`, :func:`figure_consumption`: one plan segment, planned vs
  actual, time axes that fit the segment; thrust plots with the Table II bounds, the plan's own
  delivered-thrust bounds and the failed/identified thrusters marked (as ``odin-gs plan show``);
- :func:`figure_overview`: the whole run: depth, attitude, the executor's modes and the faults.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ground_station.report.record import MissionRecord, PlaybackComparison, to_plan_frame
from odin_fc.model.frames import from_plan_frame
from odin_fc.model.params import N_THRUSTERS, FloatArray, VehicleParams, default_params
from odin_fc.plan import Plan

POSE_LABELS = ("x [m]", "y [m]", "z (down) [m]", "φ roll [deg]", "θ pitch [deg]", "ψ yaw [deg]")


def _finish(fig: Figure, ax: Any, path: Path, xlabel: str, ylabel: str, title: str,
            legend: dict[str, Any]) -> Path:
    """The common end of a one-axes figure: labels, title, grid, legend, layout, saved."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(**legend)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


def _pose_columns(states: FloatArray) -> FloatArray:
    cols = states[:, 0:6].copy()
    cols[:, 3:6] = np.degrees(cols[:, 3:6])
    return cols


def _window(cmp: PlaybackComparison) -> tuple[float, float]:
    """The segment's time axis: what was flown (not the whole plan when it was interrupted)."""
    end = float(cmp.time[-1]) if cmp.time.size else 1.0
    return 0.0, max(end, 1e-3)


def figure_pose(cmp: PlaybackComparison, record: MissionRecord, path: Path, title: str) -> Path:
    """The paper's Fig. 6 for one segment: planned vs actual x, y, z, φ, θ, ψ (its plan frame)."""
    fig = Figure(figsize=(11, 8))
    axes = fig.subplots(3, 2, sharex=True)
    actual, planned = _pose_columns(cmp.actual), _pose_columns(cmp.planned)
    lo, hi = _window(cmp)
    for j, ax in enumerate(axes.T.flat):
        ax.plot(cmp.time, planned[:, j], color="tab:blue", ls="--", lw=1.2, label="planned")
        ax.plot(cmp.time, actual[:, j], color="tab:orange", lw=1.2, label="actual (truth)")
        for t_fault, _thruster, _kind in record.faults:
            if record.playback_start is not None and lo <= t_fault - record.playback_start <= hi:
                ax.axvline(t_fault - record.playback_start, color="tab:red", lw=0.8, alpha=0.6)
        ax.set_ylabel(POSE_LABELS[j])
        ax.set_xlim(lo, hi)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time since this segment's playback start [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def figure_thrusts(cmp: PlaybackComparison, plan: Plan, path: Path, title: str,
                   params: VehicleParams | None = None, marks: dict[int, str] | None = None) -> Path:
    """The eight thrusts of one segment: planned (knots, linear between them) vs delivered (truth).

    Dashed grey: Table II bounds; dotted red: the plan's own delivered-thrust bounds where they
    differ (a fault identification); red titles: thrusters failed in the plan or marked in
    ``marks`` (thruster -> text, e.g. "injected stuck; identified stuck +2.50 N").
    """
    params = params or default_params()
    marks = marks or {}
    fig = Figure(figsize=(11, 9))
    axes = fig.subplots(4, 2, sharex=True)
    lo_t, hi_t = _window(cmp)
    for i, ax in enumerate(axes.flat[:N_THRUSTERS]):
        lo, hi = float(params.thrust_min[i]), float(params.thrust_max[i])
        ax.axhline(lo, color="0.5", ls="--", lw=0.8)
        ax.axhline(hi, color="0.5", ls="--", lw=0.8)
        ax.axhline(0.0, color="0.85", lw=0.6)
        if plan.thrust_bounds is not None:
            b_lo, b_hi = float(plan.thrust_bounds[0][i]), float(plan.thrust_bounds[1][i])
            if abs(b_lo - lo) > 1e-9 or abs(b_hi - hi) > 1e-9:
                ax.axhspan(b_lo, b_hi if b_hi > b_lo else b_lo + 1e-3, color="tab:red", alpha=0.12)
                ax.axhline(b_lo, color="tab:red", ls=":", lw=0.9)
                ax.axhline(b_hi, color="tab:red", ls=":", lw=0.9)
        failed = (i + 1) in plan.failed
        ax.plot(plan.knot_times, plan.knot_thrusts[:, i], color="tab:red" if failed else "tab:blue", ls="--",
                lw=1.1, label="planned (delivered)")
        ax.plot(cmp.time, cmp.thrust_applied[:, i], color="tab:orange", lw=1.0, label="delivered (truth)")
        ax.set_ylim(lo * 1.15, hi * 1.4)
        ax.set_xlim(lo_t, hi_t)
        ax.set_ylabel(f"γ{i + 1} [N]")
        note = ", ".join(x for x in ("failed in plan" if failed else "", marks.get(i + 1, "")) if x)
        ax.set_title(f"thruster {i + 1}" + (f" ({note})" if note else ""), fontsize=8,
                     color="tab:red" if note else "black")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time since this segment's playback start [s]")
    fig.suptitle(title + "  (grey dashed: Table II bounds; red dotted: the plan's delivered-thrust bounds)",
                 fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def figure_consumption(cmp: PlaybackComparison, path: Path, title: str) -> Path:
    """Cumulative consumption (A·s) of one segment, planned vs actual."""
    fig = Figure(figsize=(8, 4))
    ax = fig.subplots()
    ax.plot(cmp.time, cmp.consumption_planned, ls="--", label="planned")
    ax.plot(cmp.time, cmp.consumption_actual, label="actual (ESC currents)")
    ax.set_xlim(*_window(cmp))
    return _finish(fig, ax, path, "time since this segment's playback start [s]", "consumption [A·s]", title,
                   legend={"loc": "best"})


def figure_top_view(record: MissionRecord, segments: Sequence[Any], target: FloatArray, path: Path) -> Path:
    """x-y seen from above, mission frame (origin and x axis: the pose where the first playback
    began): the original plan, every replan (from where it began), the actual path, the target."""
    fig = Figure(figsize=(8, 7))
    ax = fig.subplots()
    if record.playback_start is not None:
        k0 = int(np.searchsorted(record.truth_time, record.playback_start - 1e-9))
        k0 = min(k0, record.truth_time.size - 1)
        actual = to_plan_frame(record.truth_state[k0:], record.truth_state[k0])
        ax.plot(actual[:, 0], actual[:, 1], color="tab:orange", lw=1.6, label="actual path (truth)")
        for t_fault, thruster, kind in record.faults:
            k = min(int(np.searchsorted(record.truth_time, t_fault)), record.truth_time.size - 1)
            if k >= k0:
                ax.plot(actual[k - k0, 0], actual[k - k0, 1], "x", color="tab:red", ms=9, mew=2)
                ax.annotate(f"T{thruster} {kind}", (actual[k - k0, 0], actual[k - k0, 1]), fontsize=8,
                            color="tab:red", xytext=(5, -12), textcoords="offset points")
    plan = record.plan
    if plan.predicted_times.size:
        ax.plot(plan.predicted_states[:, 0], plan.predicted_states[:, 1], ls="--", color="tab:blue",
                lw=1.2, label="original plan")
    colours = ("tab:green", "tab:purple", "tab:brown", "tab:pink", "tab:cyan")
    for k, seg in enumerate(segments, start=1):
        anchor = getattr(seg, "anchor", None)
        if anchor is None or not seg.plan.predicted_times.size:
            continue
        path_k = from_plan_frame(anchor, seg.plan.predicted_states)
        ax.plot(path_k[:, 0], path_k[:, 1], ls="--", lw=1.2, color=colours[(k - 1) % len(colours)],
                label=f"replan {k}")
        ax.plot(path_k[0, 0], path_k[0, 1], "o", ms=4, color=colours[(k - 1) % len(colours)])
    ax.plot(0.0, 0.0, "s", color="black", ms=6, label="playback start")
    ax.plot(target[0], target[1], "*", color="gold", mec="black", ms=16, label="target")
    tol = getattr(record, "tolerance", None)
    if tol:
        circle = np.linspace(0.0, 2 * np.pi, 100)
        ax.plot(target[0] + tol * np.cos(circle), target[1] + tol * np.sin(circle), color="0.5", lw=0.8,
                ls=":", label=f"tolerance {tol:g} m")
    ax.set_aspect("equal", adjustable="datalim")
    return _finish(fig, ax, path, "x [m] (mission frame)", "y [m] (mission frame)",
                   "Top view: plans, actual path and target", legend={"loc": "best", "fontsize": 8})


def cumulative_consumption(record: MissionRecord) -> FloatArray:
    """Cumulative A·s of the whole run from the truth currents (rectangle rule, the truth's own ticks)."""
    t = record.truth_time
    period = np.diff(t, prepend=t[0]) if t.size else t
    return np.cumsum(record.truth_current.sum(axis=1) * period)


def figure_mission_consumption(record: MissionRecord, segments: Sequence[Any], path: Path,
                               params: VehicleParams | None = None) -> Path:
    """Consumption over the whole mission (vehicle time), with each plan's prediction from its start."""
    from ground_station.report.record import planned_consumption_curve

    params = params or default_params()
    fig = Figure(figsize=(11, 4.5))
    ax = fig.subplots()
    t = record.truth_time
    total = cumulative_consumption(record)
    ax.plot(t, total, color="black", lw=1.4, label=f"actual (ESC currents): {total[-1]:.1f} A·s in total"
            if total.size else "actual")
    starts = [(record.plan, record.playback_start, "original plan")]
    starts += [(seg.plan, seg.start, f"replan {k}") for k, seg in enumerate(segments, start=1)]
    for plan, start, name in starts:
        if start is None or not t.size:
            continue
        local = np.linspace(0.0, plan.duration, 200)
        offset = float(np.interp(start, t, total))
        ax.plot(start + local, offset + planned_consumption_curve(plan, local, params), ls="--", lw=1.1,
                label=f"{name}: predicted from its start")
    for when, _mode in record.phases:
        ax.axvline(when, color="0.85", lw=0.7)
    for t_fault, thruster, kind in record.faults:
        ax.axvline(t_fault, color="tab:red", lw=0.9)
        ax.annotate(f"T{thruster} {kind}", (t_fault, 0.95), xycoords=("data", "axes fraction"), fontsize=7,
                    color="tab:red", xytext=(3, 0), textcoords="offset points")
    return _finish(fig, ax, path, "vehicle time [s]", "consumption [A·s]",
                   "Consumption over the whole mission", legend={"loc": "upper left", "fontsize": 8})


def label_levels(times: Sequence[float], span: float, gap: float = 0.07, levels: int = 4) -> list[int]:
    """A row (0 = top) for each label at ``times`` so that labels closer than ``gap`` x ``span`` do not
    share a row (the mode timeline: ARMED and DIVE are a fraction of a second apart)."""
    last: list[float] = [-np.inf] * levels
    rows = []
    for when in times:
        row = next((r for r in range(levels) if when - last[r] >= gap * span), int(np.argmin(last)))
        last[row] = when
        rows.append(row)
    return rows


def figure_overview(record: MissionRecord, path: Path) -> Path:
    """The whole run: true and measured depth, attitude, the executor's modes and the faults."""
    fig = Figure(figsize=(11, 6.5))
    ax_z, ax_att = fig.subplots(2, 1, sharex=True)
    ax_z.plot(record.truth_time, record.truth_state[:, 2], label="depth (truth)")
    if record.telemetry_time.size:
        ax_z.plot(record.telemetry_time, record.telemetry_depth, ls=":", label="depth (telemetry)")
    for j, name in enumerate(("φ", "θ", "ψ")):
        ax_att.plot(record.truth_time, np.degrees(record.truth_state[:, 3 + j]), label=f"{name} (truth)")
    span = float(record.truth_time[-1] - record.truth_time[0]) if record.truth_time.size > 1 else 1.0
    rows = label_levels([t for t, _ in record.phases], span)
    for (t, mode), row in zip(record.phases, rows, strict=True):
        for ax in (ax_z, ax_att):
            ax.axvline(t, color="0.6", lw=0.7)
        ax_z.annotate(mode, (t, 1.0 - 0.09 * row), xycoords=("data", "axes fraction"), fontsize=7,
                      va="top", ha="left", xytext=(2, -2), textcoords="offset points",
                      bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "0.7", "lw": 0.5})
    for t_fault, thruster, kind in record.faults:
        for ax in (ax_z, ax_att):
            ax.axvline(t_fault, color="tab:red", lw=0.9)
        ax_att.annotate(f"T{thruster} {kind}", (t_fault, 0.02), xycoords=("data", "axes fraction"),
                        fontsize=7, color="tab:red")
    ax_z.invert_yaxis()
    ax_z.set_ylabel("depth [m]")
    ax_att.set_ylabel("attitude [deg]")
    ax_att.set_xlabel("vehicle time [s]")
    for ax in (ax_z, ax_att):
        ax.grid(True, alpha=0.3)
    ax_z.legend(loc="lower left", fontsize=8)
    ax_att.legend(loc="best", fontsize=8)
    fig.suptitle("Mission overview: depth, attitude and the executor's modes", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)
