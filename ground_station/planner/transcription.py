"""Direct transcription of the full problem: RK2 (explicit midpoint) on N intervals.

Decision variables, interval by interval (k = 0..N-1), then the final state:

    w = [ x_k (12) | thrust_k (8, or 16 = γ⁻ and γ⁺) | h_k (1) ]_k , x_N (12)

with the paper's RK2 step as the constraint, γ_k constant over the interval:

    x_{k+1} = x_k + h_k · f(x_k + h_k/2 · f(x_k, γ_k), γ_k)

The step h_k is one variable per interval tied by h_{k+1} = h_k (a single T would be a dense
column in the KKT matrix); for min time h is free, for fixed-T problems its bounds pin it to
T/N (IPOPT then treats it as a parameter). Keeping the midpoint state as a variable instead
(one f per constraint, a sparser Hessian) was measured: the larger KKT system costs MUMPS more
than the cheaper Hessian saves once the block functions are compiled (docs/planner.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ground_station.planner.blocknlp import BlockNLP
from odin_fc.model import N_STATES, N_THRUSTERS, VehicleParams, dynamics_function

NX, NU = N_STATES, N_THRUSTERS

#: Bounds on the pitch angle keep the Euler-rate matrix (1/cos θ) away from its singularity.
PITCH_LIMIT = 1.4


@dataclass(frozen=True)
class Layout:
    """Where each quantity lives in the flat variable vector of the full transcription."""

    n: int
    split: bool  # thrust as γ⁻, γ⁺ (consumption criteria) instead of γ
    #: terminal ball instead of x_N = χT: 12 more variables (a copy of χT, pinned by bounds) and
    #: one constraint ‖x_N − χT‖² ≤ TERMINAL_RADIUS² (see :func:`full_problem`)
    relaxed: bool = False

    @property
    def nu(self) -> int:
        return 2 * NU if self.split else NU

    @property
    def block(self) -> int:
        return NX + self.nu + 1

    @property
    def size(self) -> int:
        return self.n * self.block + NX + (NX if self.relaxed else 0)

    def target(self) -> np.ndarray:
        """Indices of the pinned copy of χT (relaxed layouts only)."""
        if not self.relaxed:
            raise ValueError("only a relaxed layout has a target copy")
        return self.n * self.block + NX + np.arange(NX)

    def x(self, k: int | np.ndarray) -> np.ndarray:
        """Indices of state x_k (k may be an array): shape (..., 12)."""
        k = np.asarray(k)
        base = np.where(k < self.n, k * self.block, self.n * self.block)
        return base[..., None] + np.arange(NX)

    def u(self, k: int | np.ndarray) -> np.ndarray:
        return (np.asarray(k) * self.block + NX)[..., None] + np.arange(self.nu)

    def h(self, k: int | np.ndarray) -> np.ndarray:
        return np.asarray(k) * self.block + NX + self.nu

    def pack(self, states: np.ndarray, thrust: np.ndarray, h: float | np.ndarray) -> np.ndarray:
        """Flat vector from states (N+1, 12), thrust (N, 8) γ (split here if needed) and h."""
        w = np.zeros(self.size)
        k = np.arange(self.n)
        w[self.x(np.arange(self.n + 1))] = states
        thrust = np.asarray(thrust, dtype=float)
        if self.split and thrust.shape[1] == NU:
            thrust = np.hstack([np.minimum(thrust, 0.0), np.maximum(thrust, 0.0)])
        w[self.u(k)] = thrust
        w[self.h(k)] = h
        return w

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(states (N+1, 12), thrust γ (N, 8), h (N,)) from a flat vector."""
        w = np.asarray(w, dtype=float).ravel()
        k = np.arange(self.n)
        states = w[self.x(np.arange(self.n + 1))]
        u = w[self.u(k)]
        gamma = u[:, :NU] + u[:, NU:] if self.split else u
        return states, gamma, w[self.h(k)]


def rk2_defect(f: ca.Function, nu: int, split: bool):
    """Residual x_next − RK2(x, γ, h) of the local vector z = [x, thrust, h, x_next]."""
    def expr(z: ca.SX, _c: ca.SX) -> ca.SX:
        x = z[0:NX]
        u = z[NX:NX + nu]
        gamma = u[0:NU] + u[NU:2 * NU] if split else u
        h = z[NX + nu]
        x_next = z[NX + nu + 1:2 * NX + nu + 1]
        return x_next - x - h * f(x + 0.5 * h * f(x, gamma), gamma)
    return expr


#: Weight ε of the regularisation ε ∫ Σ (γ_i / 10 N)² dt added to every criterion. Singular
#: arcs make the fine-grid KKT systems nearly singular in the thrust directions and IPOPT then
#: creeps (150–250 iterations at N = 1000); this small convex term makes them regular. Its
#: value in the objective is ≈ 0.1 (s or A·s); plans report the true T and consumption.
REGULARISATION = 1e-3

#: Radius of the terminal ball of a relaxed problem, ‖x_N − χT‖ ≤ r (Euclidean, 12 components):
#: half of the planner's success tolerance (``api.FEASIBILITY_TOL`` = 0.1), so the plan still
#: passes the re-simulation check with room for the transcription's own integration error.
TERMINAL_RADIUS = 0.05
#: After a relaxed solve converges, the ball is shrunk through these radii (warm-started solves)
#: and the plan of the smallest radius that still converges is kept: as close to the exact
#: target as the search gets, and the relaxation's gain in the objective as small as it can be.
TERMINAL_RADII = (0.05, 0.02, 0.01, 0.005, 0.002, 0.001)


