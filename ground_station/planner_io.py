"""Turn a planner result into a plan file, and parse the operator's state/thruster arguments.

The planner (:mod:`ground_station.planner`) returns a :class:`PlanResult`; the vehicle executes a
:class:`odin_fc.plan.Plan`. This module is the one place that maps one onto the other, so every
plan written by ``odin-gs plan`` (and the reference plans in ``plans/``) carries the same metadata.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray, VehicleParams, default_params
from odin_fc.plan import CRITERIA, Plan, PlanError, SolverInfo, validate_plan
from odin_fc.plan.format import BOUND_TOLERANCE

#: Solver failures within this many newtons of a bound are IPOPT round-off (its bound_relax_factor),
#: so they are clipped onto the bound; anything larger is left for validation to reject.
_CLIP_SLACK = BOUND_TOLERANCE
#: A failed thruster's thrust below this is round-off of a fixed variable and is set to exactly 0.
_FAILED_SLACK = 1e-6

STPP_CRITERIA = ("stpp-min-consumption", "stpp-min-time")


class ResultNotUsableError(PlanError):
    """The solve did not succeed, so its result must not become a (successful) plan."""


def parse_numbers(text: str, name: str, count: int | None = None) -> FloatArray:
    """Parse ``"5,4,1"`` (commas and/or spaces) into floats; the error names the option."""
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        values = np.array([float(p) for p in parts], dtype=float)
    except ValueError as exc:
        raise ValueError(f"{name}: '{text}' is not a list of numbers") from exc
    if count is not None and values.shape[0] != count:
        raise ValueError(f"{name}: expected {count} numbers, got {values.shape[0]}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name}: all numbers must be finite, got '{text}'")
    return values


def parse_thrusters(text: str, name: str = "--failed") -> tuple[int, ...]:
    """Parse ``"2,3"`` into sorted 1-based thruster numbers; empty text or 'none' means none."""
    text = text.strip()
    if text.lower() in ("", "none", "-"):
        return ()
    numbers: list[int] = []
    for part in text.replace(",", " ").split():
        try:
            value = int(part)
        except ValueError as exc:
            raise ValueError(f"{name}: '{part}' is not a thruster number") from exc
        if not 1 <= value <= N_THRUSTERS:
            raise ValueError(f"{name}: thruster {value} does not exist (thrusters are 1..{N_THRUSTERS})")
        numbers.append(value)
    return tuple(sorted(set(numbers)))


def parse_thruster_sets(text: str, name: str, keywords: Mapping[str, Sequence[tuple[int, ...]]] | None = None,
                        allow_empty: bool = True) -> list[tuple[int, ...]]:
    """Parse ``"2,3;1,2,3"`` (';' between sets) into thruster sets, in order, each as
    :func:`parse_thrusters` reads it; a token that is a key of ``keywords`` (e.g. ``singles``) stands
    for its sets. Empty tokens are skipped; ``allow_empty=False`` refuses a set naming no thruster."""
    sets: list[tuple[int, ...]] = []
    for token in (t.strip() for t in text.split(";")):
        if not token:
            continue
        if keywords and token in keywords:
            sets.extend(tuple(s) for s in keywords[token])
            continue
        try:
            group = parse_thrusters(token, name)
        except ValueError as exc:
            if not keywords:
                raise
            raise ValueError(f"{exc} (or one of: {', '.join(keywords)})") from None
        if not group and not allow_empty:
            raise ValueError(f"{name}: '{token}' names no thruster")
        sets.append(group)
    return sets


def target_state(position: ArrayLike | None = None, full: ArrayLike | None = None) -> FloatArray:
    """χT from a target position (x, y, z; at rest, level) or from all 12 components."""
    if full is not None:
        return np.asarray(full, dtype=float).reshape(N_STATES)
    x = np.zeros(N_STATES)
    if position is not None:
        x[:3] = np.asarray(position, dtype=float).reshape(3)
    return x


#: What precedes the command in a plan's ``note`` (:func:`recorded_note`).
COMMAND_MARK = "command: "


def plan_command(request: Any, params_path: str | None = None) -> str:
    """The ``odin-gs plan`` command that makes ``request`` again (floats written exactly, by repr).

    The planner is deterministic, so this command reproduces the plan bit for bit on the same
    code and vehicle parameters (tests/test_planner_determinism.py re-plans the committed plans).
    """
    crit = str(request.criterion)
    kind = "stpp" if crit.startswith("stpp") else crit
    words = ["odin-gs", "plan", kind]
    if request.c_t is not None and crit.endswith("consumption"):
        words += ["--ct", repr(float(request.c_t))]
    if kind == "stpp":
        words += ["--p", str(int(request.p))]
        if request.junction is not None:
            words += ["--junction", repr(float(request.junction))]
        if crit == "stpp-min-time":
            words.append("--min-time")
    if request.failed:
        words += ["--failed", ",".join(str(int(i)) for i in request.failed)]
    bounds = getattr(request, "thrust_bounds", None)
    if bounds is not None:
        words += ["--thrust-min", *(repr(float(v)) for v in bounds[0])]
        words += ["--thrust-max", *(repr(float(v)) for v in bounds[1])]
    words += ["--grid", str(int(request.n_intervals))]
    x0 = np.asarray(request.x0, dtype=float).reshape(N_STATES)
    xT = np.asarray(request.xT, dtype=float).reshape(N_STATES)
    if np.any(x0 != 0.0):
        words += ["--initial-state", *(repr(float(v)) for v in x0)]
    if not np.array_equal(xT, target_state((5.0, 4.0, 1.0))):
        words += ["--target-state", *(repr(float(v)) for v in xT)]
    if params_path is not None:
        words += ["--params", str(params_path)]
    return " ".join(words)


def recorded_note(note: str, command: str) -> str:
    """A plan's note: the operator's text, then the command that made the plan."""
    return f"{note}; {COMMAND_MARK}{command}" if note else f"{COMMAND_MARK}{command}"


def recorded_command(note: str) -> str | None:
    """The command a plan's note records (:func:`recorded_note`), or None."""
    if COMMAND_MARK + "odin-gs " not in note:
        return None
    return note.rsplit(COMMAND_MARK, 1)[1]


