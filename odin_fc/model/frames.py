"""Frames of the ZYX Euler convention: R(φ, θ, ψ), the Euler-rate matrix, Rᵀk, angle wrapping,
the water surface and the plan frame — each rule of the vehicle's geometry written once.

The symbolic twin of :func:`rotation` is ``odin_fc.model.dynamics.rotation_matrix`` (CasADi, inside
the dynamics); ``tests/test_model.py`` checks that the two agree. Everything outside the CasADi
graph — controller, telemetry, planner guesses, rollout — uses these.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

from odin_fc.model.params import FloatArray


def _rotation_rows(cf: Any, sf: Any, ct: Any, st: Any, cp: Any, sp: Any) -> list[list[Any]]:
    """The entries of R = Rz(ψ) Ry(θ) Rx(φ) from the cosines and sines (floats or arrays)."""
    return [
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ]


def rotation(phi: float, theta: float, psi: float) -> FloatArray:
    """Body-to-earth rotation R = Rz(ψ) Ry(θ) Rx(φ), a 3×3 numpy matrix."""
    return np.array(_rotation_rows(math.cos(phi), math.sin(phi), math.cos(theta), math.sin(theta),
                                   math.cos(psi), math.sin(psi)))


def rotations(phi: FloatArray, theta: FloatArray, psi: FloatArray) -> FloatArray:
    """:func:`rotation` for n attitudes at once: an n×3×3 array."""
    rows = _rotation_rows(np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi))
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def euler_rate_matrix(phi: float, theta: float) -> FloatArray:
    """E(φ, θ) with (φ̇, θ̇, ψ̇) = E Ω for ZYX Euler angles (singular at θ = ±π/2)."""
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])


_TWO_PI = 2.0 * math.pi


def _is_symbolic(value: Any) -> bool:
    return isinstance(value, (ca.SX, ca.MX))


def wrap_angle(a: Any) -> Any:
    """Angle(s) wrapped to [−π, π): floats, numpy arrays, or CasADi SX/MX expressions.

    Numbers use Python's floored ``%`` (the same result as numpy's ``mod``); CasADi's ``fmod``
    truncates instead, so the symbolic form subtracts the floored multiple of 2π explicitly.
    """
    if _is_symbolic(a):
        return a - _TWO_PI * ca.floor((a + math.pi) / _TWO_PI)
    if isinstance(a, np.ndarray):
        return np.mod(a + math.pi, _TWO_PI) - math.pi
    return (a + math.pi) % _TWO_PI - math.pi


def down_in_body(phi: Any, theta: Any) -> tuple[Any, Any, Any]:
    """Rᵀk, the earth's down axis seen in the body frame (depends on roll φ and pitch θ only).

    Gravity in body axes is g·Rᵀk, buoyancy −ρgV·Rᵀk, the earth's vertical speed ż = (Rᵀk)·ν.
    Floats give floats (``math``), CasADi expressions give expressions; the caller stacks them.
    """
    sin: Callable[[Any], Any]
    cos: Callable[[Any], Any]
    if _is_symbolic(phi) or _is_symbolic(theta):
        sin, cos = ca.sin, ca.cos
    elif isinstance(phi, np.ndarray) or isinstance(theta, np.ndarray):
        sin, cos = np.sin, np.cos
    else:
        sin, cos = math.sin, math.cos
    ct = cos(theta)
    return -sin(theta), sin(phi) * ct, cos(phi) * ct


def surface_boundary(x: Any) -> Any:
    """The water surface at z = 0 applied to a CasADi state χ (12): the floor the model lacks.

    ODIN is positively buoyant; at rest it floats. When z ≤ 0 the depth is clamped to 0 and the
    upward (earth −z) part of the body velocity is removed: ν ← ν − min(0, (Rᵀk)·ν)·Rᵀk. Attitude
    and rotation stay free (no waves, no loss of buoyancy out of the water, no surface drag).
    The simulator applies it after every RK4 substep; the estimator after every prediction step.
    """
    down = ca.vertcat(*down_in_body(x[3], x[4]))
    nu = x[6:9]
    z_rate = ca.dot(down, nu)  # earth ż = k·(R ν) = (Rᵀk)·ν
    upward = ca.if_else(ca.logic_and(x[2] <= 0, z_rate < 0), z_rate, 0)
    return ca.vertcat(x[0:2], ca.fmax(x[2], 0), x[3:6], nu - upward * down, x[9:12])


def relative_state(start: FloatArray, now: FloatArray) -> FloatArray:
    """``now`` (12-state, earth frame) expressed in the plan frame anchored at ``start``.

    A plan's origin is the pose where playback starts: position rotated by −ψ₀ about the vertical
    and shifted to the start point; yaw ψ − ψ₀ (wrapped); roll, pitch and the body velocities are
    frame-independent. Used onboard (playback report, telemetry) and by the ground station.
    """
    start = np.asarray(start, dtype=float)
    now = np.asarray(now, dtype=float)
    c, s = math.cos(start[5]), math.sin(start[5])
    d = now[0:3] - start[0:3]
    out = now.copy()
    out[0] = c * d[0] + s * d[1]
    out[1] = -s * d[0] + c * d[1]
    out[2] = d[2]
    out[5] = wrap_angle(float(now[5] - start[5]))
    return out


def from_plan_frame(anchor: FloatArray, states: FloatArray) -> FloatArray:
    """Inverse of :func:`relative_state` for rows of ``states`` (12-state): from the plan frame
    anchored at ``anchor`` back to the outer (earth or mission) frame."""
    anchor = np.asarray(anchor, dtype=float)
    out = np.array(states, dtype=float, copy=True).reshape(-1, 12)
    c, s = math.cos(anchor[5]), math.sin(anchor[5])
    x, y = out[:, 0].copy(), out[:, 1].copy()
    out[:, 0] = anchor[0] + c * x - s * y
    out[:, 1] = anchor[1] + s * x + c * y
    out[:, 2] = anchor[2] + out[:, 2]
    out[:, 5] = np.angle(np.exp(1j * (out[:, 5] + anchor[5])))  # wrapped, row by row
    return out
