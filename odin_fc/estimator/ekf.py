"""Stage 2: the state estimator, an extended Kalman filter around the one vehicle model.

- **Predict**: the process model is the vehicle model (odin_fc.model) integrated with RK4 over one
  tick, driven by the thrust the flight controller commanded for that tick: x⁺ = RK4(x, γ, h),
  P⁺ = F P Fᵀ + Q with F the step's Jacobian. One CasADi call per step
  (:meth:`EstimatorModel.step`) gives x⁺ (with the water surface and the yaw wrapped), F, and the
  accelerometer model with its Jacobian at x⁺ for the update.
- **Update**: one Kalman update per tick with whatever arrived: depth
  (pressure sensor) → z, attitude reference → (φ, θ, ψ), gyro → (p, q, r), accelerometer → the
  model's specific force (which ties the filter to u, v, w and to the commanded thrust). Angle
  residuals are wrapped to [−π, π), and so is the yaw state. The update is filterpy's
  ``ExtendedKalmanFilter.update`` (K = P Hᵀ S⁻¹, Joseph-form covariance) written out in numpy
  (:class:`KalmanState`): filterpy's generic version cost more than the rest of the tick.
- **Innovation gate**: before the update, each sensor block's innovation y is tested by its
  Mahalanobis distance d² = yᵀ S⁻¹ y, S = H P Hᵀ + R the block's innovation covariance, against a
  chi-square limit (``EKF_GATE_CHI1`` for depth, ``EKF_GATE_CHI3`` for the 3-axis sensors). A block
  over the limit is left out of this tick's update and counted (``gate_rejections``); the channel is
  reported in ``StateEstimate.gated``. Depth or attitude refused for ``EKF_GATE_RST_S`` on end means
  the filter, not the sensor, is wrong: the filter is reset from the readings.
- **Always finite**: a state or covariance that is non-finite or absurd (speed beyond
  ``EKF_MAX_VEL``, rates beyond 2·``SNS_GYRO_MAX``, depth outside the SNS_DEPTH limits, a negative or
  huge variance), or any exception in the filter, resets it from the latest readings that passed the
  sensor checks, with an event (``drain_events``); :meth:`StateEstimator.step` never raises.
- **The water surface** is a floor at z = 0 (the model alone would let a buoyant vehicle rise on):
  ``odin_fc.model.frames.surface_boundary``, the simulator's own rule, after every prediction step.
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
from dataclasses import replace

import numpy as np
from scipy.linalg.lapack import dposv

from odin_fc.estimator.model_functions import EstimatorModel
from odin_fc.ground_link import ParameterSource
from odin_fc.messages import (
    EstimatorInnovation,
    SensorFault,
    SensorSample,
    SensorStatus,
    StateEstimate,
    VehicleEvent,
)
from odin_fc.model import VehicleModel
from odin_fc.model.frames import wrap_angle as _wrap_model
from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray

log = logging.getLogger(__name__)

IDX_Z = 2
IDX_ATT = (3, 4, 5)
IDX_RATE = (9, 10, 11)
#: Initial 1-sigma of the twelve states once the first depth and attitude readings arrived.
INITIAL_SIGMA = np.array([1e-3, 1e-3, 0.02, 0.02, 0.02, 0.02, 0.05, 0.05, 0.05, 0.02, 0.02, 0.02])
#: Longest step the predictor takes at once (s): a late tick is integrated in pieces.
MAX_STEP = 0.05
#: A state variance above this is absurd (x, y dead-reckoned for a day stay far below): reset.
MAX_VARIANCE = 1e6
#: The gated channels (SensorSample field names), in measurement-vector order.
GATED = ("depth", "attitude", "gyro", "accel")
MAV_SEVERITY_WARNING = 4


def wrap_angle(a: FloatArray | float) -> FloatArray:
    """Angle(s) wrapped to [−π, π), as an array (``odin_fc.model.frames.wrap_angle``)."""
    return np.asarray(_wrap_model(np.asarray(a, dtype=float)))


class KalmanState:
    """The filter's state x and covariance P, and the Kalman update (filterpy's, without its
    generality: one dense update, numpy only)."""

    def __init__(self) -> None:
        self.x = np.zeros(N_STATES)
        self.P = np.diag(INITIAL_SIGMA**2)
        self._eye = np.eye(N_STATES)

    def update(self, y: FloatArray, h_mat: FloatArray, r_mat: FloatArray,
               s_mat: FloatArray | None = None, pht: FloatArray | None = None) -> None:
        """Fuse the residual ``y`` = z − h(x) with Jacobian ``h_mat`` and noise ``r_mat``:
        x += K y, P = (I − KH) P (I − KH)ᵀ + K R Kᵀ with K = P Hᵀ S⁻¹, S = H P Hᵀ + R
        (``s_mat`` and ``pht`` when the caller has them already)."""
        p = self.P
        if pht is None:
            pht = p @ h_mat.T
        if s_mat is None:
            s_mat = h_mat @ pht + r_mat
        # K = P Hᵀ S⁻¹ = (S⁻¹ H P)ᵀ by Cholesky (S is symmetric positive definite: H P Hᵀ + R with
        # R > 0); LAPACK directly costs a third of numpy's inv. A non-definite S (a broken P) is
        # solved generally, and the sanity check that follows resets the filter if it must.
        _, kt, info = dposv(s_mat, pht.T)
        if info != 0:
            kt = np.linalg.solve(s_mat, pht.T)
        k = kt.T
        self.x = self.x + k @ y
        i_kh = self._eye - k @ h_mat
        self.P = i_kh @ p @ i_kh.T + k @ r_mat @ k.T


class StateEstimator:
    """EKF over the 12-state χ; feed it one :class:`SensorSample` and the applied thrust per tick."""

    def __init__(self, params: ParameterSource, model: VehicleModel | None = None) -> None:
        self.tunables = params
        self.model = EstimatorModel(model)
        self.ekf = KalmanState()
        self._accel_at: tuple[FloatArray, FloatArray] | None = None  # model accel at the current x
        self.initialized = False
        self.time: float | None = None
        self._gamma = np.zeros(N_THRUSTERS)
        self.updates = 0
        self.resets = 0  # re-initialisations after a divergence (or a long gate lock-out)
        self.gate_rejections = dict.fromkeys(GATED, 0)  # readings refused by the innovation gate
        self.last_reset_reason = ""
        self._gate_refused: dict[str, tuple[float, str]] = {}  # channel -> (time, reason) of the last
        self._gate_ok = dict.fromkeys(GATED, -math.inf)  # time each channel last passed the gate
        self._gated: tuple[SensorStatus, ...] = ()
        self._gated_key: tuple[tuple[str, int], ...] = ()
        self._latest: dict[str, tuple[float, FloatArray | float]] = {}  # checked readings, for resets
        self._events: list[VehicleEvent] = []
        self._last_depth = -math.inf  # time of the last depth / attitude reading
        self._last_attitude = -math.inf
        self._layouts: dict[tuple[bool, bool, bool, bool], _Layout] = {}
        self._q_key: tuple[float, ...] = ()
        self._q = np.zeros((N_STATES, N_STATES))
        self._accel_innovation: FloatArray | None = None
        self._innovation: EstimatorInnovation | None = None  # of the last step (None after a reset)

    # --- inputs -------------------------------------------------------------------------------

    def set_thrust(self, gamma: FloatArray) -> None:
        """The thrust (8, N) commanded from now until the next tick: drives the next prediction."""
        self._gamma = np.array(gamma, dtype=float)
        self._accel_at = None

    def shift(self, dx: FloatArray) -> None:
        """Add a correction to the state (a re-done dead reckoning: odin_fc.health.reckoning); the
        covariance is kept. Nothing before initialisation."""
        if not self.initialized:
            return
        self.ekf.x = self.ekf.x + np.asarray(dx, dtype=float)
        self._accel_at = None

    def step(self, sample: SensorSample) -> StateEstimate | None:
        """Predict to ``sample.time`` and fuse the sample (the readings the innovation gate passes).

        None until depth and attitude have been seen, and again whenever either has been silent for
        more than SENSOR_TIMEOUT_S: dead reckoning alone is no estimate to fly closed loop on.
        Never raises: a filter that fails or diverges is reset (see the module docstring).
        """
        for name in ("depth", "attitude", "gyro"):
            value = getattr(sample, name)
            if value is not None:
                self._latest[name] = (sample.time, value)
        if sample.depth is not None:
            self._last_depth = sample.time
        if sample.attitude is not None:
            self._last_attitude = sample.time
        if not self.initialized:
            self._try_initialize(sample)
            return self.estimate() if self.initialized else None
        assert self.time is not None
        try:
            dt = sample.time - self.time
            if dt > 0:
                self._predict(dt)
            self.time = max(self.time, sample.time)
            prior = self.ekf.x.copy()
            self._accel_innovation = None
            self._update(sample)
            problem = self._sanity()
            self._innovation = (EstimatorInnovation(sample.time, max(dt, 0.0), self.ekf.x - prior,
                                                    self._accel_innovation) if problem is None else None)
        except Exception as exc:  # a filter must never stop the control loop
            problem = f"filter error {exc!r}"
        if problem is None:
            problem = self._gate_lockout(sample.time)
        if problem is not None:
            self._reset(sample.time, problem)
            if not self.initialized:
                return None
        timeout = self.tunables.get("SENSOR_TIMEOUT_S")
        if sample.time - self._last_depth > timeout or sample.time - self._last_attitude > timeout:
            return None
        return self.estimate()

    def drain_events(self) -> list[VehicleEvent]:
        """Resets since the last call, as events for the operator."""
        out, self._events = self._events, []
        return out

    def estimate(self) -> StateEstimate | None:
        """The current estimate (a copy), or None before initialisation."""
        if not self.initialized or self.time is None:
            return None
        sigma = np.sqrt(np.maximum(np.diag(self.ekf.P), 0.0))
        inn = self._innovation
        inn = inn if inn is not None and inn.time == self.time else None
        return StateEstimate(self.time, np.array(self.ekf.x, dtype=float), sigma,
                             horizontal_dead_reckoned=True, gated=self.gated_status(self.time),
                             resets=self.resets, innovation=inn)

    # --- filter -------------------------------------------------------------------------------

    def _try_initialize(self, s: SensorSample) -> None:
        if s.depth is None or s.attitude is None or not _finite(s.depth, s.attitude, s.gyro):
            return  # (the sensor stage refuses non-finite readings; this is for direct callers)
        self._start(s.time, s.depth, s.attitude, s.gyro)
        log.info("estimator initialised at t=%.3f s: depth %.3f m, attitude %s rad",
                 s.time, s.depth, np.round(s.attitude, 4).tolist())

    def _start(self, t: float, depth: float, attitude: FloatArray, gyro: FloatArray | None,
               xy: tuple[float, float] = (0.0, 0.0)) -> None:
        x = np.zeros(N_STATES)
        x[0], x[1] = xy
        x[IDX_Z] = depth
        x[3:6] = attitude
        x[5] = float(wrap_angle(x[5]))
        if gyro is not None:
            x[9:12] = gyro
        self.ekf.x = x
        self.ekf.P = np.diag(INITIAL_SIGMA**2)
        self._accel_at = None
        self.time = t
        self.initialized = True
        self._gate_ok = dict.fromkeys(GATED, t)

    def _sanity(self) -> str | None:
        """Why the state or covariance cannot be right (None when it can)."""
        x, p = self.ekf.x, self.ekf.P
        if not math.isfinite(float(x.sum()) + float(p.sum())):  # a NaN or inf anywhere (or overflow)
            return "non-finite state or covariance"
        g = self.tunables.get
        v = x.tolist()
        z = v[IDX_Z]
        if not g("SNS_DEPTH_MIN") - 1.0 <= z <= g("SNS_DEPTH_MAX") + 1.0:
            return f"depth estimate {z:.4g} m outside the plausible range"
        speed = max(abs(v[6]), abs(v[7]), abs(v[8]))
        if speed > g("EKF_MAX_VEL"):
            return f"speed estimate {speed:.4g} m/s beyond EKF_MAX_VEL {g('EKF_MAX_VEL'):g} m/s"
        rate = max(abs(v[9]), abs(v[10]), abs(v[11]))
        if rate > 2.0 * g("SNS_GYRO_MAX"):
            return f"rate estimate {rate:.4g} rad/s beyond 2 x SNS_GYRO_MAX"
        var = p.diagonal().tolist()
        if min(var) < 0.0 or max(var) > MAX_VARIANCE:
            return f"covariance out of bounds (variances {min(var):.3g} .. {max(var):.3g})"
        return None

    def _gate_lockout(self, now: float) -> str | None:
        """A reason to reset when depth or attitude keep being refused by the gate."""
        limit = self.tunables.get("EKF_GATE_RST_S")
        for name in ("depth", "attitude"):
            refused = self._gate_refused.get(name)
            if refused is not None and refused[0] >= now - 1e-9 and now - self._gate_ok[name] > limit:
                return (f"{name} refused by the innovation gate for {now - self._gate_ok[name]:.2f} s "
                        f"(> EKF_GATE_RST_S {limit:g} s; last {refused[1]})")
        return None

    def _reset(self, now: float, reason: str) -> None:
        """Start the filter again from the latest checked depth, attitude (and gyro) readings."""
        self.resets += 1
        self.last_reset_reason = reason
        timeout = self.tunables.get("SENSOR_TIMEOUT_S")
        fresh = {k: v for k, (t, v) in self._latest.items() if now - t <= timeout and _finite(v)}
        x = self.ekf.x
        xy = (float(x[0]), float(x[1])) if np.all(np.isfinite(x[:2])) else (0.0, 0.0)
        if "depth" in fresh and "attitude" in fresh:
            gyro = fresh.get("gyro")
            self._start(now, float(fresh["depth"]),
                        np.asarray(fresh["attitude"], dtype=float),
                        None if gyro is None else np.asarray(gyro, dtype=float), xy)
            what = "reset from the latest depth and attitude readings"
        else:
            self.initialized = False
            what = "waiting for depth and attitude readings to start again"
        text = f"estimator reset #{self.resets} at t={now:.3f} s: {reason}; {what}"
        log.error("%s", text)
        self._events.append(VehicleEvent(now, MAV_SEVERITY_WARNING, text))

    def gated_status(self, now: float) -> tuple[SensorStatus, ...]:
        """Channels refused by the gate within SNS_UNHEALTHY_S (cached while nothing changes)."""
        hold = self.tunables.get("SNS_UNHEALTHY_S")
        key = tuple((n, self.gate_rejections[n]) for n, (t, _) in self._gate_refused.items()
                    if now - t <= hold)
        if key != self._gated_key:
            self._gated_key = key
            self._gated = tuple(
                SensorStatus(n, False, SensorFault.INNOVATION, self._gate_refused[n][1], count,
                             self._gate_refused[n][0]) for n, count in key)
        return self._gated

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
            x, f, acc, jac = self.model.step(x, self._gamma, h)
            p = f @ p @ f.T + q
        ekf.x, ekf.P = x, p
        self._accel_at = (acc, jac)

    def _update(self, s: SensorSample) -> None:
        use_accel = s.accel is not None and self.tunables.get("EKF_USE_ACCEL") >= 0.5
        key = (s.depth is not None, s.attitude is not None, s.gyro is not None, use_accel)
        if not any(key):
            return
        layout = self._layouts.get(key)
        if layout is None:
            layout = self._layouts[key] = _Layout(key)
        r_mat = layout.noise(self.tunables)
        ekf = self.ekf
        x = ekf.x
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
            if self._accel_at is None:  # no prediction since x last changed
                self._accel_at = self.model.accel(x, self._gamma)
            f_pred, jac = self._accel_at
            hx[n_lin:] = f_pred
            h_mat[n_lin:] = jac
        y = z - hx
        mask = layout.angle_mask
        y[mask] = _wrap_model(y[mask])
        pht = ekf.P @ h_mat.T
        s_mat = h_mat @ pht + r_mat
        refused = self._gate(s.time, layout, y, s_mat)
        if refused:
            # Fuse only what passed: the same update without the refused channels.
            self._update(replace(s, **dict.fromkeys(refused)))  # type: ignore[arg-type]
            return
        if use_accel:  # measured − predicted specific force, before the update (fault detection)
            self._accel_innovation = y[n_lin:].copy()
        ekf.update(y, h_mat, r_mat, s_mat, pht)
        ekf.x[5] = _wrap(ekf.x[5])
        self._accel_at = None
        self.updates += 1

    def _gate(self, now: float, layout: _Layout, y: FloatArray, s_mat: FloatArray) -> list[str]:
        """Channels whose innovation block fails the chi-square gate (Mahalanobis distance).

        Per block b: d² = y_bᵀ S_bb⁻¹ y_b with S = H P Hᵀ + R the innovation covariance.
        """
        g = self.tunables.get
        d2: list[float] = []
        if layout.has_depth:
            d2.append(float(y[0] * y[0] / s_mat[0, 0]))
        rows3 = layout.rows3
        if rows3.size:
            s3 = s_mat.ravel()[layout.flat3].tolist()  # the 3x3 diagonal blocks of S, one gather
            d2.extend(_mahalanobis3(b, yb) for b, yb in zip(s3, y[rows3].tolist(), strict=True))
        chi1, chi3 = g("EKF_GATE_CHI1"), g("EKF_GATE_CHI3")
        refused: list[str] = []
        for name, value in zip(layout.block_names, d2, strict=True):
            limit = chi1 if name == "depth" else chi3
            if value <= limit:  # False for NaN too
                self._gate_ok[name] = now
                continue
            refused.append(name)
            self.gate_rejections[name] += 1
            which = "EKF_GATE_CHI1" if name == "depth" else "EKF_GATE_CHI3"
            self._gate_refused[name] = (now, f"innovation d^2 = {value:.4g} > {which} {limit:g}")
        return refused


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
        # Gate blocks: depth is row 0 when present; each 3-axis sensor is three consecutive rows.
        self.has_depth = has_depth
        self.block_names = [n for n, on in (("depth", has_depth), ("attitude", has_att), ("gyro", has_gyro),
                                            ("accel", has_accel)) if on]
        first = 1 if has_depth else 0
        self.rows3 = np.array([[first + 3 * k + j for j in range(3)]
                               for k in range(len(self.block_names) - first)], dtype=int).reshape(-1, 3)
        n_rows = len(noise)
        self.flat3 = self.rows3[:, :, None] * n_rows + self.rows3[:, None, :]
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


def _finite(*values: FloatArray | float | None) -> bool:
    """True when every given value (scalars, arrays; None is skipped) is finite."""
    return all(v is None or bool(np.all(np.isfinite(v))) for v in values)


def _mahalanobis3(s: list[list[float]], y: list[float]) -> float:
    """yᵀ S⁻¹ y for a symmetric 3x3 S, by its adjugate (plain floats: numpy's solve costs ~9 µs here).

    NaN when S is singular or not finite, which the gate refuses.
    """
    (a, b, c), (_, e, f), (_, _, i) = s
    # Cofactors of the symmetric matrix [[a b c] [b e f] [c f i]].
    c00, c01, c02 = e * i - f * f, c * f - b * i, b * f - c * e
    c11, c12, c22 = a * i - c * c, b * c - a * f, a * e - b * b
    det = a * c00 + b * c01 + c * c02
    y0, y1, y2 = y
    q = (c00 * y0 * y0 + c11 * y1 * y1 + c22 * y2 * y2
         + 2.0 * (c01 * y0 * y1 + c02 * y0 * y2 + c12 * y1 * y2))
    return q / det if det > 0.0 else math.nan


def _wrap(a: float) -> float:
    return float(_wrap_model(float(a)))
