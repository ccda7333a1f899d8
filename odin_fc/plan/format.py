"""The thrust plan: a timed thrust waypoint sequence, its JSON file format and its validation.

A plan is a list of knots (t_k, γ_k[8]); the thrust between two knots is the straight line
between them. Two knots at the same time make a step (the later one applies from that time
on), so a piecewise-constant control is two knots per arc and an STPP junction is the line
between the last knot of one arc and the first of the next. ``docs/plan-format.md`` documents
every field. The same rules validate a file on the ground and an upload on the vehicle.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray, VehicleParams, default_params
from odin_fc.util.files import atomic_write_text

PLAN_FORMAT = "odin-thrust-plan"
PLAN_VERSION = 1
CRITERIA = ("min-time", "min-consumption", "stpp-min-consumption", "stpp-min-time", "manual")
#: Bounds are checked with this slack (N): plans are solved to IPOPT's tolerance, not exactly.
BOUND_TOLERANCE = 1e-6
#: A failed thruster must be at zero to within this (N).
FAILED_TOLERANCE = 1e-9
MAX_KNOTS = 10_000
#: Longest plan (s): far beyond an ODIN dive, and float32 knot times (the wire) still resolve 1 ms.
MAX_DURATION_S = 3600.0


class PlanError(ValueError):
    """A plan is malformed or breaks a rule; the message names the field."""


@dataclass(frozen=True)
class SolverInfo:
    """How the plan was computed, copied from the planner's result."""

    name: str = "ipopt"
    status: str = "unknown"
    success: bool = False
    iterations: int = 0
    solve_time: float = 0.0
    n_variables: int = 0


@dataclass(frozen=True, eq=False)
class Plan:
    """A validated thrust plan with its metadata."""

    knot_times: FloatArray  # (K,) seconds from the start of playback, non-decreasing
    knot_thrusts: FloatArray  # (K, 8) newtons, thruster 1..8 order
    criterion: str
    x0: FloatArray  # 12, initial state the plan was computed from
    xT: FloatArray  # 12, target state  # noqa: N815 (the paper's χT)
    failed: tuple[int, ...] = ()  # 1-based
    params_sha256: str = ""
    c_t: float | None = None
    p: int | None = None
    junction: float | None = None
    predicted_consumption: float | None = None  # A·s
    predicted_final_error: float | None = None  # ||χ(T) − χT|| re-simulated
    predicted_times: FloatArray = field(default_factory=lambda: np.zeros(0))
    predicted_states: FloatArray = field(default_factory=lambda: np.zeros((0, N_STATES)))
    solver: SolverInfo = field(default_factory=SolverInfo)
    created: str = ""
    note: str = ""
    #: Delivered-thrust bounds (lower (8,), upper (8,)) the plan was computed for, when a fault
    #: identification changed them (stuck [s, s], weak g x Table II); None: Table II, failed at 0 N.
    thrust_bounds: tuple[FloatArray, FloatArray] | None = None

    @property
    def duration(self) -> float:
        """Length of the plan in seconds (time of the last knot)."""
        return float(self.knot_times[-1])

    @property
    def n_knots(self) -> int:
        """Number of thrust waypoints."""
        return int(self.knot_times.shape[0])

    def thrust_at(self, t: float) -> FloatArray:
        """Thrust (8,) at time ``t``: linear between knots, right value at a step, zero outside."""
        times = self.knot_times
        if t < times[0] or t > times[-1]:
            return np.zeros(N_THRUSTERS)
        k = int(np.searchsorted(times, t, side="right")) - 1
        if k >= len(times) - 1:
            return np.array(self.knot_thrusts[-1], dtype=float)
        t0, t1 = times[k], times[k + 1]
        g0, g1 = self.knot_thrusts[k], self.knot_thrusts[k + 1]
        if t1 <= t0:
            return np.array(g1, dtype=float)
        a = (t - t0) / (t1 - t0)
        return np.asarray((1.0 - a) * g0 + a * g1, dtype=float)

    @property
    def plan_id(self) -> int:
        """32-bit identity of what the vehicle executes (knots, failed set), sent in MAVLink plan items."""
        return plan_identity(self.knot_times, self.knot_thrusts, self.failed)


