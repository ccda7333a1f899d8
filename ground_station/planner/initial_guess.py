"""Initial guesses: smooth state paths with thrust from inverse dynamics, and grid refinement.

One strategy for every case:
- a *path guess* joins χ0 and χT by cubic Hermite curves in the pose (x, y, z, φ, θ, ψ) that
  match the initial and final velocities (so a start not at rest is handled), optionally with a
  smooth attitude/position excursion (the "start" of a multi-start); body velocities follow from
  the kinematics, and thrust from inverse dynamics (the wrench the path needs, allocated to the
  thrusters that work by bounded least squares);
- a *refinement* carries a solution from a coarse grid to a fine one (states interpolated in
  normalised time, thrust sampled piecewise constant, the step scaled).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import lsq_linear

from odin_fc.model import N_STATES, N_THRUSTERS, VehicleModel, VehicleParams
from odin_fc.model.frames import euler_rate_matrix, rotation

NX, NU = N_STATES, N_THRUSTERS


def pose_rate(x: np.ndarray) -> np.ndarray:
    """η̇ (6,) of a state."""
    r = rotation(*x[3:6])
    return np.concatenate([r @ x[6:9], euler_rate_matrix(x[3], x[4]) @ x[9:12]])


def estimate_duration(x0: np.ndarray, xT: np.ndarray) -> float:
    """A rough duration scale for a manoeuvre (only used to start the search)."""
    dist = float(np.linalg.norm(xT[:3] - x0[:3]))
    turn = float(np.linalg.norm(xT[3:6] - x0[3:6]))
    return max(4.0, 2.7 * dist + 3.0 * turn)


@dataclass(frozen=True)
class Start:
    """One start of a multi-start: duration factor and a smooth excursion of the pose."""

    duration_factor: float
    excursion: np.ndarray  # (6,) amplitude of a sin(πτ) bump on x, y, z, φ, θ, ψ


def starts(count: int, seed: int = 20080) -> list[Start]:
    """Deterministic list of starts; the first is the plain path."""
    rng = np.random.default_rng(seed)
    out = [Start(1.0, np.zeros(6))]
    for _ in range(count - 1):
        exc = np.concatenate([rng.uniform(-1.0, 1.0, 3), rng.uniform(-0.6, 0.6, 3)])
        out.append(Start(float(rng.uniform(0.8, 1.3)), exc))
    return out


def path_guess(x0: np.ndarray, xT: np.ndarray, duration: float, n: int,
               start: Start | None = None) -> np.ndarray:
    """States (n+1, 12) along a smooth path from x0 to xT over ``duration``."""
    tau = np.linspace(0.0, 1.0, n + 1)
    h00 = 2 * tau**3 - 3 * tau**2 + 1
    h10 = tau**3 - 2 * tau**2 + tau
    h01 = -2 * tau**3 + 3 * tau**2
    h11 = tau**3 - tau**2
    d00 = (6 * tau**2 - 6 * tau) / duration
    d10 = (3 * tau**2 - 4 * tau + 1) / duration
    d01 = (-6 * tau**2 + 6 * tau) / duration
    d11 = (3 * tau**2 - 2 * tau) / duration
    e0, eT = x0[:6], xT[:6]
    r0, rT = pose_rate(x0) * duration, pose_rate(xT) * duration
    eta = np.outer(h00, e0) + np.outer(h10, r0) + np.outer(h01, eT) + np.outer(h11, rT)
    deta = np.outer(d00, e0) + np.outer(d10, r0) + np.outer(d01, eT) + np.outer(d11, rT)
    if start is not None and np.any(start.excursion):
        # sin²(πτ) bump: zero value and slope at both ends, so boundary conditions stay exact.
        bump = np.sin(np.pi * tau) ** 2
        dbump = 2 * np.pi * np.sin(np.pi * tau) * np.cos(np.pi * tau) / duration
        eta = eta + np.outer(bump, start.excursion)
        deta = deta + np.outer(dbump, start.excursion)
    states = np.zeros((n + 1, NX))
    states[:, :6] = eta
    for i in range(n + 1):
        phi, theta, psi = eta[i, 3:6]
        theta = float(np.clip(theta, -1.3, 1.3))
        states[i, 6:9] = rotation(phi, theta, psi).T @ deta[i, :3]
        states[i, 9:12] = np.linalg.solve(euler_rate_matrix(phi, theta), deta[i, 3:6])
    states[0], states[-1] = x0, xT
    return states


def inverse_dynamics_thrust(model: VehicleModel, states: np.ndarray, duration: float,
                            lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Thrust (n, 8) per interval that best gives the path's accelerations (bounded least squares)."""
    params: VehicleParams = model.params
    n = states.shape[0] - 1
    h = duration / n
    inertia = np.concatenate([params.mass_matrix_diag, params.inertia_diag])
    active = hi > lo
    out = np.zeros((n, NU))
    out[:, ~active] = lo[~active]  # pinned: dead (0 N) or stuck (its thrust, which the others must cancel)
    pinned = np.asarray(params.tcm)[:, ~active] @ lo[~active]
    tcm = np.asarray(params.tcm)[:, active]
    for k in range(n):
        xm = 0.5 * (states[k] + states[k + 1])
        accel = (states[k + 1, 6:] - states[k, 6:]) / h
        free = model.derivative(xm, np.zeros(NU))[6:]
        wrench = inertia * (accel - free) - pinned
        res = lsq_linear(tcm, wrench, bounds=(lo[active], hi[active]), method="bvls")
        out[k, active] = res.x
    return out


def resample_states(states: np.ndarray, n_new: int) -> np.ndarray:
    """States on a grid of n_new intervals, linear in normalised time."""
    s_old = np.linspace(0.0, 1.0, states.shape[0])
    s_new = np.linspace(0.0, 1.0, n_new + 1)
    return np.stack([np.interp(s_new, s_old, states[:, i]) for i in range(states.shape[1])], axis=1)


def resample_controls(controls: np.ndarray, n_new: int) -> np.ndarray:
    """Piecewise-constant controls (n, m) on n_new intervals (value at each new midpoint)."""
    n_old = controls.shape[0]
    mid = (np.arange(n_new) + 0.5) / n_new
    return controls[np.minimum((mid * n_old).astype(int), n_old - 1)]
