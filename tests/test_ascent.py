"""The failsafe's best ascent (odin_fc.model.ascent) and the campaign's physical outlook of a case
(ground_station.mission.outlook): level first, a steady tilted attitude when level sinks."""

from __future__ import annotations

import numpy as np
import pytest

from ground_station.mission.outlook import outlook, true_bounds
from odin_fc.model import default_params
from odin_fc.model.ascent import (
    _rest_wrench,
    _rollout,
    _rollout_start,
    best_ascent,
    level_ascent,
    tilted_candidates,
)
from odin_fc.protocol.faults import FaultSpec

P = default_params()
#: Seen in the Monte Carlo: level, the survivors sank at 14 N; the vehicle now surfaces tilted.
STUCK_DOWN = [(3, FaultSpec.dead()), (8, FaultSpec.stuck(-13.36))]
#: Two thrusters stuck at nearly full reverse: nothing rises, at any attitude of the grid.
HOPELESS = [(4, FaultSpec.stuck(-13.3)), (8, FaultSpec.stuck(-14.4))]


def tilted_ascent(lo, hi):
    """The grid attitude whose LP promises the fastest rise (None: no attitude can be held)."""
    return min(tilted_candidates(P, lo, hi), key=lambda t: t.net_n, default=None)


def test_when_the_level_ascent_sinks_a_steady_tilted_attitude_rises():
    lo, hi = true_bounds(P, STUCK_DOWN)
    assert level_ascent(P, lo, hi)[1] > 10.0  # level: sinks hard
    tilted = tilted_ascent(lo, hi)
    assert tilted is not None and tilted.net_n < -5.0
    assert np.all(tilted.gamma >= lo - 1e-9) and np.all(tilted.gamma <= hi + 1e-9)
    # steady: the thrusts cancel the restoring moment's roll and pitch torque at that attitude
    rest = _rest_wrench(P, tilted.roll, tilted.pitch)
    torque = np.asarray(P.tcm, dtype=float)[3:5] @ tilted.gamma + rest[3:5]
    assert np.abs(torque).max() < 1e-6
    gamma, net = best_ascent(P, lo, hi)
    assert net < -5.0 and np.all(gamma >= lo - 1e-9) and np.all(gamma <= hi + 1e-9)
    # the one it takes climbs in the model, at least as much as the LP's best attitude
    x0 = _rollout_start(None)
    assert _rollout(P, gamma, x0)[0] >= max(_rollout(P, tilted.gamma, x0)[0], 1.0)


def test_a_level_ascent_that_rises_is_kept():
    lo, hi = true_bounds(P, [(6, FaultSpec.stuck(-4.0))])
    gamma, net = best_ascent(P, lo, hi)
    level_gamma, level_net = level_ascent(P, lo, hi)
    assert np.array_equal(gamma, level_gamma) and net == pytest.approx(level_net, abs=0.05) and net < 0.0


def test_the_ascent_is_judged_where_the_vehicle_settles_not_at_the_lps_attitude():
    """R00131 of the seed-1216 campaign (2 stuck at -8.88 N, 7 dead): the LP's best steady attitude
    (60°/60°) promised 20 N up; the vehicle settled at -20°/37° and sank a metre a minute."""
    lo, hi = np.array(P.thrust_min, dtype=float), np.array(P.thrust_max, dtype=float)
    lo[1] = hi[1] = -8.88
    lo[6] = hi[6] = 0.0
    x0 = _rollout_start(None)
    lp_best = tilted_ascent(lo, hi)
    assert lp_best is not None and lp_best.net_n < -15.0
    assert _rollout(P, lp_best.gamma, x0)[0] < 0.0  # it sinks
    gamma, net = best_ascent(P, lo, hi)
    climb = _rollout(P, gamma, x0)[0]
    assert climb > 5.0 and net < 0.0  # 5 m up in a minute, and the settled force points up
    # from the state the campaign's vehicle was in (rolled -55°, rising), the same choice
    tumbling = x0.copy()
    tumbling[3], tumbling[4], tumbling[8] = np.radians(-55.0), np.radians(11.0), -0.25
    assert np.array_equal(best_ascent(P, lo, hi, tumbling)[0], gamma)


def test_outlook_tells_a_defect_from_what_physics_does_not_allow():
    can_hold = outlook(P, [(6, FaultSpec.dead())])
    assert can_hold.can_hold and not can_hold.unavoidable and "can hold" in can_hold.describe()
    buoyant = outlook(P, [(2, FaultSpec.dead()), (4, FaultSpec.dead())])
    assert not buoyant.can_hold and buoyant.passive_net_n < 0 and not buoyant.unavoidable
    tilted = outlook(P, STUCK_DOWN)
    assert not tilted.unavoidable and "best ascent rises" in tilted.describe()
    hopeless = outlook(P, HOPELESS)
    assert hopeless.unavoidable and hopeless.describe().startswith("physically unavoidable")


def test_true_bounds_follow_the_simulators_fault_models():
    lo, hi = true_bounds(P, [(1, FaultSpec.weak(0.5)), (2, FaultSpec.phantom(0.8, 0.3)),
                             (3, FaultSpec.stuck(-99.0)), (5, FaultSpec.silent())])
    tmin, tmax = np.asarray(P.thrust_min), np.asarray(P.thrust_max)
    assert (lo[0], hi[0]) == pytest.approx((0.5 * tmin[0], 0.5 * tmax[0]))
    assert (lo[1], hi[1]) == pytest.approx((0.8 * tmin[1] + 0.3, 0.8 * tmax[1] + 0.3))
    assert lo[2] == hi[2] == pytest.approx(tmin[2])  # clamped, as the simulator clamps it
    assert lo[4] == hi[4] == 0.0
    assert (lo[3], hi[3]) == (tmin[3], tmax[3])


@pytest.mark.slow
def test_a_thruster_stuck_pushing_down_no_longer_sinks_the_vehicle(tmp_path, monkeypatch):
    """SITL: thruster 3 dead, then 8 stuck at -13.36 N in the hold. Level, the survivors sank;
    now the failsafe ascent tilts the vehicle and it surfaces."""
    from pathlib import Path

    from ground_station.mission.runner import MissionOptions, MissionRunner
    from odin_fc.plan import load_plan
    from odin_fc.protocol.faults import Anchor, parse_fault

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    plan_path = Path(__file__).resolve().parents[1] / "plans" / "stpp2-ct2.json"
    faults = [parse_fault(text, Anchor.PLAYBACK) for text in ("3:dead@play+10", "8:stuck=-13.36@hold+3")]
    options = MissionOptions(plan_path=plan_path, plan=load_plan(plan_path), out=tmp_path / "run",
                             faults=faults, end_hold=2.0, seed=3, replanner="rollout")
    outcome = MissionRunner(options).run()
    s = outcome.summary
    assert s["verdict"] == "surfaced", outcome.outcome
    assert "rising with net" in outcome.outcome and s["final_depth_m"] <= 0.25
