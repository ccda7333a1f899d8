"""Ground side of the thruster-failure recovery: frames, the replanners, telemetry parsing, and
(slow) whole SITL missions that lose thrusters mid-plan, flown through `odin-gs mission run`'s runner.
"""

from __future__ import annotations

import math
import signal
from types import SimpleNamespace

import numpy as np
import pytest

from ground_station.mission.monitor import TelemetryMonitor
from ground_station.mission.replan import (
    ReplanError,
    RolloutReplanner,
    StppReplanner,
    relative_to,
    replan,
    replan_frame,
)
from odin_fc.executor.playback import relative_state
from odin_fc.link.telemetry import euler_to_quaternion
from odin_fc.model import VehicleModel, default_params
from odin_fc.model.frames import from_plan_frame

TARGET = np.array([5.0, 4.0, 1.0] + [0.0] * 9)


def moving_state() -> np.ndarray:
    s = np.zeros(12)
    s[0:6] = [2.0, 1.2, 0.45, 0.01, -0.02, 0.6]
    s[6:12] = [0.12, -0.03, 0.02, 0.0, 0.0, 0.01]
    return s


def test_relative_to_is_the_vehicles_plan_frame_and_inverts():
    anchor, state = moving_state(), TARGET.copy()
    np.testing.assert_allclose(relative_to(anchor, state), relative_state(anchor, state))
    back = from_plan_frame(anchor, relative_to(anchor, state)[None, :])[0]
    np.testing.assert_allclose(back, state, atol=1e-12)


def test_replan_frame_zeroes_position_and_heading_but_keeps_motion():
    x0, xt = replan_frame(moving_state(), TARGET)
    np.testing.assert_allclose(x0[[0, 1, 2, 5]], 0.0, atol=1e-12)
    np.testing.assert_allclose(x0[[3, 4]], moving_state()[[3, 4]])
    np.testing.assert_allclose(x0[6:12], moving_state()[6:12])  # not from rest
    d = np.hypot(*(TARGET[0:2] - moving_state()[0:2]))
    assert math.hypot(xt[0], xt[1]) == pytest.approx(d)
    assert xt[5] == pytest.approx(-0.6)


@pytest.mark.parametrize("replanner", [StppReplanner, RolloutReplanner], ids=["stpp", "rollout"])
def test_replan_from_a_moving_state_reaches_the_target_without_the_failed_thruster(replanner):
    result = replan(replanner(), moving_state(), TARGET, (6,))
    plan = result.plan
    assert plan.failed == (6,) and np.all(plan.knot_thrusts[:, 5] == 0.0)
    # Independent check: re-simulate the plan (finer step) from its x0, then map into the mission frame.
    _, states = VehicleModel().simulate(plan.x0, plan.thrust_at, plan.duration, 0.01)
    end = from_plan_frame(moving_state(), states[-1:])[0]
    assert np.linalg.norm(end[0:3] - TARGET[0:3]) < 0.1
    assert abs(math.remainder(end[5], 2 * math.pi)) < math.radians(2.0)


def test_stpp_replan_is_an_stpp_plan_of_minimum_time_from_the_state():
    """p = 2: three constant arcs and two linear junctions of the vehicle's junction length."""
    plan = replan(StppReplanner(), moving_state(), TARGET, (3,)).plan
    assert plan.criterion == "stpp-min-time" and plan.p == 2
    t, g = plan.knot_times, plan.knot_thrusts
    assert len(t) == 6
    for j in range(3):  # each arc: two equal knots
        assert np.array_equal(g[2 * j], g[2 * j + 1])
    junctions = np.diff(t)[1::2]
    assert junctions == pytest.approx([default_params().junction_duration] * 2, abs=1e-6)
    # not from rest: x0 carries the vehicle's velocity (in the replan frame)
    assert plan.x0[6] == pytest.approx(moving_state()[6])


def test_replan_refuses_a_set_that_cannot_hold_before_solving():
    with pytest.raises(ReplanError, match="cannot hold depth and attitude"):
        replan(RolloutReplanner(), moving_state(), TARGET, (2, 4))


