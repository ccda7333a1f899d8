"""Thruster geometry helpers: bounds with failures, the hold wrench, and the §2.5 controllability test.

The §2.5 test answers two different questions, kept apart here:

- :func:`hold_capability`: can the survivors hold depth and attitude against the net buoyancy and
  the CB moment (the wrench :func:`hold_wrench`)? A vehicle that cannot hold can only surface.
- :func:`pure_directions` (the paper's test proper): which pure surge/sway/heave forces remain on
  top of the hold wrench. A missing direction does *not* make a target unreachable (the vehicle can
  turn, or combine motions); the planner uses it only as a hint. :func:`controllability` combines
  both as the flight controller's hold-or-surface decision (unchanged: every direction required).

Thrusters are numbered 1..8 in everything a person reads (CLI, plan files, reports, MAVLink
instance numbers) and 0..7 in arrays.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from odin_fc.model.params import N_THRUSTERS, FloatArray, VehicleParams

#: The six test directions of §2.5: pure surge, sway and heave, both senses.
#: Names of the six wrench axes (force x, y, z; moment x, y, z), for messages.
AXIS_NAMES = ("surge", "sway", "heave", "roll", "pitch", "yaw")
TRANSLATION_TESTS = (("+surge", 0, 1.0), ("-surge", 0, -1.0), ("+sway", 1, 1.0),
                     ("-sway", 1, -1.0), ("+heave", 2, 1.0), ("-heave", 2, -1.0))


def linprog(*args: Any, **kwargs: Any) -> Any:
    """``scipy.optimize.linprog``, imported on first use.

    scipy.optimize costs ≈ 0.4 s to import, and most programs that read the thruster geometry
    (the ground station flying a mission, the plan tools) never solve an LP. The flight controller
    imports it at start anyway (its allocator), so a fault never waits for this import.
    """
    from scipy.optimize import linprog as scipy_linprog

    return scipy_linprog(*args, **kwargs)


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


#: Per-thruster (lower, upper) bounds of the *delivered* thrust (8 each), e.g. from a fault
#: identification: dead [0, 0], stuck [s, s] (a thrust the others must cancel), weak gain x Table II.
Bounds = tuple[FloatArray, FloatArray]


def _box(params: VehicleParams, failed: Iterable[int], bounds: Bounds | None = None
         ) -> list[tuple[float, float]]:
    lo, hi = thrust_bounds(params, failed)
    if bounds is not None:  # identified bounds, with the failed ones still pinned at 0
        pinned = lo == hi
        lo = np.where(pinned, lo, np.asarray(bounds[0], dtype=float))
        hi = np.where(pinned, hi, np.asarray(bounds[1], dtype=float))
    return [(float(lo[i]), float(hi[i])) for i in range(N_THRUSTERS)]


def hold_capability(params: VehicleParams, failed: Iterable[int] = (), bounds: Bounds | None = None
                    ) -> float:
    """Largest fraction s ≤ 1 of the hold wrench the survivors can give exactly (an LP).

    1.0: they can hold depth and attitude level and still (the vehicle may hold in place);
    below 1: they cannot, whatever they do (LP optimum). ``-inf`` if not even s = 0 is possible
    (never with the Table II bounds: γ = 0 gives s = 0; with ``bounds`` that fix a stuck thruster
    at a thrust the others cannot cancel, it is).
    """
    tcm = np.asarray(params.tcm)
    hold = hold_wrench(params)
    # variables [γ (8), s]; TCM·γ − s·hold = 0; maximise s
    a_eq = np.hstack([tcm, -hold.reshape(6, 1)])
    cost = np.zeros(N_THRUSTERS + 1)
    cost[-1] = -1.0
    res = linprog(cost, A_eq=a_eq, b_eq=np.zeros(6), bounds=[*_box(params, failed, bounds), (0.0, 1.0)],
                  method="highs")
    return max(0.0, float(-res.fun)) if res.status == 0 else float("-inf")


def pure_directions(params: VehicleParams, failed: Iterable[int] = (), bounds: Bounds | None = None
                    ) -> dict[str, float]:
    """The §2.5 margins: newtons of pure ±surge/±sway/±heave on top of the hold wrench (≤ 0: none).

    For each direction d, the largest α such that an admissible γ gives TCM·γ = hold_wrench + α·d
    with the other five wrench components those of the hold wrench (``-inf``: not even α = 0).
    """
    tcm = np.asarray(params.tcm)
    hold = hold_wrench(params)
    box = _box(params, failed, bounds)
    margins: dict[str, float] = {}
    for name, axis, sign in TRANSLATION_TESTS:
        direction = np.zeros(6)
        direction[axis] = sign
        # variables [γ (8), α]; maximise α  <=> minimise −α
        a_eq = np.hstack([tcm, -direction.reshape(6, 1)])
        cost = np.zeros(N_THRUSTERS + 1)
        cost[-1] = -1.0
        res = linprog(cost, A_eq=a_eq, b_eq=hold, bounds=[*box, (None, 1e3)], method="highs")
        margins[name] = float(-res.fun) if res.status == 0 else float("-inf")
    return margins


def wrench_range(params: VehicleParams, failed: Iterable[int] = (),
                 bounds: Bounds | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(smallest, largest) component of the body wrench TCM·γ over admissible γ, per axis (6,) each.

    Equal everywhere: the wrench is fixed whatever the plan does (e.g. every thruster dead or stuck).
    """
    tcm = np.asarray(params.tcm)
    box = _box(params, failed, bounds)
    low, high = np.zeros(6), np.zeros(6)
    for axis in range(6):
        for sign, out in ((1.0, high), (-1.0, low)):
            res = linprog(-sign * tcm[axis], bounds=box, method="highs")
            if res.status == 0:
                out[axis] = sign * float(-res.fun)
    return low, high


