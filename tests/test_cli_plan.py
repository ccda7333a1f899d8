"""``odin-gs plan``: exit codes, files written (or not), progress, summary, and ``plan show`` plots.

Most tests run the CLI against a small fake planner (installed as ``ground_station.planner`` for the
test) so that the command's own logic is tested in milliseconds; the tests marked ``real`` at the
end run the real planner on coarse grids.
"""

from __future__ import annotations

import io
import json
import sys
import types
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from ground_station.cli import main
from ground_station.commands.plan import default_out_name, failed_path
from ground_station.progress import SolveProgress
from odin_fc.model import VehicleModel, default_params
from odin_fc.plan import load_plan

P = default_params()
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# --- fake planner ----------------------------------------------------------------------------------


class FakePlanningError(Exception):
    pass


@dataclass(frozen=True)
class FakeRequest:
    criterion: str
    x0: np.ndarray
    xT: np.ndarray  # noqa: N815 (the planner API's name)
    failed: tuple[int, ...] = ()
    c_t: float | None = None
    n_intervals: int = 1000
    p: int = 2
    junction: float | None = None
    thrust_bounds: Any = None


def fake_solve(request: FakeRequest, params: Any = None, progress: Any = None) -> SimpleNamespace:
    """Piecewise-constant thrusts (surge plus heave) re-simulated with the real model."""
    FAKE.requests.append(request)
    if 7 in request.failed:
        raise FakePlanningError("thrusters 7 failed: target unreachable (fake)")
    for k in range(3):
        if progress is not None:
            progress({"stage": f"coarse start {k + 1}/3", "iteration": 10 * k, "objective": 20.0 - k,
                      "inf_pr": 10.0 ** -k})
    params = params or P
    t_end = 4.0 if request.c_t is None else request.c_t * 2.0
    n = request.n_intervals
    g = np.array([-2.0, -1.0, 2.0, -1.0, 2.0, -1.0, -2.0, -1.0])
    for f in request.failed:
        g[f - 1] = 0.0
    knot_times = np.repeat(np.linspace(0.0, t_end, 3), 2)[1:-1]  # 0, T/2, T/2, T
    knot_thrusts = np.vstack([g, g, 0.5 * g, 0.5 * g])
    fn = SimpleNamespace(knot_times=knot_times, knot_thrusts=knot_thrusts)

    def thrust(t: float) -> np.ndarray:
        return g if t < t_end / 2 else 0.5 * g

    times, states = VehicleModel(params).simulate(np.asarray(request.x0), thrust, t_end, t_end / n)
    success = 8 not in request.failed
    return SimpleNamespace(
        request=request, success=success, status="Solve_Succeeded" if success else "Restoration_Failed",
        iterations=57, solve_time=0.5, n_variables=20 * n, duration=t_end,
        consumption=float(np.sum(params.current(g)) * t_end * 0.75), times=times, states=states,
        knot_times=fn.knot_times, knot_thrusts=fn.knot_thrusts,
        final_state_error=float(np.linalg.norm(states[-1] - np.asarray(request.xT))), stages=[{}, {}, {}],
    )


FAKE = types.ModuleType("ground_station.planner")
FAKE.PlanRequest = FakeRequest  # type: ignore[attr-defined]
FAKE.PlanningError = FakePlanningError  # type: ignore[attr-defined]
FAKE.solve = fake_solve  # type: ignore[attr-defined]
FAKE.requests = []  # type: ignore[attr-defined]


@pytest.fixture()
def fake(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "ground_station.planner", FAKE)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    FAKE.requests.clear()
    return FAKE


