"""The flight controller against the SITL simulator (sim_bridge), in lockstep on an in-process bus.

On python-can's virtual bus (the default bus kind), a mission runs through every phase: ARM, DIVE to
1.5 m, SETTLE (±5 cm, ±2°), open-loop PLAYBACK of a short manual plan, PLAN_END_HOLD. The truth
from the simulator is checked against the tolerances, and the flown plan against the plan's own
prediction (the model re-simulated).
"""

from __future__ import annotations

import math
from itertools import count
from pathlib import Path

import numpy as np
import pytest

from odin_fc.app import FcConfig, FlightController
from odin_fc.executor import predicted_final_state, relative_state
from odin_fc.link.plan_store import PlanStore
from odin_fc.messages import CommandKind, Mode, OperatorCommand
from odin_fc.model import VehicleModel
from odin_fc.plan import Plan, load_plan
from sim_bridge.launcher import LaunchConfig, SitlVehicle
from sim_bridge.simulator import SimConfig

_channels = count()
HOLD = -0.75  # N per vertical thruster: the four cancel ODIN's 3 N of buoyancy


class ScriptLink:
    """A ground link that sends operator commands at given vehicle times and keeps what it hears."""

    def __init__(self, script: list[tuple[float, CommandKind]]) -> None:
        self.script = sorted(script, key=lambda c: c[0])
        self.replies: list[tuple[OperatorCommand, object]] = []
        self.events: list[str] = []
        self.modes: list[tuple[float, Mode]] = []

    def poll(self, now: float) -> list[OperatorCommand]:
        out = []
        while self.script and self.script[0][0] <= now:
            out.append(OperatorCommand(now, self.script.pop(0)[1], "test"))
        return out

    def reply(self, command, result) -> None:
        self.replies.append((command, result))

    def publish(self, telemetry) -> None:
        self.events.extend(e.text for e in telemetry.events)
        if not self.modes or self.modes[-1][1] != telemetry.status.mode:
            self.modes.append((telemetry.time, telemetry.status.mode))

    def ground_silence(self) -> None:
        return None  # scripted: no ground station to hear, no link-loss failsafe

    def close(self) -> None:
        pass


def fly_scripted(plan: Plan, sim: SimConfig, faults: list = (), channel: str = "fc-sitl"):
    """Arm at 0.5 s and start at 1 s (scripted link), with ``plan`` stored.

    Returns (fc, link, truth, the simulator's summary)."""
    store = PlanStore()
    store.replace(plan)
    link = ScriptLink([(0.5, CommandKind.ARM), (1.0, CommandKind.START_MISSION)])
    holder: dict[str, FlightController] = {}

    def factory(bus):
        holder["fc"] = FlightController(FcConfig(), bus=bus, link=link, plans=store)
        return holder["fc"]

    config = LaunchConfig(sim=sim, can=f"local:{channel}-{next(_channels)}", faults=list(faults))
    vehicle = SitlVehicle(config, fc_factory=factory)
    summary = vehicle.run()
    assert vehicle.result is not None
    return holder["fc"], link, vehicle.result.truth, summary


def manual_plan() -> Plan:
    """A 12 s surge-and-turn plan with 1.2 s junctions, and its prediction by the model."""
    fwd = np.array([-3.0, HOLD, 3.0, HOLD, 3.0, HOLD, -3.0, HOLD])  # surge, heave hold
    turn = np.array([0.6, 0, -0.6, 0, 0.6, 0, -0.6, 0])  # yaw torque
    coast = np.array([0, HOLD, 0, HOLD, 0, HOLD, 0, HOLD])
    times = np.array([0.0, 1.2, 6.0, 7.2, 12.0])
    thrusts = np.vstack([coast, fwd + turn, fwd + turn, coast, coast])
    plan = Plan(knot_times=times, knot_thrusts=thrusts, criterion="manual", x0=np.zeros(12), xT=np.zeros(12))
    t, states = VehicleModel().simulate(np.zeros(12), plan.thrust_at, plan.duration, 0.01)
    return Plan(knot_times=times, knot_thrusts=thrusts, criterion="manual", x0=np.zeros(12), xT=states[-1],
                predicted_times=t, predicted_states=states)


