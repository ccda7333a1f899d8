"""Dead reckoning redone when a phantom thruster's model changes (odin_fc.health.phantom).

x and y have no sensor: the estimator integrates them from the thrust it is told is delivered. A
phantom found late, latched on the wrong thruster of a torque-twin pair, or identified with a gain
and bias that settle only after a while, had the estimator integrate the wrong force for seconds
to minutes; that drift stays in the estimate (the accelerometer's innovation is below its noise),
the plan frame and every replan start from it, and the mission ends "on target" by the estimate
and a metre off in truth (Monte Carlo, session 6). Depth and attitude are measured and correct
themselves; the horizontal position and velocity do not.

So the tick-by-tick inputs are kept: the time step, the attitude and body velocity of the estimate,
the thrust the estimator was driven with (what the estimate *accounts for*) and the command behind
it. When the phantom model changes, the thrust it implies for every kept tick (the new thruster at
gain·command + bias, a withdrawn one back at its command) is compared with the accounted one, and
the horizontal effect of the difference is integrated through the model's translational dynamics,
linearised along the estimate's own path (earth frame, a sphere: one mass, the drag's derivative at
the tick's speed)::

    Δv̇ = R · M⁻¹ · TCM_force · Δγ − d(ν) · Δv,    Δṗ = Δv

The result (Δx, Δy and the body velocity it implies now) is added to the estimate and the kept ticks
then account for the new model, so the next change only adds its own difference. Linear in Δγ: the
estimate's path is not re-flown (the errors are centimetres per second against speeds of decimetres).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from odin_fc.messages import ThrusterFault
from odin_fc.model.frames import rotation, rotations
from odin_fc.model.params import N_STATES, FloatArray, VehicleParams

#: Most vehicle seconds of ticks kept (50 Hz: 15 000 ticks, ~2 MB). Missions are ~1-2 min; drift of
#: a model older than this is left as it is.
HISTORY_S = 300.0


class DeadReckoningLog:
    """The estimator's inputs per tick, to redo x, y when a phantom's model changes."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self.vehicle = vehicle
        tcm = np.asarray(vehicle.tcm, dtype=float)
        self._force = tcm[0:3] / np.asarray(vehicle.mass_matrix_diag, dtype=float)[:, None]  # 3 x 8
        m = float(np.mean(vehicle.mass_matrix_diag[0:2]))
        self._d_lin = -float(np.mean(vehicle.linear_drag_linear[0:2])) / m  # 1/s
        self._d_cub = -3.0 * float(np.mean(vehicle.linear_drag_cubic[0:2])) / m  # s/m²
        # (time, dt, [roll, pitch, yaw, u, v], accounted thrust 8, command 8)
        self._ticks: deque[tuple[float, float, FloatArray, FloatArray, FloatArray]] = deque()
        # The phantom models the kept ticks account for, one a latched phantom (its key).
        self._models: dict[int, ThrusterFault] = {}

    @property
    def model(self) -> ThrusterFault | None:
        """The model of the first phantom (key 0) the kept ticks account for."""
        return self._models.get(0)

    def clear(self) -> None:
        """Forget every tick and the models (disarm)."""
        self._ticks.clear()
        self._models.clear()

    def add(self, time: float, dt: float, state: FloatArray, thrust: FloatArray, command: FloatArray) -> None:
        """One tick: the estimate's state after the step, the thrust the step was driven with, the
        command behind it (the thrust with the phantom model taken out)."""
        self._ticks.append((time, dt, np.asarray(state[3:8], dtype=float).copy(),
                            np.array(thrust, dtype=float), np.array(command, dtype=float)))
        while self._ticks and time - self._ticks[0][0] > HISTORY_S:
            self._ticks.popleft()

    def trim_before(self, time: float) -> None:
        """Drop the ticks before ``time`` (before any phantom: nothing to redo there)."""
        while self._ticks and self._ticks[0][0] < time:
            self._ticks.popleft()

    def correct(self, fault: ThrusterFault | None, since: float, state: FloatArray,
                key: int = 0) -> FloatArray | None:
        """The state correction (12) for phantom ``key``'s model becoming ``fault`` over the ticks
        from ``since`` on, with ``state`` the estimate now (its attitude turns the velocity into the
        body frame); None when nothing changes. The kept ticks then account for ``fault``. Each key
        owns its thruster's column: the other phantoms' models stay as they were."""
        old = self._models.get(key)
        if fault is None:
            self._models.pop(key, None)
        else:
            self._models[key] = fault
        if not self._ticks or _same(old, fault):
            return None
        times = np.fromiter((t[0] for t in self._ticks), float, len(self._ticks))
        first = int(np.searchsorted(times, since))
        ticks = list(self._ticks)[first:]
        if not ticks:
            return None
        thrust, new = _thrusts(ticks, old, fault)
        pos, vel = self._integrate(ticks, new - thrust)
        for j, tick in enumerate(ticks):  # from now on the ticks account for the new model
            tick[3][:] = new[j]
        dx = np.zeros(N_STATES)
        dx[0:2] = pos
        dx[6:9] = _body(vel, state)
        return dx

    def velocity_effect(self, fault: ThrusterFault, since: float, state: FloatArray) -> FloatArray:
        """The body velocity (3) ``fault``'s model would add to the estimate over the ticks from
        ``since`` on, against what they account for now; nothing is changed (a hypothesis's
        starting offset, odin_fc.health.twin_force)."""
        times = np.fromiter((t[0] for t in self._ticks), float, len(self._ticks))
        ticks = list(self._ticks)[int(np.searchsorted(times, since)):]
        if not ticks:
            return np.zeros(3)
        thrust, new = _thrusts(ticks, None, fault)
        return _body(self._integrate(ticks, new - thrust)[1], state)

    def _integrate(self, ticks: list, delta: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Horizontal position and velocity (earth frame) a thrust difference ``delta`` (n x 8) adds
        over the ticks, through the mass and the linearised drag."""
        a = delta @ self._force.T  # n x 3, body frame, m/s²
        att = np.stack([t[2] for t in ticks])  # n x 5: roll, pitch, yaw, u, v
        earth = np.einsum("nij,nj->ni", rotations(att[:, 0], att[:, 1], att[:, 2]), a)  # tick by tick
        ax, ay = earth[:, 0], earth[:, 1]
        dts = np.array([t[1] for t in ticks])
        damping = self._d_lin + self._d_cub * 0.5 * (att[:, 3] ** 2 + att[:, 4] ** 2)  # 1/s
        keep = np.clip(1.0 - damping * dts, 0.0, 1.0)
        px = py = vx = vy = 0.0
        for kj, axj, ayj, dt in zip(keep.tolist(), (ax * dts).tolist(), (ay * dts).tolist(), dts.tolist(),
                                    strict=True):
            vx, vy = vx * kj + axj, vy * kj + ayj
            px, py = px + vx * dt, py + vy * dt
        return np.array([px, py]), np.array([vx, vy])


def _thrusts(ticks: list, old: ThrusterFault | None,
             fault: ThrusterFault | None) -> tuple[FloatArray, FloatArray]:
    """The thrust the ticks account for (n x 8) and the thrust with ``old`` replaced by ``fault``."""
    thrust = np.stack([t[3] for t in ticks])  # n x 8
    command = np.stack([t[4] for t in ticks])
    new = thrust.copy()
    if old is not None and (fault is None or old.thruster != fault.thruster):
        new[:, old.thruster - 1] = command[:, old.thruster - 1]  # withdrawn: it delivered its command
    if fault is not None:
        k = fault.thruster - 1
        new[:, k] = fault.gain * command[:, k] + fault.bias
    return thrust, new


def _body(vel: FloatArray, state: FloatArray) -> FloatArray:
    """A horizontal earth-frame velocity in the body frame of the estimate ``state``."""
    r = rotation(float(state[3]), float(state[4]), float(state[5]))
    return np.asarray(r.T @ np.array([vel[0], vel[1], 0.0]))


def _same(a: ThrusterFault | None, b: ThrusterFault | None) -> bool:
    if a is None or b is None:
        return a is b
    return (a.thruster == b.thruster and math.isclose(a.gain, b.gain, abs_tol=1e-9)
            and math.isclose(a.bias, b.bias, abs_tol=1e-9))

