"""How a thrust plan travels over MAVLink: float32 knots in ODIN_PLAN_ITEM messages.

Both ends use this module: the ground to cut a plan into items, the vehicle to rebuild and validate
what it received. The wire carries float32, so the plan identity (``odin_fc.plan.plan_identity``) is
the identity of the float32 knots; :func:`wire_plan` converts a plan once, and everything after
that (identity, validation, storage) works on exactly the values that travel.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray, VehicleParams
from odin_fc.plan import Plan, plan_identity

#: mission_type of the ODIN thrust plan (MAV_MISSION_TYPE_ODIN_THRUST_PLAN in odin.xml).
PLAN_MISSION_TYPE = 200

#: odin_fc.plan criterion name -> ODIN_PLAN_CRITERION value (odin.xml).
CRITERION_CODES: dict[str, int] = {
    "min-time": 0,
    "min-consumption": 1,
    "stpp-min-consumption": 2,
    "stpp-min-time": 3,
    "manual": 4,
}
CRITERION_NAMES: dict[int, str] = {code: name for name, code in CRITERION_CODES.items()}


def params_hash(sha256_hex: str) -> int:
    """The 32-bit parameter-file tag carried in ODIN_PLAN_ITEM.params_hash (0 when unknown)."""
    if not sha256_hex:
        return 0
    return int.from_bytes(bytes.fromhex(sha256_hex[:8]), "little")


def failed_mask(failed: Iterable[int]) -> int:
    """Bit i-1 set for each failed thruster i (1..8)."""
    mask = 0
    for i in failed:
        if not 1 <= i <= N_THRUSTERS:
            raise ValueError(f"failed thruster {i} is not a thruster number 1..{N_THRUSTERS}")
        mask |= 1 << (i - 1)
    return mask


def failed_from_mask(mask: int) -> tuple[int, ...]:
    """The sorted failed-thruster numbers of a mask."""
    return tuple(i + 1 for i in range(N_THRUSTERS) if mask & (1 << i))


@dataclass(frozen=True, eq=False)
class WirePlan:
    """The executable content of a plan exactly as MAVLink carries it."""

    times: FloatArray  # (K,) float32 values (stored as float64)
    thrusts: FloatArray  # (K, 8) float32 values (stored as float64)
    failed: tuple[int, ...]
    criterion: str
    params_hash: int

    @property
    def n_knots(self) -> int:
        """Number of knots (the MISSION_COUNT count)."""
        return int(self.times.shape[0])

    @cached_property
    def plan_id(self) -> int:
        """Plan identity (ODIN_PLAN_ITEM.plan_id, ODIN_PLAN_STATUS.plan_id), cached."""
        return plan_identity(self.times, self.thrusts, self.failed)

    @property
    def failed_mask(self) -> int:
        """Failed thrusters as a bitmask."""
        return failed_mask(self.failed)

    def same_content(self, other: WirePlan) -> bool:
        """Bit-identical knots, same failed set, criterion and parameter tag."""
        return (
            np.array_equal(self.times, other.times)
            and np.array_equal(self.thrusts, other.thrusts)
            and self.failed == other.failed
            and self.criterion == other.criterion
            and self.params_hash == other.params_hash
        )


def to_float32(values: FloatArray) -> FloatArray:
    """Round to float32 (what travels) and hold the result as float64 (what numpy code expects)."""
    return np.asarray(values, dtype=np.float32).astype(np.float64)


def wire_plan(plan: Plan) -> WirePlan:
    """The float32 content of ``plan`` that an upload sends."""
    if plan.criterion not in CRITERION_CODES:
        raise ValueError(f"criterion: '{plan.criterion}' has no MAVLink code")
    return WirePlan(
        times=to_float32(plan.knot_times),
        thrusts=to_float32(plan.knot_thrusts),
        failed=tuple(sorted(plan.failed)),
        criterion=plan.criterion,
        params_hash=params_hash(plan.params_sha256),
    )


def plan_from_wire(wire: WirePlan, params: VehicleParams, note: str = "") -> Plan:
    """A :class:`Plan` of the received content (not yet validated).

    Only the executable content travels: x0/xT are zero and the predictions empty. The parameter
    tag is resolved against ``params``: a match stamps this vehicle's full hash into the plan, a
    mismatch stamps the tag (so ``validate_plan`` rejects it, naming the field).
    """
    if wire.params_hash == 0:
        sha = ""
    elif wire.params_hash == params_hash(params.sha256):
        sha = params.sha256
    else:
        sha = f"{wire.params_hash.to_bytes(4, 'little').hex()}(tag)"
    return Plan(
        knot_times=np.array(wire.times, dtype=float),
        knot_thrusts=np.array(wire.thrusts, dtype=float),
        criterion=wire.criterion,
        x0=np.zeros(N_STATES),
        xT=np.zeros(N_STATES),
        failed=wire.failed,
        params_sha256=sha,
        note=note,
    )

