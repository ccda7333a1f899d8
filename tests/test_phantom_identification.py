"""A phantom thruster with a gain *and* a bias error (delivered = gain·command + bias, the ESC status
agreeing with the command): after the model-based detection the FC identifies both
(odin_fc.health.phantom_fit), and a refinement of a fault the running plan already knew does not
interrupt that plan (odin_fc.executor.machine: no FAULT_HOLD churn).

Found by a Monte Carlo probe: with the bias-only fit the "bias" followed the command, every move of
the bounds by > 0.2 N interrupted the replanned playback, and the mission looped until it failed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_fault_identification import MavlinkCaptureLink, dead, estimate, fly, in_playback
from test_fc_sitl import manual_plan

from odin_fc.executor import Executor
from odin_fc.health.phantom_fit import GainBiasFit
from odin_fc.link.plan_store import PlanStore
from odin_fc.messages import (
    CommandKind,
    FaultEvidence,
    Mode,
    OperatorCommand,
    ThrusterFault,
    ThrusterFaultKind,
)
from odin_fc.model import default_params
from sim_bridge.faults import Anchor, FaultEvent, FaultSpec

P = default_params()


def phantom(i: int, gain: float, bias: float, t: float = 3.0) -> ThrusterFault:
    lo, hi = gain * float(P.thrust_min[i - 1]) + bias, gain * float(P.thrust_max[i - 1]) + bias
    return ThrusterFault(t, i, ThrusterFaultKind.PHANTOM, FaultEvidence.MODEL, gain, 0.02, bias, 0.02, lo, hi,
                         2.0, 1.7, "phantom")


# --- the fit, on synthetic samples (the model's wrench, noise of the detector's SAMPLE_SIGMA) -------

def _synthetic_fit(commands, gain: float, bias: float, model=(1.0, 0.0), seed: int = 0):
    from odin_fc.health.phantom import NUISANCE_PRIOR, SAMPLE_SIGMA

    rng = np.random.default_rng(seed)
    col = np.asarray(P.tcm, dtype=float)[:, 2]  # thruster 3: yaw torque and horizontal force
    fit = GainBiasFit(col, 1.0 / SAMPLE_SIGMA**2, NUISANCE_PRIOR)
    g_m, b_m = model
    for k, c in enumerate(commands):
        modelled = g_m * c + b_m
        q = col * ((gain * c + bias) - modelled) + rng.normal(0.0, SAMPLE_SIGMA)
        fit.add(0.02 * k, q, np.zeros((6, 3)), c, modelled)
        if k % 50 == 49:
            fit.close_chunk()
    return fit, 0.02 * len(commands)


def test_fit_finds_gain_and_bias_when_the_command_varies_whatever_the_model_was():
    t = np.arange(0.0, 20.0, 0.02)
    commands = 3.0 * np.sin(2 * math.pi * t / 6.0)
    for model in [(1.0, 0.0), (0.9, 0.4), (0.6, 0.75)]:  # absolute terms: the model in use does not bias it
        fit, now = _synthetic_fit(commands, 0.7, 0.3, model)
        s = fit.solve(now, 30.0, prior_gain=1.0, gain_sigma=0.1)
        assert s is not None
        assert abs(s.gain - 0.7) <= 0.03 and abs(s.bias - 0.3) <= 0.05, (model, s)
        assert s.gain_sigma < 0.03 and s.command_spread > 1.5


def test_fit_keeps_the_gain_at_its_prior_when_the_command_is_steady():
    # A steady 2 N command: gain·2 + bias is all the data says; the gain stays at its prior (0.9) and the
    # bias takes the rest, so the delivered thrust at the operating point is right.
    fit, now = _synthetic_fit(np.full(1000, 2.0), 0.7, 0.3)
    s = fit.solve(now, 30.0, prior_gain=0.9, gain_sigma=0.1)
    assert s is not None
    assert abs(s.gain - 0.9) <= 0.02, s
    assert abs((s.gain * 2.0 + s.bias) - (0.7 * 2.0 + 0.3)) <= 0.05, s


def test_fit_forgets_what_another_fault_made_look_unexplained():
    fit, now = _synthetic_fit(3.0 * np.sin(np.arange(0.0, 10.0, 0.02)), 0.7, 0.3)
    before = fit.solve(now, 30.0, 1.0, 0.1)
    col = np.asarray(P.tcm, dtype=float)[:, 2]
    for k in range(40):  # 0.8 s of a large unexplained wrench (a stuck thruster not yet found)
        fit.add(now + 0.02 * k, col * 8.0, np.zeros((6, 3)), 1.0, 1.0)
    fit.drop_since(now)
    after = fit.solve(now + 1.0, 30.0, 1.0, 0.1)
    assert before is not None and after is not None
    assert after.gain == pytest.approx(before.gain, abs=1e-3)
    assert after.bias == pytest.approx(before.bias, abs=0.01)


# --- no churn: the executor ---------------------------------------------------------------------------

def playing_with_phantom(gain: float = 1.0, bias: float = 0.5) -> Executor:
    """A playback of a plan uploaded after thruster 3 was identified phantom (a replan that knew it)."""
    ex = in_playback()
    ex.report_identified([phantom(3, gain, bias, 3.0)], 3.0)
    assert ex.mode == Mode.FAULT_HOLD
    ex.step(3.5, estimate(3.5))
    ex.plans.replace(manual_plan())  # the replan (the ground station plans with the identification)
    ex.step(4.0, estimate(4.0))
    assert ex.command(OperatorCommand(4.0, CommandKind.RESUME_PLAYBACK), 4.0).accepted
    assert ex.mode == Mode.PLAYBACK
    ex.drain_events()
    return ex


def test_a_refinement_the_remaining_plan_fits_does_not_interrupt_the_playback():
    ex = playing_with_phantom()
    for k, (g, b) in enumerate([(0.85, 0.45), (0.75, 0.35), (0.7, 0.3)]):  # bounds move by 2 N and more
        ex.report_identified([phantom(3, g, b, 5.0 + k)], 5.0 + k)
        out = ex.step(5.0 + k, estimate(5.0 + k))
        assert ex.mode == Mode.PLAYBACK, ex.reason
        assert out.faults[0].gain == g  # the plan's thrusts map to commands through the new model
    texts = [e.text for e in ex.drain_events()]
    assert not any("FAULT_HOLD" in t for t in texts)
    said = [t for t in texts if "re-identified" in t and "goes on" in t]
    assert len(said) == 1, texts  # INFO, rate-limited (one per REFINED_EVENT_S)


def test_a_refinement_the_remaining_plan_exceeds_interrupts_the_playback():
    ex = playing_with_phantom()
    # gain 0.25: thruster 3 now delivers at most 0.25 x 7.16 = 1.79 N; the plan still asks 2.4 N for
    # 4.8 s (about 2.7 N s beyond, PLAN_REFINE_NS 1).
    ex.report_identified([phantom(3, 0.25, 0.0, 5.0)], 5.0)
    assert ex.mode == Mode.FAULT_HOLD and "3" in ex.reason


def test_a_plan_at_its_bound_goes_on_when_the_bound_moves_a_little():
    # A replanned plan sits at the bounds it was made for; a refinement 0.15 N inside them makes the
    # allocator clip 0.1 N (beyond the 0.05 N slack) for 4.8 s: 0.5 N s, not a reason to stop.
    ex = playing_with_phantom(gain=2.4 / float(P.thrust_max[2]), bias=0.0)  # 2.4 N: the plan's maximum
    ex.report_identified([phantom(3, 2.25 / float(P.thrust_max[2]), 0.0, 5.0)], 5.0)
    assert ex.mode == Mode.PLAYBACK, ex.reason


def test_only_the_remaining_knots_count():
    ex = playing_with_phantom()
    # After the turn (knots from 7.2 s of playback on ask 0 N of thruster 3), the same bounds are fine.
    t = ex.mission.playback_start + 7.5
    ex.report_identified([phantom(3, 0.25, 0.0, t)], t)
    assert ex.mode == Mode.PLAYBACK, ex.reason


def test_a_new_fault_or_a_kind_change_still_interrupts():
    ex = playing_with_phantom()
    ex.report_identified([phantom(3, 0.8, 0.4, 5.0), dead(2, 5.0)], 5.0)
    assert ex.mode == Mode.FAULT_HOLD
    ex = playing_with_phantom()
    weak = ThrusterFault(5.0, 3, ThrusterFaultKind.WEAK, FaultEvidence.THRUST, 0.8, 0.01, 0.0, 0.01,
                         0.8 * float(P.thrust_min[2]), 0.8 * float(P.thrust_max[2]), 5.0, 5.0, "weak")
    ex.report_identified([weak], 5.0)
    assert ex.mode == Mode.FAULT_HOLD


def test_a_refinement_during_the_playback_of_a_plan_made_before_the_fault_interrupts():
    # The plan stored before the fault (here: resumed as it is) was not made for it: news, as before.
    ex = in_playback()
    ex.report_identified([phantom(3, 1.0, 0.5, 3.0)], 3.0)
    ex.step(4.0, estimate(4.0))
    assert ex.command(OperatorCommand(4.0, CommandKind.RESUME_PLAYBACK), 4.0).accepted
    ex.report_identified([phantom(3, 0.85, 0.45, 5.0)], 5.0)
    assert ex.mode == Mode.FAULT_HOLD


def test_a_phantom_found_during_the_playback_still_interrupts_it():
    # Not faulted when the playback started: the open-loop plan did not know it.
    ex = in_playback()
    ex.report_identified([phantom(3, 1.0, 0.5, 3.0)], 3.0)
    assert ex.mode == Mode.FAULT_HOLD


def test_refinements_in_fault_hold_do_not_postpone_its_replan_failsafe():
    ex = in_playback()
    ex.report_identified([phantom(3, 1.0, 0.5, 3.0)], 3.0)
    assert ex.mode == Mode.FAULT_HOLD
    limit = ex.tunables.get("FS_REPLAN_S")
    t = 3.0
    while t < 3.0 + limit + 2.0:
        t += 1.0
        g = 1.0 - 0.3 * min(1.0, (t - 3.0) / 20.0)
        ex.report_identified([phantom(3, g, 0.5 - 0.2 * (1.0 - g), t)], t)
        ex.step(t, estimate(t))
    assert ex.mode == Mode.SURFACE and "FS_REPLAN_S" in ex.reason


# --- SITL: identification with the command varying, and a replayed plan not interrupted --------------

class UploadLink(MavlinkCaptureLink):
    """The scripted link, plus plan uploads at given vehicle times (what the ground station's replan does)."""

    def __init__(self, script, store: PlanStore, uploads) -> None:
        super().__init__(script)
        self.store, self.uploads = store, sorted(uploads, key=lambda u: u[0])

    def poll(self, now: float):
        while self.uploads and self.uploads[0][0] <= now:
            self.store.replace(self.uploads.pop(0)[1])
        return super().poll(now)


def test_gain_and_bias_of_a_phantom_converge_once_the_command_varies_and_the_plan_is_not_interrupted():
    # 3:phantom=0.6,0.5 from the start of the playback (the manual plan asks 0 -> 2.4 -> 0 N of thruster 3):
    # detected in the playback (bias-only fit, gain 1) -> FAULT_HOLD; the plan is resumed once (it fits
    # the identified bounds) and flies the command 0 -> 2.4 N again: the excitation that separates the
    # gain from the bias (the plan is uploaded again after the detection, as a replan is). Sensor
    # noise, 5 % frame loss, model mismatch (drag 1.1, added mass 0.9).
    from odin_fc.model.mismatch import ModelMismatch

    store = PlanStore()
    link = UploadLink([(0.5, CommandKind.ARM), (1.0, CommandKind.START_MISSION),
                       (30.0, CommandKind.RESUME_PLAYBACK)], store, [(29.0, manual_plan())])
    fc, link, _, _ = fly(56.0, [FaultEvent(0.0, 3, FaultSpec.phantom(0.6, 0.5), Anchor.PLAYBACK)], seed=5,
                         mismatch=ModelMismatch(1.1, 0.9), store=store, link=link)
    f = fc.phantom.fault
    assert f is not None and f.thruster == 3 and f.kind == ThrusterFaultKind.PHANTOM
    modes = [m for _, m in link.modes]
    assert modes.count(Mode.FAULT_HOLD) == 1 and modes.count(Mode.PLAYBACK) == 2, link.modes
    assert modes[-1] == Mode.PLAN_END_HOLD  # the resumed playback ran to its end, not interrupted
    # Tolerance: 0.1 in gain, 0.15 N in bias (the estimator absorbs part of the wrench while the
    # command steps; the model's drag and added mass are 10 % off).
    assert abs(f.gain - 0.6) <= 0.1 and abs(f.bias - 0.5) <= 0.15, f
    assert math.isfinite(f.gain_sigma) and f.gain_sigma < 0.1
    assert f.thrust_max == pytest.approx(f.gain * float(P.thrust_max[2]) + f.bias)
    assert any(m.thruster == 3 and m.kind == 5 and abs(m.gain - 0.6) <= 0.1 for m in link.faults)
    assert any("re-identified" in e and "goes on" in e for e in link.events)


# --- a whole mission (slow): the Monte Carlo case that looped -------------------------------------------

@pytest.mark.slow
def test_a_mission_with_gain_and_bias_phantoms_recovers_without_looping(tmp_path, monkeypatch):
    # Monte Carlo probe case (seed 100003): 6:phantom=0.7,0.1 at t=39.2 s and 8:phantom=0.66,-0.15 at
    # t=43.06 s into the STPP_2 mission. With the bias-only fit every re-identification interrupted the
    # replanned playback: 10 FAULT_HOLD entries, then "playback never ended" (failed).
    import json
    from pathlib import Path

    from ground_station.mission.runner import MissionOptions, MissionRunner
    from odin_fc.plan import load_plan
    from odin_fc.protocol.faults import Anchor, parse_fault

    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    plan = Path(__file__).resolve().parents[1] / "plans" / "stpp2-ct2.json"  # the campaign's STPP_2 plan
    faults = [parse_fault(f, default_anchor=Anchor.PLAYBACK)
              for f in ("8:phantom=0.66,-0.15@t=43.06", "6:phantom=0.7,0.1@t=39.2")]
    options = MissionOptions(plan_path=plan, plan=load_plan(plan), out=tmp_path / "run", faults=faults,
                             end_hold=2.0, seed=100003, replanner="stpp", target_tolerance=0.5)
    MissionRunner(options).run()
    mission = json.loads((tmp_path / "run" / "mission.json").read_text())
    holds = [e for e in mission["events"] if "-> FAULT_HOLD" in e["text"]]
    assert len(holds) <= 3, [e["text"] for e in holds]  # bounded: no loop
    assert max(e["time"] for e in mission["events"]) < 200.0  # not hundreds of vehicle seconds
    assert mission["verdict"] == "reached", mission["outcome"]
    assert mission["final_position_error_m"] <= 0.5


def test_resume_accepts_a_plan_made_for_bounds_a_refinement_moved_a_little_and_refuses_a_large_excess():
    ex = in_playback()
    ex.report_identified([phantom(3, 2.4 / float(P.thrust_max[2]), 0.0, 3.0)], 3.0)  # the plan's 2.4 N max
    assert ex.mode == Mode.FAULT_HOLD
    ex.report_identified([phantom(3, 2.3 / float(P.thrust_max[2]), 0.0, 4.0)], 4.0)  # 0.1 N inward
    assert ex.command(OperatorCommand(4.0, CommandKind.RESUME_PLAYBACK), 4.0).accepted
    ex = in_playback()
    ex.report_identified([phantom(3, 1.5 / float(P.thrust_max[2]), 0.0, 3.0)], 3.0)  # 0.9 N short for 4.8 s
    result = ex.command(OperatorCommand(4.0, CommandKind.RESUME_PLAYBACK), 4.0)
    assert not result.accepted and "delivers only" in result.reason
