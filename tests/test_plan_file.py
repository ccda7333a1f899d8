"""Plan files: every validation rule rejects a bad file with a message naming the field;
the PlanResult -> Plan conversion never turns a failed solve into a plan; reference plans load."""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pytest

from ground_station.planner_io import (
    ResultNotUsableError,
    parse_numbers,
    parse_thrusters,
    plan_from_result,
    target_state,
)
from odin_fc.model import VehicleModel, default_params
from odin_fc.plan import Plan, PlanError, SolverInfo, load_plan, plan_from_dict, plan_to_dict, save_plan
from odin_fc.plan.format import _checksum

P = default_params()
PLANS_DIR = Path(__file__).resolve().parent.parent / "plans"


def make_plan(failed: tuple[int, ...] = (3,)) -> Plan:
    """A small STPP-shaped plan: two constant arcs joined by a 1 s junction, thruster 3 at 0."""
    g1 = np.array([-3.0, -2.0, 0.0, -2.0, 2.0, -2.0, 1.0, -2.0])
    g2 = np.array([2.0, 1.0, 0.0, 1.0, -1.0, 1.0, -1.5, 1.0])
    for f in failed:
        g1[f - 1] = g2[f - 1] = 0.0
    times = np.array([0.0, 2.0, 3.0, 5.0])
    thrusts = np.vstack([g1, g1, g2, g2])
    plan = Plan(knot_times=times, knot_thrusts=thrusts, criterion="stpp-min-consumption",
                x0=np.zeros(12), xT=np.zeros(12), failed=failed, params_sha256=P.sha256, c_t=1.5, p=1,
                junction=1.0, solver=SolverInfo(status="Solve_Succeeded", success=True, iterations=12))
    t, x = VehicleModel(P).simulate(plan.x0, plan.thrust_at, plan.duration, 0.1)
    return replace(plan, predicted_times=t, predicted_states=x, predicted_consumption=12.5,
                   xT=x[-1].copy(), predicted_final_error=0.0)


@pytest.fixture()
def doc() -> dict:
    return plan_to_dict(make_plan())


def resealed(doc: dict) -> dict:
    """Recompute the checksum so that the rule under test, not the checksum, is what fails."""
    out = copy.deepcopy(doc)
    out["checksum"] = _checksum(out)
    return out


def rejects(doc: dict, *fragments: str) -> str:
    with pytest.raises(PlanError) as info:
        plan_from_dict(doc)
    msg = str(info.value)
    for frag in fragments:
        assert frag in msg, f"{frag!r} not in {msg!r}"
    return msg


# --- round trip ---------------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path):
    plan = make_plan()
    path = save_plan(plan, tmp_path / "p.json")
    back = load_plan(path)
    np.testing.assert_array_equal(back.knot_times, plan.knot_times)
    np.testing.assert_array_equal(back.knot_thrusts, plan.knot_thrusts)
    np.testing.assert_array_equal(back.predicted_states, plan.predicted_states)
    assert back.failed == (3,) and back.c_t == 1.5 and back.p == 1 and back.junction == 1.0
    assert back.plan_id == plan.plan_id
    assert back.solver.success and back.solver.iterations == 12
    assert not list(tmp_path.glob(".p.json.*")), "atomic save left a temp file behind"
    assert path.stat().st_mode & 0o044, "plan file must be readable by others (mkstemp makes 0600)"


def test_interpolation_is_linear_between_knots_and_steps_at_equal_times():
    plan = make_plan()
    np.testing.assert_allclose(plan.thrust_at(2.5), 0.5 * (plan.knot_thrusts[1] + plan.knot_thrusts[2]))
    np.testing.assert_allclose(plan.thrust_at(1.0), plan.knot_thrusts[0])
    np.testing.assert_allclose(plan.thrust_at(6.0), np.zeros(8))


# --- every rule, the message names the field ------------------------------------------------------


def test_bad_version(doc):
    doc["version"] = 2
    rejects(resealed(doc), "version")


def test_version_true_is_not_version_1(doc):
    doc["version"] = True
    rejects(resealed(doc), "version")


def test_bad_format(doc):
    doc["format"] = "ardupilot-mission"
    rejects(resealed(doc), "format")


