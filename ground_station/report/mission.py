"""The mission report (report.html, report.json, PNG figures): the verdict first, then why.

The page leads with the verdict (ground_station/report/verdict.py), the total consumption of the
whole mission and the final error against the target; then the failures (onset from the
simulator's truth, detection and identification from the vehicle's ODIN_THRUSTER_FAULT, the
identification against what the thruster truly delivered); then the plans: the original one and
every replan (a recovered mission has several, each played from where the vehicle was). Figures:
top view, consumption over the whole mission, the run's overview, and per segment pose, thrust
(with bounds and the failed/identified thrusters marked) and consumption, on time axes that fit
the segment. report.json holds the same numbers under stable keys; the page shows them with
human labels and units.
"""

from __future__ import annotations

import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ground_station.report.figures import (
    cumulative_consumption,
    figure_consumption,
    figure_mission_consumption,
    figure_overview,
    figure_pose,
    figure_thrusts,
    figure_top_view,
)
from ground_station.report.record import MissionRecord, compare_playback
from ground_station.report.recovery import RecoveryInfo, mission_final_error, recovery_summary, thruster_marks
from ground_station.report.recovery import failure_rows as _failure_rows
from ground_station.report.verdict import VERDICTS, classify, honest_outcome
from odin_fc.model.params import VehicleParams, default_params

#: report.json keys -> the label the page shows (with the unit).
LABELS = {
    "verdict": "Verdict",
    "outcome": "Outcome",
    "consumption_total_As": "Total consumption of the whole mission [A·s]",
    "mission_position_error_m": "Final position error against the target [m] (truth)",
    "target_tolerance_m": "Tolerance for reaching the target [m]",
    "mission_depth_error_m": "Final depth error [m] (+ = too deep)",
    "final_depth_m": "Final depth [m] (truth)",
    "plan_id": "Original plan id",
    "criterion": "Plan criterion",
    "plan_duration_s": "Original plan duration [s]",
    "failed_in_plan": "Failed thrusters assumed by the original plan",
    "faults_injected": "Faults injected (simulator)",
    "playback_start_s": "Playback started at [s] (vehicle time)",
    "playback_end_s": "Original plan stopped at [s] (vehicle time)",
    "mission_end_s": "Mission ended at [s] (vehicle time)",
    "fault_time_s": "First fault at [s] (truth)",
    "detection_time_s": "First detection at [s] (vehicle)",
    "position_error_m": "Original plan: final position error against its prediction [m]",
    "depth_error_m": "Original plan: final depth error against its prediction [m]",
    "attitude_error_deg": "Original plan: final attitude error against its prediction [deg]",
    "consumption_actual_As": "Original plan: consumption during its playback, actual [A·s]",
    "consumption_planned_As": "Original plan: consumption during its playback, predicted [A·s]",
    # replanned segments
    "segment": "Segment",
    "failed": "Failed thrusters of the replan",
    "planned_with": "Planned with",
    "method": "Replanner",
    "hold_time_s": "FAULT_HOLD entered at [s]",
    "start_s": "Playback started at [s]",
    "end_s": "Playback ended at [s]",
    "plan_knots": "Knots",
    "replan_s": "Replan took [s] (vehicle time)",
    "upload_s": "Upload took [s]",
    "recovery_s": "Hold to resume [s]",
    "predicted_consumption_As": "Predicted consumption [A·s]",
    "planned_vs_actual_position_error_m": "Final position error against its prediction [m]",
    "planned_vs_actual_depth_error_m": "Final depth error against its prediction [m]",
    "planned_vs_actual_attitude_error_deg": "Final attitude error against its prediction [deg]",
    "planned_vs_actual_consumption_actual_As": "Consumption during its playback, actual [A·s]",
    "planned_vs_actual_consumption_planned_As": "Consumption during its playback, predicted [A·s]",
    # failures
    "thruster": "Thruster",
    "injected": "Injected",
    "injected_as": "Injected as",
    "onset_s": "Onset [s] (truth)",
    "detected_s": "Detected [s] (vehicle)",
    "latency_s": "Detection latency [s]",
    "identified_as": "Identified as (ODIN_THRUSTER_FAULT)",
    "true_thrust_N": "True delivered thrust after onset, median [N]",
    "true_gain": "True gain delivered/commanded, median",
    "estimate_bias_N": "Estimated bias [N]",
    "estimate_gain": "Estimated gain",
}
#: The lead table, in this order.
_LEAD = ("verdict", "consumption_total_As", "mission_position_error_m", "target_tolerance_m",
         "mission_depth_error_m", "final_depth_m", "plan_id", "criterion", "plan_duration_s",
         "failed_in_plan",
         "faults_injected", "playback_start_s", "playback_end_s", "mission_end_s", "fault_time_s",
         "detection_time_s", "position_error_m", "depth_error_m", "attitude_error_deg",
         "consumption_actual_As", "consumption_planned_As")