def fly(plan: Plan, duration: float, params: dict[str, float] | None = None):
    store = PlanStore()
    store.replace(plan)
    link = ScriptLink([(0.5, CommandKind.ARM), (1.0, CommandKind.START_MISSION)])
    holder: dict[str, FlightController] = {}

    def factory(bus):
        fc = FlightController(FcConfig(), bus=bus, link=link, plans=store)
        for name, value in (params or {}).items():
            fc.params.set(name, value)
        holder["fc"] = fc
        return fc

    spec = f"virtual:fc-sitl-{next(_channels)}"
    vehicle = SitlVehicle(LaunchConfig(sim=SimConfig(duration=duration, seed=1), can=spec),
                          fc_factory=factory)
    summary = vehicle.run()
    assert vehicle.result is not None
    truth = vehicle.result.truth
    return holder["fc"], link, truth.time[: truth.rows], truth.state[: truth.rows], summary


@pytest.fixture(scope="module")
def mission():
    plan = manual_plan()
    fc, link, t, x, summary = fly(plan, 50.0, {"SETTLE_HOLD_S": 5.0})
    return plan, fc, link, t, x, summary


def _mode_times(link: ScriptLink, mode: Mode) -> tuple[float, float]:
    for i, (t, m) in enumerate(link.modes):
        if m == mode:
            end = link.modes[i + 1][0] if i + 1 < len(link.modes) else math.inf
            return t, end
    raise AssertionError(f"never in {mode.name}: {link.modes}")


def test_mission_goes_through_every_phase(mission):
    _, fc, link, _, _, summary = mission
    assert [r.accepted for _, r in link.replies] == [True, True]
    seen = [m for _, m in link.modes]
    assert seen == [Mode.DISARMED, Mode.ARMED, Mode.DIVE, Mode.SETTLE, Mode.PLAYBACK, Mode.PLAN_END_HOLD]
    assert any("playback done" in e for e in link.events)
    assert summary["stale_commands"] == 0
    assert fc.cost.ticks == summary["ticks"]  # one FC step per simulator tick


def test_dive_settles_within_tolerances_on_the_truth(mission):
    _, _, link, t, x, _ = mission
    start, _ = _mode_times(link, Mode.PLAYBACK)
    # The last 5 s before playback (the settle hold) and the truth, not the estimate.
    window = (t >= start - 5.0) & (t < start)
    assert window.sum() > 200
    assert np.max(np.abs(x[window, 2] - 1.5)) <= 0.05
    assert np.max(np.abs(np.degrees(x[window, 3:5]))) <= 2.0
    yaw0 = x[window, 5][0]
    assert np.max(np.abs(np.degrees(x[window, 5] - yaw0))) <= 2.0
    # Settled, not just inside: at playback start the depth error is well below the tolerance.
    assert abs(x[int(np.searchsorted(t, start)), 2] - 1.5) < 0.025


def test_playback_ends_near_the_plans_prediction(mission):
    plan, fc, link, t, x, _ = mission
    start, _ = _mode_times(link, Mode.PLAYBACK)
    i0 = int(np.searchsorted(t, start))
    i1 = int(np.searchsorted(t, start + plan.duration))
    rel = relative_state(x[i0], x[i1])
    pred = predicted_final_state(plan)
    err = rel - pred
    err[5] = math.remainder(err[5], 2 * math.pi)
    moved = np.linalg.norm(pred[:2])
    assert moved > 1.0  # the plan really goes somewhere
    # Open loop, the ESC lag (0.1 s) and the not-quite-still start are the only differences
    # (measured: 2.8 cm in position, mostly depth, and < 0.01 deg in attitude over 1.1 m).
    assert np.linalg.norm(err[:3]) < 0.08
    assert np.max(np.abs(np.degrees(err[3:6]))) < 1.0
    # The FC's own record (estimate-based) agrees with the truth on depth and yaw.
    rec = fc.executor.last_record
    assert rec is not None and rec.completed
    est_rel = rec.relative_final
    assert abs(est_rel[2] - rel[2]) < 0.02
    assert abs(math.remainder(est_rel[5] - rel[5], 2 * math.pi)) < math.radians(1.0)


