"""Model-based detection of thrust nobody commanded ("phantom" thrust: the ESC status agrees with the
command, the vehicle's motion does not), and its isolation to one thruster.

Input, once a tick: the estimator's :class:`~odin_fc.messages.EstimatorInnovation` (what the
measurements said against the model driven by the thrust the FC believes is delivered) and that
thrust. Per tick it forms an *unexplained wrench* sample (body frame, 6)::

    q = [ M ⊙ accel innovation ;  J ⊙ (rate correction / dt) ]

(M, J: the model's mass and inertia diagonals; the accelerometer sees unexplained force directly,
the gyro-driven rate corrections sum to the unexplained torque × time). A thruster i delivering
``gain·γᵢ + bias`` instead of γᵢ adds ``TCMᵢ · ((gain − 1)·γᵢ + bias)`` to every sample.

Over a sliding window of ``PHAN_WINDOW_S`` it fits, by weighted least squares, each hypothesis
"thruster i" (the regressor TCMᵢ, i.e. a constant extra thrust on it) together with the nuisance a
real vehicle always has, which must not raise an alarm: the model's drag and added mass are wrong by
some fraction (regressors: the model's drag wrench, linear and angular, and its net force M ν̇). The
generalized likelihood ratio of the best thruster, T = (RSS without it − RSS with it), is compared
with ``PHAN_GLR``; it must stay above for ``PHAN_CONFIRM_S`` and its fitted thrust must exceed
``PHAN_MIN_N``. The identification (PHANTOM, gain 1, bias ± σ, evidence MODEL) is then latched.

A second (and third, up to ``PHAN_MAX``) phantom is sought the same way on what the latched ones
leave: each latched thruster adds two nuisance columns to the window's fit (its column, and its
column times its command: whatever bias and gain error its own fit has not settled yet), so only
thrust that none of them can explain raises a new one. A new latch drops what the older fits saw of
it, unexplained, since its evidence began.

After the latch the thruster's gain *and* bias are identified (:mod:`odin_fc.health.phantom_fit`):
every sample, in absolute terms (the model's part added back), joins a forgetting least-squares fit
of (bias, gain, nuisance) with a prior on the gain (a steady command says nothing about it); the
fit is published once a window as delivered = gain·command + bias, bounds gain × Table II + bias.

Torque twins (thrusters whose torque columns are parallel or opposite: the four horizontal ones, 2
and 6, 4 and 8) are told apart by force alone. With ``PHAN_AMBIG`` the latch does not pick one on
evidence that cannot decide: every twin within ``PHAN_GLR`` of the best stays a candidate, each
published at its posterior weight p (gain 1 + p·(g − 1), bias p·b): the shared torque in full, the
force as the posterior mean. The candidates' fits leave out the horizontal-force rows (``FIT_ROWS``
says why), and one that gets ahead of the others by ``PHAN_GLR`` takes the fault.

What cannot be seen: a wrench with no sensor. Horizontal *position* has none; horizontal force is
seen only through the accelerometer (0.8 N on 197 kg is 0.004 m/s², against 0.02 m/s² of noise per
sample), and a horizontal force along the commanded force or the velocity is, by construction,
indistinguishable from the allowed added-mass and drag error. Thrusters 1 and 5 (and 3 and 7) give
the same yaw torque with opposite forces: between the two of a pair only that weak horizontal
evidence decides. docs/fault-recovery.md has the numbers.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from odin_fc.estimator.model_functions import BufferedFunction
from odin_fc.ground_link import ParameterSource
from odin_fc.health.phantom_fit import GainBias, GainBiasFit
from odin_fc.health.reckoning import DeadReckoningLog
from odin_fc.health.twin_force import TwinForceBank
from odin_fc.messages import (
    EstimatorInnovation,
    FaultEvidence,
    StateEstimate,
    ThrusterFault,
    ThrusterFaultKind,
)
from odin_fc.model import dynamics_function
from odin_fc.model.params import N_STATES, N_THRUSTERS, FloatArray, VehicleParams

#: Per-axis 1-σ of one unexplained-wrench sample (N, N, N, N·m, N·m, N·m), measured on clean SITL runs
#: with the simulator's sensor noise (tests/test_phantom.py re-measures it); the weights of the fit.
SAMPLE_SIGMA = np.array([8.0, 8.0, 8.0, 0.25, 0.25, 0.3])
#: |cos| of two thrusters' torque columns above which the isolation between them rests on force alone.
TWIN_COS = 0.95
#: Prior 1-σ of the model's relative error in added mass, linear drag and angular drag. Without a
#: prior a turning vehicle's yaw-torque error is fully explained by a (large) drag error; with it,
#: the nuisance may take what a real vehicle's parameters plausibly miss (±10 % tested) and no more.
NUISANCE_PRIOR = np.array([0.15, 0.15, 0.15])
#: Prior 1-σ of a latched phantom's remaining bias (N) and gain error while another one is sought:
#: wide (its own fit settles them), only so that a steady command, which makes the two columns one,
#: leaves the window's normal equations well posed.
LATCHED_BIAS_SIGMA = 5.0
LATCHED_GAIN_SIGMA = 1.0
#: Rows of the unexplained wrench the fits after a latch use (with PHAN_AMBIG): all but the horizontal
#: force. x, y have no sensor, so the estimator's horizontal velocity follows whatever model it is
#: driven with and its accelerometer innovation stays near zero under that model, right or wrong: every
#: other hypothesis then looks off by its whole force difference, for ever (measured on the Monte
#: Carlo's R00262: the true thruster fell behind the latched twin by a likelihood ratio of 0.4 a
#: second). A constant horizontal force shows in the accelerometer only for the drag time constant
#: (~7 s) after it starts: that evidence is in the detection window, not later.
FIT_ROWS = np.array([0.0, 0.0, 1.0, 1.0, 1.0, 1.0])
#: Two torque twins are also tried together ("both are phantoms") when their columns, over the rows the
#: fits use, are this far from parallel (|cos| below it): 2 and 6, 4 and 8 (heave tells their sum from
#: their difference); never the horizontal ones, which differ in unsensed force only.
JOINT_MAX_COS = 0.9999
#: Likelihood ratio of "both" over the best one alone below which the pair adds nothing (the 95 %
#: point of chi-squared with two degrees of freedom: its extra bias and gain).
JOINT_TIE = 6.0
#: A twin ambiguity's published weights move only in steps at least this large (each move is a
#: refinement of the models the executor, the allocator and the dead reckoning use).
WEIGHT_STEP = 0.1


@dataclass
class _Track:
    """One latched phantom: its identification, its (gain, bias) fit and its twins' fits."""

    fault: ThrusterFault
    fit: GainBiasFit
    # The same samples under "it is thruster k instead" for every k with this thruster's torque
    # signature (the isolation's weak spot): re-isolation when one explains them better.
    twins: dict[int, GainBiasFit]
    twin_since: float  # vehicle time the twins' fits began
    exclude: frozenset[int]  # thrusters already faulty at the latch (never a twin)
    reisolations: int = 0
    # Torque twins the evidence could not tell from ``fault`` (PHAN_AMBIG): their full models, every
    # candidate's log-likelihood from the detection window, and the weights published.
    rivals: dict[int, ThrusterFault] = field(default_factory=dict)
    prior: dict[int, float] = field(default_factory=dict)
    weights: dict[int, float] = field(default_factory=dict)
    # What the allocator, the estimator and the executor get: ``fault`` alone, or each candidate's
    # model scaled by its weight (the torque they share in full, the force as the posterior mean).
    parts: tuple[ThrusterFault, ...] = ()
    reckoned: tuple[ThrusterFault, ...] = ()  # the parts the dead-reckoning log accounts for
    # While ambiguous (PHAN_TWIN_FORCE): each candidate's accelerometer evidence against the velocity
    # its own model implies (odin_fc.health.twin_force), the horizontal force the fits leave out.
    bank: TwinForceBank | None = None
    # While ambiguous between two twins that the fit rows can tell apart together: the fit of "both
    # are phantoms" (biases, gains), against which each one alone is judged.
    joint: GainBiasFit | None = None
    both: bool = False  # the two twins are both phantoms: published whole, refined by ``joint``


