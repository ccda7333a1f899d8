"""Stage 2: the state estimator, an extended Kalman filter (filterpy) around the one vehicle model.

- **Predict**: the process model is the vehicle model (odin_fc.model) integrated with RK4 over one
  tick, driven by the thrust the flight controller commanded for that tick. filterpy's
  ``ExtendedKalmanFilter.predict()`` is linear (x = F·x), so the filter's ``x`` and ``P`` are set
  here instead: x⁺ = RK4(x, γ, h), P⁺ = F P Fᵀ + Q with F the step's Jacobian.
- **Update**: one ``ExtendedKalmanFilter.update`` per tick with whatever arrived: depth
  (pressure sensor) → z, attitude reference → (φ, θ, ψ), gyro → (p, q, r), accelerometer → the
  model's specific force (which ties the filter to u, v, w and to the commanded thrust). Angle
  residuals are wrapped to [−π, π), and so is the yaw state.
- **The water surface** is a floor at z = 0 (the model alone would let a buoyant vehicle rise on).
- **Horizontal position** (x, y) has no onboard sensor: it is dead-reckoned from the model and
  velocity, its uncertainty grows without bound, and every estimate says so
  (``StateEstimate.horizontal_dead_reckoned``). The origin is where the filter started.

Why an EKF and not a UKF: with 12 states the UKF needs 25 model evaluations per tick plus
filterpy's per-sigma-point Python loops; the EKF needs one RK4 step and one Jacobian (it runs
every tick, and its cost is most of the flight controller's; docs/flight-controller.md).
"""

from __future__ import annotations

import logging
import math

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from odin_fc.estimator.model_functions import EstimatorModel
from odin_fc.ground_link import ParameterSource
from odin_fc.messages import SensorSample, StateEstimate
from odin_fc.model import VehicleModel
from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray

log = logging.getLogger(__name__)

IDX_Z = 2
IDX_ATT = (3, 4, 5)
IDX_RATE = (9, 10, 11)
#: Initial 1-sigma of the twelve states once the first depth and attitude readings arrived.
INITIAL_SIGMA = np.array([1e-3, 1e-3, 0.02, 0.02, 0.02, 0.02, 0.05, 0.05, 0.05, 0.02, 0.02, 0.02])
#: Longest step the predictor takes at once (s): a late tick is integrated in pieces.
MAX_STEP = 0.05


