"""What a mission report is made of: the run's record, and a plan's playback lined up with its prediction.

Inputs are plain arrays (the simulator's ground truth, the ground station's telemetry record)
so the same report serves a SITL run and, with truth replaced by an external track (the
paper's video), a pool run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from odin_fc.model.frames import relative_state
from odin_fc.model.params import FloatArray, VehicleParams, default_params
from odin_fc.plan import Plan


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
    outcome: str = ""
    # Fault recovery (ground_station/report/recovery.py): a RecoveryInfo, and the simulator's
    # per-tick fault codes (truth "fault" column) to find the true fault onsets.
    recovery: Any = None
    truth_fault: FloatArray | None = None
    truth_setpoint: FloatArray | None = None  # (n, 8) commanded thrust (truth "setpoint")
    #: The vehicle's identifications (ODIN_THRUSTER_FAULT as ThrusterFault.to_dict()), in arrival order.
    identifications: list[dict[str, Any]] = field(default_factory=list)
    injected: list[str] = field(default_factory=list)  # the faults asked of the simulator (N:kind=..@when)
    tolerance: float = 0.5  # m: final position error within this = target reached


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