def exit_code(argv: list[str]) -> int:
    """The process exit code: argparse errors raise SystemExit(2) by themselves."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


# --- plan <criterion> ------------------------------------------------------------------------------


def test_min_time_writes_a_valid_plan(fake, tmp_path, capsys):
    out = tmp_path / "plans" / "mt.json"
    rc = main(["plan", "min-time", "--target", "5,4,1", "--grid", "60", "--failed", "3", "--out", str(out),
               "--note", "cli test"])
    assert rc == 0
    plan = load_plan(out)
    assert plan.criterion == "min-time" and plan.failed == (3,) and plan.c_t is None
    np.testing.assert_array_equal(plan.xT[:3], [5, 4, 1])
    assert plan.solver.success and plan.solver.iterations == 57
    assert plan.note == "cli test; command: odin-gs plan min-time --failed 3 --grid 60"
    assert plan.predicted_times.shape == (61,)
    req = fake.requests[-1]
    assert req.n_intervals == 60 and req.failed == (3,)
    text = capsys.readouterr()
    assert "Solve summary" in text.out and "plan written to" in text.out
    assert "coarse start 3/3" in text.err  # non-terminal progress: one line per stage


def test_min_consumption_and_stpp_pass_their_options(fake, tmp_path):
    assert main(["plan", "min-consumption", "--ct", "2", "--grid", "60", "--out", str(tmp_path / "mc.json"),
                 "--quiet"]) == 0
    assert fake.requests[-1].criterion == "min-consumption" and fake.requests[-1].c_t == 2.0
    assert load_plan(tmp_path / "mc.json").c_t == 2.0
    state = ["0"] * 12
    state[2] = "1.5"
    assert main(["plan", "stpp", "--ct", "1.75", "--p", "3", "--junction", "0.8", "--failed", "2,3",
                 "--grid", "60", "--target-state", *state, "--out", str(tmp_path / "st.json"),
                 "--quiet"]) == 0
    req = fake.requests[-1]
    assert req.criterion == "stpp-min-consumption" and req.p == 3 and req.junction == 0.8
    assert req.xT[2] == 1.5 and req.failed == (2, 3)
    plan = load_plan(tmp_path / "st.json")
    assert plan.p == 3 and plan.junction == 0.8 and plan.c_t == 1.75
    assert main(["plan", "stpp", "--min-time", "--grid", "60", "--out", str(tmp_path / "smt.json"),
                 "--quiet"]) == 0
    assert fake.requests[-1].criterion == "stpp-min-time" and fake.requests[-1].c_t is None
    assert load_plan(tmp_path / "smt.json").junction == P.junction_duration


def test_default_file_name(fake, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["plan", "stpp", "--ct", "1.75", "--failed", "3,2", "--grid", "60", "--quiet"]) == 0
    assert (tmp_path / "stpp2-min-consumption-ct1.75-failed23.json").exists()
    req = SimpleNamespace(criterion="min-time", c_t=None, failed=(), p=2)
    assert default_out_name(req) == "min-time.json"
    assert failed_path(Path("plans/x.json")) == Path("plans/x.failed.json")


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["min-consumption"], "--ct"),  # cT is required
        (["min-consumption", "--ct", "0.5"], "--ct"),
        (["min-consumption", "--ct", "nan"], "--ct"),
        (["stpp", "--min-time", "--ct", "2"], "--ct"),
        (["min-time", "--failed", "9"], "thruster 9"),
        (["min-time", "--failed", "two"], "--failed"),
        (["min-time", "--target", "1,2"], "--target"),
        (["min-time", "--initial-state", "0", "0", "0"], "--initial-state: expected 12 numbers"),
        (["min-time", "--target-state", *(["0"] * 11), "x"], "--target-state"),
        (["min-time", "--grid", "5"], "--grid"),
        (["stpp", "--ct", "2", "--junction", "0"], "--junction"),
        (["min-time", "--target", "1,2,3", "--target-state", *(["0"] * 12)], "not allowed with"),
        (["min-time", "--ct", "2"], "unrecognized arguments"),
    ],
)
def test_bad_input_is_exit_2_with_a_message_and_no_file(fake, tmp_path, capsys, argv, needle):
    out = tmp_path / "x.json"
    assert exit_code(["plan", *argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err
    assert not out.exists()


def test_infeasible_is_exit_3_and_writes_nothing(fake, tmp_path, capsys):
    out = tmp_path / "x.json"
    assert main(["plan", "min-time", "--failed", "7", "--grid", "60", "--out", str(out), "--quiet"]) == 3
    assert "infeasible" in capsys.readouterr().err
    assert not out.exists() and not failed_path(out).exists()


def test_solver_failure_is_exit_3_never_a_plan(fake, tmp_path, capsys):
    out = tmp_path / "x.json"
    assert main(["plan", "min-time", "--failed", "8", "--grid", "60", "--out", str(out), "--quiet"]) == 3
    assert "solver failed" in capsys.readouterr().err
    assert not out.exists() and not failed_path(out).exists()
    assert main(["plan", "min-time", "--failed", "8", "--grid", "60", "--out", str(out), "--quiet",
                 "--keep-failed"]) == 3
    assert not out.exists()
    kept = load_plan(failed_path(out))
    assert kept.solver.success is False and kept.solver.status == "Restoration_Failed"


def test_progress_records_and_renders_without_a_terminal():
    from rich.console import Console

    console = Console(file=io.StringIO(), force_terminal=False)
    with SolveProgress("t", console=console) as prog:
        prog({"stage": "coarse", "iteration": 1, "objective": 3.0, "inf_pr": 1e-2})
        prog({"stage": "coarse", "iteration": 2, "objective": 2.0, "inf_pr": 1e-3})
        prog({"stage": "fine", "iteration": 1, "objective": 1.9, "inf_pr": 1e-1})
    assert prog.stages == ["coarse", "fine"] and prog.latest["objective"] == 1.9 and prog.updates == 3
    text = console.file.getvalue()  # type: ignore[attr-defined]
    assert text.count("coarse") == 1 and "fine" in text


# --- plan show -------------------------------------------------------------------------------------


def test_show_prints_and_plots(fake, tmp_path, capsys):
    plan_path = tmp_path / "st.json"
    assert main(["plan", "stpp", "--ct", "1.75", "--failed", "2,3", "--grid", "60", "--out", str(plan_path),
                 "--quiet"]) == 0
    capsys.readouterr()
    assert main(["plan", "show", str(plan_path), "--out-dir", str(tmp_path / "png"), "--knots"]) == 0
    out = capsys.readouterr().out
    assert "stpp-min-consumption" in out and "2, 3" in out and "Knots (4)" in out
    for name in ("st-thrusts.png", "st-trajectory.png"):
        data = (tmp_path / "png" / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 20_000  # a real figure, not an empty canvas


def test_show_rejects_a_bad_file_naming_the_field(fake, tmp_path, capsys):
    plan_path = tmp_path / "p.json"
    assert main(["plan", "min-time", "--grid", "60", "--out", str(plan_path), "--quiet"]) == 0
    doc = json.loads(plan_path.read_text())
    doc["version"] = 99
    plan_path.write_text(json.dumps(doc))
    capsys.readouterr()
    assert main(["plan", "show", str(plan_path), "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert "version" in err and "Traceback" not in err
    plan_path.write_text(plan_path.read_text()[:100])
    assert main(["plan", "show", str(plan_path), "--no-plot"]) == 2
    assert "not valid JSON" in capsys.readouterr().err
    assert main(["plan", "show", str(tmp_path / "missing.json")]) == 2


def test_show_other_params_needs_the_override(fake, tmp_path, capsys):
    plan_path = tmp_path / "p.json"
    assert main(["plan", "min-time", "--grid", "60", "--out", str(plan_path), "--quiet"]) == 0
    vehicle = json.loads((Path(__file__).resolve().parent.parent / "odin_fc/model/vehicle.json").read_text())
    vehicle["mass"] = 127.0
    other = tmp_path / "other.json"
    other.write_text(json.dumps(vehicle))
    assert main(["plan", "show", str(plan_path), "--params", str(other), "--no-plot"]) == 2
    assert "params_sha256" in capsys.readouterr().err
    assert main(["plan", "show", str(plan_path), "--params", str(other), "--no-plot",
                 "--ignore-params-hash"]) == 0


# --- the real planner, coarse grids -----------------------------------------------------------------


@pytest.fixture()
def real(monkeypatch, tmp_path, tmp_path_factory):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    # One compiled-function cache for the session (the planner keeps it under HOME otherwise).
    monkeypatch.setenv("ODIN_PLANNER_CACHE", str(tmp_path_factory.getbasetemp() / "planner-cache"))


def replay_error(plan) -> float:
    """Position miss when the knots are replayed by an independent fine RK4 (not the planner's RK2)."""
    _, states = VehicleModel(P).simulate(plan.x0, plan.thrust_at, plan.duration, 0.002)
    return float(np.linalg.norm(states[-1, :3] - plan.xT[:3]))


@pytest.mark.slow
def test_real_min_time_coarse_grid(real, tmp_path, capsys):
    out = tmp_path / "mt.json"
    rc = main(["plan", "min-time", "--grid", "150", "--out", str(out)])
    text = capsys.readouterr()
    assert rc == 0, text.err
    plan = load_plan(out)
    assert plan.solver.success and plan.criterion == "min-time" and plan.n_knots == 300
    # A coarse grid is less accurate, not a different problem: T near the paper's 17.31 s.
    assert 16.5 < plan.duration < 19.0
    assert replay_error(plan) < 0.05
    assert "Solve summary" in text.out


@pytest.mark.slow
def test_real_pool_stpp_coarse_grid_and_show(real, tmp_path, capsys):
    out = tmp_path / "pool.json"
    rc = main(["plan", "stpp", "--ct", "1.75", "--failed", "2,3", "--grid", "100", "--out", str(out),
               "--quiet"])
    assert rc == 0, capsys.readouterr().err
    plan = load_plan(out)
    assert plan.failed == (2, 3) and plan.p == 2 and plan.c_t == 1.75
    assert plan.duration == pytest.approx(1.75 * P.tmin_reference, rel=1e-9)
    assert np.all(plan.knot_thrusts[:, [1, 2]] == 0.0)
    assert replay_error(plan) < 0.05
    assert main(["plan", "show", str(out), "--out-dir", str(tmp_path)]) == 0
    assert (tmp_path / "pool-thrusts.png").read_bytes().startswith(PNG_MAGIC)


def test_real_unreachable_request_is_exit_3(real, tmp_path, capsys):
    # Every thruster failed: an LP certificate (no force or moment at all) refuses it at once.
    out = tmp_path / "x.json"
    assert main(["plan", "min-time", "--failed", "1,2,3,4,5,6,7,8", "--grid", "60", "--out", str(out),
                 "--quiet"]) == 3
    err = capsys.readouterr().err
    assert "infeasible" in err and "unreachable" in err and "Traceback" not in err
    assert not out.exists()



def test_per_thruster_bounds_reach_the_planner_and_are_recorded(fake, tmp_path):
    lo, hi = np.array(P.thrust_min, float), np.array(P.thrust_max, float)
    lo[0], hi[0] = 0.5 * lo[0], 0.5 * hi[0]  # thruster 1 weak at half
    out = tmp_path / "weak1.json"
    lo_text, hi_text = [repr(float(v)) for v in lo], [repr(float(v)) for v in hi]
    rc = main(["plan", "min-time", "--grid", "60", "--out", str(out), "--quiet",
               "--thrust-min", *lo_text, "--thrust-max", *hi_text])
    assert rc == 0
    req = fake.requests[-1]
    np.testing.assert_array_equal(req.thrust_bounds[0], lo)
    plan = load_plan(out)
    np.testing.assert_array_equal(plan.thrust_bounds[1], hi)
    assert f"--thrust-min {lo_text[0]}" in plan.note and f"--thrust-max {hi_text[0]}" in plan.note
    assert main(["plan", "min-time", "--grid", "60", "--thrust-min", *lo_text]) == 2  # both or none
