"""The mission report: what the plan predicted against what the vehicle did.

Inputs are plain arrays (the simulator's ground truth, the ground station's telemetry record)
so the same report serves a SITL run and, with truth replaced by an external track (the
paper's video), a pool run. Figures: the paper's Fig. 6 (planned vs actual position and
attitude during playback), thrusts planned vs applied, consumption planned vs actual, and an
overview of the whole run (depth and executor mode).
"""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from odin_fc.model.frames import relative_state
from odin_fc.model.params import N_THRUSTERS, FloatArray, VehicleParams, default_params
from odin_fc.plan import Plan

POSE_LABELS = ("x [m]", "y [m]", "z (down) [m]", "φ roll [deg]", "θ pitch [deg]", "ψ yaw [deg]")


@dataclass
class MissionRecord:
    """Everything the report needs about one run."""

    plan: Plan
    truth_time: FloatArray  # (n,) vehicle seconds
    truth_state: FloatArray  # (n, 12)
    truth_thrust: FloatArray  # (n, 8) delivered thrust
    truth_current: FloatArray  # (n, 8) A
    playback_start: float | None  # vehicle time playback began (None: never reached)
    playback_end: float | None = None
    phases: list[tuple[float, str]] = field(default_factory=list)  # (time, mode) transitions
    events: list[tuple[float, str]] = field(default_factory=list)  # STATUSTEXT and the like
    faults: list[tuple[float, int, str]] = field(default_factory=list)  # injected (time, thruster, kind)
    telemetry_time: FloatArray = field(default_factory=lambda: np.zeros(0))
    telemetry_depth: FloatArray = field(default_factory=lambda: np.zeros(0))
    telemetry_attitude: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))  # rad
    outcome: str = ""
    # Fault recovery (ground_station/report/recovery.py): a RecoveryInfo, and the simulator's
    # per-tick fault codes (truth "fault" column) to find the true fault onsets.
    recovery: Any = None
    truth_fault: FloatArray | None = None


def to_plan_frame(states: FloatArray, start: FloatArray) -> FloatArray:
    """Express earth-frame poses relative to the playback start pose (the plan's χ0 = 0 frame).

    Positions are shifted to the start point and turned by the start heading, yaw is taken
    relative to the start heading; roll and pitch stay absolute (the dive levels the vehicle).
    """
    # The vehicle's own definition of the plan frame, applied row by row.
    return np.array([relative_state(start, row) for row in np.asarray(states, dtype=float)])


def planned_consumption_curve(plan: Plan, times: FloatArray, params: VehicleParams) -> FloatArray:
    """Cumulative A·s the plan predicts at each of ``times`` (fine trapezoidal quadrature)."""
    fine = np.linspace(0.0, plan.duration, max(2000, plan.n_knots * 4))
    amps = np.array([params.current(plan.thrust_at(float(t))).sum() for t in fine])
    cumulative = np.concatenate([[0.0], np.cumsum(0.5 * (amps[1:] + amps[:-1]) * np.diff(fine))])
    return np.interp(times, fine, cumulative)


@dataclass(frozen=True)
class PlaybackComparison:
    """Planned vs actual over the playback window, in the plan frame."""

    time: FloatArray  # seconds since playback start
    actual: FloatArray  # (n, 12)
    planned: FloatArray  # (n, 12), interpolated from the plan's predicted trajectory
    thrust_applied: FloatArray  # (n, 8)
    consumption_actual: FloatArray  # cumulative A·s
    consumption_planned: FloatArray

    def final_errors(self) -> dict[str, float]:
        """Errors at the end of playback against the plan's target χT."""
        if self.time.size == 0:
            return {}
        end = self.actual[-1]
        target = self.planned[-1]
        return {
            "position_error_m": float(np.linalg.norm(end[0:3] - target[0:3])),
            "depth_error_m": float(end[2] - target[2]),
            "attitude_error_deg": float(np.degrees(np.linalg.norm(end[3:6] - target[3:6]))),
            "consumption_actual_As": float(self.consumption_actual[-1]),
            "consumption_planned_As": float(self.consumption_planned[-1]),
        }