def plan_identity(knot_times: FloatArray, knot_thrusts: FloatArray, failed: tuple[int, ...] = ()) -> int:
    """Hash of the executable content as float32 (what MAVLink carries); never 0."""
    h = hashlib.sha256()
    h.update(np.asarray(knot_times, dtype="<f4").tobytes())
    h.update(np.asarray(knot_thrusts, dtype="<f4").tobytes())
    h.update(bytes(failed))
    value = int.from_bytes(h.digest()[:4], "little")
    return value or 1


# --- validation ---------------------------------------------------------------------------------


def _finite_array(value: Any, name: str, shape: tuple[int | None, ...]) -> FloatArray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise PlanError(f"{name}: not an array of numbers") from exc
    if arr.ndim != len(shape) or any(s is not None and arr.shape[i] != s for i, s in enumerate(shape)):
        want = " x ".join("K" if s is None else str(s) for s in shape)
        raise PlanError(f"{name}: expected shape {want}, got {' x '.join(map(str, arr.shape)) or 'scalar'}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0].tolist()
        raise PlanError(f"{name}: non-finite value at index {bad}")
    return arr


def validate_plan(plan: Plan, params: VehicleParams | None = None, check_params_hash: bool = True) -> None:
    """Check every rule of an executable plan; raise :class:`PlanError` naming the field."""
    params = params or default_params()
    times, thrusts = plan.knot_times, plan.knot_thrusts
    k = times.shape[0]
    if k < 2:
        raise PlanError("knots: a plan needs at least 2 knots")
    if k > MAX_KNOTS:
        raise PlanError(f"knots: {k} knots is more than the limit of {MAX_KNOTS}")
    if thrusts.shape != (k, N_THRUSTERS):
        raise PlanError(f"knots.thrust: expected {k} x {N_THRUSTERS}, got {thrusts.shape}")
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(thrusts))):
        raise PlanError("knots: non-finite time or thrust")
    if abs(times[0]) > 1e-9:
        raise PlanError(f"knots.t[0]: the first knot must be at t = 0, got {times[0]}")
    steps = np.diff(times)
    if np.any(steps < 0):
        i = int(np.argmax(steps < 0)) + 1
        raise PlanError(f"knots.t[{i}]: times must not decrease ({times[i - 1]} then {times[i]})")
    if k >= 3 and np.any((steps[:-1] == 0) & (steps[1:] == 0)):
        i = int(np.argmax((steps[:-1] == 0) & (steps[1:] == 0))) + 1
        raise PlanError(f"knots.t[{i}]: at most two knots may share a time (a step)")
    if times[-1] <= 0:
        raise PlanError("knots.t: the plan has zero duration")
    if times[-1] > MAX_DURATION_S:
        raise PlanError(f"knots.t: the plan lasts {times[-1]:g} s, more than the limit of "
                        f"{MAX_DURATION_S:g} s")
    lo, hi = params.thrust_min, params.thrust_max
    if plan.thrust_bounds is not None:
        lo, hi = _validate_bounds(plan.thrust_bounds, params)
    for j in range(N_THRUSTERS):
        col = thrusts[:, j]
        if np.any(col < lo[j] - BOUND_TOLERANCE) or np.any(col > hi[j] + BOUND_TOLERANCE):
            i = int(np.argmax((col < lo[j] - BOUND_TOLERANCE) | (col > hi[j] + BOUND_TOLERANCE)))
            raise PlanError(
                f"knots.thrust[{i}][{j}]: thruster {j + 1} asked {col[i]:.4f} N, "
                f"outside its bounds [{lo[j]}, {hi[j]}] N"
            )
    for f in plan.failed:
        if not 1 <= f <= N_THRUSTERS:
            raise PlanError(f"failed_thrusters: {f} is not a thruster number 1..{N_THRUSTERS}")
        if np.any(np.abs(thrusts[:, f - 1]) > FAILED_TOLERANCE):
            raise PlanError(f"knots.thrust: failed thruster {f} must be at 0 N throughout")
    if plan.criterion not in CRITERIA:
        raise PlanError(f"criterion: '{plan.criterion}' is not one of {', '.join(CRITERIA)}")
    for name, vec in (("x0", plan.x0), ("xT", plan.xT)):
        if vec.shape != (N_STATES,) or not np.all(np.isfinite(vec)):
            raise PlanError(f"{name}: expected {N_STATES} finite numbers")
    if plan.c_t is not None and not (math.isfinite(plan.c_t) and plan.c_t >= 1.0):
        raise PlanError(f"c_t: must be a finite number >= 1, got {plan.c_t}")
    if plan.junction is not None and not (math.isfinite(plan.junction) and plan.junction >= 0.0):
        raise PlanError(f"junction: must be a finite number of seconds >= 0, got {plan.junction}")
    if plan.p is not None and (isinstance(plan.p, bool) or not isinstance(plan.p, int) or plan.p < 0):
        raise PlanError(f"p: expected a non-negative integer or null, got {plan.p!r}")
    for name, value in (("predicted.consumption", plan.predicted_consumption),
                        ("predicted.final_state_error", plan.predicted_final_error)):
        if value is not None and not math.isfinite(value):
            raise PlanError(f"{name}: expected a finite number or null, got {value}")
    _validate_trajectory(plan.predicted_times, plan.predicted_states)
    if check_params_hash and plan.params_sha256 and plan.params_sha256 != params.sha256:
        raise PlanError(
            "vehicle.params_sha256: the plan was computed for other vehicle parameters "
            f"({plan.params_sha256[:12]}…, this vehicle has {params.sha256[:12]}…)"
        )