class PhantomDetector:
    """Sliding-window GLR over single-thruster thrust errors, with drag and added-mass nuisance; up
    to ``PHAN_MAX`` phantoms, each found on what the ones latched before it leave unexplained."""

    def __init__(self, tunables: ParameterSource, vehicle: VehicleParams) -> None:
        self.tunables = tunables
        self.vehicle = vehicle
        self._inertia = np.concatenate([vehicle.mass_matrix_diag, vehicle.inertia_diag])
        self._nuisance_fn = _nuisance_function(vehicle, self._inertia)
        self._tcm = np.asarray(vehicle.tcm, dtype=float)
        self._w = 1.0 / SAMPLE_SIGMA**2
        self._window: deque[tuple[FloatArray, FloatArray]] = deque()  # (q 6, nuisance 6 x (3 + 2·tracks))
        self._since: float | None = None  # time the current best hypothesis went over the limit
        self._quiet_until = -math.inf  # no samples before this time (after a fault model changed)
        self._search_from = -math.inf  # no search for a further phantom before this time (a latch)
        self._tracks: list[_Track] = []
        self._chunk_samples = 0  # samples since the tracks' fits last closed a chunk
        # Thrusters whose torque column is parallel (or opposite) to each one's: told apart only by
        # force (the accelerometer, or the depth for the vertical ones).
        torque = self._tcm[3:6]
        norm = np.linalg.norm(torque, axis=0)
        cos = (torque.T @ torque) / np.maximum(np.outer(norm, norm), 1e-12)
        self._ambiguous = {i + 1: [k + 1 for k in range(N_THRUSTERS) if k != i and abs(cos[i, k]) > TWIN_COS]
                           for i in range(N_THRUSTERS)}
        self.statistic = 0.0  # last GLR of the best thruster (for logs and tests)
        self.peak = 0.0  # the largest statistic since the last reset (the margin to PHAN_GLR)
        # The estimator's inputs since the phantom became suspect: x, y are dead-reckoned again
        # whenever a phantom's model changes (odin_fc.health.reckoning); the state correction
        # waits in ``correction`` for the FC to apply (take_correction).
        self.reckoning = DeadReckoningLog(vehicle)
        self.correction: FloatArray | None = None
        self._last_state: FloatArray | None = None  # the estimate of the tick being judged

    @property
    def faults(self) -> tuple[ThrusterFault, ...]:
        """Every latched phantom identification, in the order they were found (an ambiguous one as
        one weighted model per torque twin it may be)."""
        return tuple(p for t in self._tracks for p in t.parts)

    @property
    def fault(self) -> ThrusterFault | None:
        """The first latched phantom's most likely thruster, with its whole model, if any."""
        return self.leading[0] if self._tracks else None

    @property
    def leading(self) -> tuple[ThrusterFault, ...]:
        """Per latched phantom, its most likely thruster with its whole (unweighted) model."""
        return tuple(f for t in self._tracks for f in (
            t.parts if t.both else (t.fault if not t.rivals else {t.fault.thruster: t.fault, **t.rivals}[
                max(t.weights, key=lambda k: t.weights[k])],)))

    @property
    def ambiguous(self) -> tuple[dict[int, float], ...]:
        """Per latched phantom still ambiguous between torque twins: each candidate's weight."""
        return tuple(dict(t.weights) for t in self._tracks if t.rivals and not t.both)

    @property
    def reisolations(self) -> int:
        """Moves of a latched fault to another thruster since the last reset."""
        return sum(t.reisolations for t in self._tracks)

    def restart(self, now: float) -> None:
        """Start the window again (keeping latched detections): the fault models changed, so what
        the samples so far show is explained by the new ones, or is about to be. For PHAN_HOLDOFF_S
        after ``now`` no samples are taken: the estimator is still correcting the state error the
        fault built up before it was detected, and those corrections look like thrust nobody
        commanded (seen: a false phantom on thruster 2 0.8 s after thruster 6 died)."""
        self._window.clear()
        self._since = None
        self._chunk_samples = 0
        self._quiet_until = now + self.tunables.get("PHAN_HOLDOFF_S")
        for track in self._tracks:  # the last window saw the other fault unexplained: not this one
            self._drop_since(track, now - self.tunables.get("PHAN_WINDOW_S"))

    def reset(self) -> None:
        """Forget the window and any detection (disarm)."""
        self._window.clear()
        self._since = None
        self._quiet_until = self._search_from = -math.inf
        self._tracks = []
        self._chunk_samples = 0
        self.statistic = self.peak = 0.0
        self.reckoning.clear()
        self.correction = None

    def take_correction(self) -> FloatArray | None:
        """The estimate's state correction (12) from phantom model changes since the last call, if any."""
        c, self.correction = self.correction, None
        return c

    def update(self, est: StateEstimate | None, thrust: FloatArray, active: bool,
               exclude: frozenset[int] = frozenset()) -> ThrusterFault | None:
        """One tick: the estimate (with its innovation), the thrust the estimator was driven with over
        the step, whether to watch (armed, away from the surface), thrusters not to consider (already
        faulty). Returns the first latched phantom identification, if any (all: ``faults``)."""
        inn = est.innovation if est is not None else None
        if not active or est is None or inn is None or inn.accel is None or inn.dt <= 0.0:
            if not active:
                self._window.clear()
                self._since = None
                self._chunk_samples = 0
            return self.fault
        self._last_state = est.state
        self._step_banks(est, inn, thrust)
        if est.time < self._quiet_until:
            return self.fault
        self._add(est, inn, thrust)
        if self._tracks:
            self._refine(est.time)
        if len(self._tracks) < round(self.tunables.get("PHAN_MAX")):
            self._test(est.time, exclude)
        for key, track in enumerate(self._tracks):
            if track.parts is not track.reckoned:
                self._redo_reckoning(key, track, est)
        return self.fault

    def _redo_reckoning(self, key: int, track: _Track, est: StateEstimate) -> None:
        """A phantom's model changed (latch, re-isolation, refinement): the dead reckoning of x, y
        done with the old one is redone (odin_fc.health.reckoning), over the ticks the new model
        claims. A latch: from its evidence's window on (the fault acted in it). A re-isolation: every
        kept tick (its hypothesis is "thruster k, not i, since the latch"). A refinement: from the
        thruster's own detection on (a latch, or a re-isolation: before it, it was not this model's
        thruster; seen in the Monte Carlo: a second phantom on the twin of the first moved the fault
        to it, and refinements of the new thruster, applied back to the first one's latch, shifted
        the estimate by 1.7 m). Each thruster of a latched phantom (one, or the torque twins of an
        ambiguous one) has its own column of the log; a twin given up or taken on is, like a
        re-isolation, redone over every kept tick."""
        old = {f.thruster: f for f in track.reckoned}
        new = {f.thruster: f for f in track.parts}
        track.reckoned = track.parts
        if self.tunables.get("PHAN_RECKON") < 0.5:
            return
        window = self.tunables.get("PHAN_WINDOW_S")
        for j in sorted(set(old) | set(new)):
            f = new.get(j)
            since = -math.inf
            if not old and f is not None:
                since = f.evidence_since - window
            elif f is not None and j in old:
                since = f.detected_at - window
            elif f is not None and f.evidence_since > track.fault.evidence_since:
                since = f.evidence_since - window  # a later phantom on its twin, merged (both)
            dx = self.reckoning.correct(f, since, est.state, key * N_THRUSTERS + j - 1)
            if dx is not None:
                self.correction = dx if self.correction is None else self.correction + dx
                for other in self._tracks:  # the estimate's velocity moves: each hypothesis's offset too
                    if other.bank is not None:
                        other.bank.shift(dx[6:9])

    # --- internals ----------------------------------------------------------------------------

    def _step_banks(self, est: StateEstimate, inn: EstimatorInnovation, thrust: FloatArray) -> None:
        """Every ambiguous phantom's candidates judged on the accelerometer (PHAN_TWIN_FORCE)."""
        assert inn.accel is not None
        q_force = self._inertia[:3] * inn.accel
        for track in self._tracks:
            if track.bank is None:
                continue
            models = {track.fault.thruster: track.fault, **track.rivals}
            base = np.array(thrust, dtype=float)
            for f in track.parts:  # under any one hypothesis the other candidates deliver their commands
                base[f.thruster - 1] = (base[f.thruster - 1] - f.bias) / f.gain
            thrusts = {}
            for k, f in models.items():
                t = base.copy()
                t[k - 1] = f.gain * base[k - 1] + f.bias
                thrusts[k] = t
            track.bank.step(inn.dt, est.state[6:9], est.state[9:12], q_force, thrusts,
                            np.asarray(thrust, dtype=float), inn.correction[6:9])

    def _start_bank(self, track: _Track) -> None:
        """An ambiguous latch: each candidate's velocity offset starts at what its own model, rather
        than the nominal one the estimate was driven with, implies since the evidence began (the
        dead reckoning's redo then moves the estimate by the published model's part)."""
        models = {track.fault.thruster: track.fault, **track.rivals}
        bank = TwinForceBank(self.vehicle, self._w, sorted(models))
        since = track.fault.evidence_since - self.tunables.get("PHAN_WINDOW_S")
        state = self._last_state
        for k, f in models.items():
            if state is not None and self.tunables.get("PHAN_RECKON") >= 0.5:
                bank.dv[k] += self.reckoning.velocity_effect(f, since, state)
        track.bank = bank

    def _add(self, est: StateEstimate, inn: EstimatorInnovation, thrust: FloatArray) -> None:
        assert inn.accel is not None
        q = np.concatenate([self._inertia[:3] * inn.accel, self._inertia[3:] * inn.correction[9:12] / inn.dt])
        net_force, drag = self._nuisance_fn(est.state, thrust)
        base = np.zeros((6, 3))
        base[:3, 0] = net_force[:, 0]  # net force M·ν̇: an added-mass error scales it
        base[:3, 1] = drag[:3, 0]  # linear drag wrench: a drag error scales it
        base[3:, 2] = drag[3:, 0]  # angular drag
        commands = np.array(thrust, dtype=float)
        # Each latched phantom may still be off in bias and gain: two more nuisance columns each (each
        # twin of an ambiguous one), so what is left to find is what none of them can explain.
        nuisance = np.zeros((6, 3 + 2 * len(self.faults)))
        nuisance[:, :3] = base
        n = 0
        for track in self._tracks:
            shift = np.zeros(6)
            for f in track.parts:
                col = self._tcm[:, f.thruster - 1]
                # What the FC commanded (through the lag): the estimator's thrust inverted through the model.
                modelled = float(thrust[f.thruster - 1])
                command = (modelled - f.bias) / f.gain
                commands[f.thruster - 1] = command
                shift += col * (modelled - command)
                nuisance[:, 3 + 2 * n] = col
                nuisance[:, 4 + 2 * n] = col * command
                n += 1
            # Every hypothesis "thruster k alone, at gain·command + bias": the model's phantom part
            # is taken back out of the sample (the others delivered their commands), and k's own
            # thrust (modelled at its command) is the one to fit.
            absolute = q + shift
            i = track.fault.thruster
            track.fit.add(est.time, absolute, base, float(commands[i - 1]), float(commands[i - 1]))
            for k, twin in track.twins.items():
                twin.add(est.time, absolute, base, float(commands[k - 1]), float(commands[k - 1]))
            if track.joint is not None:
                pair = [j - 1 for j in sorted({i, *track.rivals})]
                track.joint.add(est.time, absolute, base, commands[pair], commands[pair])
        if est.time >= self._search_from:
            self._window.append((q, nuisance))
        n = max(2, round(self.tunables.get("PHAN_WINDOW_S") / inn.dt))
        while len(self._window) > n:
            self._window.popleft()
        self.reckoning.add(est.time, inn.dt, est.state, thrust, commands)
        if not self._tracks:  # nothing to redo before the evidence window of a latch yet to come
            g = self.tunables.get
            self.reckoning.trim_before(est.time - 2.0 * g("PHAN_WINDOW_S") - g("PHAN_CONFIRM_S"))

    def _test(self, now: float, exclude: frozenset[int]) -> None:
        n = len(self._window)
        g = self.tunables.get
        if n < max(2, round(0.5 * g("PHAN_WINDOW_S") / 0.02)):
            return
        sums = self._sums()
        latched = {f.thruster for f in self.faults}
        allowed = [i for i in range(N_THRUSTERS) if i + 1 not in exclude and i + 1 not in latched]
        t_all, b_all, sig_all = _glr(sums, self._tcm * np.sqrt(self._w)[:, None], n, self._prior())
        best, best_t, best_b = None, 0.0, 0.0
        for i in allowed:
            if t_all[i] > best_t:
                best, best_t, best_b = i + 1, float(t_all[i]), float(b_all[i])
        self.statistic = best_t
        self.peak = max(self.peak, best_t)
        over = best is not None and best_t > g("PHAN_GLR") and abs(best_b) >= g("PHAN_MIN_N")
        # Detection: something unexplained for PHAN_CONFIRM_S; isolation: the best thruster then
        # (thrusters with the same torque signature may take turns being best meanwhile).
        if not over:
            self._since = None
            return
        if self._since is None:
            self._since = now
        assert best is not None
        if now - self._since < g("PHAN_CONFIRM_S"):
            return
        i = best
        others = (f"; besides the phantom{'s' if len(latched) > 1 else ''} on "
                  f"{', '.join(str(k) for k in sorted(latched))}" if latched else "")
        since = self._since

        def latch(k: int) -> ThrusterFault:
            b, sig, t = float(b_all[k - 1]), float(sig_all[k - 1]), float(t_all[k - 1])
            return ThrusterFault(
                now, k, ThrusterFaultKind.PHANTOM, FaultEvidence.MODEL, 1.0, math.nan, b, sig,
                self._bound(k, "lo", 1.0, b), self._bound(k, "hi", 1.0, b), now, since,
                f"model: the motion shows {b:+.2f} +/- {sig:.2f} N on thruster {k} that nobody "
                f"commanded (GLR {t:.0f}, PHAN_GLR {g('PHAN_GLR'):g}, for {now - since:.2f} s"
                f"{others}; its ESC status agrees with the command)")

        fault = latch(i)
        for track in self._tracks:  # their fits saw this one unexplained since its evidence began
            self._drop_since(track, self._since - g("PHAN_WINDOW_S"))
        # From now on the window measures what the identified ones leave, after the hold-off: the
        # estimator is still correcting the error this one built up, and that looks like thrust
        # nobody commanded (seen: a false second phantom 0.8 s after a latch).
        self._window.clear()
        self._since = None
        self._chunk_samples = 0
        self._search_from = now + g("PHAN_HOLDOFF_S")
        partner = self._joint_partner(i)
        if partner is not None:
            # The twin of a latched phantom, and the fit rows tell the pair apart together (2 and 6, 4
            # and 8): both, fitted jointly; fitted apart, each would take the other's torque for its own.
            a, b = sorted((i, partner.fault.thruster))
            why = f"; both torque twins {a} and {b} are phantoms (the second found on what the first leaves)"
            first = partner.fault
            partner.fault = replace(first, reason=first.reason.split("; identified", 1)[0] + why)
            partner.rivals = {i: replace(fault, reason=fault.reason + why)}
            partner.both, partner.twin_since = True, now
            partner.joint = self._joint_fit(partner, new_tracks=0)
            partner.twins = {}
            self._publish(partner)
            return
        track = _Track(fault, self._new_fit(i), {}, now, exclude)
        # Torque twins (same torque signature: told apart by force alone) whose likelihood is within
        # PHAN_GLR of the best stay candidates: no commitment the evidence does not support.
        track.prior = {i: 0.5 * best_t}
        if g("PHAN_AMBIG") >= 0.5:
            for k in self._ambiguous[i]:
                if k - 1 in allowed and best_t - float(t_all[k - 1]) < g("PHAN_GLR"):
                    track.rivals[k] = latch(k)
                    track.prior[k] = 0.5 * float(t_all[k - 1])
        track.weights = _softmax(track.prior)
        if track.rivals and g("PHAN_TWIN_FORCE") >= 0.5:
            self._start_bank(track)
        track.joint = self._joint_fit(track)
        self._tracks.append(track)
        self._start_twins(track, now)
        self._publish(track)

    def _prior(self) -> FloatArray:
        """Prior information of the window's nuisance coefficients: the model's errors, then each
        latched phantom's remaining bias and gain error (weak: they are what its fit has not settled)."""
        extra = np.tile([1.0 / LATCHED_BIAS_SIGMA**2, 1.0 / LATCHED_GAIN_SIGMA**2], len(self.faults))
        return np.concatenate([1.0 / NUISANCE_PRIOR**2, extra])

    def _new_fit(self, thruster: int) -> GainBiasFit:
        """A (gain, bias) fit of one thruster after a latch: without the horizontal-force rows when
        twins are compared fairly (PHAN_AMBIG; FIT_ROWS says why)."""
        return GainBiasFit(self._tcm[:, thruster - 1], self._fit_weights(), NUISANCE_PRIOR)

    def _joint_fit(self, track: _Track, new_tracks: int = 1) -> GainBiasFit | None:
        """The fit of "both twins are phantoms", for two twins whose columns the fit rows tell apart
        together (JOINT_MAX_COS), with PHAN_TWIN_FORCE, if PHAN_MAX leaves room for both
        (``new_tracks``: whether ``track`` is still to be added)."""
        pair = sorted({track.fault.thruster, *track.rivals})
        g = self.tunables.get
        room = len(self._tracks) + new_tracks + 1 <= round(g("PHAN_MAX"))
        if len(pair) != 2 or g("PHAN_TWIN_FORCE") < 0.5 or not room:
            return None
        if not self._jointly_identifiable(*pair):
            return None
        return GainBiasFit(self._tcm[:, [j - 1 for j in pair]], self._fit_weights(), NUISANCE_PRIOR)

    def _fit_weights(self) -> FloatArray:
        """The samples' weights in the fits after a latch (FIT_ROWS with PHAN_AMBIG)."""
        return self._w * FIT_ROWS if self.tunables.get("PHAN_AMBIG") >= 0.5 else self._w

    def _jointly_identifiable(self, a: int, b: int) -> bool:
        """Whether the fit rows tell two thrusters' biases apart when both are fitted (JOINT_MAX_COS)."""
        cols = self._tcm[:, [a - 1, b - 1]] * np.sqrt(self._fit_weights())[:, None]
        cos = float(cols[:, 0] @ cols[:, 1]) / float(np.linalg.norm(cols[:, 0]) * np.linalg.norm(cols[:, 1]))
        return abs(cos) < JOINT_MAX_COS

    def _joint_partner(self, thruster: int) -> _Track | None:
        """A latched single phantom on a twin of ``thruster`` that the fit rows tell apart from it
        together, if any (and PHAN_TWIN_FORCE is on)."""
        if self.tunables.get("PHAN_TWIN_FORCE") < 0.5:
            return None
        for track in self._tracks:
            k = track.fault.thruster
            if (not track.rivals and thruster in self._ambiguous[k]
                    and self._jointly_identifiable(k, thruster)):
                return track
        return None

    def _others(self, track: _Track) -> set[int]:
        """Thrusters the other latched phantoms are modelled on."""
        return {f.thruster for t in self._tracks if t is not track for f in t.parts}

    def _start_twins(self, track: _Track, now: float) -> None:
        latched = self._others(track)
        track.twins = {k: self._new_fit(k) for k in self._ambiguous[track.fault.thruster]
                       if k not in track.exclude and k not in latched}
        track.twin_since = now

    def _publish(self, track: _Track) -> None:
        """The models the rest of the FC gets for this phantom: its fault, or, while ambiguous, each
        candidate k at weight p: gain 1 + p·(g_k − 1), bias p·b_k. Twins share the torque, so the
        weighted models add up to the whole torque; the force is the posterior mean (a tie between
        opposite forces models none: a wrong pick would model the opposite one, twice the error)."""
        if not track.rivals or track.both:
            track.parts = (track.fault, *track.rivals.values())
            track.weights = {f.thruster: 1.0 for f in track.parts}
            return
        models = {track.fault.thruster: track.fault, **track.rivals}
        names = ", ".join(str(k) for k in sorted(models))
        parts = []
        for k, f in models.items():
            p = track.weights[k]
            gain, bias = 1.0 + p * (f.gain - 1.0), p * f.bias
            parts.append(replace(
                f, gain=gain, bias=bias, gain_sigma=p * f.gain_sigma, bias_sigma=p * f.bias_sigma,
                thrust_min=self._bound(k, "lo", gain, bias), thrust_max=self._bound(k, "hi", gain, bias),
                reason=(f"{f.reason}; ambiguous between torque twins {names} (same torque, told apart by "
                        f"force alone): weight {p:.2f} of this model")))
        track.parts = tuple(parts)

    def _weigh(self, track: _Track, now: float) -> None:
        """An ambiguous phantom, once a window: each candidate's likelihood (detection window plus
        its fit since the latch). One ahead of every other by PHAN_GLR over at least PHAN_REISO_S
        of samples wins (the others are withdrawn); else the weights are the posterior, published
        when one moved by WEIGHT_STEP."""
        g = self.tunables.get
        memory, sig = g("PHAN_ID_MEMORY_S"), g("PHAN_GAIN_SIG")
        fits = {track.fault.thruster: track.fit, **{k: track.twins[k] for k in track.rivals}}
        logl = dict(track.prior)
        if track.bank is not None:
            for k in logl:
                logl[k] += track.bank.logl[k]
        for k, fit in fits.items():
            r = fit.residual(now, memory, sig)
            if r is None:
                return
            logl[k] -= 0.5 * r[0]
        order = sorted(logl, key=lambda k: -logl[k])
        settled = now - track.twin_since >= g("PHAN_REISO_S")
        pair_lead = 0.0  # how much better "both" explains the samples than the best one alone
        if track.joint is not None and settled:
            # "Both" nests each one alone: it has the best one's other evidence, and its likelihood ratio
            # against it is the difference of the two fits' residuals.
            both, best = track.joint.residual(now, memory, sig), fits[order[0]].residual(now, memory, sig)
            if both is not None and best is not None:
                pair_lead = best[0] - both[0]
                if pair_lead > g("PHAN_GLR") and self._split(track, pair_lead, now):
                    return
        lead = 2.0 * (logl[order[0]] - logl[order[1]])
        # One alone wins only when the pair does not explain the samples better either (beyond chance
        # for its two more parameters): a heave error of both twins resolves slower than the wrong pick.
        if lead > g("PHAN_GLR") and settled and pair_lead < JOINT_TIE:
            self._resolve(track, order[0], lead, now)
            return
        weights = _softmax(logl)
        if max(abs(weights[k] - track.weights[k]) for k in weights) >= WEIGHT_STEP:
            track.weights = weights

    def _resolve(self, track: _Track, winner: int, lead: float, now: float) -> None:
        """An ambiguous phantom is the ``winner``'s: the others are withdrawn (their fits stay, as
        twins: a later re-isolation may still move it)."""
        names = ", ".join(str(k) for k in sorted({track.fault.thruster, *track.rivals}))
        if winner != track.fault.thruster:
            old = track.fault
            track.twins[old.thruster] = track.fit
            track.fit = track.twins.pop(winner)
            track.fault = replace(track.rivals[winner], detected_at=old.detected_at)
        head = track.fault.reason.split("; identified", 1)[0]
        track.fault = replace(track.fault, reason=(
            f"{head}; told apart from its torque twins ({names}) by a likelihood ratio of {lead:.0f} > "
            f"PHAN_GLR {self.tunables.get('PHAN_GLR'):g} over {now - track.twin_since:.0f} s"))
        track.rivals = {}
        track.bank = track.joint = None
        self.restart(now)  # the model changed: the window's column count too

    def _split(self, track: _Track, lead: float, now: float) -> bool:
        """An ambiguity between two twins is both of them: each is published with its whole model,
        and both models come from their joint fit from now on (fitted apart, each would take the
        other's torque for its own: their columns are nearly opposite)."""
        g = self.tunables.get
        assert track.joint is not None
        sols = track.joint.solve_all(now, g("PHAN_ID_MEMORY_S"), g("PHAN_GAIN_SIG"))
        if sols is None:
            return False
        models = {track.fault.thruster: track.fault, **track.rivals}
        pair = sorted(models)
        why = (f"; both torque twins {pair[0]} and {pair[1]} are phantoms: together they explain the motion "
               f"better than either alone by a likelihood ratio of {lead:.0f} > PHAN_GLR {g('PHAN_GLR'):g}")
        for k in pair:
            head = models[k].reason.split("; identified", 1)[0]
            models[k] = replace(models[k], detected_at=track.fault.detected_at, reason=head + why)
        track.both, track.bank = True, None
        self._identify_both(track, now, models, sols)
        self.restart(now)
        return True

    def _identify_both(self, track: _Track, now: float, models: dict[int, ThrusterFault],
                       sols: list[GainBias]) -> None:
        """Both twins' models from their joint fit's solution (in thruster order)."""
        fitted = {k: self._identified(models[k], now, sol)
                  for k, sol in zip(sorted(models), sols, strict=True)}
        i = track.fault.thruster
        track.fault = fitted.pop(i)
        track.rivals = fitted

    def _drop_since(self, track: _Track, time: float) -> None:
        track.fit.drop_since(time)
        for twin in track.twins.values():
            twin.drop_since(time)
        if track.joint is not None:
            track.joint.drop_since(time)

    def _refine(self, now: float) -> None:
        """After a latch: once a window, each latched phantom's gain and bias fit over every sample
        so far (forgetting PHAN_ID_MEMORY_S) is published; the gain's prior is the last published gain."""
        g = self.tunables.get
        self._chunk_samples += 1
        if self._chunk_samples < max(2, round(g("PHAN_WINDOW_S") / 0.02)):
            return
        self._chunk_samples = 0
        for track in self._tracks:
            track.fit.close_chunk()
            for twin in track.twins.values():
                twin.close_chunk()
            if track.joint is not None:
                track.joint.close_chunk()
        for track in list(self._tracks):
            if not track.rivals and self._reisolate(track, now):
                self._publish(track)
                return
            if track.both:
                # A pair merged at a second latch refines only once its joint fit has PHAN_REISO_S of
                # samples (the pair's difference is weakly determined: noisy on a few).
                sols = (track.joint.solve_all(now, g("PHAN_ID_MEMORY_S"), g("PHAN_GAIN_SIG"))
                        if track.joint is not None and now - track.twin_since >= g("PHAN_REISO_S") else None)
                if sols is not None:
                    self._identify_both(track, now, {track.fault.thruster: track.fault, **track.rivals}, sols)
                self._publish(track)
                continue
            sol = track.fit.solve(now, g("PHAN_ID_MEMORY_S"), track.fault.gain, g("PHAN_GAIN_SIG"))
            if sol is not None:
                track.fault = self._identified(track.fault, now, sol)
            for k, rival in track.rivals.items():
                sol = track.twins[k].solve(now, g("PHAN_ID_MEMORY_S"), rival.gain, g("PHAN_GAIN_SIG"))
                if sol is not None:
                    track.rivals[k] = self._identified(rival, now, sol)
            if track.rivals:
                self._weigh(track, now)
            self._publish(track)

    def _reisolate(self, track: _Track, now: float) -> bool:
        """Move the fault to a thruster of the same torque signature when, over at least
        PHAN_REISO_S of samples since the latch, it explains them better by more than PHAN_GLR
        (likelihood ratio of the two (bias, gain) fits), at most PHAN_REISO_MAX times an arming."""
        g = self.tunables.get
        if (not track.twins or self.reisolations >= g("PHAN_REISO_MAX")
                or now - track.twin_since < g("PHAN_REISO_S")):
            return False
        memory, sig = g("PHAN_ID_MEMORY_S"), g("PHAN_GAIN_SIG")
        mine = track.fit.residual(now, memory, sig)
        if mine is None:
            return False
        latched = self._others(track)
        best, best_gain = None, 0.0
        for k, twin in track.twins.items():
            theirs = twin.residual(now, memory, sig)
            if (k not in latched and theirs is not None
                    and mine[0] - theirs[0] > max(best_gain, g("PHAN_GLR"))):
                best, best_gain = k, mine[0] - theirs[0]
        if best is None:
            return False
        old = track.fault
        sol = track.twins[best].solve(now, memory, 1.0, sig)
        if sol is None:
            return False
        track.reisolations += 1
        i = old.thruster
        track.fault = self._identified(replace(
            old, thruster=best, detected_at=now,
            reason=(f"model: re-isolated from thruster {i} (same torque signature): thruster {best} "
                    f"explains the motion better by a likelihood ratio of {best_gain:.0f} > PHAN_GLR "
                    f"{g('PHAN_GLR'):g} over {now - track.twin_since:.0f} s; its ESC status agrees with "
                    "the command")), now, sol)
        # Every fit starts again, after the hold-off (the estimator now corrects the state error the
        # wrong model built up): hypotheses are compared over the same samples only.
        track.fit = self._new_fit(best)
        self.restart(now)
        self._start_twins(track, now + g("PHAN_HOLDOFF_S"))  # i among them: undoable
        return True

    def _identified(self, f: ThrusterFault, now: float, s: GainBias) -> ThrusterFault:
        i = f.thruster
        lo, hi = self._bound(i, "lo", s.gain, s.bias), self._bound(i, "hi", s.gain, s.bias)
        head = f.reason.split("; identified", 1)[0]
        why = (f"{head}; identified gain {s.gain:.3f} +/- {s.gain_sigma:.3f}, bias {s.bias:+.2f} +/- "
               f"{s.bias_sigma:.2f} N over {s.samples:.0f} samples (command spread {s.command_spread:.2f} N)")
        return replace(f, time=now, gain=s.gain, gain_sigma=s.gain_sigma, bias=s.bias,
                       bias_sigma=s.bias_sigma, thrust_min=lo, thrust_max=hi, reason=why)

    def _sums(self) -> _Sums:
        sw = np.sqrt(self._w)
        q = np.stack([s[0] for s in self._window]) * sw  # n x 6
        nu = np.stack([s[1] for s in self._window]) * sw[None, :, None]  # n x 6 x k
        return _Sums(nu.sum(axis=0), q.sum(axis=0), np.einsum("kai,kaj->ij", nu, nu),
                     np.einsum("kai,ka->i", nu, q), float(np.einsum("ka,ka->", q, q)))

    def _bound(self, i: int, which: str, gain: float, bias: float) -> float:
        """Delivered-thrust bound: the command's Table II bound through gain and bias."""
        v = self.vehicle.thrust_min[i - 1] if which == "lo" else self.vehicle.thrust_max[i - 1]
        return gain * float(v) + bias


