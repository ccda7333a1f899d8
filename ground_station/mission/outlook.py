"""What the TRUE faults of a mission leave the vehicle able to do, by the one model (§2.5 test).

A campaign's unsafe case is either a defect (the survivors could have held, or at least risen)
or physically unavoidable: with the faults the simulator really injected, the survivors cannot
hold depth and attitude and, at their best ascent (level, or at any steady tilted attitude the
thrusts can balance), the vehicle still sinks (thrusters stuck pushing down harder than the rest
can push up). This module tells the two apart with the same
LPs the flight controller uses (odin_fc.model.thrusters.controllability, odin_fc.model.ascent),
fed with the injected faults instead of the vehicle's identification.

A silent thruster counts as 0 N: it may still push, but the vehicle cannot know what it does and
must leave it out; a phantom one delivers gain × Table II box + bias.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from odin_fc.model import VehicleParams, controllability
from odin_fc.model.ascent import best_ascent, passive_vertical_force
from odin_fc.model.params import FloatArray
from odin_fc.protocol.faults import FaultKind, FaultSpec


@dataclass(frozen=True)
class Outlook:
    """The survivors' capability with the true faults."""

    can_hold: bool  # §2.5 hold test: depth and attitude against buoyancy and the stuck thrusts
    passive_net_n: float  # net downward force with every thruster off (negative: rises by buoyancy)
    ascent_net_n: float  # net downward force at the best ascent, level or tilted (negative: rises)

    @property
    def unavoidable(self) -> bool:
        """No controller could have saved it: it cannot hold, and sinks even at its best ascent."""
        return not self.can_hold and self.passive_net_n >= 0.0 and self.ascent_net_n >= 0.0

    def describe(self) -> str:
        """One line for the campaign tables."""
        if self.can_hold:
            return "the survivors can hold (a safe end was possible)"
        if self.passive_net_n < 0.0:
            return f"cannot hold; thrusters off it rises by buoyancy ({-self.passive_net_n:.2f} N up)"
        if self.ascent_net_n < 0.0:
            return f"cannot hold; the best ascent rises ({-self.ascent_net_n:.2f} N up)"
        return (f"physically unavoidable: cannot hold, and sinks at every steady attitude up to 60° of "
                f"roll and pitch ({self.ascent_net_n:.2f} N down at the best; {self.passive_net_n:.2f} N "
                "with thrusters off)")


def true_bounds(params: VehicleParams,
                faults: Iterable[tuple[int, FaultSpec]]) -> tuple[FloatArray, FloatArray]:
    """Delivered-thrust bounds of the eight thrusters with these (thruster, spec) faults, the last
    spec of a thruster winning (as in the simulator)."""
    lo = np.asarray(params.thrust_min, dtype=float).copy()
    hi = np.asarray(params.thrust_max, dtype=float).copy()
    tmin, tmax = lo.copy(), hi.copy()
    for thruster, spec in faults:
        k = thruster - 1
        if spec.kind in (FaultKind.DEAD, FaultKind.SILENT):
            lo[k] = hi[k] = 0.0
        elif spec.kind == FaultKind.STUCK:
            lo[k] = hi[k] = float(np.clip(spec.thrust, tmin[k], tmax[k]))
        elif spec.kind == FaultKind.WEAK:
            lo[k], hi[k] = spec.gain * tmin[k], spec.gain * tmax[k]
        elif spec.kind == FaultKind.PHANTOM:
            lo[k], hi[k] = spec.gain * tmin[k] + spec.bias, spec.gain * tmax[k] + spec.bias
    return lo, hi


def outlook(params: VehicleParams, faults: Iterable[tuple[int, FaultSpec]]) -> Outlook:
    """Hold test, passive and best-ascent vertical force with the true faults."""
    lo, hi = true_bounds(params, faults)
    ctrl = controllability(params, (), bounds=(lo, hi))
    passive = passive_vertical_force(params, lo, hi)
    ascent = best_ascent(params, lo, hi)[1] if not ctrl.can_hold and passive >= 0.0 else -math.inf
    return Outlook(bool(ctrl.can_hold), passive, ascent)