def test_a_missing_pure_direction_is_left_to_the_planner():
    # {1, 3}: the survivors hold, but give no pure surge: the vehicle can still turn, the planner decides.
    asked = []

    class Recorder:
        name = last_method = "recorder"

        def prepare(self) -> None:
            pass

        def make(self, x0, xT, failed, bounds=None):
            asked.append(failed)
            raise ReplanError("recorder: no plan (test)")

    with pytest.raises(ReplanError, match="recorder"):
        replan(Recorder(), moving_state(), TARGET, (1, 3))
    assert asked == [(1, 3)]


def test_stpp_replanner_reports_a_planner_failure_as_replan_error(monkeypatch):
    import ground_station.planner as planner

    def fail(request, params=None, progress=None):
        raise planner.PlanningError(f"no plan for {request.criterion}")

    monkeypatch.setattr(planner, "solve", fail)
    with pytest.raises(ReplanError, match="stpp replanner: no plan for stpp-min-time"):
        StppReplanner().make(np.zeros(12), TARGET, (6,))


def test_stpp_falls_back_to_the_rollout_and_says_why(monkeypatch):
    from ground_station.mission.replan import make_replanner

    def fail(self, x0, xT, failed, bounds=None):
        raise ReplanError("stpp replanner: no verified plan (test)")

    monkeypatch.setattr(StppReplanner, "make", fail)
    result = replan(make_replanner("stpp"), moving_state(), TARGET, (6,))
    assert result.method.startswith("rollout (fallback: stpp replanner: no verified plan (test))")
    assert np.all(result.plan.knot_thrusts[:, 5] == 0.0)


def _msg(kind: str, **fields):
    return SimpleNamespace(get_type=lambda: kind, get_srcSystem=lambda: 1, get_srcComponent=lambda: 1,
                           **fields)


def test_monitor_reads_odometry_and_the_esc_failure_flags():
    mon = TelemetryMonitor()
    s = moving_state()
    q = euler_to_quaternion(*s[3:6])
    mon.handle(_msg("ODOMETRY", time_usec=12_340_000, x=s[0], y=s[1], z=s[2], q=q, vx=s[6], vy=s[7], vz=s[8],
                    rollspeed=s[9], pitchspeed=s[10], yawspeed=s[11]))
    assert mon.odometry is not None and mon.odometry[0] == pytest.approx(12.34)
    np.testing.assert_allclose(mon.odometry[1], s, atol=1e-9)
    # Detections and identifications come from ODIN_THRUSTER_FAULT (test_fault_identification_ground.py);
    # the common ESC_INFO GENERIC flag marks a thruster unusable too (a vehicle that does not identify).
    mon.handle(_msg("ESC_INFO", index=4, failure_flags=[0, 64, 0, 0]))  # GENERIC on thruster 6
    mon.handle(_msg("ESC_INFO", index=0, failure_flags=[0, 0, 64, 0]))  # and on 3
    assert mon.unusable == {3, 6}


def test_telemetry_sends_odometry_in_the_mission_frame():
    from odin_fc.ground_link import VehicleTelemetry
    from odin_fc.link.telemetry import LinkCounters, TelemetryStreamer
    from odin_fc.messages import ExecutorStatus, Mode, StateEstimate
    from odin_fc.protocol.mavlink import dialect

    sent = []

    class Mav:
        def __getattr__(self, name):
            return lambda *a, **k: sent.append((name, a))

    origin = moving_state()
    now = origin.copy()
    now[0] += 1.0
    streamer = TelemetryStreamer(Mav(), dialect(), LinkCounters(), lambda: None, {"ODOMETRY": 5.0})
    tel = VehicleTelemetry(time=3.0, status=ExecutorStatus(3.0, Mode.FAULT_HOLD, None, 0.0),
                           estimate=StateEstimate(3.0, now, np.full(12, 0.1)), sensors=None, command=None,
                           thrusters=(None,) * 8, consumed_charge=0.0, current=0.0, plan_origin=origin)
    streamer.publish(tel, 0.0)
    odo = [a for name, a in sent if name == "odometry_send"]
    assert len(odo) == 1
    expected = relative_state(origin, now)
    assert odo[0][3:6] == pytest.approx(tuple(expected[0:3]))
    assert odo[0][13][0] == pytest.approx(0.01)  # x variance from the 1σ