def _softmax(logl: dict[int, float]) -> dict[int, float]:
    """Normalised weights from log-likelihoods."""
    top = max(logl.values())
    w = {k: math.exp(v - top) for k, v in logl.items()}
    total = sum(w.values())
    return {k: v / total for k, v in w.items()}


def _nuisance_function(vehicle: VehicleParams, inertia: FloatArray) -> BufferedFunction:
    """(x, γ) -> (M ⊙ ν̇ (3), drag wrench (6)), from the model itself (one CasADi call a tick).

    The drag wrench is the difference between the model with its drag doubled and the model: the
    dynamics are never restated here.
    """
    double = replace(vehicle, linear_drag_linear=vehicle.linear_drag_linear * 2,
                     linear_drag_cubic=vehicle.linear_drag_cubic * 2,
                     angular_drag_linear=vehicle.angular_drag_linear * 2,
                     angular_drag_cubic=vehicle.angular_drag_cubic * 2)
    f, f2 = dynamics_function(vehicle), dynamics_function(double)
    x = ca.SX.sym("x", N_STATES)
    g = ca.SX.sym("gamma", N_THRUSTERS)
    xdot, xdot2 = f(x, g), f2(x, g)
    m = ca.DM(inertia)
    net = m[0:3] * xdot[6:9]
    drag = m * (xdot2[6:12] - xdot[6:12])
    return BufferedFunction(ca.Function("odin_phantom_nuisance", [x, g], [net, drag]))


