"""Open-loop plan playback and the plan frame.

A plan's coordinates are relative to the pose where playback starts: its origin is the start
position and its x axis the start heading (the vehicle is level at the start, after settling).
:func:`odin_fc.model.frames.relative_state` (re-exported here) maps an estimate into that frame so
a report can compare the flown trajectory with the plan's prediction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odin_fc.messages import StateEstimate
from odin_fc.model.frames import relative_state, wrap_angle
from odin_fc.model.params import N_STATES, FloatArray
from odin_fc.plan import Plan


def predicted_final_state(plan: Plan) -> FloatArray:
    """Where the plan says the vehicle ends (its re-simulated trajectory's end, else its target)."""
    if plan.predicted_states.shape[0] > 0:
        return np.array(plan.predicted_states[-1], dtype=float)
    return np.array(plan.xT, dtype=float)


def predicted_state_at(plan: Plan, t: float) -> FloatArray | None:
    """The plan's predicted state ``t`` seconds into playback (linear in its trajectory), or None
    when the plan carries no trajectory and ``t`` is before its end."""
    times, states = plan.predicted_times, plan.predicted_states
    if times.size >= 2 and states.shape[0] == times.size:
        return np.array([np.interp(t, times, states[:, j]) for j in range(N_STATES)])
    return predicted_final_state(plan) if t >= plan.duration else None


@dataclass(frozen=True)
class PlaybackRecord:
    """One playback: where it started, where it ended, and how far from the plan's prediction."""

    plan_id: int
    start_time: float
    start_state: FloatArray  # estimate at playback start, earth frame
    end_time: float | None = None
    end_state: FloatArray | None = None  # estimate at plan end, earth frame
    completed: bool = False  # False when interrupted (abort, fault)

    @property
    def relative_final(self) -> FloatArray | None:
        """The end estimate in the plan frame (comparable with the plan's predicted final state)."""
        if self.end_state is None:
            return None
        return relative_state(self.start_state, self.end_state)

    def predicted_end(self, plan: Plan) -> FloatArray | None:
        """What the plan predicted for the moment playback ended (its final state if completed)."""
        if self.end_time is None:
            return None
        if self.completed:
            return predicted_final_state(plan)
        return predicted_state_at(plan, self.end_time - self.start_time)

    def final_error(self, plan: Plan) -> FloatArray | None:
        """relative_final − the plan's prediction for that moment (12), yaw wrapped; x, y dead-reckoned."""
        rel = self.relative_final
        pred = self.predicted_end(plan)
        if rel is None or pred is None:
            return None
        err = rel - pred
        err[5] = wrap_angle(float(err[5]))
        return err


def start_record(plan: Plan, est: StateEstimate) -> PlaybackRecord:
    """A new record for ``plan`` starting from ``est``."""
    return PlaybackRecord(plan.plan_id, est.time, np.array(est.state, dtype=float).reshape(N_STATES))
