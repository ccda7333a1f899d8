"""STPP_p: p switching times, p+1 constant-thrust arcs joined by linear junctions of fixed length δ.

Decision variables: the states at the nodes of a :class:`StppGrid`, the arc levels γ⁽ʲ⁾ (split
into γ⁻ and γ⁺ for the consumption criterion) and the arc durations ξ_j ≥ 0, with
Σ ξ_j + p·δ = T. Arc j has ``arc_nodes`` intervals of ξ_j / arc_nodes, each junction
``junction_nodes`` intervals of δ / junction_nodes; each interval is integrated with
``substeps`` explicit steps (RK2 or RK4) inside its constraint, the thrust interpolated linearly
in time inside a junction.

Two grids are used (the NLP code is the same):

- :data:`REFERENCE_GRID`, the paper's transcription: an RK2 step per interval, 60 intervals an
  arc. Every node state is a variable, so each arc's level and duration touch ~60 constraints:
  dense columns, ~40 ms an IPOPT iteration for p = 2, and now and then a start that stalls
  (in MUMPS; the last resort bounds that: ``solver.FAR_START_OPTIONS``).
- :func:`replan_grid`, multiple shooting: few intervals an arc, each integrated with 4 RK4
  steps. A few hundred variables, a fast and robust solve: what the in-mission replanner uses.
  RK4 at h ≤ :data:`MAX_SUBSTEP` is more accurate than the reference RK2 grid; both are checked
  by the same independent fine re-simulation.

Consumption: an arc costs ξ_j Σ Amps(γ⁽ʲ⁾) exactly. A junction is costed in the NLP as the ramp of
the split parts, δ/2 Σ (Amps(γ⁽ʲ⁾) + Amps(γ⁽ʲ⁺¹⁾)): exact unless a thruster changes sign inside
the junction, where it is an upper bound (smooth, so IPOPT sees no kink at zero). The plan's
reported consumption is always the exact integral of the executed piecewise-linear thrust.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import lru_cache, partial
from typing import Any

import casadi as ca
import numpy as np

from ground_station.planner import initial_guess as ig
from ground_station.planner import verify
from ground_station.planner.blocknlp import BlockNLP
from ground_station.planner.errors import NoConvergenceError, PlanningError
from ground_station.planner.full import HOMOTOPY, workers
from ground_station.planner.multistart import choose
from ground_station.planner.solver import (
    COARSE_MAX_ITER,
    FAR_START_OPTIONS,
    IpoptOptions,
    Progress,
    SolveOutcome,
    Solver,
)
from ground_station.planner.transcription import (
    PITCH_LIMIT,
    TERMINAL_RADII,
    TERMINAL_RADIUS,
    homotopy_box,
    reduced_thrusters,
    thrust_box,
    thrust_regularisation,
)
from ground_station.planner.types import PlanRequest, Solution
from odin_fc.model import N_STATES, N_THRUSTERS, VehicleModel, VehicleParams, dynamics_function

NX, NU = N_STATES, N_THRUSTERS
N_STARTS = 4
#: Starts per batch of a multi-start with ``agree_stop`` (fixed: independent of the workers).
BATCH = 2
#: Default ``agree_stop`` of the reference-grid STPP: 0, every start runs. (2, stopping once the
#: first two starts agree, lost optima: STPP_2 {2} at cT 2.5 ended at 169.04 A·s because starts 1
#: and 2 agree on it, while starts 3 and 4 reach 164.42; docs/planner.md.) ``PlanRequest.agree_stop``
#: still asks for the early stop.
AGREE_STOP = 0
T_MAX = 600.0
#: Longest integration step of a shooting grid (s): RK4 on ODIN's dynamics is accurate and
#: stable well beyond it (fastest eigenvalues ≈ −5 s⁻¹ at mission speeds).
MAX_SUBSTEP = 0.35
#: Node bounds of a shooting grid on |body velocity| (m/s) and |body rate| (rad/s): far above
#: what ODIN reaches under its thrust limits (min-time plans peak at 0.33 m/s and 1 rad/s), they
#: keep a wild iterate inside the RK4 stability region (cubic drag stiffens the dynamics fast).
SHOOTING_SPEED_LIMIT = 0.6
SHOOTING_RATE_LIMIT = 1.2
#: Fractions s of the continuation in T from STPP_p's minimum time T_min to a request's T
#: (:func:`from_min_time`): warm-started solves at T_min + s (T − T_min).
TIME_HOMOTOPY = (0.1, 0.3, 0.6, 1.0)
#: Seeded starts, in all, of the last resort's widened search (:func:`from_min_time`): when STPP_p's
#: minimum time from the request's starts is longer than T (the request would fail), the relaxed
#: min-time search goes on with the next seeded starts up to this count (the first ones are not run
#: again). Measured on the three triple failures that fail (docs/planner.md, session 8): 40 seeded
#: starts find nothing below the best of the first 16.
WIDE_STARTS = 16


@dataclass(frozen=True)
class StppGrid:
    """How STPP arcs and junctions are discretised (see the module doc)."""

    arc_nodes: int = 60
    junction_nodes: int = 8
    substeps: int = 1
    method: str = "rk2"  # or "rk4"
    banded: bool = False  # per-interval copies of levels and durations (StppLayout)
    #: the final state in a ball around χT (``transcription.TERMINAL_RADIUS``) instead of on it:
    #: a fallback when the exact target is locally infeasible (see :func:`solve_request`)
    relaxed: bool = False

    @property
    def shooting(self) -> bool:
        """True for multiple-shooting grids (several steps an interval)."""
        return not (self.method == "rk2" and self.substeps == 1)

    @property
    def max_arc(self) -> float:
        """Longest arc allowed (s): T_MAX on the reference grid, else MAX_SUBSTEP per step."""
        return MAX_SUBSTEP * self.arc_nodes * self.substeps if self.shooting else T_MAX


#: The paper's transcription (one RK2 step per interval), used for ``odin-gs plan stpp``.
REFERENCE_GRID = StppGrid()


def replan_grid(longest_arc: float, junction: float, substeps: int = 1) -> StppGrid:
    """An RK4 shooting grid whose arcs may last up to ``longest_arc`` s, every step ≤ MAX_SUBSTEP."""
    nodes = max(2, int(np.ceil(longest_arc / (MAX_SUBSTEP * substeps))))
    junction_nodes = max(1, int(np.ceil(junction / (MAX_SUBSTEP * substeps))))
    return StppGrid(arc_nodes=nodes, junction_nodes=junction_nodes, substeps=substeps, method="rk4")


class StppLayout:
    """Indices of states, arc levels and durations in the STPP variable vector.

    Each interval's constraint reads "its" level and duration through ``copy_level(k)``,
    ``copy_xi(k)`` (and a junction's next level through ``copy_next(k)``). Plain layout
    (``grid.banded`` False): those are the p+1 levels and durations themselves, after the node
    states, so each touches ~60 constraints (dense KKT columns). Banded layout: every interval
    carries its own copy, an arc interval [x_k | γ_k | ξ_k] and a junction interval
    [x_k | γ_a | γ_b], tied to its neighbours by equality links (:meth:`links`), so every
    constraint touches only interval k and node k+1. The *master* copy (an arc's first interval)
    carries the bounds, the objective and the total-duration constraint. Measured (docs/planner.md):
    the banded KKT system is 2.5× larger and MUMPS takes longer on it, so the plain layout is the
    default.
    """

    def __init__(self, p: int, split: bool, grid: StppGrid = REFERENCE_GRID) -> None:
        self.p, self.split, self.grid = p, split, grid
        self.nu = 2 * NU if split else NU
        a, jn = grid.arc_nodes, grid.junction_nodes
        self.n_steps = (p + 1) * a + p * jn
        self.n_nodes = self.n_steps + 1
        # the intervals of each arc and each junction, in time order
        self.arc_steps: list[np.ndarray] = []
        self.junction_steps: list[np.ndarray] = []
        self._arc_of = np.zeros(self.n_steps, dtype=np.int64)  # arc (or junction) number of each step
        is_arc = np.zeros(self.n_steps, dtype=bool)
        k = 0
        for j in range(p + 1):
            self.arc_steps.append(np.arange(k, k + a))
            is_arc[k:k + a] = True
            self._arc_of[k:k + a] = j
            k += a
            if j < p:
                self.junction_steps.append(np.arange(k, k + jn))
                self._arc_of[k:k + jn] = j
                k += jn
        self._first = np.array([ks[0] for ks in self.arc_steps])
        if grid.banded:
            block = np.where(is_arc, NX + self.nu + 1, NX + 2 * self.nu)
        else:
            block = np.full(self.n_steps, NX)
        self.offset = np.concatenate([[0], np.cumsum(block)]).astype(np.int64)
        self._tail = int(self.offset[-1]) + NX  # plain layout: levels, then durations, from here
        self.size = self._tail if grid.banded else self._tail + (p + 1) * (self.nu + 1)
        if grid.relaxed:
            self._target = self.size
            self.size += NX  # a copy of χT, pinned by bounds

    def target(self) -> np.ndarray:
        """Indices of the pinned copy of χT (relaxed grids only)."""
        return self._target + np.arange(NX)

    def x(self, k) -> np.ndarray:
        return self.offset[np.asarray(k)][..., None] + np.arange(NX)

    def level(self, j) -> np.ndarray:
        """Arc j's level (its master copy)."""
        if self.grid.banded:
            return self.copy_level(self._first[np.asarray(j)])
        return (self._tail + np.asarray(j) * self.nu)[..., None] + np.arange(self.nu)

    def xi(self, j) -> np.ndarray:
        """Arc j's duration (its master copy)."""
        if self.grid.banded:
            return self.copy_xi(self._first[np.asarray(j)])
        return self._tail + (self.p + 1) * self.nu + np.asarray(j)

    def copy_level(self, k) -> np.ndarray:
        """The level that interval k reads (a junction interval: the level before it)."""
        if not self.grid.banded:
            return self.level(self._arc_of[np.asarray(k)])
        return (self.offset[np.asarray(k)] + NX)[..., None] + np.arange(self.nu)

    def copy_xi(self, k) -> np.ndarray:
        """The duration that arc interval k reads."""
        if not self.grid.banded:
            return self.xi(self._arc_of[np.asarray(k)])
        return self.offset[np.asarray(k)] + NX + self.nu

    def copy_next(self, k) -> np.ndarray:
        """The level after junction interval k."""
        if not self.grid.banded:
            return self.level(self._arc_of[np.asarray(k)] + 1)
        return (self.offset[np.asarray(k)] + NX + self.nu)[..., None] + np.arange(self.nu)

    def links(self) -> tuple[np.ndarray, np.ndarray]:
        """Index pairs (M, 2·nu) of level copies and (M, 2) of duration copies that must be equal."""
        if not self.grid.banded:
            return np.zeros((0, 2 * self.nu), dtype=np.int64), np.zeros((0, 2), dtype=np.int64)
        lv, du = [], []
        for j, ks in enumerate(self.arc_steps):
            lv.append(np.hstack([self.copy_level(ks[:-1]), self.copy_level(ks[1:])]))
            du.append(np.stack([self.copy_xi(ks[:-1]), self.copy_xi(ks[1:])], axis=1))
            if j < self.p:
                js, nxt = self.junction_steps[j], self.arc_steps[j + 1]
                lv.append(np.hstack([self.copy_level(ks[-1:]), self.copy_level(js[:1])]))
                lv.append(np.hstack([self.copy_level(js[:-1]), self.copy_level(js[1:])]))
                lv.append(np.hstack([self.copy_next(js[:-1]), self.copy_next(js[1:])]))
                lv.append(np.hstack([self.copy_next(js[-1:]), self.copy_level(nxt[:1])]))
        return np.vstack(lv), np.vstack(du)

    def fill(self, w: np.ndarray, levels: np.ndarray, xi: np.ndarray) -> None:
        """Write levels (p+1, nu, split if needed) and durations (p+1,) into every copy of ``w``."""
        for j, ks in enumerate(self.arc_steps):
            w[self.copy_level(ks)] = levels[j]
            w[self.copy_xi(ks)] = xi[j]
            if j < self.p:
                js = self.junction_steps[j]
                w[self.copy_level(js)] = levels[j]
                w[self.copy_next(js)] = levels[j + 1]

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(node states, levels γ (p+1, 8), durations ξ (p+1,)) from the master copies."""
        w = np.asarray(w, dtype=float).ravel()
        states = w[self.x(np.arange(self.n_nodes))]
        lv = w[self.level(np.arange(self.p + 1))]
        gamma = lv[:, :NU] + lv[:, NU:] if self.split else lv
        return states, gamma, w[self.xi(np.arange(self.p + 1))]

    def node_times(self, xi: np.ndarray, junction: float) -> np.ndarray:
        steps = np.empty(self.n_steps)
        for j, ks in enumerate(self.arc_steps):
            steps[ks] = xi[j] / self.grid.arc_nodes
        for ks in self.junction_steps:
            steps[ks] = junction / self.grid.junction_nodes
        return np.concatenate([[0.0], np.cumsum(steps)])


def _gamma(u: ca.SX, split: bool) -> ca.SX:
    return u[0:NU] + u[NU:2 * NU] if split else u


def _integrate(f: ca.Function, grid: StppGrid, x: ca.SX, thrust, h) -> ca.SX:
    """``grid.substeps`` explicit steps of h; ``thrust(s)`` is the thrust at fraction s of the interval."""
    n = grid.substeps
    for i in range(n):
        def at(frac: float, i: int = i) -> ca.SX:
            return thrust((i + frac) / n)
        if grid.method == "rk2":
            x = x + h * f(x + 0.5 * h * f(x, at(0.0)), at(0.5))
        else:
            k1 = f(x, at(0.0))
            k2 = f(x + 0.5 * h * k1, at(0.5))
            k3 = f(x + 0.5 * h * k2, at(0.5))
            k4 = f(x + h * k3, at(1.0))
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@lru_cache(maxsize=16)
def stpp_problem(params: VehicleParams, p: int, junction: float, criterion: str,
                 grid: StppGrid = REFERENCE_GRID) -> tuple[StppLayout, BlockNLP]:
    split = criterion == "consumption"
    lay = StppLayout(p, split, grid)
    nu = lay.nu
    nlp = BlockNLP(lay.size)
    f = dynamics_function(params)

    def arc_expr(z: ca.SX, c: ca.SX) -> ca.SX:
        x, u, xi, xn = z[0:NX], z[NX:NX + nu], z[NX + nu], z[NX + nu + 1:2 * NX + nu + 1]
        g = _gamma(u, split)
        # c[0] = 1 / (steps an arc), a constant rather than a literal: the compiled library
        # then serves every node count (one compilation per vehicle, criterion and method)
        return xn - _integrate(f, grid, x, lambda _s: g, xi * c[0])

    rows = []
    for j, ks in enumerate(lay.arc_steps):
        jj = np.full(ks.size, j)
        rows.append(np.hstack([lay.x(ks), lay.copy_level(ks), lay.copy_xi(ks)[:, None], lay.x(ks + 1)]))
    arc_idx = np.vstack(rows)
    arc_const = np.full((1, arc_idx.shape[0]), 1.0 / (grid.arc_nodes * grid.substeps))
    nlp.add_constraints("arc", arc_expr, arc_idx.shape[1], arc_idx, arc_const)

    n_j = grid.junction_nodes
    h_j = junction / (n_j * grid.substeps)
    if p > 0:
        def junction_expr(z: ca.SX, c: ca.SX) -> ca.SX:
            x = z[0:NX]
            ga = _gamma(z[NX:NX + nu], split)
            gb = _gamma(z[NX + nu:NX + 2 * nu], split)
            xn = z[NX + 2 * nu:2 * NX + 2 * nu]

            def thrust(s: float) -> ca.SX:
                frac = c[0] + s / n_j  # c[0]: fraction of the junction where the interval starts
                return (1 - frac) * ga + frac * gb
            return xn - _integrate(f, grid, x, thrust, h_j)

        rows, consts = [], []
        for j, ks in enumerate(lay.junction_steps):
            jj = np.full(ks.size, j)
            rows.append(np.hstack([lay.x(ks), lay.copy_level(ks), lay.copy_next(ks), lay.x(ks + 1)]))
            consts.append((np.arange(n_j) / n_j)[None, :])
        j_idx = np.vstack(rows)
        nlp.add_constraints("junction", junction_expr, j_idx.shape[1], j_idx, np.hstack(consts))

    level_links, xi_links = lay.links()
    if grid.banded:
        nlp.add_constraints("link_level", lambda z, c: z[nu:2 * nu] - z[0:nu], 2 * nu, level_links)
        nlp.add_constraints("link_xi", lambda z, c: z[1] - z[0], 2, xi_links)
    if grid.relaxed:  # second-to-last row: ‖x_N − χT‖² ≤ r² (StppProblem.bounds)
        nlp.add_constraints("terminal", lambda z, c: ca.sumsqr(z[0:NX] - z[NX:2 * NX]), 2 * NX,
                            np.hstack([lay.x(lay.n_nodes - 1), lay.target()])[None, :])
    # last row (plan() sets its bounds: = T − pδ, or in [0, T_MAX] for min time)
    nlp.add_constraints("total", lambda z, c: ca.sum1(z), p + 1, lay.xi(np.arange(p + 1))[None, :])

    jj = np.arange(p + 1)
    if criterion == "time":
        nlp.add_objective("time", lambda z, c: z[0], 1, lay.xi(jj)[:, None])
    else:
        a_n, a_p = params.current_per_newton_negative, params.current_per_newton_positive

        def cost(u: ca.SX) -> ca.SX:
            return -a_n * ca.sum1(u[0:NU]) + a_p * ca.sum1(u[NU:2 * NU])

        nlp.add_objective("arc_amps", lambda z, c: z[nu] * cost(z[0:nu]), nu + 1,
                          np.hstack([lay.level(jj), lay.xi(jj)[:, None]]))
        if p > 0:
            first = np.array([js[0] for js in lay.junction_steps])
            nlp.add_objective("junction_amps",
                              lambda z, c: 0.5 * junction * (cost(z[0:nu]) + cost(z[nu:2 * nu])),
                              2 * nu, np.hstack([lay.copy_level(first), lay.copy_next(first)]))
    nlp.add_objective("reg", thrust_regularisation(nu, split), nu + 1,
                      np.hstack([lay.level(jj), lay.xi(jj)[:, None]]))
    # everything but the node counts: instance counts do not enter the compiled functions
    kind = ("stpp-banded" if grid.banded else "stpp") + ("-relaxed" if grid.relaxed else "")
    nlp.compile((kind, params.sha256, p, junction, criterion, grid.method, grid.substeps,
                 grid.junction_nodes, grid.shooting))
    return lay, nlp


@dataclass
class StppSolution(Solution):
    """An STPP solve: the common solution plus the arcs (durations, levels) and ``hit_bound``.

    ``hit_bound``: an arc reached the grid's longest allowed duration (the caller regrids). A
    result with ``success`` False and ``hit_bound`` True is a partial iterate to restart from
    (no knots).
    """

    durations: np.ndarray = field(default_factory=lambda: np.zeros(0))
    levels: np.ndarray = field(default_factory=lambda: np.zeros((0, NU)))
    hit_bound: bool = False
    objective: float = float("nan")


@dataclass(frozen=True)
class MultistartPolicy:
    """How an STPP request searches: counts only (starts, iterations), never wall time.

    ``n_starts`` seeded starts (:func:`initial_guess.starts`: the plain path first), each capped
    at ``start_iterations`` IPOPT iterations; ``enough_converged`` ends the search once that many
    starts have converged (then the starts run one after the other); ``parallel`` runs them in
    forked workers otherwise; ``stop_at_bound`` ends it at the first start with an arc at the
    grid's longest; ``homotopy`` adds the reduced-bounds homotopy candidate.
    ``agree_stop``: the starts run in batches of :data:`BATCH` (whatever the number of workers,
    so the plan does not depend on it); after a batch, the search ends once that many converged
    starts agree (within ``multistart.AGREE_RTOL``) with the best so far. 0 runs every start.
    ``solver_options``: extra IPOPT options of every solve (``solver.FAR_START_OPTIONS``).
    ``first_start``: the starts run are ``first_start`` … ``n_starts`` − 1 of the seeded sequence.
    """

    n_starts: int = N_STARTS
    start_iterations: int = COARSE_MAX_ITER
    enough_converged: int | None = None
    parallel: bool = True
    stop_at_bound: bool = False
    homotopy: bool = False
    agree_stop: int = 0
    solver_options: IpoptOptions = ()
    #: the first seeded start to run (0-based): a widened search skips the starts already run
    first_start: int = 0

    @classmethod
    def for_request(cls, request: PlanRequest, **overrides: Any) -> MultistartPolicy:
        """The policy a request asks for (its counts, defaults elsewhere), with ``overrides``."""
        base = cls(n_starts=int(request.n_starts or N_STARTS),
                   start_iterations=int(request.start_iterations or COARSE_MAX_ITER),
                   enough_converged=request.enough_converged)
        policy = replace(base, **overrides)
        if request.agree_stop is not None:
            policy = replace(policy, agree_stop=int(request.agree_stop))
        return policy


@dataclass(frozen=True)
class StppBounds:
    """Variable and constraint bounds of one solve (boundary states, thrust box, T)."""

    lbw: np.ndarray
    ubw: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    fixed_T: float | None  # noqa: N815 (the paper's T)


class StppProblem:
    """One STPP NLP, built (and compiled) once, then solved for any χ0, χT, thrust box and T.

    ``problem(...)`` caches one per (vehicle, p, δ, criterion, grid); IPOPT solvers are cached
    per (iteration cap, warm) when no progress callback is attached.
    """

    def __init__(self, params: VehicleParams, p: int, junction: float, criterion: str,
                 grid: StppGrid = REFERENCE_GRID) -> None:
        self.params, self.p, self.junction, self.criterion, self.grid = params, p, junction, criterion, grid
        self.lay, self.nlp = stpp_problem(params, p, junction, criterion, grid)
        self.model = VehicleModel(params)
        self.name = (f"stpp_{criterion}_{p}" + ("_shooting" if grid.shooting else "")
                     + ("_relaxed" if grid.relaxed else ""))
        self._solvers: dict[tuple[int, bool, tuple], Solver] = {}

    def bounds(self, x0: np.ndarray, xT: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               duration: float | None) -> StppBounds:
        """Bounds for χ0 → χT with thrust in [lo, hi] per thruster; ``duration`` None = min time.

        The thrust box enters the transcription here only (the master copy of each arc level).
        """
        lay, grid, p = self.lay, self.grid, self.p
        lbw = np.full(lay.size, -np.inf)
        ubw = np.full(lay.size, np.inf)
        jj = np.arange(p + 1)
        lbw[lay.level(jj)], ubw[lay.level(jj)] = thrust_box(lo, hi, lay.split)
        lbw[lay.xi(jj)] = 0.0
        ubw[lay.xi(jj)] = grid.max_arc
        nodes = lay.x(np.arange(lay.n_nodes))
        lbw[nodes[:, 4]], ubw[nodes[:, 4]] = -PITCH_LIMIT, PITCH_LIMIT
        if grid.shooting:
            lbw[nodes[:, 6:9]], ubw[nodes[:, 6:9]] = -SHOOTING_SPEED_LIMIT, SHOOTING_SPEED_LIMIT
            lbw[nodes[:, 9:12]], ubw[nodes[:, 9:12]] = -SHOOTING_RATE_LIMIT, SHOOTING_RATE_LIMIT
        lbw[lay.x(0)] = ubw[lay.x(0)] = x0
        end = lay.target() if grid.relaxed else lay.x(lay.n_nodes - 1)
        lbw[end] = ubw[end] = xT
        lbg = np.zeros(self.nlp.n_g)
        ubg = np.zeros(self.nlp.n_g)
        if grid.relaxed:
            lbg[-2], ubg[-2] = -np.inf, TERMINAL_RADIUS ** 2
        if duration is None:
            lbg[-1], ubg[-1] = 0.0, T_MAX
        else:
            arcs = duration - p * self.junction
            lbg[-1] = ubg[-1] = arcs
            if arcs > (p + 1) * grid.max_arc:
                raise PlanningError(f"T = {duration:.3f} s is longer than this STPP grid allows "
                                    f"({p + 1} arcs of at most {grid.max_arc:.1f} s)")
        return StppBounds(lbw, ubw, lbg, ubg, duration)

    def guess(self, x0: np.ndarray, xT: np.ndarray, duration: float, start: ig.Start,
              lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """A start: the path guess on the node times, arc levels from inverse dynamics."""
        lay, p, junction = self.lay, self.p, self.junction
        arc_total = max(duration - p * junction, 0.5 * (p + 1))
        xi = np.full(p + 1, arc_total / (p + 1))
        total = arc_total + p * junction
        n_fine = 200
        path = ig.path_guess(x0, xT, total, n_fine, start)
        t_fine = np.linspace(0.0, total, n_fine + 1)
        t_nodes = lay.node_times(xi, junction)
        states = np.stack([np.interp(t_nodes, t_fine, path[:, i]) for i in range(NX)], axis=1)
        n_coarse = 40
        coarse = ig.resample_states(path, n_coarse)
        thrust = ig.inverse_dynamics_thrust(self.model, coarse, total, lo, hi)
        t_mid = (np.arange(n_coarse) + 0.5) * total / n_coarse
        w = np.zeros(lay.size)
        w[lay.x(np.arange(lay.n_nodes))] = states
        levels = np.zeros((p + 1, lay.nu))
        start_t = 0.0
        for j in range(p + 1):
            sel = (t_mid >= start_t) & (t_mid <= start_t + xi[j])
            level = np.clip(thrust[sel].mean(axis=0), lo, hi) if np.any(sel) else np.zeros(NU)
            levels[j] = np.concatenate([np.minimum(level, 0), np.maximum(level, 0)]) if lay.split else level
            start_t += xi[j] + junction
        lay.fill(w, levels, xi)
        return w

    def warm_guess(self, earlier: StppSolution) -> np.ndarray:
        """A variable vector from an earlier solution (levels, durations; states interpolated)."""
        lay = self.lay
        xi = np.asarray(earlier.durations, dtype=float)
        w = np.zeros(lay.size)
        t_nodes = lay.node_times(xi, self.junction)
        old_t, old_x = np.asarray(earlier.times), np.asarray(earlier.states)
        w[lay.x(np.arange(lay.n_nodes))] = np.stack([np.interp(t_nodes, old_t, old_x[:, i])
                                                     for i in range(NX)], axis=1)
        levels = np.asarray(earlier.levels, dtype=float)
        if lay.split:
            levels = np.hstack([np.minimum(levels, 0), np.maximum(levels, 0)])
        lay.fill(w, levels, xi)
        return w

    def solver(self, max_iter: int, warm: bool = False, progress: Progress | None = None,
               bounds: StppBounds | None = None, options: IpoptOptions = ()) -> Solver:
        """An IPOPT solver of this NLP (cached when no ``progress`` callback is attached)."""
        if progress is not None:
            return Solver(self.nlp, self.name + ("_warm" if warm else ""), warm=warm, progress=progress,
                          max_iter=max_iter, lbg=None if bounds is None else bounds.lbg,
                          ubg=None if bounds is None else bounds.ubg, options=options)
        key = (max_iter, warm, options)
        if key not in self._solvers:
            self._solvers[key] = Solver(self.nlp, self.name + ("_warm" if warm else ""), warm=warm,
                                        max_iter=max_iter, options=options)
        return self._solvers[key]

    def run(self, solver: Solver, w0: np.ndarray, b: StppBounds, lbw: np.ndarray | None = None,
            ubw: np.ndarray | None = None, warm_from: SolveOutcome | None = None) -> SolveOutcome:
        """One IPOPT solve from ``w0`` (optionally other variable bounds, warm multipliers)."""
        lam = {} if warm_from is None else {"lam_w0": warm_from.lam_w, "lam_g0": warm_from.lam_g}
        return solver.run(w0, b.lbw if lbw is None else lbw, b.ubw if ubw is None else ubw, b.lbg, b.ubg,
                          **lam)

    def solution(self, out: SolveOutcome) -> StppSolution:
        """The plan of a converged outcome: knots (two per arc, straight junctions), states, arcs."""
        lay, p, junction = self.lay, self.p, self.junction
        states, gamma, xi = lay.unpack(out.w)
        # IPOPT may end a hair outside a bound (bound_relax_factor): an arc of −1e-8 s is 0 s
        xi = np.maximum(xi, 0.0)
        kt, kg = [], []
        t = 0.0
        for j in range(p + 1):
            kt += [t, t + xi[j]]
            kg += [gamma[j], gamma[j]]
            t += xi[j] + junction
        return StppSolution(success=out.success, status=out.status, n_variables=lay.size,
                            times=lay.node_times(xi, junction), states=states, knot_times=np.array(kt),
                            knot_thrusts=np.array(kg), durations=xi, levels=gamma,
                            hit_bound=bool(np.max(xi) >= 0.99 * self.grid.max_arc), objective=out.objective)

    def partial(self, out: SolveOutcome) -> StppSolution:
        """A not-converged iterate as a start for a regridded solve (no knots)."""
        states, gamma, xi = self.lay.unpack(out.w)
        xi = np.maximum(xi, 0.0)
        return StppSolution(success=False, status=out.status, n_variables=self.lay.size,
                            times=self.lay.node_times(xi, self.junction), states=states,
                            knot_times=np.zeros(0), knot_thrusts=np.zeros((0, NU)), durations=xi,
                            levels=gamma, hit_bound=True, objective=out.objective)


@lru_cache(maxsize=16)
def problem(params: VehicleParams, p: int, junction: float, criterion: str,
            grid: StppGrid = REFERENCE_GRID) -> StppProblem:
    """The (cached) STPP problem: build once, solve many times."""
    return StppProblem(params, p, junction, criterion, grid)


# Forked multi-start workers get their job through the pool initializer (fork: nothing is pickled)
_WORKER: dict[str, Any] = {}


def _init_worker(job: Callable[[int, Solver], SolveOutcome], make_solver: Callable[[], Solver]) -> None:
    _WORKER.clear()
    _WORKER.update(job=job, make_solver=make_solver)


def _run_in_worker(i: int) -> SolveOutcome:
    if "solver" not in _WORKER:
        _WORKER["solver"] = _WORKER["make_solver"]()
    return _WORKER["job"](i, _WORKER["solver"])


def _stage(name: str, out: SolveOutcome, **extra: Any) -> dict:
    return {"stage": name, "status": out.status, "iterations": out.iterations,
            "seconds": round(out.seconds, 3), "cpu": round(out.cpu_seconds, 3),
            "eval_cpu": round(out.eval_cpu_seconds, 3), "objective": out.objective} | extra


def homotopy_candidate(prob: StppProblem, x0: np.ndarray, xT: np.ndarray, lo: np.ndarray,
                       hi: np.ndarray, b: StppBounds, t_guess: float, max_iter: int,
                       progress: Progress | None, stages: list[dict],
                       options: IpoptOptions = ()) -> SolveOutcome | None:
    """The healthy-box plain start, then the request's box restored over ``HOMOTOPY`` (warm).

    None when the request's thrust box is the healthy one (the seeded starts cover that case).
    """
    full_lo, full_hi = np.asarray(prob.params.thrust_min, float), np.asarray(prob.params.thrust_max, float)
    if not np.any(reduced_thrusters(full_lo, full_hi, lo, hi)):
        return None
    lay, jj = prob.lay, np.arange(prob.p + 1)
    lb, ub = b.lbw.copy(), b.ubw.copy()
    lb[lay.level(jj)], ub[lay.level(jj)] = thrust_box(full_lo, full_hi, lay.split)
    cold = prob.solver(max_iter, progress=progress, bounds=b, options=options)
    cold.set_stage("stpp homotopy scale 1")
    w0 = prob.guess(x0, xT, b.fixed_T or t_guess, ig.starts(1)[0], full_lo, full_hi)
    chained = prob.run(cold, w0, b, lb, ub)
    stages.append(_stage("stpp homotopy scale 1", chained))
    warm = prob.solver(max_iter, warm=True, progress=progress, bounds=b, options=options)
    for scale in HOMOTOPY:
        if not chained.success:
            break
        lo_s, hi_s = homotopy_box(full_lo, full_hi, lo, hi, scale)
        lb[lay.level(jj)], ub[lay.level(jj)] = thrust_box(lo_s, hi_s, lay.split)
        warm.set_stage(f"stpp homotopy scale {scale:g}")
        chained = prob.run(warm, chained.w, b, lb, ub, warm_from=chained)
        stages.append(_stage(f"stpp homotopy scale {scale:g}", chained))
    return chained


def multistart(prob: StppProblem, x0: np.ndarray, xT: np.ndarray, lo: np.ndarray,
               hi: np.ndarray, duration: float | None, policy: MultistartPolicy,
               progress: Progress | None, stages: list[dict],
               initial: StppSolution | None = None) -> StppSolution:
    """Solve ``prob`` for one request by ``policy``; raises NoConvergenceError if nothing converged.

    Outcomes stay in start order and the choice is :func:`multistart.choose`, so the plan is the
    same whatever the load or the number of workers. ``initial`` (an earlier solution, e.g. on a
    shorter grid) replaces the first start's guess. With ``policy.stop_at_bound`` a search that
    stopped at the grid's bound without a converged start returns a partial solution (hit_bound).
    """
    b = prob.bounds(x0, xT, lo, hi, duration)
    lay, p, grid = prob.lay, prob.p, prob.grid
    t_guess = duration or ig.estimate_duration(x0, xT) * 1.1 + p * prob.junction
    n, first = policy.n_starts, policy.first_start

    def run_start(i: int, solver: Solver) -> SolveOutcome:
        start = ig.starts(n)[i]
        if i == 0 and initial is not None:
            w0 = prob.warm_guess(initial)
        else:
            w0 = prob.guess(x0, xT, duration or t_guess * start.duration_factor, start, lo, hi)
        solver.set_stage(f"stpp start {i + 1}/{n}")
        return prob.run(solver, w0, b)

    n_workers = min(workers(), n - first) if policy.parallel and policy.enough_converged is None else 1
    hit_bound = False
    outcomes: list[SolveOutcome] = []
    batches = ([range(i, min(i + BATCH, n)) for i in range(first, n, BATCH)] if policy.agree_stop
               else [range(first, n)])

    stopped: list[bool] = []

    def agreed() -> bool:
        if (policy.agree_stop > 0 and len(outcomes) < n - first
                and choose(outcomes).agreeing >= policy.agree_stop):
            stopped.append(True)
        return bool(stopped)

    if n_workers > 1:
        make = partial(Solver, prob.nlp, prob.name, max_iter=policy.start_iterations,
                       options=policy.solver_options)
        ctx = mp.get_context("fork")
        with ctx.Pool(n_workers, initializer=_init_worker, initargs=(run_start, make)) as pool:
            for batch in batches:
                for i, out in zip(batch, pool.imap(_run_in_worker, batch), strict=True):
                    outcomes.append(out)
                    if progress is not None:
                        progress({"stage": f"stpp start {i + 1}/{n}", "iteration": out.iterations,
                                  "objective": out.objective, "inf_pr": 0.0, "status": out.status})
                if agreed():
                    break
    else:
        solver = prob.solver(policy.start_iterations, progress=progress, bounds=b,
                             options=policy.solver_options)
        for i in range(first, n):
            outcomes.append(run_start(i, solver))
            # converged or not: an iterate pressed against the grid's longest arc says the grid
            # is too short for this manoeuvre (a failed start here is usually just that)
            if policy.stop_at_bound and np.max(lay.unpack(outcomes[-1].w)[2]) >= 0.99 * grid.max_arc:
                hit_bound = True
                break
            enough = policy.enough_converged
            if enough is not None and choose(outcomes).converged >= enough:
                stages.append({"stage": "stpp early stop",
                               "reason": f"{enough} starts converged after {i + 1} starts"})
                break
            if (i + 1 - first) % BATCH == 0 and agreed():
                break
    if stopped:
        stages.append({"stage": "stpp early stop", "reason": f"{policy.agree_stop} starts agreed after "
                       f"{len(outcomes)} of {n - first} starts"})
    grid_note = (f"{grid.method}: {grid.arc_nodes} nodes an arc × {grid.substeps} steps"
                 + (" (banded)" if grid.banded else ""))
    for i, out in enumerate(outcomes, start=first):
        stages.append(_stage(f"stpp start {i + 1}/{n}", out, compiled=prob.nlp.compile_note,
                             workers=n_workers, grid=grid_note))
    chained = None
    if policy.homotopy and not hit_bound:
        chained = homotopy_candidate(prob, x0, xT, lo, hi, b, t_guess, policy.start_iterations,
                                     progress, stages, policy.solver_options)
        if chained is not None:
            outcomes.append(chained)
    choice = choose(outcomes)
    stages.append(choice.summary() | {"homotopy": chained is not None})
    if choice.index is None and hit_bound:
        return prob.partial(outcomes[-1])  # the caller regrids from this iterate
    if choice.index is None:
        what = f"T = {duration:.3f} s" if duration else "any T"
        raise NoConvergenceError(
            f"STPP_{p}: no plan with {p} switching times and {prob.junction} s junctions reaches χT in "
            f"{what} (none of {len(outcomes)} candidates converged; statuses: "
            + ", ".join(sorted({s['status'] for s in stages if 'status' in s})) + ")")
    sol = prob.solution(outcomes[choice.index])
    sol.hit_bound = sol.hit_bound or hit_bound
    stages.append({"stage": "stpp solution", "durations": sol.durations.tolist(),
                   "levels": sol.levels.tolist(),
                   "consumption_exact": verify.consumption(prob.params, sol.knot_times, sol.knot_thrusts),
                   "objective_nlp": sol.objective})
    return sol


def shrink_terminal(prob: StppProblem, x0: np.ndarray, xT: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    duration: float | None, sol: StppSolution, max_iter: int,
                    stages: list[dict], options: IpoptOptions = ()) -> tuple[StppSolution, float]:
    """A relaxed-grid solution re-solved with the terminal ball shrunk through ``TERMINAL_RADII``.

    Returns the solution of the smallest radius that still converged, and that radius
    (``options``: extra IPOPT options, as in :class:`MultistartPolicy`).
    """
    b = prob.bounds(x0, xT, lo, hi, duration)
    radius, out = TERMINAL_RADIUS, None
    for r in TERMINAL_RADII:
        if r >= radius:
            continue
        ubg = b.ubg.copy()
        ubg[-2] = r ** 2  # the terminal row (StppProblem.bounds)
        br = replace(b, ubg=ubg)
        if out is None:
            nxt = prob.run(prob.solver(max_iter, options=options), prob.warm_guess(sol), br)
        else:
            nxt = prob.run(prob.solver(max_iter, warm=True, options=options), out.w, br, warm_from=out)
        stages.append(_stage(f"stpp relaxed radius {r:g}", nxt))
        if not nxt.success:
            break
        out, radius = nxt, r
    stages.append({"stage": "stpp relaxed radius", "radius": radius})
    return (sol if out is None else prob.solution(out)), radius


def stretched(sol: StppSolution, lay: StppLayout, duration: float, junction: float) -> StppSolution:
    """``sol`` with its arcs scaled to total ``duration`` (junctions kept), node states unchanged.

    A start for the same grid at a longer (or shorter) T: node k keeps its state, only the node
    times move, so :meth:`StppProblem.warm_guess` maps the states node to node.
    """
    xi = np.asarray(sol.durations, dtype=float)
    arcs = duration - lay.p * junction
    xi = xi * (arcs / xi.sum()) if xi.sum() > 0 else np.full(xi.size, arcs / xi.size)
    return replace(sol, durations=xi, times=lay.node_times(xi, junction))


def _min_time(params: VehicleParams, p: int, junction: float, x0: np.ndarray, xT: np.ndarray,
              lo: np.ndarray, hi: np.ndarray, grid: StppGrid, policy: MultistartPolicy,
              progress: Progress | None, stages: list[dict], how: str,
              found: list[tuple[float, StppGrid, StppSolution, str]]) -> float | None:
    """One STPP_p min-time search of the last resort; its T_min (None: nothing converged).

    A converged search is appended to ``found`` as (T_min, grid, plan, ``how``).
    """
    label = "relaxed" if grid.relaxed else "exact"
    try:
        best = multistart(problem(params, p, junction, "time", grid), x0, xT, lo, hi, None, policy,
                          progress, stages)
    except NoConvergenceError as exc:
        stages.append({"stage": "stpp min-time fallback", "grid": label, "reason": str(exc)})
        return None
    t_min = float(best.durations.sum() + p * junction)
    found.append((t_min, grid, best, how))
    stages.append({"stage": "stpp min-time fallback", "t_min": t_min, "relaxed": grid.relaxed, "search": how})
    return t_min


def _switch_hint(plan: StppSolution, p: int, junction: float) -> str:
    """What the shortest STPP_p plan's arcs say about p: arcs shorter than half a junction mean
    its switching times are spent on junctions, not on thrust levels."""
    short = int(np.sum(plan.durations < 0.5 * junction))
    spent = (f"{short} of its {p + 1} arcs are shorter than half a junction, so its switches are "
             "spent; " if short else "")
    return f"{spent}one more switching time (--p {p + 1}) may reach T"


def from_min_time(params: VehicleParams, p: int, junction: float, x0: np.ndarray, xT: np.ndarray,
                  lo: np.ndarray, hi: np.ndarray, duration: float, policy: MultistartPolicy,
                  progress: Progress | None, stages: list[dict], why: str) -> tuple[StppSolution, StppGrid]:
    """The fixed-T candidate from STPP_p's own minimum time: the last resort of a fixed-T request.

    Solves STPP_p min time (T free) by the same search on the exact grid, and on the relaxed one
    when that fails or needs more than T: the shortest T this parameterisation was found to
    need, T_min. T_min > T: raises
    NoConvergenceError saying so (a local optimum, not a certificate). Otherwise the min-time
    plan is feasible at T_min and is continued in T: warm-started minimum-consumption solves at
    T_min + s (T − T_min) for s in :data:`TIME_HOMOTOPY`. Returns the plan at T and its grid
    (relaxed when the min-time plan was; the caller then shrinks the ball). Every solve here uses
    ``policy.solver_options`` (:func:`solve_request` passes ``solver.FAR_START_OPTIONS``).
    """
    stages.append({"stage": "stpp min-time fallback", "reason": why})
    time_policy = replace(policy, agree_stop=0)
    opts = policy.solver_options
    # (T_min, grid, plan, how it was found) of each search that converged
    found: list[tuple[float, StppGrid, StppSolution, str]] = []
    for grid in (REFERENCE_GRID, replace(REFERENCE_GRID, relaxed=True)):
        how = f"with the final state within {TERMINAL_RADIUS:g} of χT" if grid.relaxed else "exactly"
        t_min = _min_time(params, p, junction, x0, xT, lo, hi, grid, time_policy, progress, stages, how,
                          found)
        if t_min is not None and t_min <= duration:
            break  # the exact grid first; the relaxed one only when the exact T_min is too long
    if not found or min(f[0] for f in found) > duration:
        # the request would fail: the relaxed search goes on with the next seeded starts
        wide = replace(time_policy, n_starts=WIDE_STARTS, first_start=time_policy.n_starts, homotopy=False)
        if wide.first_start < wide.n_starts:
            how = (f"with the final state within {TERMINAL_RADIUS:g} of χT from seeded starts "
                   f"{wide.first_start + 1}–{wide.n_starts}")
            _min_time(params, p, junction, x0, xT, lo, hi, replace(REFERENCE_GRID, relaxed=True), wide,
                      progress, stages, how, found)
    if not found:
        raise NoConvergenceError(f"{why}; STPP_{p} minimum time (T free, same starts, exact and relaxed) "
                                 "did not converge either")
    t_min, grid, best, _ = min(found, key=lambda f: f[0])
    if t_min > duration:
        mins = "; ".join(f"{t:.3f} s {how}" for t, _, _, how in found)
        arcs = ", ".join(f"{x:.3f}" for x in best.durations)
        raise NoConvergenceError(
            f"the best STPP_{p} plan found needs T ≥ {t_min:.3f} s > T = {duration:.3f} s (STPP_{p} "
            f"minimum time from the same starts: {mins}; a local optimum, not a certificate that "
            f"T = {duration:.3f} s is infeasible); its arcs are ({arcs}) s: "
            f"{_switch_hint(best, p, junction)}; {why}")
    ball = f" (final state within {TERMINAL_RADIUS:g} of χT)" if grid.relaxed else ""
    prob = problem(params, p, junction, "consumption", grid)
    out: SolveOutcome | None = None
    sol = best
    for s in TIME_HOMOTOPY:
        t_s = t_min + s * (duration - t_min)
        b = prob.bounds(x0, xT, lo, hi, t_s)
        w0 = prob.warm_guess(stretched(sol, prob.lay, t_s, junction))
        if out is None:
            nxt = prob.run(prob.solver(policy.start_iterations, options=opts), w0, b)
        else:
            warm = prob.solver(policy.start_iterations, warm=True, options=opts)
            nxt = prob.run(warm, w0, b, warm_from=out)
        stages.append(_stage(f"stpp time homotopy T = {t_s:.3f} s", nxt))
        if not nxt.success:
            raise NoConvergenceError(
                f"{why}; STPP_{p} minimum time{ball} is {t_min:.3f} s ≤ T, but its continuation in T "
                f"stopped at T = {t_s:.3f} s ({nxt.status})")
        out, sol = nxt, prob.solution(nxt)
    return sol, grid


def solve_request(params: VehicleParams, request: PlanRequest, x0: np.ndarray, xT: np.ndarray,
                  lo: np.ndarray, hi: np.ndarray, progress: Progress | None,
                  stages: list[dict]) -> StppSolution:
    """An STPP request on the grid its ``transcription`` names.

    Collocation: the reference grid, starts in parallel, with the homotopy candidate; when no
    candidate converges, the same search once more on the relaxed problem (final state within
    ``TERMINAL_RADIUS`` of χT, half the success tolerance: a weakly controllable mode can make the
    exact target locally infeasible while a plan ending within the tolerance exists). Shooting:
    the arcs' longest allowed duration comes from a duration estimate; as soon as a start
    converges with an arc at that bound (the estimate was short), the multi-start goes on on a
    grid with room for 1.6× longer arcs, from that plan.
    """
    p = int(request.p)
    junction = float(request.junction if request.junction is not None else params.junction_duration)
    criterion = "time" if request.criterion == "stpp-min-time" else "consumption"
    duration = None if criterion == "time" else float(request.c_t or 0.0) * params.tmin_reference
    if request.transcription == "collocation":
        policy = MultistartPolicy.for_request(request, homotopy=True, agree_stop=AGREE_STOP)
        try:
            return multistart(problem(params, p, junction, criterion), x0, xT, lo, hi, duration, policy,
                              progress, stages)
        except NoConvergenceError as exc:
            why = str(exc)
        stages.append({"stage": "relaxed terminal", "radius": TERMINAL_RADIUS, "reason": why})
        relaxed, via = replace(REFERENCE_GRID, relaxed=True), ""
        try:
            sol = multistart(problem(params, p, junction, criterion, relaxed), x0, xT, lo, hi, duration,
                             policy, progress, stages)
        except NoConvergenceError as exc:
            why = f"{why}; relaxed to ‖χ(T) − χT‖ ≤ {TERMINAL_RADIUS:g}: {exc}"
            if duration is None:
                raise NoConvergenceError(why) from None
            # the last resort's starts are far from feasible, where MUMPS's factorisations stalled:
            # bounded by solver.FAR_START_OPTIONS. Rows that solved before never get here, so
            # their plans do not change
            policy = replace(policy, solver_options=FAR_START_OPTIONS)
            sol, grid = from_min_time(params, p, junction, x0, xT, lo, hi, duration, policy, progress,
                                      stages, why)
            via = " (from the STPP minimum-time plan, continued in T)"
            if not grid.relaxed:
                sol.status += via
                return sol
        sol, radius = shrink_terminal(problem(params, p, junction, criterion, relaxed), x0, xT, lo, hi,
                                      duration, sol, policy.start_iterations, stages, policy.solver_options)
        sol.status += (f" (relaxed target: ‖χ(T) − χT‖ ≤ {radius:g} instead of = χT, because no "
                       "candidate reached χT exactly)") + via
        return sol
    if criterion == "time":
        longest = max(3.0, 0.8 * ig.estimate_duration(x0, xT) * 1.3)
    else:
        longest = max(3.0, float(request.c_t or 0.0) * params.tmin_reference - p * junction)
    # The shooting grid is the mission replanner's: it starts from wherever the vehicle is, with
    # any failure set, and there MUMPS stalled as in the last resort (a 4-start replan of 160 s
    # CPU in the 1 000-mission campaign; 9.9 s bounded). Replans that needed no large Hessian
    # perturbation run exactly as before (docs/planner.md, "Bounded linear algebra in the replanner").
    policy = MultistartPolicy.for_request(request, parallel=False, solver_options=FAR_START_OPTIONS)
    out = multistart(problem(params, p, junction, criterion, replan_grid(longest, junction)), x0, xT, lo, hi,
                     duration, replace(policy, stop_at_bound=True), progress, stages)
    if not out.hit_bound:
        return out
    grid = replan_grid(1.6 * longest, junction)
    stages.append({"stage": "stpp regrid", "reason": f"an arc reached the grid's "
                   f"{replan_grid(longest, junction).max_arc:.2f} s: going on with room for 1.6× longer "
                   "arcs, from that plan"})
    return multistart(problem(params, p, junction, criterion, grid), x0, xT, lo, hi, duration, policy,
                      progress, stages, initial=out)