class _Sums:
    """Normal-equation sums of a window of whitened samples (q: 6, N: 6 x 3)."""

    __slots__ = ("n_sum", "nn", "nq", "q_sum", "qq")

    def __init__(self, n_sum: FloatArray, q_sum: FloatArray, nn: FloatArray, nq: FloatArray, qq: float):
        self.n_sum, self.q_sum, self.nn, self.nq, self.qq = n_sum, q_sum, nn, nq, qq


def _glr(s: _Sums, cols: FloatArray, n: int,
         prior_info: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per thruster (8): the likelihood ratio of "thrust error on i" against nuisance only, the fitted
    error (N) and its σ; ``cols`` the whitened TCM (6 x 8), ``n`` samples in the window,
    ``prior_info`` the prior information (1/σ²) of each nuisance coefficient.

    Adding one regressor to a least-squares fit lowers its residual sum of squares by rhs² / info,
    with info its Schur complement after the nuisance: that drop is the likelihood ratio T.
    """
    a_nn = s.nn + np.diag(prior_info)
    inv_nn = np.linalg.inv(a_nn)
    a_cn = cols.T @ s.n_sum  # 8 x 3
    a_cc = n * np.einsum("ji,ji->i", cols, cols)  # 8
    b_c = cols.T @ s.q_sum  # 8
    # Schur complement on the thruster coefficient: its information after the nuisance.
    info = a_cc - np.einsum("ij,jk,ik->i", a_cn, inv_nn, a_cn)
    rhs = b_c - a_cn @ inv_nn @ s.nq
    with np.errstate(divide="ignore", invalid="ignore"):
        coef = np.where(info > 0, rhs / info, 0.0)
        t = np.where(info > 0, rhs * rhs / info, 0.0)
        sigma = np.where(info > 0, 1.0 / np.sqrt(np.maximum(info, 1e-300)), np.inf)
    return t, coef, sigma
