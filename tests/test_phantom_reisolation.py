"""Re-isolation of a phantom thruster (odin_fc.health.phantom): thrusters with the same torque
signature are told apart by force alone, and the latch sometimes picks the wrong one; after it, the
same samples are fitted under "it is thruster k instead" for each such k, and the fault moves when
one explains them better by more than PHAN_GLR (over at least PHAN_REISO_S). The executor then
treats the old thruster as healthy again and the new one as a new fault (FAULT_HOLD, replan).

Found by the Monte Carlo: a phantom on 5 latched on 3, the replan compensated the wrong thruster
and the mission ended 3.6 m from its target.
"""

from __future__ import annotations

import numpy as np
import pytest

from odin_fc.health.phantom import NUISANCE_PRIOR, SAMPLE_SIGMA, PhantomDetector
from odin_fc.health.phantom_fit import GainBiasFit
from odin_fc.model import default_params
from odin_fc.parameters import Parameters

P = default_params()


def test_the_ambiguous_thrusters_are_those_of_the_same_torque_signature():
    detector = PhantomDetector(Parameters(), P)
    horizontal = {1, 3, 5, 7}  # yaw torque only, ±: told apart by horizontal force
    for i in horizontal:
        assert set(detector._ambiguous[i]) == horizontal - {i}
    assert detector._ambiguous[2] == [6] and detector._ambiguous[6] == [2]  # opposite heave
    assert detector._ambiguous[4] == [8] and detector._ambiguous[8] == [4]


def test_the_right_thruster_explains_the_same_samples_better():
    """Synthetic: a phantom on 5 (gain 0.7, bias 0.8) seen by a model that blamed 3; both
    hypotheses fitted on the same samples in their own absolute terms, as the detector does."""
    rng = np.random.default_rng(1)
    tcm = np.asarray(P.tcm, dtype=float)
    w = 1.0 / SAMPLE_SIGMA**2
    latched, truth = GainBiasFit(tcm[:, 2], w, NUISANCE_PRIOR), GainBiasFit(tcm[:, 4], w, NUISANCE_PRIOR)
    g_m, b_m = 1.0, -0.7  # the latch's model of 3
    for k in range(1500):  # 30 s at 50 Hz, commands varying as in a playback
        c3, c5 = 3.0 * np.sin(0.11 * k), 4.0 * np.cos(0.07 * k)
        m3 = g_m * c3 + b_m
        q = tcm[:, 4] * ((0.7 * c5 + 0.8) - c5) + tcm[:, 2] * (c3 - m3) + rng.normal(0.0, SAMPLE_SIGMA)
        latched.add(0.02 * k, q, np.zeros((6, 3)), c3, m3)
        truth.add(0.02 * k, q - tcm[:, 2] * (c3 - m3), np.zeros((6, 3)), c5, c5)
        if k % 50 == 49:
            latched.close_chunk()
            truth.close_chunk()
    mine, theirs = latched.residual(30.0, 30.0, 0.1), truth.residual(30.0, 30.0, 0.1)
    assert mine is not None and theirs is not None and mine[1] == pytest.approx(theirs[1])
    assert mine[0] - theirs[0] > 15.0  # PHAN_GLR
    sol = truth.solve(30.0, 30.0, 1.0, 0.1)
    assert sol is not None and abs(sol.gain - 0.7) < 0.1 and abs(sol.bias - 0.8) < 0.15


@pytest.mark.slow
def test_a_phantom_latched_on_the_wrong_thruster_moves_to_the_right_one(tmp_path, monkeypatch):
    """SITL, the Monte Carlo case: 5 delivers 0.65·command + 0.75 N from the dive on, 8 sticks at
    2.18 N. The latch blames 3; the fault moves to 5 with gain and bias near the truth, and the
    mission's error is a fraction of the 3.6 m it had without re-isolation."""
    from pathlib import Path

    from ground_station.mission.runner import MissionOptions, MissionRunner
    from odin_fc.plan import load_plan
    from odin_fc.protocol.faults import Anchor, parse_fault

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    plan_path = Path(__file__).resolve().parents[1] / "plans" / "stpp2-ct2.json"
    faults = [parse_fault(t, Anchor.TIME) for t in ("5:phantom=0.65,0.75@0.28", "8:stuck=2.18@24.34")]
    options = MissionOptions(plan_path=plan_path, plan=load_plan(plan_path), out=tmp_path / "run",
                             faults=faults, end_hold=2.0, seed=700021)
    s = MissionRunner(options).run().summary
    texts = [e["text"] for e in s["events"]]
    # Moved from 3 (PHAN_AMBIG 0, or a latch that committed), or kept ambiguous between the twins
    # and resolved to 5 (the others withdrawn).
    assert any(("re-isolated from thruster 3" in t and "thruster 5 degraded" in t)
               or "ambiguous between torque twins 1, 3, 5, 7" in t for t in texts), texts
    assert any("thruster 3: phantom identification withdrawn" in t for t in texts)
    assert s["identifications"][-1]["thruster"] == 5, s["identifications"][-1]
    five = [f for f in s["identifications"] if f["thruster"] == 5 and f["kind"] == "phantom"]
    assert five and abs(five[-1]["gain"] - 0.65) < 0.15 and abs(five[-1]["bias_N"] - 0.75) < 0.3
    assert s["final_position_error_m"] < 1.0, s["outcome"]