def test_not_an_object():
    with pytest.raises(PlanError, match="JSON object"):
        plan_from_dict([1, 2, 3])


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_thrust(doc, value):
    doc["knots"]["thrust"][1][4] = value
    rejects(resealed(doc), "knots.thrust", "non-finite", "[1, 4]")


def test_non_finite_time(doc):
    doc["knots"]["t"][2] = float("nan")
    rejects(resealed(doc), "knots.t", "non-finite")


def test_non_finite_from_json_text(tmp_path, doc):
    # Python's json writes and reads the non-standard token Infinity: the loader must catch it.
    doc["predicted"]["consumption"] = float("inf")
    path = tmp_path / "inf.json"
    path.write_text(json.dumps(resealed(doc)))
    assert "Infinity" in path.read_text()
    with pytest.raises(PlanError, match=r"predicted\.consumption"):
        load_plan(path)


def test_decreasing_times(doc):
    doc["knots"]["t"][2] = 1.5  # 0, 2, 1.5, 5
    rejects(resealed(doc), "knots.t[2]", "decrease")


def test_three_knots_at_one_time(doc):
    doc["knots"]["t"] = [0.0, 2.0, 2.0, 2.0]
    doc["duration"] = 2.0
    rejects(resealed(doc), "knots.t[", "two knots")


def test_first_knot_not_at_zero(doc):
    doc["knots"]["t"][0] = 0.5
    rejects(resealed(doc), "knots.t[0]")


@pytest.mark.parametrize("thruster", range(1, 9))
@pytest.mark.parametrize("side", ["min", "max"])
def test_out_of_bounds_per_thruster(thruster, side):
    doc = plan_to_dict(make_plan(failed=()))
    j = thruster - 1
    bound = P.thrust_min[j] if side == "min" else P.thrust_max[j]
    doc["knots"]["thrust"][2][j] = float(bound) + (-0.01 if side == "min" else 0.01)
    msg = rejects(resealed(doc), f"knots.thrust[2][{j}]", f"thruster {thruster}")
    assert f"{bound}" in msg  # the bound that was broken is shown


@pytest.mark.parametrize("thruster", range(1, 9))
def test_exactly_at_the_bound_is_accepted(thruster):
    doc = plan_to_dict(make_plan(failed=()))
    doc["knots"]["thrust"][2][thruster - 1] = float(P.thrust_max[thruster - 1])
    plan_from_dict(resealed(doc))


def test_failed_thruster_nonzero(doc):
    doc["knots"]["thrust"][1][2] = 0.5  # thruster 3 is in failed_thrusters
    rejects(resealed(doc), "failed thruster 3", "knots.thrust")


def test_failed_thruster_number_out_of_range(doc):
    doc["failed_thrusters"] = [9]
    rejects(resealed(doc), "failed_thrusters", "9")


def test_failed_thrusters_not_numbers(doc):
    doc["failed_thrusters"] = ["two"]
    rejects(resealed(doc), "failed_thrusters")


@pytest.mark.parametrize(
    ("path", "value", "field"),
    [
        (("knots", "thrust"), [[0.0] * 7] * 4, "knots.thrust"),
        (("knots", "thrust"), [[0.0] * 8] * 3, "knots.thrust"),
        (("knots", "t"), [[0.0, 1.0]], "knots.t"),
        (("x0",), [0.0] * 11, "x0"),
        (("xT",), "five", "xT"),
        (("predicted", "trajectory", "state"), [[0.0] * 12], "predicted.trajectory.state"),
    ],
)
def test_wrong_shape(doc, path, value, field):
    node = doc
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    rejects(resealed(doc), field)


def test_single_knot(doc):
    doc["knots"] = {"t": [0.0], "thrust": [[0.0] * 8]}
    doc["duration"] = 0.0
    rejects(resealed(doc), "knots")


def test_missing_field(doc):
    del doc["knots"]["thrust"]
    rejects(resealed(doc), "knots.thrust", "missing")


def test_checksum_mismatch(doc):
    doc["knots"]["thrust"][1][0] = -3.5  # a valid value, but edited after writing
    rejects(doc, "checksum")


