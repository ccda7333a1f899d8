"""Thrust plans: timed thrust waypoints (knots) with linear interpolation, and their file format."""

from odin_fc.plan.format import (
    CRITERIA,
    PLAN_FORMAT,
    PLAN_VERSION,
    Plan,
    PlanError,
    SolverInfo,
    load_plan,
    plan_from_dict,
    plan_identity,
    plan_to_dict,
    save_plan,
    validate_plan,
)

__all__ = [
    "CRITERIA",
    "PLAN_FORMAT",
    "PLAN_VERSION",
    "Plan",
    "PlanError",
    "SolverInfo",
    "load_plan",
    "plan_from_dict",
    "plan_identity",
    "plan_to_dict",
    "save_plan",
    "validate_plan",
]
