"""Phantom thrust (the ESC status agrees with the command, the water does not) found by the
model-based detector (odin_fc/health/phantom.py) in the SITL loop: sensor noise, 5 % CAN frame loss
and a ±10 % mismatch of drag and added mass between the simulated vehicle and the FC's model.

Target (issue 11): 0.8 N on any thruster detected within 2 s of open-loop playback and isolated to
it; no false alarm in 100 clean seeded runs with the mismatch.
"""

from __future__ import annotations

import pytest
from test_fault_identification import fly

from odin_fc.messages import FaultEvidence, Mode, ThrusterFaultKind
from odin_fc.model.mismatch import ModelMismatch
from sim_bridge.faults import Anchor, FaultEvent, FaultSpec

CORNERS = [ModelMismatch(1.1, 0.9), ModelMismatch(0.9, 1.1), ModelMismatch(1.1, 1.1), ModelMismatch(0.9, 0.9)]


def playback_start(link) -> float:
    return next(t for t, m in link.modes if m == Mode.PLAYBACK)


@pytest.mark.parametrize(("thruster", "bias", "corner"),
                         [(2, 0.8, 0), (3, -0.8, 1), (6, -0.8, 2), (8, 0.8, 3), (5, 0.8, 0)])
def test_phantom_bias_is_detected_and_isolated_within_2_s_of_playback(thruster, bias, corner):
    fc, link, _, _ = fly(20.0, [FaultEvent(0.0, thruster, FaultSpec.phantom(1.0, bias), Anchor.PLAYBACK)],
                         seed=40 + thruster, mismatch=CORNERS[corner])
    f = fc.phantom.fault
    assert f is not None, "not detected"
    assert f.thruster == thruster and f.kind == ThrusterFaultKind.PHANTOM
    assert f.evidence == FaultEvidence.MODEL
    assert f.detected_at - playback_start(link) <= 2.0
    assert abs(f.bias - bias) <= 0.2, f  # refined once the hold runs with the first estimate
    assert len(fc.phantom.leading) == 1
    # Nobody else accused; its torque twins (told apart by force alone) may still be candidates.
    assert thruster in fc.reporter.published
    assert set(fc.reporter.published) <= {thruster, *fc.phantom._ambiguous[thruster]}
    assert Mode.FAULT_HOLD in [m for _, m in link.modes]  # the plan was open-loop on a wrong thruster
    assert any(m.thruster == thruster and m.kind == 5 for m in link.faults)  # ODIN_THRUSTER_FAULT PHANTOM


def test_phantom_gain_and_bias_of_the_issue_is_detected_on_thruster_4():
    # 4:phantom=0.8,0.3: at the -0.75 N hold it delivers 0.8 x -0.75 + 0.3 = -0.30 N, 0.45 N off.
    fc, link, _, _ = fly(20.0, [FaultEvent(0.0, 4, FaultSpec.phantom(0.8, 0.3), Anchor.PLAYBACK)], seed=9,
                         mismatch=CORNERS[0])
    f = fc.phantom.fault
    assert f is not None and f.thruster == 4
    assert f.detected_at - playback_start(link) <= 2.0
    # The error at the operating point (the gain is not separated, see the docs): 0.45 N at the
    # hold's -0.75 N, more once the hold commands 4 harder to make up for it.
    assert 0.3 <= f.bias <= 0.8


def clean_run(seed: int, duration: float = 18.0):
    fc, link, _, summary = fly(duration, [], seed=seed, mismatch=CORNERS[seed % 4])
    return fc, link, summary


def test_no_false_alarm_in_clean_runs_with_mismatch_noise_and_frame_loss_quick():
    for seed in range(3):
        fc, link, summary = clean_run(1000 + seed, duration=30.0)  # through the whole playback
        assert summary["frames_dropped"] > 0
        assert fc.phantom.fault is None and fc.reporter.published == {}, (seed, fc.reporter.published)
        assert Mode.PLAN_END_HOLD in [m for _, m in link.modes]


@pytest.mark.slow
def test_no_false_alarm_in_100_clean_seeded_runs_with_mismatch():
    worst = 0.0
    for seed in range(100):
        fc, link, _ = clean_run(seed)
        assert Mode.PLAYBACK in [m for _, m in link.modes], seed
        assert fc.phantom.fault is None and fc.reporter.published == {}, (seed, fc.reporter.published)
        assert not any("unusable" in e or "degraded" in e for e in link.events), seed
        worst = max(worst, fc.phantom.peak)
    print(f"largest phantom statistic in 100 clean runs: {worst:.1f} (PHAN_GLR 15)")