def test_wrong_params_hash(doc):
    doc["vehicle"]["params_sha256"] = "0" * 64
    rejects(resealed(doc), "vehicle.params_sha256")
    plan_from_dict(resealed(doc), check_params_hash=False)  # shown, e.g. by `plan show --ignore-params-hash`


def test_duration_must_match_last_knot(doc):
    doc["duration"] = 4.0
    rejects(resealed(doc), "duration")


def test_criterion_unknown(doc):
    doc["criterion"] = "fastest"
    rejects(resealed(doc), "criterion")


def test_c_t_below_one(doc):
    doc["c_t"] = 0.5
    rejects(resealed(doc), "c_t")


@pytest.mark.parametrize("value", [True, -1, 1.5])
def test_bad_p(doc, value):
    doc["p"] = value
    rejects(resealed(doc), "p:")


def test_negative_junction(doc):
    doc["junction"] = -1.2
    rejects(resealed(doc), "junction")


@pytest.mark.parametrize(
    ("key", "value"), [("iterations", "many"), ("iterations", [1]), ("success", "yes"), ("solve_time", -1)]
)
def test_bad_solver_fields(doc, key, value):
    doc["solver"][key] = value
    rejects(resealed(doc), f"solver.{key}")


def test_trajectory_times_decreasing(doc):
    doc["predicted"]["trajectory"]["t"][3] = -1.0
    rejects(resealed(doc), "predicted.trajectory.t[3]")


