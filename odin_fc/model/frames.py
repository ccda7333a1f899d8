"""Frames of the ZYX Euler convention, numerically (numpy): R(φ, θ, ψ) and the Euler-rate matrix.

The symbolic twin of :func:`rotation` is ``odin_fc.model.dynamics.rotation_matrix`` (CasADi, inside
the dynamics); ``tests/test_model.py`` checks that the two agree. Everything outside the CasADi
graph — controller, telemetry, planner guesses, rollout — uses these.
"""

from __future__ import annotations

import math

import numpy as np

from odin_fc.model.params import FloatArray


def rotation(phi: float, theta: float, psi: float) -> FloatArray:
    """Body-to-earth rotation R = Rz(ψ) Ry(θ) Rx(φ), a 3×3 numpy matrix."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return np.array([
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ])


def euler_rate_matrix(phi: float, theta: float) -> FloatArray:
    """E(φ, θ) with (φ̇, θ̇, ψ̇) = E Ω for ZYX Euler angles (singular at θ = ±π/2)."""
    sf, cf = math.sin(phi), math.cos(phi)
    ct, tt = math.cos(theta), math.tan(theta)
    return np.array([[1.0, sf * tt, cf * tt], [0.0, cf, -sf], [0.0, sf / ct, cf / ct]])