def wrap_angle(a: FloatArray | float) -> FloatArray:
    """Angle(s) wrapped to [−π, π)."""
    return np.asarray((np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi)


class StateEstimator:
    """EKF over the 12-state χ; feed it one :class:`SensorSample` and the applied thrust per tick."""

    def __init__(self, params: ParameterSource, model: VehicleModel | None = None) -> None:
        self.tunables = params
        self.model = EstimatorModel(model)
        self.ekf = ExtendedKalmanFilter(dim_x=N_STATES, dim_z=1)
        self.ekf.x = np.zeros(N_STATES)
        self.ekf.P = np.diag(INITIAL_SIGMA**2)
        self.initialized = False
        self.time: float | None = None
        self._gamma = np.zeros(N_THRUSTERS)
        self.updates = 0
        self.resets = 0  # re-initialisations after a divergence
        self._last_depth = -math.inf  # time of the last depth / attitude reading
        self._last_attitude = -math.inf
        self._layouts: dict[tuple[bool, bool, bool, bool], _Layout] = {}
        self._q_key: tuple[float, ...] = ()
        self._q = np.zeros((N_STATES, N_STATES))

    # --- inputs -------------------------------------------------------------------------------

    def set_thrust(self, gamma: FloatArray) -> None:
        """The thrust (8, N) commanded from now until the next tick: drives the next prediction."""
        self._gamma = np.array(gamma, dtype=float)

    def step(self, sample: SensorSample) -> StateEstimate | None:
        """Predict to ``sample.time`` and fuse the sample.

        None until depth and attitude have been seen, and again whenever either has been silent for
        more than SENSOR_TIMEOUT_S: dead reckoning alone is no estimate to fly closed loop on.
        """
        if sample.depth is not None:
            self._last_depth = sample.time
        if sample.attitude is not None:
            self._last_attitude = sample.time
        if not self.initialized:
            self._try_initialize(sample)
            return self.estimate() if self.initialized else None
        assert self.time is not None
        dt = sample.time - self.time
        if dt > 0:
            self._predict(dt)
        self.time = max(self.time, sample.time)
        self._update(sample)
        if not (np.all(np.isfinite(self.ekf.x)) and np.all(np.isfinite(self.ekf.P))):
            # Never fly on a diverged filter: start again from the next depth + attitude readings
            # (meanwhile there is no estimate, and closed-loop modes abort).
            log.error("estimator diverged at t=%.3f s (non-finite state); re-initialising", sample.time)
            self.initialized = False
            self.resets += 1
            return None
        timeout = self.tunables.get("SENSOR_TIMEOUT_S")
        if sample.time - self._last_depth > timeout or sample.time - self._last_attitude > timeout:
            return None
        return self.estimate()

    def estimate(self) -> StateEstimate | None:
        """The current estimate (a copy), or None before initialisation."""
        if not self.initialized or self.time is None:
            return None
        sigma = np.sqrt(np.maximum(np.diag(self.ekf.P), 0.0))
        return StateEstimate(self.time, np.array(self.ekf.x, dtype=float), sigma,
                             horizontal_dead_reckoned=True)

    def reset_horizontal(self, x: float = 0.0, y: float = 0.0) -> None:
        """Put the dead-reckoned horizontal position back to (x, y) (e.g. at a known start point)."""
        self.ekf.x[0], self.ekf.x[1] = x, y

    # --- filter -------------------------------------------------------------------------------

    def _try_initialize(self, s: SensorSample) -> None:
        if s.depth is None or s.attitude is None:
            return
        x = np.zeros(N_STATES)
        x[IDX_Z] = s.depth
        x[3:6] = s.attitude
        x[5] = float(wrap_angle(x[5]))
        if s.gyro is not None:
            x[9:12] = s.gyro
        self.ekf.x = x
        self.ekf.P = np.diag(INITIAL_SIGMA**2)
        self.time = s.time
        self.initialized = True
        log.info("estimator initialised at t=%.3f s: depth %.3f m, attitude %s rad",
                 s.time, s.depth, np.round(s.attitude, 4).tolist())

    def _process_noise(self, dt: float) -> FloatArray:
        g = self.tunables.get
        key = (dt, g("EKF_Q_POS"), g("EKF_Q_ANG"), g("EKF_Q_VEL"), g("EKF_Q_RATE"))
        if key != self._q_key:  # rebuilt only when a parameter (or the step) changes
            self._q_key = key
            self._q = np.diag(np.repeat(key[1:], 3) * dt)
        return self._q

    def _predict(self, dt: float) -> None:
        ekf = self.ekf
        n = max(1, math.ceil(dt / MAX_STEP - 1e-9))
        h = dt / n
        q = self._process_noise(h)
        x, p = ekf.x, ekf.P
        for _ in range(n):
            x, f = self.model.predict(x, self._gamma, h)
            p = f @ p @ f.T + q
            if x[2] < 0.0:
                _surface(x)
        x[5] = _wrap(x[5])
        ekf.x, ekf.P = x, p
        ekf.x_prior, ekf.P_prior = x, p  # filterpy bookkeeping; update() builds new arrays

    def _update(self, s: SensorSample) -> None:
        use_accel = s.accel is not None and self.tunables.get("EKF_USE_ACCEL") >= 0.5
        key = (s.depth is not None, s.attitude is not None, s.gyro is not None, use_accel)
        if not any(key):
            return
        layout = self._layouts.get(key)
        if layout is None:
            layout = self._layouts[key] = _Layout(key)
        r_mat = layout.noise(self.tunables)
        x = self.ekf.x
        z = layout.z
        i = 0
        if key[0]:
            z[0] = s.depth
            i = 1
        for value, on in ((s.attitude, key[1]), (s.gyro, key[2]), (s.accel, key[3])):
            if on:
                z[i:i + 3] = value
                i += 3
        hx = layout.hx
        n_lin = layout.n_linear
        hx[:n_lin] = x[layout.state_idx]
        h_mat = layout.h
        if use_accel:
            f_pred, jac = self.model.accel(x, self._gamma)
            hx[n_lin:] = f_pred
            h_mat[n_lin:] = jac
        mask = layout.angle_mask

        def residual(a: FloatArray, b: FloatArray) -> FloatArray:
            y = a - b
            y[mask] = wrap_angle(y[mask])
            return y

        self.ekf.update(z, lambda _x: h_mat, lambda _x: hx, R=r_mat, residual=residual)
        self.ekf.x[5] = _wrap(self.ekf.x[5])
        self.updates += 1


class _Layout:
    """Measurement vector layout for one combination of available sensors (cached)."""

    def __init__(self, key: tuple[bool, bool, bool, bool]) -> None:
        has_depth, has_att, has_gyro, has_accel = key
        idx: list[int] = []
        noise: list[str] = []
        angles: list[bool] = []
        if has_depth:
            idx.append(IDX_Z)
            noise.append("depth")
            angles.append(False)
        if has_att:
            idx.extend(IDX_ATT)
            noise.extend(["att"] * 3)
            angles.extend([True] * 3)
        if has_gyro:
            idx.extend(IDX_RATE)
            noise.extend(["gyro"] * 3)
            angles.extend([False] * 3)
        if has_accel:  # nonlinear rows: filled each tick from the model's Jacobian
            noise.extend(["accel"] * 3)
            angles.extend([False] * 3)
        self.state_idx = np.array(idx, dtype=int)
        self.n_linear = len(idx)
        # H: selector rows for the linear measurements; accelerometer rows refilled each tick.
        self.h = np.zeros((len(noise), N_STATES))
        self.h[np.arange(len(idx)), idx] = 1.0
        self.hx = np.zeros(len(noise))
        self.noise_keys = tuple(noise)
        self.angle_mask = np.array(angles)
        self.z = np.zeros(len(noise))  # measurement vector, refilled each tick
        self._r_key: tuple[float, ...] = ()
        self._r = np.zeros((0, 0))

    def noise(self, tunables: ParameterSource) -> FloatArray:
        """R for this layout from the EKF_R_* parameters (rebuilt only when one changes)."""
        g = tunables.get
        key = (g("EKF_R_DEPTH"), g("EKF_R_ATT"), g("EKF_R_GYRO"), g("EKF_R_ACCEL"))
        if key != self._r_key:
            self._r_key = key
            sigma = dict(zip(("depth", "att", "gyro", "accel"), key, strict=True))
            self._r = np.diag(np.array([sigma[k] for k in self.noise_keys]) ** 2)
        return self._r


def _surface(x: FloatArray) -> None:
    """The water surface, which the vehicle model does not know: a buoyant ODIN floats at z = 0.

    Clamp z and remove the upward (earth −z) part of the body velocity, as the simulator does;
    without it the filter, fed z ≈ 0 by the depth sensor, would carry a false climb rate.
    """
    phi, theta = float(x[3]), float(x[4])
    down = np.array([-math.sin(theta), math.sin(phi) * math.cos(theta), math.cos(phi) * math.cos(theta)])
    z_rate = float(down @ x[6:9])
    x[2] = 0.0
    if z_rate < 0.0:
        x[6:9] -= z_rate * down


def _wrap(a: float) -> float:
    return (float(a) + math.pi) % (2.0 * math.pi) - math.pi