def test_paper_failure_case_thrusters_2_and_3_dead_from_the_start():
    """The paper's experiment: thrusters 2 and 3 failed. The dive and settle use the other six."""
    from sim_bridge.faults import FaultEvent, FaultSpec

    hold3 = np.array([0, 0, 0, -1.0, 0, -1.0, 0, -1.0])  # three vertical thrusters carry the 3 N
    plan = Plan(knot_times=np.array([0.0, 4.0]), knot_thrusts=np.vstack([hold3, hold3]), criterion="manual",
                x0=np.zeros(12), xT=np.zeros(12), failed=(2, 3))
    store = PlanStore()
    store.replace(plan)
    link = ScriptLink([(0.5, CommandKind.ARM), (1.0, CommandKind.START_MISSION)])
    faults = [FaultEvent(0.0, 2, FaultSpec.dead()), FaultEvent(0.0, 3, FaultSpec.dead())]
    spec = f"local:fc-sitl-{next(_channels)}"
    vehicle = SitlVehicle(LaunchConfig(sim=SimConfig(duration=35.0, seed=2), can=spec, faults=faults),
                          fc_factory=lambda bus: FlightController(FcConfig(), bus=bus, link=link,
                                                                  plans=store))
    vehicle.run()
    assert vehicle.result is not None
    truth = vehicle.result.truth
    t, x = truth.time[: truth.rows], truth.state[: truth.rows]
    phases = [Mode.DISARMED, Mode.ARMED, Mode.DIVE, Mode.SETTLE, Mode.PLAYBACK]
    assert [m for _, m in link.modes][:5] == phases
    start, _ = _mode_times(link, Mode.PLAYBACK)
    window = (t >= start - 5.0) & (t < start)
    assert np.max(np.abs(x[window, 2] - 1.5)) <= 0.05
    assert np.max(np.abs(np.degrees(x[window, 3:5]))) <= 2.0
    # The allocator never asked the dead thrusters for anything.
    assert np.all(truth.setpoint[: truth.rows, 1:3] == 0.0)


def test_thruster_dying_in_playback_is_detected_and_held():
    """Thruster 1 dies 3 s into playback: the ESC flags it, the FC holds depth without it."""
    from sim_bridge.faults import FaultEvent, FaultSpec

    # Playback starts about 18 s in (see test_mission_goes_through_every_phase): fail at 21 s.
    faults = [FaultEvent(21.0, 1, FaultSpec.dead())]
    fc, link, truth, _ = fly_scripted(manual_plan(), SimConfig(duration=40.0, seed=3), faults)
    t, x = truth.time[: truth.rows], truth.state[: truth.rows]
    assert [m for _, m in link.modes][-2:] == [Mode.PLAYBACK, Mode.FAULT_HOLD]
    hold_start, _ = _mode_times(link, Mode.FAULT_HOLD)
    assert 21.0 < hold_start < 22.0  # a few ESC status frames after the failure
    assert any("thruster 1 unusable" in e for e in link.events)
    assert 1 in fc.executor.unusable()
    rec = fc.executor.last_record
    assert rec is not None and not rec.completed
    # Closed-loop hold on seven thrusters: the depth at the fault is kept, thruster 1 left at zero.
    after = t > hold_start + 10.0
    depth_at_fault = x[int(np.searchsorted(t, hold_start)), 2]
    assert np.max(np.abs(x[after, 2] - depth_at_fault)) < 0.05
    assert np.all(truth.setpoint[: truth.rows][t > hold_start + 0.1, 0] == 0.0)


