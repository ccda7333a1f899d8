"""Stage 4: thrust allocation, a body wrench to the eight thrusts through the TCM.

Closed-loop modes ask for a 6-DOF wrench (:class:`WrenchRequest`); the allocator finds γ ∈ R⁸
with TCM·γ ≈ wrench, every γᵢ within its Table II bounds and unusable thrusters at zero. It is a
bounded least-squares problem, solved in two steps to keep the tick cheap:

1. the minimum-norm unconstrained solution (a cached pseudo-inverse per set of usable thrusters);
   when it is inside the bounds it is the answer (the usual case: a few newtons around hold);
2. otherwise ``scipy.optimize.lsq_linear`` with the bounds, on the wrench rows plus a tiny
   thrust-norm term so the answer is unique when the wrench is reachable.

Open-loop playback sends a :class:`ThrustRequest`: the thrusts pass through, clipped to the
bounds, unusable thrusters at zero. Every :class:`ThrustCommand` reports which thrusters hit a
bound and the wrench residual |TCM·γ − wrench|.

Identified faults (:class:`ThrusterFault`, delivered = gain·command + bias within its bounds) use
the same model everywhere: the allocator works in *delivered* thrust. A stuck thruster's thrust is a
known disturbance (TCM column × its thrust, subtracted from the wrench; it is commanded 0); a weak
or phantom one has its delivered bounds, and its command is (delivered − bias) / gain. Plan knots
are delivered thrusts too (a replanned plan holds a stuck thruster at its thrust): they map to
commands through the same model. ``ThrustCommand.delivered`` is what the model expects the water to
see (the estimator is driven by it).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import lsq_linear

from odin_fc.messages import ThrustCommand, ThrusterFault, ThrusterFaultKind, ThrustRequest, WrenchRequest
from odin_fc.model.params import N_THRUSTERS, FloatArray, VehicleParams, default_params
from odin_fc.model.thrusters import check_thruster_numbers

#: Weight of the thrust norm next to the wrench error in the bounded problem (N² per N²).
NORM_WEIGHT = 1e-4
#: A thrust this close to a bound (N) counts as saturated.
BOUND_EPS = 1e-6


class Allocator:
    """Maps wrench or thrust requests to a :class:`ThrustCommand`, respecting bounds and failures."""

    def __init__(self, params: VehicleParams | None = None,
                 axis_weights: Iterable[float] | None = None) -> None:
        self.params = params or default_params()
        self.tcm = np.asarray(self.params.tcm, dtype=float)
        # Row weights used only when the wrench cannot be met (bounded solve): which axes give way.
        w = np.ones(6) if axis_weights is None else np.asarray(list(axis_weights), dtype=float)
        if w.shape != (6,) or np.any(w <= 0) or not np.all(np.isfinite(w)):
            raise ValueError(
                "axis_weights: expected 6 positive numbers (surge, sway, heave, roll, pitch, yaw)")
        self.axis_weights = w
        self._cache: dict[frozenset[int], _Setup] = {}
        self.fallbacks = 0  # how many ticks needed the bounded solver (for profiling)

    def bounds(self, unusable: frozenset[int]) -> tuple[FloatArray, FloatArray]:
        """Per-thruster (lower, upper) bounds with unusable thrusters (1-based) pinned at zero."""
        setup = self._setup(unusable)
        return setup.lo.copy(), setup.hi.copy()

    def _setup(self, unusable: frozenset[int]) -> _Setup:
        # Everything that depends only on the unusable set is computed once per set.
        cached = self._cache.get(unusable)
        if cached is None:
            check_thruster_numbers(unusable)
            usable = np.array([i + 1 not in unusable for i in range(N_THRUSTERS)])
            a = self.tcm * usable  # unusable columns zeroed: their thrust stays 0
            lo = np.where(usable, self.params.thrust_min, 0.0)
            hi = np.where(usable, self.params.thrust_max, 0.0)
            pinv = np.linalg.pinv(a)
            pinv[~usable] = 0.0  # exactly zero, not round-off, for unusable thrusters
            cached = _Setup(pinv, a, lo, hi, usable)
            self._cache[unusable] = cached
        return cached

    def allocate_wrench(self, request: WrenchRequest, armed: bool, unusable: frozenset[int] = frozenset(),
                        faults: Sequence[ThrusterFault] = ()) -> ThrustCommand:
        """Thrusts that best produce ``request.wrench`` within bounds (with the faults' models)."""
        wrench = np.asarray(request.wrench, dtype=float)
        if faults:
            return self._allocate_modelled(request.time, wrench, armed, unusable, faults)
        s = self._setup(unusable)
        gamma = s.pinv @ wrench
        if (gamma < s.lo_eps).any() or (gamma > s.hi_eps).any():
            gamma = np.minimum(np.maximum(self._bounded(s.a, wrench, s.lo, s.hi, unusable), s.lo), s.hi)
        # Not zero even unsaturated when failures leave the wrench outside the TCM's range.
        err = s.a @ gamma - wrench
        residual = float(np.sqrt(err @ err))
        return self._command(request.time, gamma, armed, s, residual)

    def _allocate_modelled(self, time: float, wrench: FloatArray, armed: bool, unusable: frozenset[int],
                           faults: Sequence[ThrusterFault]) -> ThrustCommand:
        # Delivered-thrust space: stuck thrusters are a known disturbance and a zeroed column; the
        # others keep their columns with their identified delivered bounds.
        stuck = {f.thruster: f.disturbance for f in faults if f.kind == ThrusterFaultKind.STUCK}
        zeroed = frozenset(unusable | set(stuck))
        s = self._setup(zeroed)
        disturbance = np.zeros(N_THRUSTERS)
        for i, d in stuck.items():
            disturbance[i - 1] = d
        target = wrench - self.tcm @ disturbance
        lo, hi = s.lo.copy(), s.hi.copy()
        for f in faults:
            if f.commanded and f.thruster not in zeroed:
                lo[f.thruster - 1], hi[f.thruster - 1] = f.thrust_min, f.thrust_max
        gamma = s.pinv @ target
        if (gamma < lo - BOUND_EPS).any() or (gamma > hi + BOUND_EPS).any():
            gamma = np.minimum(np.maximum(self._bounded(s.a, target, lo, hi, zeroed), lo), hi)
        err = s.a @ gamma - target
        delivered = gamma + disturbance
        return self._modelled_command(time, delivered, armed, s, float(np.sqrt(err @ err)), lo, hi, faults,
                                      zeroed)

    def _modelled_command(self, time: float, delivered: FloatArray, armed: bool, s: _Setup, residual: float,
                          lo: FloatArray, hi: FloatArray, faults: Sequence[ThrusterFault],
                          zeroed: frozenset[int]) -> ThrustCommand:
        """Commands for ``delivered`` thrusts through the fault models (stuck and unusable at 0)."""
        command = delivered.copy()
        for i in zeroed:
            command[i - 1] = 0.0
        for f in faults:
            if f.thruster in zeroed:
                continue
            if f.commanded:
                command[f.thruster - 1] = f.command_for(float(delivered[f.thruster - 1]))
        command = np.minimum(np.maximum(command, self.params.thrust_min), self.params.thrust_max)
        usable = np.array([i + 1 not in zeroed for i in range(N_THRUSTERS)])
        at_bound = usable & ((delivered <= lo + BOUND_EPS) | (delivered >= hi - BOUND_EPS))
        return ThrustCommand(time, command, armed, tuple(at_bound.tolist()), residual, delivered)

    def _bounded(self, a: FloatArray, wrench: FloatArray, lo: FloatArray, hi: FloatArray,
                 unusable: frozenset[int]) -> FloatArray:
        self.fallbacks += 1
        usable = [i for i in range(N_THRUSTERS) if i + 1 not in unusable]
        w = self.axis_weights
        a_u = a[:, usable] * w[:, None]
        # Stack the weighted wrench rows over a small thrust-norm term: unique, least-norm answer.
        a_aug = np.vstack([a_u, np.sqrt(NORM_WEIGHT) * np.eye(len(usable))])
        b_aug = np.concatenate([wrench * w, np.zeros(len(usable))])
        res = lsq_linear(a_aug, b_aug, bounds=(lo[usable], hi[usable]), method="bvls")
        gamma = np.zeros(N_THRUSTERS)
        gamma[usable] = res.x
        return gamma

    def pass_through(self, request: ThrustRequest, armed: bool, unusable: frozenset[int] = frozenset(),
                     faults: Sequence[ThrusterFault] = ()) -> ThrustCommand:
        """Plan thrusts clipped to the bounds, unusable thrusters at zero (open-loop playback).

        With identified faults the plan's thrusts are delivered thrusts: clipped to each model's
        bounds and turned into commands through it (a stuck thruster delivers its thrust, commanded 0).
        """
        thrust = np.asarray(request.thrust, dtype=float)
        if thrust.shape != (N_THRUSTERS,):
            raise ValueError(f"ThrustRequest.thrust: expected {N_THRUSTERS} values, got shape {thrust.shape}")
        if faults:
            stuck = {f.thruster: f.disturbance for f in faults if f.kind == ThrusterFaultKind.STUCK}
            zeroed = frozenset(unusable | set(stuck))
            s = self._setup(zeroed)
            lo, hi = s.lo.copy(), s.hi.copy()
            for f in faults:
                if f.commanded and f.thruster not in zeroed:
                    lo[f.thruster - 1], hi[f.thruster - 1] = f.thrust_min, f.thrust_max
            delivered = np.minimum(np.maximum(thrust, lo), hi)
            for i, d in stuck.items():
                delivered[i - 1] = d
            cmd = self._modelled_command(request.time, delivered, armed, s, 0.0, lo, hi, faults, zeroed)
            clipped = np.abs(delivered - thrust) > BOUND_EPS
            clipped[[i - 1 for i in stuck]] = False
            sat = tuple(bool(a or c) for a, c in zip(cmd.saturated, clipped, strict=True))
            return ThrustCommand(cmd.time, cmd.thrust, cmd.armed, sat, 0.0, cmd.delivered)
        s = self._setup(unusable)
        gamma = np.minimum(np.maximum(thrust, s.lo), s.hi)
        clipped = np.abs(gamma - thrust) > BOUND_EPS
        cmd = self._command(request.time, gamma, armed, s, 0.0)
        if np.any(clipped):
            sat = tuple(bool(s or c) for s, c in zip(cmd.saturated, clipped, strict=True))
            cmd = ThrustCommand(cmd.time, cmd.thrust, cmd.armed, sat, cmd.residual)
        return cmd

    def allocate(self, request: WrenchRequest | ThrustRequest | None, time: float, armed: bool,
                 unusable: frozenset[int] = frozenset(), faults: Sequence[ThrusterFault] = ()
                 ) -> ThrustCommand:
        """Dispatch on the request type; None (or disarmed) commands zero thrust.

        ``delivered`` of the result includes the thrust of stuck thrusters even then (they push
        whatever they are told).
        """
        if request is None or not armed:
            stuck = np.zeros(N_THRUSTERS)
            for f in faults:
                stuck[f.thruster - 1] = f.disturbance
            return ThrustCommand(time, np.zeros(N_THRUSTERS), armed, delivered=stuck if faults else None)
        if isinstance(request, ThrustRequest):
            return self.pass_through(request, armed, unusable, faults)
        return self.allocate_wrench(request, armed, unusable, faults)

    @staticmethod
    def _command(time: float, gamma: FloatArray, armed: bool, s: _Setup, residual: float) -> ThrustCommand:
        at_bound = s.usable & ((gamma <= s.lo + BOUND_EPS) | (gamma >= s.hi - BOUND_EPS))
        return ThrustCommand(time, gamma, armed, tuple(at_bound.tolist()), residual)


class _Setup:
    """Cached matrices and bounds for one set of unusable thrusters."""

    __slots__ = ("a", "hi", "hi_eps", "lo", "lo_eps", "pinv", "usable")

    def __init__(self, pinv: FloatArray, a: FloatArray, lo: FloatArray, hi: FloatArray,
                 usable: NDArray[np.bool_]) -> None:
        self.pinv, self.a, self.lo, self.hi, self.usable = pinv, a, lo, hi, usable
        self.lo_eps, self.hi_eps = lo - BOUND_EPS, hi + BOUND_EPS