def utc_now() -> str:
    """Current time as an ISO-8601 UTC string (seconds), for the plan's ``created`` field."""
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def _tidy_thrusts(thrusts: FloatArray, failed: tuple[int, ...], params: VehicleParams,
                  bounds: tuple[FloatArray, FloatArray] | None = None) -> FloatArray:
    """Remove solver round-off at the bounds and on failed thrusters; keep real violations."""
    out = np.array(thrusts, dtype=float, copy=True)
    lo, hi = (np.asarray(params.thrust_min), np.asarray(params.thrust_max)) if bounds is None else bounds
    near_lo = (out < lo) & (out >= lo - _CLIP_SLACK)
    near_hi = (out > hi) & (out <= hi + _CLIP_SLACK)
    out = np.where(near_lo, lo, np.where(near_hi, hi, out))
    if bounds is not None:  # a thrust pinned by the bounds (dead, stuck) is exactly its value
        pinned = hi - lo <= _FAILED_SLACK
        return np.where(pinned & (np.abs(out - lo) <= _CLIP_SLACK), lo, out)
    for f in failed:
        col = out[:, f - 1]
        out[:, f - 1] = np.where(np.abs(col) <= _FAILED_SLACK, 0.0, col)
    return out


def plan_from_result(
    result: Any,
    params: VehicleParams | None = None,
    *,
    note: str = "",
    allow_failed: bool = False,
    created: str | None = None,
) -> Plan:
    """Build a validated :class:`Plan` from a planner ``PlanResult``.

    Raises :class:`ResultNotUsableError` when the solve failed (unless ``allow_failed``, used only for
    ``--keep-failed`` debugging files, whose ``solver.success`` stays false), and
    :class:`~odin_fc.plan.PlanError` when the result breaks a plan rule.
    """
    params = params or default_params()
    request = result.request
    if not result.success and not allow_failed:
        raise ResultNotUsableError(f"solver: the solve did not succeed (status {result.status!r})")
    criterion = str(request.criterion)
    if criterion not in CRITERIA:
        raise PlanError(f"criterion: '{criterion}' is not one of {', '.join(CRITERIA)}")
    failed = tuple(sorted(int(f) for f in request.failed))
    raw_bounds = getattr(request, "thrust_bounds", None)
    bounds = None if raw_bounds is None else (np.asarray(raw_bounds[0], dtype=float).reshape(-1),
                                              np.asarray(raw_bounds[1], dtype=float).reshape(-1))
    stpp = criterion in STPP_CRITERIA
    junction = request.junction if request.junction is not None else params.junction_duration
    c_t = float(request.c_t) if request.c_t is not None and criterion.endswith("consumption") else None
    times = np.asarray(result.knot_times, dtype=float).copy()
    times[0] = 0.0 if abs(times[0]) <= 1e-12 else times[0]
    traj_t = np.asarray(result.times, dtype=float).reshape(-1)
    traj_x = np.asarray(result.states, dtype=float).reshape(-1, N_STATES)
    finite = bool(np.all(np.isfinite(traj_t)) and np.all(np.isfinite(traj_x)))
    if traj_t.shape[0] != traj_x.shape[0] or not finite:
        # Only a failed solve (kept for debugging) gets here; an unusable prediction is dropped.
        traj_t, traj_x = np.zeros(0), np.zeros((0, N_STATES))
    plan = Plan(
        knot_times=times,
        knot_thrusts=_tidy_thrusts(np.asarray(result.knot_thrusts, dtype=float), failed, params, bounds),
        thrust_bounds=bounds,
        criterion=criterion,
        x0=np.asarray(request.x0, dtype=float).reshape(N_STATES),
        xT=np.asarray(request.xT, dtype=float).reshape(N_STATES),
        failed=failed,
        params_sha256=params.sha256,
        c_t=c_t,
        p=int(request.p) if stpp else None,
        junction=float(junction) if stpp else None,
        predicted_consumption=finite_or_none(result.consumption),
        predicted_final_error=finite_or_none(result.final_state_error),
        predicted_times=traj_t,
        predicted_states=traj_x,
        solver=SolverInfo(
            name="ipopt",
            status=str(result.status),
            success=bool(result.success),
            iterations=int(result.iterations),
            solve_time=float(result.solve_time),
            n_variables=int(result.n_variables),
        ),
        created=created if created is not None else utc_now(),
        note=note,
    )
    validate_plan(plan, params)
    return plan


def finite_or_none(value: Any) -> float | None:
    """``value`` as a finite float, or None (not a number, NaN or infinite: a solver field left empty)."""
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if np.isfinite(f) else None