#: Labels that differ in a replanned segment's table.
_SEGMENT_LABELS = {"plan_duration_s": "Replan duration [s]"}
_FAILURE_COLUMNS = ("thruster", "injected_as", "onset_s", "detected_s", "latency_s", "identified_as",
                    "true_thrust_N", "true_gain")


def label(key: str) -> str:
    """The human label of a report.json key (the key itself, made readable, if it has none)."""
    return LABELS.get(key, key.replace("_", " "))


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list | tuple):
        return ", ".join(str(v) for v in value) if value else "none"
    return "—" if value is None else str(value)


def _table(rows: Sequence[tuple[str, Any]], css: str = "") -> str:
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(_fmt(v))}</td></tr>" for k, v in rows)
    return f'<table class="{css}">{body}</table>' if css else f"<table>{body}</table>"


def _grid(rows: Sequence[dict[str, Any]], columns: Sequence[str], empty: str) -> str:
    head = "".join(f"<th>{html.escape(label(c))}</th>" for c in columns)
    if not rows:
        none = f'<tr><td colspan="{len(columns)}">{html.escape(empty)}</td></tr>'
        return f'<table class="grid"><tr>{head}</tr>{none}</table>'
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_fmt(r.get(c)))}</td>" for c in columns) + "</tr>"
                   for r in rows)
    return f'<table class="grid"><tr>{head}</tr>{body}</table>'