def _validate_bounds(bounds: Any, params: VehicleParams) -> tuple[FloatArray, FloatArray]:
    """Per-thruster delivered-thrust bounds: 8 + 8 finite numbers, lower <= upper, within Table II."""
    try:
        lo_raw, hi_raw = bounds
    except (TypeError, ValueError) as exc:
        raise PlanError("thrust_bounds: expected (min, max), each 8 numbers") from exc
    lo = _finite_array(lo_raw, "thrust_bounds.min", (N_THRUSTERS,))
    hi = _finite_array(hi_raw, "thrust_bounds.max", (N_THRUSTERS,))
    tmin, tmax = np.asarray(params.thrust_min, float), np.asarray(params.thrust_max, float)
    for j in range(N_THRUSTERS):
        if lo[j] > hi[j] + BOUND_TOLERANCE:
            raise PlanError(f"thrust_bounds: thruster {j + 1} has min {lo[j]} N above max {hi[j]} N")
        if lo[j] < tmin[j] - BOUND_TOLERANCE or hi[j] > tmax[j] + BOUND_TOLERANCE:
            raise PlanError(f"thrust_bounds: thruster {j + 1} [{lo[j]}, {hi[j]}] N is outside its "
                            f"Table II bounds [{tmin[j]}, {tmax[j]}] N")
    return lo, hi


def _validate_trajectory(times: FloatArray, states: FloatArray) -> None:
    """The predicted trajectory: matching shapes, finite, times never decreasing."""
    if times.ndim != 1 or states.shape != (times.shape[0], N_STATES):
        raise PlanError(
            f"predicted.trajectory.state: expected {times.shape[0]} x {N_STATES}, got {states.shape}"
        )
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(states))):
        raise PlanError("predicted.trajectory: non-finite time or state")
    if times.size > 1 and np.any(np.diff(times) < 0):
        i = int(np.argmax(np.diff(times) < 0)) + 1
        raise PlanError(f"predicted.trajectory.t[{i}]: times must not decrease")


# --- JSON ---------------------------------------------------------------------------------------