def compare_playback(record: MissionRecord, params: VehicleParams | None = None) -> PlaybackComparison | None:
    """Cut the playback window out of the truth and line it up with the plan; None if never played."""
    params = params or default_params()
    if record.playback_start is None:
        return None
    plan_end = record.playback_start + record.plan.duration
    end = plan_end if record.playback_end is None else min(record.playback_end, plan_end)
    mask = (record.truth_time >= record.playback_start - 1e-9) & (record.truth_time <= end + 1e-9)
    if mask.sum() < 2:
        return None
    t = record.truth_time[mask] - record.playback_start
    actual = to_plan_frame(record.truth_state[mask], record.truth_state[mask][0])
    plan = record.plan
    if plan.predicted_times.size:
        planned = np.column_stack(
            [np.interp(t, plan.predicted_times, plan.predicted_states[:, j]) for j in range(12)]
        )
    else:
        planned = np.full((t.size, 12), np.nan)
    period = np.diff(record.truth_time[mask], prepend=record.truth_time[mask][0])
    amps = record.truth_current[mask].sum(axis=1)
    consumption = np.cumsum(amps * period)
    return PlaybackComparison(
        time=t,
        actual=actual,
        planned=planned,
        thrust_applied=record.truth_thrust[mask],
        consumption_actual=consumption,
        consumption_planned=planned_consumption_curve(plan, t, params),
    )


# --- figures ------------------------------------------------------------------------------------


def _pose_columns(states: FloatArray) -> FloatArray:
    cols = states[:, 0:6].copy()
    cols[:, 3:6] = np.degrees(cols[:, 3:6])
    return cols


