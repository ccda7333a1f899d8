"""Closed-loop controllers of the executor: depth, roll, pitch, yaw PID and horizontal damping.

The output is a body wrench (surge, sway, heave, roll, pitch, yaw) for the allocator. Every loop
has a feed-forward of the buoyancy hold wrench (:func:`odin_fc.model.hold_wrench`: the +3 N
downward force that cancels ODIN's positive buoyancy and the torque that cancels the restoring
moment when level), so the integrators only absorb model error. Gains are parameters
(odin_fc/parameters.py) read every tick.

- Depth is controlled in the earth frame, then the force is rotated into the body: a tilted
  vehicle still pushes straight down. The P term is limited (DEPTH_P_MAX), which sets the dive
  speed (about P_max / DEPTH_KD) and keeps the vertical thrusters out of saturation.
- The integrators run only near the setpoint (DEPTH_I_ZONE) and are clamped (anti-windup).
- Horizontal position has no sensor: the x/y loop only damps the dead-reckoned earth velocity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from odin_fc.ground_link import ParameterSource
from odin_fc.messages import StateEstimate, WrenchRequest
from odin_fc.model import VehicleParams, hold_wrench
from odin_fc.model.frames import rotation, wrap_angle

#: (KP, KI, KD) parameter names of the roll, pitch and yaw loops.
_ATTITUDE_GAINS = tuple((f"{a}_KP", f"{a}_KI", f"{a}_KD") for a in ("ROLL", "PITCH", "YAW"))


wrap = wrap_angle  # the model's angle wrapping ([−π, π)), under the controller's old name


def clamp(v: float, limit: float) -> float:
    """``v`` limited to [−limit, limit]."""
    return max(-limit, min(limit, v))


@dataclass(frozen=True)
class Setpoint:
    """What the closed loop holds: depth (m, down), attitude (rad); horizontal speed is held at zero."""

    depth: float
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


class PoseController:
    """Depth + attitude PID with buoyancy feed-forward; one instance lives as long as the executor."""

    def __init__(self, tunables: ParameterSource, vehicle: VehicleParams) -> None:
        self.tunables = tunables
        self.hold = hold_wrench(vehicle)
        self._integral = np.zeros(4)  # depth (N), roll, pitch, yaw (N m)
        self._last_time: float | None = None

    def reset(self) -> None:
        """Forget the integrators (at the start of a dive)."""
        self._integral[:] = 0.0
        self._last_time = None

    def freeze(self) -> None:
        """Stop integrating until the next :meth:`update` (open-loop phases): no jump in dt."""
        self._last_time = None

    def update(self, est: StateEstimate, sp: Setpoint) -> WrenchRequest:
        """The body wrench that drives ``est`` towards ``sp``."""
        g = self.tunables.get
        dt = 0.0 if self._last_time is None else max(0.0, est.time - self._last_time)
        self._last_time = est.time
        x = est.state
        phi, theta, psi = float(x[3]), float(x[4]), float(x[5])
        rot = rotation(phi, theta, psi)
        v_earth = rot @ x[6:9]

        # depth (earth z, positive down)
        e_z = sp.depth - float(x[2])
        if abs(e_z) < g("DEPTH_I_ZONE"):
            lim = g("DEPTH_I_MAX")
            self._integral[0] = clamp(self._integral[0] + g("DEPTH_KI") * e_z * dt, lim)
        f_down = (self.hold[2] + clamp(g("DEPTH_KP") * e_z, g("DEPTH_P_MAX")) + self._integral[0]
                  - g("DEPTH_KD") * float(v_earth[2]))
        kv = g("VEL_XY_KD")
        force_earth = np.array([-kv * float(v_earth[0]), -kv * float(v_earth[1]), f_down])
        force_body = rot.T @ force_earth

        # attitude: error in Euler angles, damping on body rates (small-angle regime)
        errors = (wrap(sp.roll - phi), wrap(sp.pitch - theta), wrap(sp.yaw - psi))
        rates = (float(x[9]), float(x[10]), float(x[11]))
        torque = np.empty(3)
        t_max, i_max = g("ATT_TORQUE_MAX"), g("ATT_I_MAX")
        for k, (kp, ki, kd) in enumerate(_ATTITUDE_GAINS):
            e = errors[k]
            self._integral[1 + k] = clamp(self._integral[1 + k] + g(ki) * e * dt, i_max)
            torque[k] = (self.hold[3 + k] + clamp(g(kp) * e, t_max) + self._integral[1 + k]
                         - g(kd) * rates[k])
        return WrenchRequest(est.time, np.concatenate([force_body, torque]))