def plan_to_dict(plan: Plan) -> dict[str, Any]:
    """The JSON document of a plan (version 1), with its checksum."""
    doc: dict[str, Any] = {
        "format": PLAN_FORMAT,
        "version": PLAN_VERSION,
        "created": plan.created,
        "note": plan.note,
        "vehicle": {"params_sha256": plan.params_sha256},
        "criterion": plan.criterion,
        "duration": plan.duration,
        "c_t": plan.c_t,
        "p": plan.p,
        "junction": plan.junction,
        "failed_thrusters": list(plan.failed),
        **({"thrust_bounds": {"min": np.asarray(plan.thrust_bounds[0], float).tolist(),
                              "max": np.asarray(plan.thrust_bounds[1], float).tolist()}}
           if plan.thrust_bounds is not None else {}),
        "x0": plan.x0.tolist(),
        "xT": plan.xT.tolist(),
        "plan_id": plan.plan_id,
        "knots": {"t": plan.knot_times.tolist(), "thrust": plan.knot_thrusts.tolist()},
        "predicted": {
            "consumption": plan.predicted_consumption,
            "final_state_error": plan.predicted_final_error,
            "trajectory": {"t": plan.predicted_times.tolist(), "state": plan.predicted_states.tolist()},
        },
        "solver": {
            "name": plan.solver.name,
            "status": plan.solver.status,
            "success": plan.solver.success,
            "iterations": plan.solver.iterations,
            "solve_time": plan.solver.solve_time,
            "n_variables": plan.solver.n_variables,
        },
    }
    doc["checksum"] = _checksum(doc)
    return doc


def _checksum(doc: dict[str, Any]) -> str:
    body = {k: v for k, v in doc.items() if k != "checksum"}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _get(doc: dict[str, Any], path: str) -> Any:
    node: Any = doc
    for part in path.split("."):
        if not isinstance(node, dict) or part not in node:
            raise PlanError(f"{path}: missing field")
        node = node[part]
    return node


def _optional_float(doc: dict[str, Any], path: str) -> float | None:
    try:
        value = _get(doc, path)
    except PlanError:
        return None
    if value is None:
        return None
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        raise PlanError(f"{path}: expected a finite number or null, got {value!r}")
    return float(value)


def _solver_info(doc: dict[str, Any]) -> SolverInfo:
    """The ``solver`` object, type-checked field by field (a wrong type names the field)."""
    success = doc.get("success", False)
    if not isinstance(success, bool):
        raise PlanError(f"solver.success: expected true or false, got {success!r}")
    ints: dict[str, int] = {}
    for key in ("iterations", "n_variables"):
        value = doc.get(key, 0)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise PlanError(f"solver.{key}: expected a non-negative integer, got {value!r}")
        ints[key] = value
    solve_time = doc.get("solve_time", 0.0)
    if (isinstance(solve_time, bool) or not isinstance(solve_time, (int, float))
            or not math.isfinite(solve_time) or solve_time < 0):
        raise PlanError(f"solver.solve_time: expected a non-negative number, got {solve_time!r}")
    return SolverInfo(
        name=str(doc.get("name", "unknown")),
        status=str(doc.get("status", "unknown")),
        success=success,
        iterations=ints["iterations"],
        solve_time=float(solve_time),
        n_variables=ints["n_variables"],
    )


def plan_from_dict(doc: Any, params: VehicleParams | None = None, check_params_hash: bool = True) -> Plan:
    """Parse and validate a plan document; raise :class:`PlanError` naming the bad field."""
    try:
        return _plan_from_dict(doc, params, check_params_hash)
    except RecursionError as exc:  # a value nested thousands deep (the checksum walks it)
        raise PlanError("plan: a value is nested too deeply") from exc
    except OverflowError as exc:  # an integer too large for a float
        raise PlanError(f"plan: a number is out of range ({exc})") from exc


