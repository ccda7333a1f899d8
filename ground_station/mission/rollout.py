"""A fast plan from any state to a target: a guidance law flown on the vehicle model, recorded.

This is the recovery's quick replanner (well under a second, against tens of seconds for an STPP
solve on this machine): a velocity-reference guidance law with attitude PD is integrated on
``odin_fc.model`` (the one dynamics), its wrench allocated to the *surviving* thrusters by bounded
least squares (TCM columns of failed thrusters removed, Table II bounds), and the thrusts it used
are recorded as plan knots. The plan is then re-simulated open loop with ``Plan.thrust_at`` (exactly
what the vehicle will play back), and that open-loop trajectory is the plan's prediction; the
final error of that prediction is checked against a tolerance, so a plan that the open-loop
vehicle would not fly to the target is refused, never uploaded.

It is not optimal (neither in time nor consumption): the STPP planner is, and it is used when the
operator asks for it (``--replanner stpp``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import lsq_linear

from odin_fc.model import VehicleModel, VehicleParams, default_params, thrust_bounds
from odin_fc.model.frames import rotation, wrap_angle
from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray
from odin_fc.plan import Plan, validate_plan


class RolloutError(RuntimeError):
    """No usable plan: the guidance did not reach the target, or its open-loop replay misses it."""


@dataclass(frozen=True)
class RolloutConfig:
    """Guidance gains and limits (tuned on the Table I model; one set for every case)."""

    dt: float = 0.1  # s, control step of the rollout and knot spacing
    speed: float = 0.22  # m/s, cruise speed of the velocity reference
    approach_gain: float = 0.35  # 1/s, v_ref = gain · error (below the cruise speed)
    velocity_gain: float = 150.0  # N/(m/s)
    attitude_kp: float = 20.0  # N m/rad
    attitude_kd: float = 12.0  # N m/(rad/s)
    max_duration: float = 90.0  # s
    position_tol: float = 0.03  # m, when the guidance counts as arrived
    speed_tol: float = 0.01  # m/s and rad/s
    hold_after: float = 1.0  # s of hold at the target at the end of the plan
    accept_error: float = 0.25  # |open-loop final state − target| (12-norm) to accept the plan


#: Cached per failure set: surviving columns, their TCM, its pseudo-inverse, lower and upper bounds.
_Allocation = tuple[list[int], FloatArray, FloatArray, FloatArray, FloatArray]


class RolloutPlanner:
    """Builds rollout plans for one vehicle; reuse it (the model and the allocator are cached)."""

    def __init__(self, params: VehicleParams | None = None, config: RolloutConfig | None = None) -> None:
        self.params = params or default_params()
        self.config = config or RolloutConfig()
        self.model = VehicleModel(self.params)
        self._alloc: dict[tuple, tuple[_Allocation, FloatArray, FloatArray]] = {}

    def _allocate(self, wrench: FloatArray, failed: tuple[int, ...],
                  bounds: tuple[FloatArray, FloatArray] | None = None) -> FloatArray:
        """Thrust for ``wrench``; a pinned thruster (dead, stuck: bounds [s, s]) delivers its s, which the
        others cancel."""
        key = (failed, None if bounds is None else (tuple(bounds[0]), tuple(bounds[1])))
        cached = self._alloc.get(key)
        if cached is None:
            lo_all, hi_all = thrust_bounds(self.params, failed) if bounds is None else (
                np.asarray(bounds[0], float), np.asarray(bounds[1], float))
            alive_idx = [i for i in range(N_THRUSTERS) if hi_all[i] > lo_all[i]]
            tcm_all = np.asarray(self.params.tcm, dtype=float)
            tcm_alive = tcm_all[:, alive_idx]
            pinned = np.where(hi_all > lo_all, 0.0, lo_all)
            cached = ((alive_idx, tcm_alive, np.asarray(np.linalg.pinv(tcm_alive), dtype=float),
                       lo_all[alive_idx], hi_all[alive_idx]), pinned, tcm_all @ pinned)
            self._alloc[key] = cached
        (alive, tcm, pinv, lo, hi), pinned, pinned_wrench = cached
        wrench = wrench - pinned_wrench
        gamma = pinv @ wrench  # minimum norm; exact when the wrench is reachable
        if (np.any(gamma < lo) or np.any(gamma > hi)
                or np.linalg.norm(tcm @ gamma - wrench) > 1e-6 * (1.0 + np.linalg.norm(wrench))):
            gamma = lsq_linear(tcm, wrench, bounds=(lo, hi), method="bvls").x
        out = pinned.copy()
        out[alive] = gamma
        return out

    def _wrench(self, x: FloatArray, target: FloatArray) -> FloatArray:
        c, p = self.config, self.params
        phi, theta, psi = x[3], x[4], x[5]
        rot = rotation(phi, theta, psi)
        v_earth = rot @ x[6:9]
        err = target[0:3] - x[0:3]
        dist = float(np.linalg.norm(err))
        v_ref = err * (min(c.speed, c.approach_gain * dist) / dist) if dist > 1e-9 else np.zeros(3)
        drag_lin = -np.asarray(p.linear_drag_linear, dtype=float)
        drag_cub = -np.asarray(p.linear_drag_cubic, dtype=float)
        feedforward = drag_lin * v_ref + drag_cub * v_ref**3  # drag of the reference speed
        force_earth = feedforward + c.velocity_gain * (v_ref - v_earth)
        force_earth[2] -= p.net_weight  # cancel the buoyancy excess (m g − ρgV < 0: push down)
        force_body = rot.T @ force_earth
        b = p.buoyancy_force
        rx, ry, _ = p.center_of_buoyancy
        hold_torque = np.array([b * ry, -b * rx, 0.0])
        att_err = np.array([-phi, -theta, wrap_angle(target[5] - psi)])
        torque = hold_torque + c.attitude_kp * att_err - c.attitude_kd * x[9:12]
        return np.concatenate([force_body, torque])

    def plan(self, x0: FloatArray, target: FloatArray, failed: tuple[int, ...] = (), note: str = "",
             bounds: tuple[FloatArray, FloatArray] | None = None) -> Plan:
        """A validated plan from ``x0`` to ``target`` (both 12-state, plan frame) without ``failed``
        (or, with ``bounds``, every thruster within its delivered-thrust bounds)."""
        c = self.config
        x0 = np.asarray(x0, dtype=float).reshape(N_STATES)
        target = np.asarray(target, dtype=float).reshape(N_STATES)
        failed = tuple(sorted(int(f) for f in failed))
        x = x0.copy()
        thrusts: list[FloatArray] = []
        arrived_at: float | None = None
        steps = int(c.max_duration / c.dt)
        for k in range(steps):
            gamma = self._allocate(self._wrench(x, target), failed, bounds)
            thrusts.append(gamma)
            x = self.model.rk4_step(x, gamma, c.dt)
            if not np.all(np.isfinite(x)):
                raise RolloutError("the guidance rollout diverged")
            close = (np.linalg.norm(x[0:3] - target[0:3]) < c.position_tol
                     and np.linalg.norm(x[6:12]) < c.speed_tol
                     and abs(wrap_angle(x[5] - target[5])) < math.radians(1.0))
            if close and arrived_at is None:
                arrived_at = (k + 1) * c.dt
            if arrived_at is not None and (k + 1) * c.dt >= arrived_at + c.hold_after:
                break
        if arrived_at is None:
            err = float(np.linalg.norm(x[0:3] - target[0:3]))
            raise RolloutError(f"the guidance did not reach the target within {c.max_duration:g} s "
                               f"(still {err:.2f} m away with thrusters {list(failed) or 'none'} failed)")
        # Knots at the start of each step; linear between them (what the vehicle plays back).
        knots = np.vstack(thrusts)
        times = np.arange(knots.shape[0], dtype=float) * c.dt
        draft = Plan(knot_times=times, knot_thrusts=knots, criterion="manual", x0=x0, xT=target,
                     failed=failed, params_sha256=self.params.sha256, thrust_bounds=bounds)
        t_pred, states = self.model.simulate(x0, draft.thrust_at, draft.duration, 0.05)
        final_error = float(np.linalg.norm(states[-1] - target))
        if final_error > c.accept_error:
            raise RolloutError(f"the open-loop replay of the rollout ends {final_error:.3f} from the target "
                               f"(limit {c.accept_error})")
        dt = np.diff(t_pred)
        amps = np.array([self.params.current(draft.thrust_at(float(t))).sum() for t in t_pred])
        consumption = float(np.sum(0.5 * (amps[1:] + amps[:-1]) * dt))
        plan = Plan(knot_times=times, knot_thrusts=knots, criterion="manual", x0=x0, xT=target,
                    failed=failed, params_sha256=self.params.sha256, thrust_bounds=bounds,
                    predicted_consumption=consumption,
                    predicted_final_error=final_error, predicted_times=t_pred, predicted_states=states,
                    note=note or "guidance rollout (ground_station.mission.rollout)")
        validate_plan(plan, self.params)
        return plan