def figure_pose(cmp: PlaybackComparison, record: MissionRecord, path: Path) -> Path:
    """The paper's Fig. 6: planned vs actual x, y, z, φ, θ, ψ during playback."""
    fig = Figure(figsize=(11, 8))
    axes = fig.subplots(3, 2, sharex=True)
    actual, planned = _pose_columns(cmp.actual), _pose_columns(cmp.planned)
    for j, ax in enumerate(axes.T.flat):
        ax.plot(cmp.time, planned[:, j], color="tab:blue", ls="--", lw=1.2, label="planned")
        ax.plot(cmp.time, actual[:, j], color="tab:orange", lw=1.2, label="actual (truth)")
        for t_fault, _thruster, _kind in record.faults:
            if record.playback_start is not None:
                ax.axvline(t_fault - record.playback_start, color="tab:red", lw=0.8, alpha=0.6)
        ax.set_ylabel(POSE_LABELS[j])
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time since playback start [s]")
    fig.suptitle("Planned vs actual pose (plan frame)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def figure_thrusts(cmp: PlaybackComparison, plan: Plan, path: Path) -> Path:
    """The eight thrusts: planned (knots, linear between them) vs what the ESCs delivered."""
    fig = Figure(figsize=(11, 9))
    axes = fig.subplots(4, 2, sharex=True)
    for i, ax in enumerate(axes.flat[:N_THRUSTERS]):
        ax.plot(plan.knot_times, plan.knot_thrusts[:, i], color="tab:blue", ls="--", lw=1.1, label="planned")
        ax.plot(cmp.time, cmp.thrust_applied[:, i], color="tab:orange", lw=1.0, label="applied")
        ax.set_ylabel(f"γ{i + 1} [N]")
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time since playback start [s]")
    fig.suptitle("Thrust planned vs applied", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def figure_consumption(cmp: PlaybackComparison, path: Path) -> Path:
    """Cumulative consumption (A·s) planned vs actual."""
    fig = Figure(figsize=(8, 4))
    ax = fig.subplots()
    ax.plot(cmp.time, cmp.consumption_planned, ls="--", label="planned")
    ax.plot(cmp.time, cmp.consumption_actual, label="actual (ESC currents)")
    ax.set_xlabel("time since playback start [s]")
    ax.set_ylabel("consumption [A·s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    return _save(fig, path)


def figure_overview(record: MissionRecord, path: Path) -> Path:
    """The whole run: true and measured depth, attitude, and the executor phases."""
    fig = Figure(figsize=(11, 6))
    ax_z, ax_att = fig.subplots(2, 1, sharex=True)
    ax_z.plot(record.truth_time, record.truth_state[:, 2], label="depth (truth)")
    if record.telemetry_time.size:
        ax_z.plot(record.telemetry_time, record.telemetry_depth, ls=":", label="depth (telemetry)")
    for j, name in enumerate(("φ", "θ", "ψ")):
        ax_att.plot(record.truth_time, np.degrees(record.truth_state[:, 3 + j]), label=f"{name} (truth)")
    for t, mode in record.phases:
        for ax in (ax_z, ax_att):
            ax.axvline(t, color="0.6", lw=0.7)
        ax_z.annotate(mode, (t, 1.0), xycoords=("data", "axes fraction"), fontsize=7, rotation=90,
                      va="top", ha="right")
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
        ax.legend(loc="best", fontsize=8)
    fig.suptitle("Mission overview", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    return path


# --- the report -----------------------------------------------------------------------------------


def _table(rows: Sequence[tuple[str, Any]]) -> str:
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(v))}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _json_value(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "—" if value is None else str(value)


def _recovery_html(rec: dict[str, Any]) -> str:
    """The fault/detection table and one table per replanned segment."""
    det = "".join(
        f"<tr><td>{d['thruster']}</td><td>{_fmt(d['fault_time_s'])}</td><td>{_fmt(d['detection_time_s'])}</td>"
        f"<td>{_fmt(d['latency_s'])}</td></tr>" for d in rec.get("fault_detection", []))
    parts = ["<h2>Thruster faults and recovery</h2>",
             "<table><tr><th>thruster</th><th>fault [s]</th><th>detected [s]</th><th>latency [s]</th></tr>"
             f"{det or '<tr><td colspan=4>no fault injected</td></tr>'}</table>"]
    for row in rec.get("replanned_segments", []):
        parts.append(f"<h3>Replanned segment {row['segment']}</h3>")
        parts.append(_table([(k, _fmt(v)) for k, v in row.items() if k != "segment"]))
    for text in rec.get("recovery_failures", []):
        parts.append(f"<p>recovery failed: {html.escape(text)}</p>")
    return "\n".join(parts)


def write_report(record: MissionRecord, out_dir: Path, params: VehicleParams | None = None) -> dict[str, Any]:
    """Write report.html, the PNG figures and report.json into ``out_dir``; return the summary."""
    params = params or default_params()
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = [figure_overview(record, out_dir / "overview.png")]
    cmp = compare_playback(record, params)
    summary: dict[str, Any] = {
        "outcome": record.outcome,
        "plan_id": record.plan.plan_id,
        "criterion": record.plan.criterion,
        "plan_duration_s": record.plan.duration,
        "failed_in_plan": list(record.plan.failed),
        "playback_start_s": record.playback_start,
        "playback_end_s": record.playback_end,
        "faults": [{"time": t, "thruster": i, "kind": k} for t, i, k in record.faults],
        "phases": [{"time": t, "mode": m} for t, m in record.phases],
    }
    if cmp is not None:
        figures += [
            figure_pose(cmp, record, out_dir / "pose.png"),
            figure_thrusts(cmp, record.plan, out_dir / "thrusts.png"),
            figure_consumption(cmp, out_dir / "consumption.png"),
        ]
        summary.update(cmp.final_errors())
    recovery_html = ""
    if record.recovery is not None:
        from ground_station.report.recovery import recovery_summary

        rec_summary, rec_figures = recovery_summary(record, record.recovery, record.truth_fault, out_dir,
                                                    params)
        figures += rec_figures
        summary["recovery"] = rec_summary
        for key in ("fault_time_s", "detection_time_s", "mission_position_error_m", "mission_depth_error_m"):
            if key in rec_summary:
                summary[key] = rec_summary[key]
        recovery_html = _recovery_html(rec_summary)
    (out_dir / "report.json").write_text(json.dumps(summary, indent=1, default=_json_value), encoding="utf-8")
    rows = [(k, f"{v:.4g}" if isinstance(v, float) else v) for k, v in summary.items()
            if not isinstance(v, list | dict)]
    events = "".join(f"<li>{t:8.2f} s — {html.escape(text)}</li>" for t, text in record.events)
    images = "".join(f'<figure><img src="{p.name}" alt="{p.stem}"><figcaption>{p.stem}</figcaption></figure>'
                     for p in figures)
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>ODIN mission report</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto}}th{{text-align:left;padding-right:1em}}
img{{max-width:100%}}</style></head><body>
<h1>ODIN mission report</h1>
{_table(rows)}
{recovery_html}
<h2>Events</h2><ul>{events or "<li>none</li>"}</ul>
<h2>Figures</h2>{images}
</body></html>
"""
    (out_dir / "report.html").write_text(page, encoding="utf-8")
    summary["figures"] = [p.name for p in figures]
    return summary
