"""The ESCs' first-order lag, for what the thrusters deliver over the next control period.

The ESC follows its setpoint with time constant ``HLTH_TAU`` (the monitor uses the same model to
check status frames). The estimator's prediction over a period is driven by the *mean* thrust of
that period, not by the command: after a step the command leads the water by about τ, and the
model-based fault detection would read that lead as an unexplained wrench at every junction.
"""

from __future__ import annotations

import math

import numpy as np

from odin_fc.model.params import N_THRUSTERS, FloatArray


class ThrustLag:
    """Lagged thrust (8, N) of the ESCs: :meth:`step` gives the mean over the next period."""

    def __init__(self) -> None:
        self.output = np.zeros(N_THRUSTERS)  # ESC output now (model)

    def step(self, target: FloatArray, dt: float, tau: float) -> FloatArray:
        """Mean output over the next ``dt`` seconds towards ``target``; the state moves to its end."""
        target = np.asarray(target, dtype=float)
        if dt <= 0.0 or tau <= 0.0:
            self.output = target.copy()
            return target.copy()
        decay = math.exp(-dt / tau)
        gap = self.output - target
        mean = target + gap * (tau / dt) * (1.0 - decay)
        self.output = target + gap * decay
        return mean

    def reset(self) -> None:
        """Thrusters at rest (disarmed)."""
        self.output[:] = 0.0
