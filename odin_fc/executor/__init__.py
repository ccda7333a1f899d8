"""Stage 3: the executor (mode state machine, closed-loop controllers, open-loop plan playback)."""

from odin_fc.executor.control import PoseController, Setpoint
from odin_fc.executor.machine import Executor, ExecutorOutput
from odin_fc.executor.playback import (
    PlaybackRecord,
    predicted_final_state,
    predicted_state_at,
    relative_state,
)

__all__ = [
    "Executor",
    "ExecutorOutput",
    "PlaybackRecord",
    "PoseController",
    "Setpoint",
    "predicted_final_state",
    "predicted_state_at",
    "relative_state",
]