@dataclass(frozen=True)
class Controllability:
    """Result of the §2.5 test: the largest pure surge/sway/heave force on top of the hold wrench."""

    failed: tuple[int, ...]
    margins: dict[str, float]  # newtons available in each test direction (<= 0: impossible)
    threshold: float
    hold: float = 1.0  # :func:`hold_capability`: fraction of the hold wrench the survivors can give

    @property
    def can_hold(self) -> bool:
        """True when the survivors can hold depth and attitude (the whole hold wrench)."""
        return self.hold >= 1.0 - 1e-9

    def hold_text(self) -> str:
        """The hold capability in words: "hold capability 0.76 of the hold wrench", or, when not even
        a zero wrench is possible (-inf: stuck thrusts the others cannot cancel), that."""
        if math.isfinite(self.hold):
            return f"hold capability {self.hold:.2f} of the hold wrench"
        return "the stuck thrusts alone are more than the others can cancel"

    def missing_directions(self) -> list[str]:
        """The pure directions (of ±surge, ±sway, ±heave) the survivors cannot give while holding."""
        return [k for k, v in self.margins.items() if v <= self.threshold]

    @property
    def controllable(self) -> bool:
        """True when every direction has more than ``threshold`` newtons available."""
        return all(v > self.threshold for v in self.margins.values())

    def reason(self) -> str:
        """A sentence a person can act on."""
        if self.controllable:
            return f"controllable with thrusters {list(self.failed) or 'none'} failed"
        missing = self.missing_directions()
        return (
            f"not controllable with thrusters {list(self.failed)} failed: the surviving thrusters "
            f"cannot produce pure {', '.join(missing)} while holding the buoyancy offset"
        )


def controllability(
    params: VehicleParams, failed: Iterable[int] = (), threshold: float = 1e-3,
    bounds: Bounds | None = None,
) -> Controllability:
    """The paper's §2.5 argument as linear programs: the flight controller's hold-or-surface test.

    ``controllable`` needs every pure direction of :func:`pure_directions` (a sufficient condition
    for holding any pose and moving from it, not a necessary one for reaching a target: the
    planner does not use it to refuse); ``can_hold`` is :func:`hold_capability` alone. ``bounds``:
    identified delivered-thrust bounds (a stuck thruster fixed at its thrust: a disturbance).
    """
    failed_t = check_thruster_numbers(failed)
    return Controllability(failed=failed_t, margins=pure_directions(params, failed_t, bounds),
                           threshold=threshold, hold=hold_capability(params, failed_t, bounds))