def _plan_from_dict(doc: Any, params: VehicleParams | None, check_params_hash: bool) -> Plan:
    if not isinstance(doc, dict):
        raise PlanError("plan: the document must be a JSON object")
    if doc.get("format") != PLAN_FORMAT:
        raise PlanError(f"format: expected '{PLAN_FORMAT}', got {doc.get('format')!r}")
    if isinstance(doc.get("version"), bool) or doc.get("version") != PLAN_VERSION:
        raise PlanError(f"version: this software reads version {PLAN_VERSION}, got {doc.get('version')!r}")
    if "checksum" in doc and doc["checksum"] != _checksum(doc):
        raise PlanError("checksum: the file does not match its checksum (corrupt or edited by hand)")
    times = _finite_array(_get(doc, "knots.t"), "knots.t", (None,))
    thrusts = _finite_array(_get(doc, "knots.thrust"), "knots.thrust", (None, N_THRUSTERS))
    failed_raw = _get(doc, "failed_thrusters")
    if not isinstance(failed_raw, list) or not all(isinstance(i, int) and not isinstance(i, bool)
                                                   for i in failed_raw):
        raise PlanError("failed_thrusters: expected a list of thruster numbers")
    traj_t = _finite_array(_get(doc, "predicted.trajectory.t"), "predicted.trajectory.t", (None,))
    traj_x = np.zeros((0, N_STATES))
    if traj_t.size:
        traj_x = _finite_array(
            _get(doc, "predicted.trajectory.state"), "predicted.trajectory.state", (traj_t.size, N_STATES)
        )
    solver_doc = doc.get("solver") or {}
    if not isinstance(solver_doc, dict):
        raise PlanError("solver: expected an object")
    p_value = doc.get("p")
    if p_value is not None and (isinstance(p_value, bool) or not isinstance(p_value, int) or p_value < 0):
        raise PlanError(f"p: expected a non-negative integer or null, got {p_value!r}")
    bounds = None
    if doc.get("thrust_bounds") is not None:  # absent in files written before per-thruster bounds
        bounds_doc = doc["thrust_bounds"]
        if not isinstance(bounds_doc, dict):
            raise PlanError("thrust_bounds: expected an object {min: [8], max: [8]}")
        bounds = (_finite_array(bounds_doc.get("min"), "thrust_bounds.min", (N_THRUSTERS,)),
                  _finite_array(bounds_doc.get("max"), "thrust_bounds.max", (N_THRUSTERS,)))
    plan = Plan(
        knot_times=times,
        knot_thrusts=thrusts,
        thrust_bounds=bounds,
        criterion=str(_get(doc, "criterion")),
        x0=_finite_array(_get(doc, "x0"), "x0", (N_STATES,)),
        xT=_finite_array(_get(doc, "xT"), "xT", (N_STATES,)),
        failed=tuple(sorted(set(failed_raw))),
        params_sha256=str(_get(doc, "vehicle.params_sha256")),
        c_t=_optional_float(doc, "c_t"),
        p=p_value,
        junction=_optional_float(doc, "junction"),
        predicted_consumption=_optional_float(doc, "predicted.consumption"),
        predicted_final_error=_optional_float(doc, "predicted.final_state_error"),
        predicted_times=traj_t,
        predicted_states=traj_x,
        solver=_solver_info(solver_doc),
        created=str(doc.get("created") or ""),
        note=str(doc.get("note") or ""),
    )
    validate_plan(plan, params, check_params_hash)
    duration = _optional_float(doc, "duration")
    if duration is not None and abs(duration - plan.duration) > 1e-6:
        raise PlanError(f"duration: {duration} does not match the last knot time {plan.duration}")
    return plan


def load_plan(path: str | Path, params: VehicleParams | None = None, check_params_hash: bool = True) -> Plan:
    """Read and validate a plan file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise PlanError(f"{path}: cannot read ({exc.strerror})") from exc
    except UnicodeDecodeError as exc:
        raise PlanError(f"{path}: not a plan file (not UTF-8 text at byte {exc.start})") from exc
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PlanError(f"{path}: not valid JSON (line {exc.lineno}: {exc.msg})") from exc
    except RecursionError as exc:  # "[[[[...": nested deeper than the parser's stack allows
        raise PlanError(f"{path}: not a plan file (JSON nested too deeply)") from exc
    except ValueError as exc:  # e.g. an integer of more than 4300 digits (sys.get_int_max_str_digits)
        raise PlanError(f"{path}: not a plan file ({exc})") from exc
    try:
        return plan_from_dict(doc, params, check_params_hash)
    except PlanError as exc:
        raise PlanError(f"{path}: {exc}") from exc


def save_plan(plan: Plan, path: str | Path, params: VehicleParams | None = None) -> Path:
    """Validate, then write atomically (temp file, fsync, rename): a crash never leaves half a plan."""
    validate_plan(plan, params)
    # Compact: a full-grid plan has thousands of knots and samples; `odin-gs plan show` is the reader.
    text = json.dumps(plan_to_dict(plan), separators=(",", ":"), allow_nan=False)
    return atomic_write_text(path, text)
