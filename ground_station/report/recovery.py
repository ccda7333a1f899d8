"""The fault-recovery part of the mission report: fault and detection times, the replanned segments.

A recovered mission has several plans: the original one, interrupted at the fault, and one per
replan, each played back from where the vehicle was when it resumed. Each segment is compared
with its own plan's prediction (in its own plan frame, as the vehicle flew it); the mission as a
whole is judged by where the vehicle ended against the *original* target, in the original frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ground_station.report.figures import figure_pose, figure_thrusts
from ground_station.report.record import MissionRecord, compare_playback, to_plan_frame
from odin_fc.model.params import FloatArray, VehicleParams
from odin_fc.plan import Plan
from odin_fc.protocol.faults import FAULT_CODES


@dataclass
class ReplanSegment:
    """One replanned plan and when it was flown."""

    plan: Plan
    start: float  # vehicle time its playback began
    end: float | None  # vehicle time it ended (None: still running / interrupted without a mark)
    failed: tuple[int, ...]
    method: str
    replan_seconds: float | None
    upload_seconds: float | None
    total_seconds: float | None  # FAULT_HOLD seen → RESUME accepted (wall)
    hold_time: float  # vehicle time of the FAULT_HOLD this segment recovers from
    anchor: FloatArray | None = None  # mission-frame state the replan started from (its frame's origin)
    faults: list[dict[str, Any]] = field(default_factory=list)  # identifications it was planned with


@dataclass
class RecoveryInfo:
    """Everything about the failures of one mission."""

    target: FloatArray  # the mission's χT in the original plan frame
    detections: list[tuple[float, int, str]] = field(default_factory=list)  # (time, thruster, reason)
    segments: list[ReplanSegment] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)  # recoveries that did not resume, with why
    mission_end: float | None = None  # vehicle time the last plan ended


def fault_onsets(truth_time: FloatArray, truth_fault: FloatArray) -> list[tuple[float, int, int]]:
    """(time, thruster, code) of every change of the simulator's fault column to a non-zero code.

    Truth row k (time t_k) holds the faults that acted over the period [t_{k-1}, t_k), so a fault
    that shows first in row k began at t_{k-1}: that is the onset returned.
    """
    out: list[tuple[float, int, int]] = []
    codes = np.asarray(truth_fault)
    if codes.ndim != 2 or codes.shape[0] < 2:
        return out
    for j in range(codes.shape[1]):
        col = codes[:, j]
        changed = np.flatnonzero((col[1:] != col[:-1]) & (col[1:] != 0)) + 1
        out += [(float(truth_time[k - 1]), j + 1, int(col[k])) for k in changed]
    if codes[0].any():
        out += [(float(truth_time[0]), j + 1, int(c)) for j, c in enumerate(codes[0]) if c]
    return sorted(out)


def detection_latencies(onsets: list[tuple[float, int, int]],
                        detections: list[tuple[float, int, str]]) -> list[dict[str, Any]]:
    """Pair each injected fault with the first detection of that thruster after it."""
    rows = []
    for t_fault, thruster, code in onsets:
        found = [(t, why) for t, i, why in detections if i == thruster and t >= t_fault - 1e-6]
        t_det, why = min(found) if found else (None, "")
        rows.append({"thruster": thruster, "fault_code": code, "fault_time_s": t_fault,
                     "detection_time_s": t_det,
                     "latency_s": None if t_det is None else round(t_det - t_fault, 4),
                     "identified_as": why})
    return rows


#: Names of the truth.npz fault codes (odin_fc.protocol.faults.FAULT_CODES, 0 = healthy).
FAULT_NAMES = {code: kind.value for kind, code in FAULT_CODES.items() if kind is not None}


def failure_rows(record: MissionRecord) -> list[dict[str, Any]]:
    """One row per injected fault: onset (truth), detection and identification (the vehicle's
    ODIN_THRUSTER_FAULT), the identification against what the thruster truly delivered."""
    onsets = fault_onsets(record.truth_time, record.truth_fault) if record.truth_fault is not None else []
    rows = []
    for t_fault, thruster, code in onsets:
        ident = next((f for f in record.identifications
                      if f["thruster"] == thruster and f["detected_s"] >= t_fault - 1e-6), None)
        asked = next((s for s in record.injected if s.startswith(f"{thruster}:")), "")
        detected = None if ident is None else float(ident["detected_s"])
        row: dict[str, Any] = {"thruster": thruster, "injected": FAULT_NAMES.get(code, str(code)),
                               "injected_as": asked, "onset_s": t_fault, "detected_s": detected,
                               "latency_s": None if detected is None else round(detected - t_fault, 4),
                               "identified_as": "not identified" if ident is None else ident["text"]}
        # What it truly delivered after the onset (truth), to compare with the estimate.
        after = (record.truth_time > t_fault + 0.5)
        if np.any(after):
            delivered = record.truth_thrust[after, thruster - 1]
            row["true_thrust_N"] = float(np.median(delivered))
            if record.truth_setpoint is not None:
                cmd = record.truth_setpoint[after, thruster - 1]
                moving = np.abs(cmd) > 0.5
                if np.count_nonzero(moving) >= 10:
                    row["true_gain"] = float(np.median(delivered[moving] / cmd[moving]))
        if ident is not None:
            row["estimate_bias_N"] = ident.get("bias_N")
            row["estimate_gain"] = ident.get("gain")
        rows.append(row)
    return rows


def mission_final_error(record: MissionRecord, info: RecoveryInfo) -> dict[str, float]:
    """Truth at the mission end, in the original plan frame, against the original target."""
    if record.playback_start is None or info.mission_end is None:
        return {}
    t = record.truth_time
    k0 = int(np.searchsorted(t, record.playback_start - 1e-9))
    k1 = min(int(np.searchsorted(t, info.mission_end - 1e-9)), t.size - 1)
    if k0 >= t.size:
        return {}
    end = to_plan_frame(record.truth_state[k1:k1 + 1], record.truth_state[k0])[0]
    err = end[0:3] - info.target[0:3]
    return {"mission_position_error_m": float(np.linalg.norm(err)),
            "mission_depth_error_m": float(err[2]),
            "mission_end_s": float(t[k1])}


def segment_summaries(record: MissionRecord, info: RecoveryInfo, out_dir: Path, params: VehicleParams,
                      draw: bool = True) -> tuple[list[dict[str, Any]], list[tuple[Path, str]]]:
    """Planned vs actual for each replanned segment, with its figures (path, caption) if ``draw``."""
    rows: list[dict[str, Any]] = []
    figures: list[tuple[Path, str]] = []
    for k, seg in enumerate(info.segments, start=1):
        sub = MissionRecord(plan=seg.plan, truth_time=record.truth_time, truth_state=record.truth_state,
                            truth_thrust=record.truth_thrust, truth_current=record.truth_current,
                            playback_start=seg.start, playback_end=seg.end, faults=record.faults)
        row: dict[str, Any] = {
            "segment": k, "plan_id": f"{seg.plan.plan_id:#010x}", "failed": list(seg.failed),
            "planned_with": ("; ".join(f["text"] for f in seg.faults)
                             or f"thrusters {list(seg.failed)} at 0 N"),
            "method": seg.method, "hold_time_s": seg.hold_time,
            "start_s": seg.start, "end_s": seg.end, "plan_duration_s": seg.plan.duration,
            "plan_knots": seg.plan.n_knots, "replan_s": seg.replan_seconds,
            "upload_s": seg.upload_seconds, "recovery_s": seg.total_seconds,
            "predicted_consumption_As": seg.plan.predicted_consumption,
        }
        cmp = compare_playback(sub, params)
        if cmp is not None:
            row.update({f"planned_vs_actual_{key}": value for key, value in cmp.final_errors().items()})
        if cmp is not None and draw:
            name = f"replan {k} (plan {seg.plan.plan_id:#010x}, {seg.method})"
            pose = f"Planned vs actual pose during {name}, in its own plan frame"
            figures.append((figure_pose(cmp, sub, out_dir / f"pose_replan{k}.png", pose), pose))
            thrust = (f"Thrust planned vs delivered during {name}: Table II bounds dashed, the replan's "
                      "delivered-thrust bounds dotted red, failed and identified thrusters in red")
            figures.append((figure_thrusts(cmp, seg.plan, out_dir / f"thrusts_replan{k}.png",
                                           f"Thrust planned vs delivered, {name}", params,
                                           thruster_marks(record, seg.faults)), thrust))
        rows.append(row)
    return rows, figures


def thruster_marks(record: MissionRecord, faults: list[dict[str, Any]]) -> dict[int, str]:
    """Per thruster: what was injected and what the vehicle identified (for the thrust plots)."""
    marks: dict[int, list[str]] = {}
    for _t, thruster, kind in record.faults:
        marks.setdefault(thruster, []).append(f"injected {kind}")
    for f in faults:
        kind = f["kind"]
        if kind == "stuck" and f.get("bias_N") is not None:
            kind += f" {f['bias_N']:+.2f} N"
        elif kind in ("weak", "phantom") and f.get("gain") is not None:
            kind += f" gain {f['gain']:.2f}"
        marks.setdefault(int(f["thruster"]), []).append(f"identified {kind}")
    return {k: "; ".join(v) for k, v in marks.items()}


def recovery_summary(record: MissionRecord, info: RecoveryInfo, truth_fault: FloatArray | None,
                     out_dir: Path, params: VehicleParams,
                     draw: bool = True) -> tuple[dict[str, Any], list[tuple[Path, str]]]:
    """The recovery block of report.json, and the extra figures."""
    onsets = fault_onsets(record.truth_time, truth_fault) if truth_fault is not None else []
    summary: dict[str, Any] = {
        "detections": [{"time_s": t, "thruster": i, "reason": r} for t, i, r in info.detections],
        "fault_detection": detection_latencies(onsets, info.detections),
        "recovery_failures": list(info.failures),
    }
    if onsets:
        summary["fault_time_s"] = onsets[0][0]
    if info.detections:
        summary["detection_time_s"] = min(t for t, _, _ in info.detections)
    rows, figures = segment_summaries(record, info, out_dir, params, draw)
    summary["replanned_segments"] = rows
    summary.update(mission_final_error(record, info))
    return summary, figures
