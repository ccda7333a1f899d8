"""Thruster geometry helpers: bounds with failures, the hold wrench, and the §2.5 controllability test.

Thrusters are numbered 1..8 in everything a person reads (CLI, plan files, reports, MAVLink
instance numbers) and 0..7 in arrays.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from odin_fc.model.params import N_THRUSTERS, FloatArray, VehicleParams

#: The six test directions of §2.5: pure surge, sway and heave, both senses.
AXIS_NAMES = ("surge", "sway", "heave", "roll", "pitch", "yaw")
TRANSLATION_TESTS = (("+surge", 0, 1.0), ("-surge", 0, -1.0), ("+sway", 1, 1.0),
                     ("-sway", 1, -1.0), ("+heave", 2, 1.0), ("-heave", 2, -1.0))


def check_thruster_numbers(failed: Iterable[int]) -> tuple[int, ...]:
    """Validate 1-based thruster numbers; return them sorted and unique."""
    numbers = sorted(set(int(i) for i in failed))
    bad = [i for i in numbers if not 1 <= i <= N_THRUSTERS]
    if bad:
        raise ValueError(f"thruster numbers must be 1..{N_THRUSTERS}, got {bad}")
    return tuple(numbers)


def thrust_bounds(params: VehicleParams, failed: Iterable[int] = ()) -> tuple[FloatArray, FloatArray]:
    """Per-thruster (lower, upper) bounds in newtons, with failed thrusters (1-based) pinned to 0."""
    lo = np.array(params.thrust_min, dtype=float)
    hi = np.array(params.thrust_max, dtype=float)
    for i in check_thruster_numbers(failed):
        lo[i - 1] = hi[i - 1] = 0.0
    return lo, hi


def hold_wrench(params: VehicleParams) -> FloatArray:
    """Body wrench the thrusters must supply to hold the vehicle level and still (6,)."""
    b = params.buoyancy_force
    rx, ry, _ = params.center_of_buoyancy
    # Cancels (m g − ρgV) k and the restoring moment −r_B × (ρgV k) at zero attitude.
    return np.array([0.0, 0.0, -params.net_weight, b * ry, -b * rx, 0.0])


@dataclass(frozen=True)
class Controllability:
    """Result of the §2.5 test: the largest pure surge/sway/heave force on top of the hold wrench."""

    failed: tuple[int, ...]
    margins: dict[str, float]  # newtons available in each test direction (<= 0: impossible)
    threshold: float

    @property
    def controllable(self) -> bool:
        """True when every direction has more than ``threshold`` newtons available."""
        return all(v > self.threshold for v in self.margins.values())

    def reason(self) -> str:
        """A sentence a person can act on."""
        if self.controllable:
            return f"controllable with thrusters {list(self.failed) or 'none'} failed"
        missing = [k for k, v in self.margins.items() if v <= self.threshold]
        return (
            f"not controllable with thrusters {list(self.failed)} failed: the surviving thrusters "
            f"cannot produce pure {', '.join(missing)} while holding the buoyancy offset"
        )


def controllability(
    params: VehicleParams, failed: Iterable[int] = (), threshold: float = 1e-3
) -> Controllability:
    """The paper's §2.5 argument as linear programs.

    For each direction d of ±surge, ±sway, ±heave, find the largest α such that some admissible
    thrust vector γ (failed thrusters at zero) gives TCM·γ = hold_wrench + α·d, with the other
    five wrench components exactly those of the hold wrench.
    """
    failed_t = check_thruster_numbers(failed)
    lo, hi = thrust_bounds(params, failed_t)
    hold = hold_wrench(params)
    tcm = np.asarray(params.tcm)
    margins: dict[str, float] = {}
    for name, axis, sign in TRANSLATION_TESTS:
        direction = np.zeros(6)
        direction[axis] = sign
        # variables [γ (8), α]; maximise α  <=> minimise −α
        a_eq = np.hstack([tcm, -direction.reshape(6, 1)])
        cost = np.zeros(N_THRUSTERS + 1)
        cost[-1] = -1.0
        bounds = [(lo[i], hi[i]) for i in range(N_THRUSTERS)] + [(None, 1e3)]
        res = linprog(cost, A_eq=a_eq, b_eq=hold, bounds=bounds, method="highs")
        margins[name] = float(-res.fun) if res.status == 0 else float("-inf")
    return Controllability(failed=failed_t, margins=margins, threshold=threshold)