PLANS = sorted((Path(__file__).resolve().parents[1] / "plans").glob("*.json"))


def manual_stpp_plan_2_3_failed() -> Plan:
    """An STPP-shaped plan (3 arcs, 1.2 s junctions) for thrusters 2 and 3 failed, with its prediction.

    Arc levels are allocated from wrenches (hold + surge, hold + sway, hold) on the six survivors.
    """
    from odin_fc.allocator import Allocator
    from odin_fc.messages import WrenchRequest
    from odin_fc.model import default_params, hold_wrench

    alloc = Allocator()
    hold = hold_wrench(default_params())

    def level(extra: list[float]) -> np.ndarray:
        w = hold + np.array(extra)
        return alloc.allocate_wrench(WrenchRequest(0.0, w), True, frozenset({2, 3})).thrust

    a, b, c = level([4.0, 0, 0, 0, 0, 0]), level([0, 3.0, 0, 0, 0, 0.3]), level([0] * 6)
    times = np.array([0.0, 6.0, 7.2, 13.0, 14.2, 20.0])
    thrusts = np.vstack([a, a, b, b, c, c])
    plan = Plan(knot_times=times, knot_thrusts=thrusts, criterion="manual", x0=np.zeros(12), xT=np.zeros(12),
                failed=(2, 3))
    t, states = VehicleModel().simulate(np.zeros(12), plan.thrust_at, plan.duration, 0.01)
    return Plan(knot_times=times, knot_thrusts=thrusts, criterion="manual", x0=np.zeros(12), xT=states[-1],
                failed=(2, 3), predicted_times=t, predicted_states=states)


def fly_plan_file(plan: Plan, seed: int = 4):
    """Dive, settle and fly ``plan`` with its failed thrusters dead in the simulator."""
    from sim_bridge.faults import FaultEvent, FaultSpec

    faults = [FaultEvent(0.0, i, FaultSpec.dead()) for i in plan.failed]
    duration = 25.0 + plan.duration + 2.0  # dive + settle take about 18 s
    fc, link, truth, _ = fly_scripted(plan, SimConfig(duration=duration, seed=seed), faults)
    return fc, link, truth.time[: truth.rows], truth.state[: truth.rows]


@pytest.mark.slow
@pytest.mark.parametrize("path", [None, *PLANS], ids=["manual-stpp-2-3-failed", *(p.stem for p in PLANS)])
def test_plans_fly_to_their_predicted_final_state(path):
    """Open-loop playback ends near the plan's own prediction (truth): the built-in manual STPP plan
    with thrusters 2 and 3 failed, and every plan committed in plans/."""
    plan = manual_stpp_plan_2_3_failed() if path is None else load_plan(path)
    name = "manual-stpp-2-3-failed" if path is None else path.name
    fc, link, t, x = fly_plan_file(plan)
    assert Mode.PLAN_END_HOLD in [m for _, m in link.modes], link.modes
    rec = fc.executor.last_record
    assert rec is not None and rec.completed
    start, _ = _mode_times(link, Mode.PLAYBACK)
    i0 = int(np.searchsorted(t, start))
    i1 = int(np.searchsorted(t, start + plan.duration))
    rel = relative_state(x[i0], x[i1])
    pred = predicted_final_state(plan)
    err = rel - pred
    err[5] = math.remainder(err[5], 2 * math.pi)
    travel = float(np.linalg.norm(pred[:3]))
    print(f"{name}: final position error {np.linalg.norm(err[:3]):.3f} m over {travel:.2f} m, "
          f"attitude error {np.round(np.degrees(err[3:6]), 2)} deg")
    # Open loop for the whole plan: ESC lag and the settled (not perfectly still) start add up.
    assert np.linalg.norm(err[:3]) < 0.1 * max(travel, 1.0)
    assert np.max(np.abs(np.degrees(err[3:6]))) < 10.0