# --- whole missions (SITL vehicle process + MAVLink), slow ------------------------------------------


@pytest.fixture(scope="module")
def mission_plan():
    """The committed STPP_2 minimum-consumption plan to (5, 4, 1) (cT = 2)."""
    from pathlib import Path

    return Path(__file__).resolve().parents[1] / "plans" / "stpp2-ct2.json"


def _run_mission(tmp_path, monkeypatch, plan_path, faults: list[str], **options_kw):
    from ground_station.mission.runner import MissionOptions, MissionRunner
    from odin_fc.plan import load_plan
    from sim_bridge.faults import Anchor, parse_fault

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    options = MissionOptions(plan_path=plan_path, plan=load_plan(plan_path), out=tmp_path / "run",
                             faults=[parse_fault(f, Anchor.PLAYBACK) for f in faults], end_hold=2.0, seed=5,
                             **options_kw)
    return MissionRunner(options).run()


@pytest.mark.slow
def test_mid_mission_single_failure_is_recovered_and_reaches_the_target(tmp_path, monkeypatch, mission_plan):
    outcome = _run_mission(tmp_path, monkeypatch, mission_plan, ["6:dead@12"])
    s = outcome.summary
    assert outcome.exit_code == 0, outcome.outcome
    assert s["verdict"] == "reached" and s["mission_position_error_m"] < 0.5
    det = s["recovery"]["fault_detection"]
    assert [d["thruster"] for d in det] == [6] and 0 < det[0]["latency_s"] <= 0.2
    seg = s["recovery"]["replanned_segments"]
    assert len(seg) == 1 and seg[0]["failed"] == [6] and seg[0]["end_s"] is not None
    assert [r["method"] for r in s["recoveries"]] == ["stpp"]
    assert (tmp_path / "run" / "report" / "pose_replan1.png").exists()


@pytest.mark.slow
def test_a_failure_set_that_cannot_hold_surfaces(tmp_path, monkeypatch, mission_plan):
    outcome = _run_mission(tmp_path, monkeypatch, mission_plan, ["2:dead@10", "4:dead@10"])
    s = outcome.summary
    assert s["verdict"] == "surfaced", outcome.outcome
    assert "cannot hold" in outcome.outcome
    assert s["final_depth_m"] <= 0.25


def test_the_ground_station_gives_the_target_up_and_surfaces_the_vehicle_when_out_of_recoveries(
        tmp_path, monkeypatch, mission_plan):
    """A recovery that cannot finish (here: no recovery allowed) ends at the surface by the
    vehicle's closed-loop SURFACE, asked over MAVLink, not under water in FAULT_HOLD."""
    outcome = _run_mission(tmp_path, monkeypatch, mission_plan, ["6:dead@3"], max_recoveries=0,
                           replanner="rollout")
    s = outcome.summary
    assert s["verdict"] == "surfaced" and outcome.exit_code == 4, outcome.outcome
    assert "gave the target up" in outcome.outcome and "recoveries did not finish" in outcome.outcome
    assert any("FAULT_HOLD -> SURFACE" in e["text"] and "requested by the operator" in e["text"]
               for e in s["events"])
    assert s["final_depth_m"] <= 0.25 and s["recoveries"] == []


def test_replan_service_answers_from_its_own_process_and_reports_a_dead_worker(tmp_path):
    from ground_station.mission.replan_service import ReplanService

    service = ReplanService("rollout", tmp_path / "replanner.log")
    try:
        result = replan(service, moving_state(), TARGET, (6,))
        assert result.method == "rollout" and np.all(result.plan.knot_thrusts[:, 5] == 0.0)
        with pytest.raises(ReplanError, match="cannot hold"):  # checked before asking the worker
            replan(service, moving_state(), TARGET, (2, 4))
        service._proc.kill()
        service._proc.wait()
        with pytest.raises(ReplanError, match="replanner process ended"):
            service.make(np.zeros(12), TARGET, (6,))
    finally:
        service.close()