def thrust_regularisation(nu: int, split: bool, eps: float = REGULARISATION):
    """ε · h · Σ (γ/10)² of the local vector z = [thrust (nu), h]."""
    def expr(z: ca.SX, _c: ca.SX) -> ca.SX:
        u = z[0:nu]
        gamma = u[0:NU] + u[NU:2 * NU] if split else u
        return eps * z[nu] * ca.sumsqr(gamma / 10.0)
    return expr


@lru_cache(maxsize=16)
def full_problem(params: VehicleParams, n: int, criterion: str,
                 relaxed: bool = False) -> tuple[Layout, BlockNLP]:
    """The block NLP of the full problem; ``criterion`` is "time" or "consumption".

    ``relaxed``: the final state lies in a ball around χT instead of on it (one inequality, the
    last constraint row; :func:`g_bounds`). Used only when the exact target is locally
    infeasible (a weakly controllable mode, e.g. roll against pitch with two diagonal vertical
    thrusters left), so the plan reaches χT within the planner's success tolerance.
    """
    split = criterion == "consumption"
    lay = Layout(n, split, relaxed)
    nlp = BlockNLP(lay.size)
    f = dynamics_function(params)
    k = np.arange(n)
    idx = np.hstack([lay.x(k), lay.u(k), lay.h(k)[:, None], lay.x(k + 1)])
    nlp.add_constraints("rk2", rk2_defect(f, lay.nu, split), idx.shape[1], idx)
    if n > 1:
        kk = np.arange(n - 1)
        nlp.add_constraints("hlink", lambda z, c: z[1] - z[0], 2,
                            np.stack([lay.h(kk), lay.h(kk + 1)], axis=1))
    nlp.add_objective("reg", thrust_regularisation(lay.nu, split), lay.nu + 1,
                      np.hstack([lay.u(k), lay.h(k)[:, None]]))
    if criterion == "time":
        nlp.add_objective("time", lambda z, c: z[0], 1, lay.h(k)[:, None])
    else:
        a_neg = params.current_per_newton_negative
        a_pos = params.current_per_newton_positive

        def amps(z: ca.SX, _c: ca.SX) -> ca.SX:
            return z[2 * NU] * (-a_neg * ca.sum1(z[0:NU]) + a_pos * ca.sum1(z[NU:2 * NU]))

        nlp.add_objective("consumption", amps, 2 * NU + 1, np.hstack([lay.u(k), lay.h(k)[:, None]]))
    if relaxed:
        nlp.add_constraints("terminal", lambda z, c: ca.sumsqr(z[0:NX] - z[NX:2 * NX]), 2 * NX,
                            np.hstack([lay.x(n), lay.target()])[None, :])
    nlp.compile()
    return lay, nlp


def g_bounds(lay: Layout, n_g: int, radius: float = TERMINAL_RADIUS) -> tuple[np.ndarray, np.ndarray]:
    """Constraint bounds: every row an equality, except a relaxed layout's terminal ball (``radius``)."""
    lbg, ubg = np.zeros(n_g), np.zeros(n_g)
    if lay.relaxed:
        lbg[-1], ubg[-1] = -np.inf, radius ** 2
    return lbg, ubg


def thrust_box(lo: np.ndarray, hi: np.ndarray, split: bool) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of one thrust vector: [lo, hi], or for split thrust γ⁻ ∈ [lo, 0] and γ⁺ ∈ [0, hi].

    A box that excludes 0 (a thruster stuck at s ≠ 0: [s, s]) puts the whole thrust on its side:
    γ⁻ ∈ [min(lo, 0), min(hi, 0)], γ⁺ ∈ [max(lo, 0), max(hi, 0)].
    """
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if split:
        return (np.concatenate([np.minimum(lo, 0.0), np.maximum(lo, 0.0)]),
                np.concatenate([np.minimum(hi, 0.0), np.maximum(hi, 0.0)]))
    return lo, hi


def reduced_thrusters(full_lo: np.ndarray, full_hi: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mask of thrusters whose requested box [lo, hi] is narrower than the healthy one."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return (lo > np.asarray(full_lo, float)) | (hi < np.asarray(full_hi, float))


def homotopy_box(full_lo: np.ndarray, full_hi: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The thrust box ``scale`` of the way from the requested box back to the healthy one.

    1 = healthy, 0 = as requested. A failed thruster ([0, 0]) gets ``scale`` × its healthy range,
    a stuck or weakened one moves linearly from its healthy range to its requested one.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return lo + scale * (np.asarray(full_lo, float) - lo), hi + scale * (np.asarray(full_hi, float) - hi)


def bounds(lay: Layout, x0: np.ndarray, xT: np.ndarray, lo: np.ndarray, hi: np.ndarray,
           h_range: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Variable bounds: boundary states, thrust box (failed thrusters at 0), step size, pitch."""
    lbw = np.full(lay.size, -np.inf)
    ubw = np.full(lay.size, np.inf)
    k = np.arange(lay.n)
    lbw[lay.u(k)], ubw[lay.u(k)] = thrust_box(lo, hi, lay.split)
    lbw[lay.h(k)] = h_range[0]
    ubw[lay.h(k)] = h_range[1]
    pitch = lay.x(np.arange(lay.n + 1))[:, 4]
    lbw[pitch] = -PITCH_LIMIT
    ubw[pitch] = PITCH_LIMIT
    lbw[lay.x(0)] = ubw[lay.x(0)] = x0
    end = lay.target() if lay.relaxed else lay.x(lay.n)
    lbw[end] = ubw[end] = xT
    return lbw, ubw