def _json_value(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _info(record: MissionRecord) -> RecoveryInfo:
    """The recovery record, or one for a run without a recovery (the plan's own end and target)."""
    if isinstance(record.recovery, RecoveryInfo):
        return record.recovery
    end = record.playback_end
    if end is None and record.playback_start is not None:
        end = min(record.playback_start + record.plan.duration, float(record.truth_time[-1]))
    return RecoveryInfo(target=np.asarray(record.plan.xT, dtype=float), mission_end=end)


def write_report(record: MissionRecord, out_dir: Path, params: VehicleParams | None = None,
                 draw: bool = True) -> dict[str, Any]:
    """Write report.html, the PNG figures (unless ``draw`` is False: a lean campaign run, whose
    reproduce command draws them) and report.json into ``out_dir``; return the summary."""
    params = params or default_params()
    out_dir.mkdir(parents=True, exist_ok=True)
    info = _info(record)
    final = mission_final_error(record, info)
    final_depth = float(record.truth_state[-1, 2]) if record.truth_time.size else float("nan")
    error = final.get("mission_position_error_m")
    verdict = classify(record.outcome, error, final_depth, record.tolerance)
    total = cumulative_consumption(record)
    failures = _failure_rows(record)
    summary: dict[str, Any] = {
        "verdict": verdict,
        "verdict_meaning": VERDICTS[verdict],
        "outcome": honest_outcome(record.outcome, verdict, error, record.tolerance),
        "consumption_total_As": float(total[-1]) if total.size else 0.0,
        "mission_position_error_m": None if verdict == "surfaced" else error,
        "target_tolerance_m": record.tolerance,
        "final_depth_m": final_depth,
        "failures": failures,
        "identifications": list(record.identifications),
        "plan_id": f"{record.plan.plan_id:#010x}",
        "criterion": record.plan.criterion,
        "plan_duration_s": record.plan.duration,
        "failed_in_plan": list(record.plan.failed),
        "faults_injected": list(record.injected),
        "playback_start_s": record.playback_start,
        "playback_end_s": record.playback_end,
        "faults": [{"time": t, "thruster": i, "kind": k} for t, i, k in record.faults],
        "phases": [{"time": t, "mode": m} for t, m in record.phases],
    }
    for key in ("mission_depth_error_m", "mission_end_s"):
        if key in final:
            summary[key] = final[key]
    segments = info.segments
    figures: list[tuple[Path, str]] = [] if not draw else [
        (figure_top_view(record, segments, info.target, out_dir / "top_view.png"),
         "Top view (x-y, mission frame): the original plan, every replan from where it began, the actual "
         "path (truth), the faults and the target with its tolerance"),
        (figure_mission_consumption(record, segments, out_dir / "consumption_mission.png", params),
         "Consumption over the whole mission (truth currents), with each plan's prediction from its start"),
        (figure_overview(record, out_dir / "overview.png"),
         "The whole run: depth (truth and telemetry), attitude, the executor's modes and the faults"),
    ]
    cmp = compare_playback(record, params)
    if cmp is not None and draw:
        name = f"the original plan ({summary['plan_id']})"
        figures += [
            (figure_pose(cmp, record, out_dir / "pose.png", f"Planned vs actual pose, {name}, plan frame"),
             f"Planned vs actual pose during {name}, in its plan frame (red lines: faults)"),
            (figure_thrusts(cmp, record.plan, out_dir / "thrusts.png", f"Thrust planned vs delivered, {name}",
                            params, thruster_marks(record, [])),
             f"Thrust planned vs delivered during {name}: Table II bounds dashed, failed and faulty "
             "thrusters in red"),
            (figure_consumption(cmp, out_dir / "consumption.png", f"Consumption during {name}"),
             f"Cumulative consumption during {name}, predicted vs actual"),
        ]
    if cmp is not None:
        summary.update(cmp.final_errors())
    recovery_html = ""
    if isinstance(record.recovery, RecoveryInfo):
        rec_summary, rec_figures = recovery_summary(record, record.recovery, record.truth_fault, out_dir,
                                                    params, draw)
        figures += rec_figures
        summary["recovery"] = rec_summary
        for key in ("fault_time_s", "detection_time_s"):
            if key in rec_summary:
                summary[key] = rec_summary[key]
        recovery_html = _recovery_html(rec_summary)
    (out_dir / "report.json").write_text(json.dumps(summary, indent=1, default=_json_value), encoding="utf-8")
    (out_dir / "report.html").write_text(_page(record, summary, failures, recovery_html, figures),
                                         encoding="utf-8")
    summary["figures"] = [p.name for p, _ in figures]
    return summary


def _recovery_html(rec: dict[str, Any]) -> str:
    """One table per replanned segment, and the recoveries that did not resume."""
    parts = []
    for row in rec.get("replanned_segments", []):
        parts.append(f"<h3>Replan {row['segment']} (plan {html.escape(str(row['plan_id']))})</h3>")
        parts.append(_table([(_SEGMENT_LABELS.get(k) or label(k), v) for k, v in row.items()
                             if k not in ("segment", "plan_id")]))
    for text in rec.get("recovery_failures", []):
        parts.append(f"<p class=\"bad\">recovery failed: {html.escape(text)}</p>")
    if not parts:
        return ""
    return "<h2>Replans</h2>\n" + "\n".join(parts)


def _page(record: MissionRecord, summary: dict[str, Any], failures: list[dict[str, Any]], recovery_html: str,
          figures: list[tuple[Path, str]]) -> str:
    verdict = summary["verdict"]
    lead = [(label(k), summary[k]) for k in _LEAD if k in summary and k != "verdict"]
    events = "".join(f"<li>{t:8.2f} s — {html.escape(text)}</li>" for t, text in record.events)
    images = "".join(f'<figure><img src="{html.escape(p.name)}" alt="{html.escape(caption)}">'
                     f"<figcaption>Figure {k}. {html.escape(caption)}</figcaption></figure>"
                     for k, (p, caption) in enumerate(figures, start=1))
    idents = "".join(f"<li>{html.escape(f['text'])}</li>" for f in record.identifications)
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>ODIN mission report: {html.escape(verdict)}</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:auto;padding:0 1em}}
th{{text-align:left;padding-right:1em;font-weight:normal;color:#333}}td{{font-weight:bold}}
table.grid td,table.grid th{{border:1px solid #ccc;padding:2px 6px}}table.grid{{border-collapse:collapse}}
.verdict{{font-size:1.6em;padding:.4em .6em;border-radius:6px;display:inline-block}}
.verdict-reached{{background:#d7f5dc}}.verdict-surfaced{{background:#dbe8fb}}
.verdict-missed{{background:#fde7c8}}.verdict-failed{{background:#f9d2d2}}.bad{{color:#a00}}
img{{max-width:100%}}figcaption{{font-size:.9em;color:#333;margin-bottom:1.5em}}</style></head><body>
<h1>ODIN mission report</h1>
<p id="verdict" class="verdict verdict-{html.escape(verdict)}">
Verdict: <b>{html.escape(verdict.upper())}</b></p>
<p>{html.escape(summary['verdict_meaning'])}.</p>
<p id="outcome">{html.escape(summary['outcome'])}</p>
{_table(lead, "lead")}
<h2>Failures</h2>
{_grid(failures, _FAILURE_COLUMNS, "no fault injected")}
<h3>The vehicle's identifications (ODIN_THRUSTER_FAULT, each new or changed one)</h3>
<ul>{idents or "<li>none</li>"}</ul>
{recovery_html}
<h2>Figures</h2>{images}
<h2>Events</h2><ul>{events or "<li>none</li>"}</ul>
</body></html>
"""
