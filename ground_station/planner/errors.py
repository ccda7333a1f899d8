"""The planner's user-facing error."""


class PlanningError(Exception):
    """A request the planner cannot turn into a plan: bad input or an infeasible problem.

    The message names what is wrong and why, in words an operator can act on.
    """
