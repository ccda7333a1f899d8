"""The planner's user-facing error."""


class PlanningError(Exception):
    """A request the planner cannot turn into a plan: bad input or an infeasible problem.

    The message names what is wrong and why, in words an operator can act on.
    """


class NoConvergenceError(PlanningError):
    """No start of the multi-start converged: not a proof that the request is impossible."""
