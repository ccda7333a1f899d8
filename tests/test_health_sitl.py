"""Thruster fault detection in the SITL loop (FC + simulator in lockstep, in-process bus), with
sensor noise and 5 % of the CAN frames lost: no false alarm in a healthy mission, dead and silent
thrusters found within 200 ms of the true fault onset (from the simulator's truth)."""

from __future__ import annotations

import numpy as np
import pytest
from test_fc_sitl import fly_scripted, manual_plan

from odin_fc.messages import Mode
from odin_fc.plan import Plan
from sim_bridge.faults import FaultEvent, FaultSpec
from sim_bridge.simulator import SimConfig


def fly(plan: Plan, duration: float, faults: list[FaultEvent] = (), drop: float = 0.05, seed: int = 7):
    return fly_scripted(plan, SimConfig(duration=duration, seed=seed, frame_drop=drop), faults, "health-sitl")


def long_plan() -> Plan:
    """The manual plan's manoeuvre, played three times (36 s): a mission-length playback."""
    base = manual_plan()
    times = np.concatenate([base.knot_times + k * base.duration for k in range(3)])
    thrusts = np.vstack([base.knot_thrusts] * 3)
    keep = np.concatenate([[True], np.diff(times) > 0])  # drop the repeated junction knots
    return Plan(knot_times=times[keep], knot_thrusts=thrusts[keep], criterion="manual", x0=np.zeros(12),
                xT=np.zeros(12))


def test_healthy_mission_with_noise_and_5_percent_frame_loss_has_no_false_alarm():
    fc, link, _truth, summary = fly(long_plan(), 65.0, seed=11)
    assert summary["frames_dropped"] > 0.04 * (summary["frames_sent"] + summary["frames_received"]) * 0.5
    assert not [e for e in link.events if "unusable" in e]
    assert fc.health.faults() == {}
    assert [m for _, m in link.modes][-2:] == [Mode.PLAYBACK, Mode.PLAN_END_HOLD]


def _onset(truth, thruster: int) -> float:
    # Row k records the faults of the period that ended at t_k: the onset is the row before.
    col = truth.fault[: truth.rows, thruster - 1]
    return float(truth.time[: truth.rows][int(np.argmax(col != 0)) - 1])


@pytest.mark.parametrize("kind", ["dead", "silent"])
def test_dead_or_silent_thruster_in_playback_is_found_within_200_ms(kind):
    spec = FaultSpec.dead() if kind == "dead" else FaultSpec.silent()
    # Playback starts about 18 s in; at 22 s thruster 3 is asked several newtons (surge + turn).
    fc, link, truth, _ = fly(manual_plan(), 26.0, [FaultEvent(22.0, 3, spec)], seed=3)
    found = fc.health.health[2]
    assert not found.healthy and found.detected_at is not None
    latency = found.detected_at - _onset(truth, 3)
    assert 0.0 < latency <= 0.2, (kind, latency, found.reason)
    assert (found.kind.value == "silent") == (kind == "silent")
    assert any("thruster 3 unusable" in e for e in link.events)
    assert Mode.FAULT_HOLD in [m for _, m in link.modes]


def test_frame_loss_is_seeded_and_spares_the_clock_frames():
    _, _, t1, s1 = fly(manual_plan(), 3.0, seed=5)
    _, _, t2, s2 = fly(manual_plan(), 3.0, seed=5)
    assert s1["frames_dropped"] == s2["frames_dropped"] > 0
    assert s1["ticks"] == s2["ticks"] == 150  # lockstep never stalled: no SITL_SYNC/FC_SYNC was lost
    np.testing.assert_array_equal(t1.state[: t1.rows], t2.state[: t2.rows])
    _, _, _, s0 = fly(manual_plan(), 3.0, seed=5, drop=0.0)
    assert s0["frames_dropped"] == 0