def test_closing_a_replan_service_ends_its_worker_even_while_it_prepares(tmp_path):
    """The mission's end does not wait for a worker still building its NLP: it is terminated."""
    from ground_station.mission.replan_service import ReplanService

    service = ReplanService("stpp", tmp_path / "replanner.log")
    service.close()  # at once: the worker is still importing or preparing
    assert service.dead() and service._proc.returncode == -signal.SIGTERM
    with pytest.raises(ReplanError, match="replanner process ended"):
        service.make(np.zeros(12), TARGET, (6,))


def _fault(thruster: int, kind: str, bias: float, gain: float = 1.0):
    from ground_station.mission.faults import ThrusterFault

    lo, hi = (bias, bias) if kind == "stuck" else (gain * -13.0 + bias, gain * 6.0 + bias)
    return ThrusterFault(thruster, kind, gain, 0.01, bias, 0.05, lo, hi, 10.0, 9.9, 11.0)


def test_a_refined_estimate_is_no_reason_to_replan_again_but_a_new_kind_or_thruster_is():
    """A drifting phantom estimate made the recovery replan forever: the vehicle maps delivered
    thrust with its newest model and refuses RESUME when the plan no longer fits, so only a new
    failed thruster or a fault's kind change makes a replan in progress stale."""
    from types import SimpleNamespace

    from ground_station.mission.recovery import Recovery, _differs

    monitor = SimpleNamespace(faults={6: _fault(6, "phantom", 0.6)}, unusable=set())
    recovery = Recovery(None, monitor, None, np.zeros(12), (), lambda s: None)  # type: ignore[arg-type]
    before = recovery._situation()
    monitor.faults = {6: _fault(6, "phantom", 1.04, gain=0.8)}  # the 1 Hz refinement moved 0.4 N
    assert not _differs(recovery._situation(), before)
    monitor.faults = {6: _fault(6, "weak", 0.0, gain=0.5)}  # re-identified as another kind
    assert _differs(recovery._situation(), before)
    monitor.faults = {6: _fault(6, "phantom", 0.6), 3: _fault(3, "dead", 0.0, gain=0.0)}
    assert _differs(recovery._situation(), before)


def test_a_lockstep_replan_keeps_the_paused_simulator_alive_and_then_runs_the_modelled_latency(monkeypatch):
    """A replan may take minutes on a loaded machine while the gated vehicle stands still: the
    recovery sends keep-alives meanwhile (else the simulator's gate timeout gives the run up, as
    two campaign missions did after a 700 s replan), and no vehicle time passes until it is done."""
    import time
    from types import SimpleNamespace

    from ground_station.mission import recovery as recovery_mod
    from ground_station.mission.recovery import Recovery

    class SlowReplanner:
        name = last_method = "slow"

        def make(self, x0, xT, failed, bounds=None):
            time.sleep(0.5)
            return RolloutReplanner().make(x0, xT, failed, bounds)

    events: list[tuple[str, float]] = []
    clock = SimpleNamespace(keepalive=lambda: events.append(("keepalive", 0.0)))
    gc = SimpleNamespace(clock=clock)
    monkeypatch.setattr(recovery_mod, "KEEPALIVE_S", 0.05)
    rec = Recovery(gc, SimpleNamespace(faults={}, unusable=set()), SlowReplanner(), TARGET, (),  # type: ignore[arg-type]
                   lambda s: events.append(("pump", s)), latency=lambda wall: 3.0)
    result = rec._solve(np.zeros(12), (3,))
    assert result.failed == (3,)
    kinds = [k for k, _ in events]
    assert kinds.count("keepalive") >= 4  # 0.5 s of solve, a keep-alive every 0.05 s
    assert kinds[-1] == "pump" and events[-1][1] == 3.0 and kinds.count("pump") == 1  # time runs only after
