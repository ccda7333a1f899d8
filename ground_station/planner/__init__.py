"""Optimal thrust planner for ODIN (CasADi + IPOPT, RK2 direct transcription).

Criteria: minimum time, minimum consumption at fixed T = c_t · Tmin, and the switching-time
parameterisation STPP_p (p switching times, linear junctions) for both. See docs/planner.md.
"""

from ground_station.planner.api import FEASIBILITY_TOL, solve, validate
from ground_station.planner.errors import NoConvergenceError, PlanningError
from ground_station.planner.types import CRITERIA, PlanRequest, PlanResult

__all__ = ["CRITERIA", "FEASIBILITY_TOL", "NoConvergenceError", "PlanRequest", "PlanResult", "PlanningError",
           "solve", "validate"]
