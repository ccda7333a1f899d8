"""The one vocabulary of mission outcomes: verdicts, what they mean, and how a mission is judged.

Used by the mission report (report.html, report.json), ``odin-gs mission run`` (its exit code,
ground_station/mission/runner.py) and the campaign and Monte Carlo tables, so a run is called the
same everywhere.
"""

from __future__ import annotations

#: Verdicts and their meaning (the report's legend).
VERDICTS = {
    "reached": "the last plan played to the end and the vehicle ended within the tolerance of the target",
    "missed": "the last plan played to the end but the vehicle ended outside the tolerance of the target",
    "surfaced": "a failsafe (the vehicle's, or the ground station giving the target up) brought the "
                "vehicle to the surface",
    "failed": "anything else: aborted, no playback, a failsafe that did not surface, a link or "
              "vehicle failure",
}
#: Verdicts of a safe end (the vehicle at the target or at the surface).
SAFE_VERDICTS = ("reached", "surfaced")
#: Telemetry/truth depth (m) at or above which a failsafe ascent counts as surfaced.
SURFACED_DEPTH = 0.2


def classify(outcome: str, final_error_m: float | None, final_depth_m: float, tolerance_m: float) -> str:
    """The verdict of a mission from how it ended (the runner's outcome text: "completed ...",
    "surfaced ...", else a failure), its final position error against the target (truth) and its
    final depth (truth)."""
    if outcome.startswith("completed"):
        return "reached" if final_error_m is not None and final_error_m <= tolerance_m else "missed"
    if outcome.startswith("surfaced"):
        return "surfaced" if final_depth_m <= SURFACED_DEPTH + 0.05 else "failed"
    return "failed"


def honest_outcome(outcome: str, verdict: str, final_error_m: float | None, tolerance_m: float) -> str:
    """The outcome text with the verdict first: a plan played to the end that missed says so."""
    if verdict == "missed":
        miss = ("no final position" if final_error_m is None
                else f"ended {final_error_m:.2f} m from the target")
        return f"missed: {outcome.removeprefix('completed: ')}, but {miss} (tolerance {tolerance_m:g} m)"
    return outcome