def test_truncated_json(tmp_path, doc):
    text = json.dumps(doc, indent=1)
    path = tmp_path / "cut.json"
    path.write_text(text[: len(text) // 2])
    with pytest.raises(PlanError, match=r"cut\.json: not valid JSON \(line \d+"):
        load_plan(path)


def test_binary_garbage(tmp_path):
    path = tmp_path / "garbage.json"
    path.write_bytes(b"\xff\xfe\x00\x81binary")
    with pytest.raises(PlanError, match=r"garbage\.json: not a plan file"):
        load_plan(path)


def test_missing_file(tmp_path):
    with pytest.raises(PlanError, match="cannot read"):
        load_plan(tmp_path / "nope.json")


def test_save_refuses_an_invalid_plan(tmp_path):
    plan = make_plan()
    bad = replace(plan, knot_thrusts=plan.knot_thrusts + np.array([0, 0, 1.0, 0, 0, 0, 0, 0]))
    with pytest.raises(PlanError, match="failed thruster 3"):
        save_plan(bad, tmp_path / "bad.json")
    assert not (tmp_path / "bad.json").exists()
    nan = replace(plan, predicted_consumption=float("nan"))
    with pytest.raises(PlanError, match=r"predicted\.consumption"):
        save_plan(nan, tmp_path / "nan.json")


# --- PlanResult -> Plan ---------------------------------------------------------------------------


@dataclass(frozen=True)
class FakeRequest:
    criterion: str = "stpp-min-consumption"
    x0: np.ndarray = field(default_factory=lambda: np.zeros(12))
    xT: np.ndarray = field(default_factory=lambda: np.zeros(12))  # noqa: N815
    failed: tuple[int, ...] = (3,)
    c_t: float | None = 1.5
    n_intervals: int = 60
    p: int = 1
    junction: float | None = None


@dataclass
class FakeResult:
    request: FakeRequest
    success: bool
    status: str
    knot_times: np.ndarray
    knot_thrusts: np.ndarray
    times: np.ndarray
    states: np.ndarray
    iterations: int = 30
    solve_time: float = 1.0
    n_variables: int = 500
    duration: float = 5.0
    consumption: float = 12.5
    final_state_error: float = 1e-6
    stages: list = field(default_factory=list)


def fake_result(success: bool = True, **changes) -> FakeResult:
    plan = make_plan()
    res = FakeResult(FakeRequest(), success, "Solve_Succeeded" if success else "Infeasible_Problem_Detected",
                     plan.knot_times, plan.knot_thrusts, plan.predicted_times, plan.predicted_states)
    for k, v in changes.items():
        setattr(res, k, v)
    return res


def test_plan_from_result_carries_the_metadata():
    plan = plan_from_result(fake_result(), P, note="unit test")
    assert plan.criterion == "stpp-min-consumption" and plan.failed == (3,)
    assert plan.c_t == 1.5 and plan.p == 1
    assert plan.junction == P.junction_duration  # request left it at the default
    assert plan.params_sha256 == P.sha256
    assert plan.solver.success and plan.solver.iterations == 30 and plan.solver.n_variables == 500
    assert plan.predicted_consumption == 12.5 and plan.note == "unit test" and plan.created.endswith("Z")


def test_min_time_plan_has_no_ct_p_junction():
    res = fake_result(request=FakeRequest(criterion="min-time", c_t=None))
    plan = plan_from_result(res, P)
    assert plan.c_t is None and plan.p is None and plan.junction is None


def test_failed_solve_is_never_a_plan():
    with pytest.raises(ResultNotUsableError, match="did not succeed"):
        plan_from_result(fake_result(success=False), P)
    kept = plan_from_result(fake_result(success=False), P, allow_failed=True)
    assert kept.solver.success is False


def test_solver_round_off_is_tidied_but_real_violations_rejected():
    res = fake_result()
    thrusts = res.knot_thrusts.copy()
    thrusts[1, 0] = P.thrust_min[0] - 5e-7  # IPOPT bound relaxation
    thrusts[2, 2] = 3e-8  # failed thruster 3, round-off
    res.knot_thrusts = thrusts
    plan = plan_from_result(res, P)
    assert plan.knot_thrusts[1, 0] == P.thrust_min[0] and plan.knot_thrusts[2, 2] == 0.0
    thrusts = thrusts.copy()
    thrusts[2, 2] = 0.2
    res.knot_thrusts = thrusts
    with pytest.raises(PlanError, match="failed thruster 3"):
        plan_from_result(res, P)


def test_argument_parsers():
    np.testing.assert_array_equal(parse_numbers("5, 4 1", "--target", 3), [5, 4, 1])
    with pytest.raises(ValueError, match="--target: expected 3 numbers"):
        parse_numbers("5,4", "--target", 3)
    with pytest.raises(ValueError, match="--target"):
        parse_numbers("5,x,1", "--target", 3)
    assert parse_thrusters("3,2,3") == (2, 3) and parse_thrusters("none") == ()
    with pytest.raises(ValueError, match="thruster 9"):
        parse_thrusters("9")
    np.testing.assert_array_equal(target_state((5, 4, 1))[:4], [5, 4, 1, 0])


# --- the committed reference plans ------------------------------------------------------------------


REFERENCE = sorted(PLANS_DIR.glob("*.json")) if PLANS_DIR.is_dir() else []
REQUIRED = {  # name: (criterion, failed, cT)
    "min-time.json": ("min-time", (), None),
    "min-consumption-ct2.json": ("min-consumption", (), 2.0),
    "stpp2-ct2.json": ("stpp-min-consumption", (), 2.0),
    "min-time-failed3.json": ("min-time", (3,), None),
    "pool-stpp2-failed23-ct1.75.json": ("stpp-min-consumption", (2, 3), 1.75),
}


@pytest.mark.parametrize("name", sorted(REQUIRED))
def test_required_reference_plans_are_committed(name):
    plan = load_plan(PLANS_DIR / name)
    criterion, failed, c_t = REQUIRED[name]
    assert (plan.criterion, plan.failed, plan.c_t) == (criterion, failed, c_t)
    np.testing.assert_array_equal(plan.x0, np.zeros(12))
    np.testing.assert_array_equal(plan.xT, [5, 4, 1] + [0] * 9)
    if c_t is not None:
        assert plan.duration == pytest.approx(c_t * P.tmin_reference, rel=1e-9)
    if criterion.startswith("stpp"):
        assert plan.p == 2 and plan.junction == P.junction_duration


@pytest.mark.parametrize("path", REFERENCE, ids=[p.name for p in REFERENCE])
def test_reference_plans_load_and_reach_their_target(path):
    plan = load_plan(path)
    assert plan.solver.success
    assert plan.predicted_times.size > 0
    # Independent check: replay the knots with a fine RK4 and compare with the target.
    _, states = VehicleModel(P).simulate(plan.x0, plan.thrust_at, plan.duration, 0.005)
    assert np.linalg.norm(states[-1, :3] - plan.xT[:3]) < 0.05, "position misses the target by > 5 cm"
