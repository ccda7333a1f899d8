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

After the latch the thruster's gain *and* bias are identified (:mod:`odin_fc.health.phantom_fit`):
every sample, in absolute terms (the model's part added back), joins a forgetting least-squares fit
of (bias, gain, nuisance) with a prior on the gain (a steady command says nothing about it); the
fit is published once a window as delivered = gain·command + bias, bounds gain × Table II + bias.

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
from dataclasses import replace

import casadi as ca
import numpy as np

from odin_fc.estimator.model_functions import BufferedFunction
from odin_fc.ground_link import ParameterSource
from odin_fc.health.phantom_fit import GainBias, GainBiasFit
from odin_fc.health.reckoning import DeadReckoningLog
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


class PhantomDetector:
    """Sliding-window GLR over single-thruster thrust errors, with drag and added-mass nuisance."""

    def __init__(self, tunables: ParameterSource, vehicle: VehicleParams) -> None:
        self.tunables = tunables
        self.vehicle = vehicle
        self._inertia = np.concatenate([vehicle.mass_matrix_diag, vehicle.inertia_diag])
        self._nuisance_fn = _nuisance_function(vehicle, self._inertia)
        self._tcm = np.asarray(vehicle.tcm, dtype=float)
        self._w = 1.0 / SAMPLE_SIGMA**2
        self._window: deque[tuple[FloatArray, FloatArray]] = deque()  # (q 6, nuisance 6x3)
        self._since: float | None = None  # time the current best hypothesis went over the limit
        self._quiet_until = -math.inf  # no samples before this time (after a fault model changed)
        self.fault: ThrusterFault | None = None
        self._fit: GainBiasFit | None = None  # gain and bias of the latched thruster
        # The same samples under "it is thruster k instead" for every k with the latched thruster's
        # torque signature (the isolation's weak spot): re-isolation when one explains them better.
        self._twins: dict[int, GainBiasFit] = {}
        self._twin_since = -math.inf  # vehicle time the twins' fits began
        self._exclude: frozenset[int] = frozenset()  # thrusters already faulty at the latch
        self.reisolations = 0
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
        # whenever the phantom's model changes (odin_fc.health.reckoning); the state correction
        # waits in ``correction`` for the FC to apply (take_correction).
        self.reckoning = DeadReckoningLog(vehicle)
        self._reckoned: ThrusterFault | None = None
        self.correction: FloatArray | None = None

    def restart(self, now: float) -> None:
        """Start the window again (keeping a latched detection): the fault models changed, so what
        the samples so far show is explained by the new ones, or is about to be. For PHAN_HOLDOFF_S
        after ``now`` no samples are taken: the estimator is still correcting the state error the
        fault built up before it was detected, and those corrections look like thrust nobody
        commanded (seen: a false phantom on thruster 2 0.8 s after thruster 6 died)."""
        self._window.clear()
        self._since = None
        self._quiet_until = now + self.tunables.get("PHAN_HOLDOFF_S")
        if self._fit is not None:  # the last window saw the other fault unexplained: not this one
            self._fit.drop_since(now - self.tunables.get("PHAN_WINDOW_S"))
            for twin in self._twins.values():
                twin.drop_since(now - self.tunables.get("PHAN_WINDOW_S"))

    def reset(self) -> None:
        """Forget the window and any detection (disarm)."""
        self._window.clear()
        self._since = None
        self._quiet_until = -math.inf
        self.fault = None
        self._fit = None
        self._twins = {}
        self.reisolations = 0
        self.statistic = self.peak = 0.0
        self.reckoning.clear()
        self._reckoned = None
        self.correction = None

    def take_correction(self) -> FloatArray | None:
        """The estimate's state correction (12) from phantom model changes since the last call, if any."""
        c, self.correction = self.correction, None
        return c

    def update(self, est: StateEstimate | None, thrust: FloatArray, active: bool,
               exclude: frozenset[int] = frozenset()) -> ThrusterFault | None:
        """One tick: the estimate (with its innovation), the thrust the estimator was driven with over
        the step, whether to watch (armed, away from the surface), thrusters not to consider (already
        faulty). Returns the latched phantom identification, if any."""
        inn = est.innovation if est is not None else None
        if not active or est is None or inn is None or inn.accel is None or inn.dt <= 0.0:
            if not active:
                self._window.clear()
                self._since = None
            return self.fault
        if est.time < self._quiet_until:
            return self.fault
        self._add(est, inn, thrust)
        self._test(est.time, exclude)
        if self.fault is not self._reckoned:
            self._redo_reckoning(est)
        return self.fault

    def _redo_reckoning(self, est: StateEstimate) -> None:
        """The phantom's model changed (latch, re-isolation, refinement): the dead reckoning of x, y
        done with the old one is redone (odin_fc.health.reckoning), over the ticks the new model
        claims. A latch: from its evidence's window on (the fault acted in it). A re-isolation: every
        kept tick (its hypothesis is "thruster k, not i, since the latch"). A refinement: from the
        thruster's own detection on (a latch, or a re-isolation: before it, it was not this model's
        thruster; seen in the Monte Carlo: a second phantom on the twin of the first moved the fault
        to it, and refinements of the new thruster, applied back to the first one's latch, shifted
        the estimate by 1.7 m)."""
        f, self._reckoned = self.fault, self.fault
        if self.tunables.get("PHAN_RECKON") < 0.5:
            return
        old, window = self.reckoning.model, self.tunables.get("PHAN_WINDOW_S")
        since = -math.inf
        if f is not None and old is None:
            since = f.evidence_since - window
        elif f is not None and old is not None and old.thruster == f.thruster:
            since = f.detected_at - window
        dx = self.reckoning.correct(f, since, est.state)
        if dx is not None:
            self.correction = dx if self.correction is None else self.correction + dx

    # --- internals ----------------------------------------------------------------------------

    def _add(self, est: StateEstimate, inn: EstimatorInnovation, thrust: FloatArray) -> None:
        assert inn.accel is not None
        q = np.concatenate([self._inertia[:3] * inn.accel, self._inertia[3:] * inn.correction[9:12] / inn.dt])
        net_force, drag = self._nuisance_fn(est.state, thrust)
        nuisance = np.zeros((6, 3))
        nuisance[:3, 0] = net_force[:, 0]  # net force M·ν̇: an added-mass error scales it
        nuisance[:3, 1] = drag[:3, 0]  # linear drag wrench: a drag error scales it
        nuisance[3:, 2] = drag[3:, 0]  # angular drag
        self._window.append((q, nuisance))
        f = self.fault
        commands = np.array(thrust, dtype=float)
        if f is not None and self._fit is not None:
            # What the FC commanded (through the lag): the estimator's thrust inverted through the model.
            modelled = float(thrust[f.thruster - 1])
            command = (modelled - f.bias) / f.gain
            commands[f.thruster - 1] = command
            self._fit.add(est.time, q, nuisance, command, modelled)
            # "Thruster k, not i": i then delivered its command, so the model's i error is explained,
            # and k (modelled at its command) is the one to fit.
            col = self._tcm[:, f.thruster - 1]
            for k, twin in self._twins.items():
                c_k = float(thrust[k - 1])
                twin.add(est.time, q - col * (command - modelled), nuisance, c_k, c_k)
        n = max(2, round(self.tunables.get("PHAN_WINDOW_S") / inn.dt))
        while len(self._window) > n:
            self._window.popleft()
        self.reckoning.add(est.time, inn.dt, est.state, thrust, commands)
        if f is None:  # nothing to redo before the evidence window of a latch yet to come
            g = self.tunables.get
            self.reckoning.trim_before(est.time - 2.0 * g("PHAN_WINDOW_S") - g("PHAN_CONFIRM_S"))

    def _test(self, now: float, exclude: frozenset[int]) -> None:
        n = len(self._window)
        g = self.tunables.get
        if self.fault is not None:
            self._refine(now)
            return
        if n < max(2, round(0.5 * g("PHAN_WINDOW_S") / 0.02)):
            return
        sums = self._sums()
        allowed = [i for i in range(N_THRUSTERS) if i + 1 not in exclude]
        t_all, b_all, sig_all = _glr(sums, self._tcm * np.sqrt(self._w)[:, None], n)
        best, best_t, best_b, best_sig = None, 0.0, 0.0, math.inf
        for i in allowed:
            if t_all[i] > best_t:
                best, best_t, best_b, best_sig = i + 1, float(t_all[i]), float(b_all[i]), float(sig_all[i])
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
        self.fault = ThrusterFault(
            now, i, ThrusterFaultKind.PHANTOM, FaultEvidence.MODEL, 1.0, math.nan, best_b, best_sig,
            self._bound(i, "lo", 1.0, best_b), self._bound(i, "hi", 1.0, best_b), now, self._since,
            f"model: the motion shows {best_b:+.2f} +/- {best_sig:.2f} N on thruster {i} that nobody "
            f"commanded (GLR {best_t:.0f} > PHAN_GLR {g('PHAN_GLR'):g} for {now - self._since:.2f} s; "
            "its ESC status agrees with the command)")
        self._window.clear()  # from now on the window measures what the identified bias leaves
        self._fit = GainBiasFit(self._tcm[:, i - 1], self._w, NUISANCE_PRIOR)
        self._start_twins(now, i, exclude)
        self._exclude = exclude

    def _start_twins(self, now: float, i: int, exclude: frozenset[int]) -> None:
        self._twins = {k: GainBiasFit(self._tcm[:, k - 1], self._w, NUISANCE_PRIOR)
                       for k in self._ambiguous[i] if k not in exclude}
        self._twin_since = now

    def _refine(self, now: float) -> None:
        """After the latch: once a window, the gain and bias fit over every sample so far (forgetting
        PHAN_ID_MEMORY_S) is published; the gain's prior is the last published gain."""
        assert self.fault is not None and self._fit is not None
        g = self.tunables.get
        n_full = max(2, round(g("PHAN_WINDOW_S") / 0.02))
        if len(self._window) < n_full:
            return
        self._window.clear()
        self._fit.close_chunk()
        for twin in self._twins.values():
            twin.close_chunk()
        f = self.fault
        if self._reisolate(now):
            return
        sol = self._fit.solve(now, g("PHAN_ID_MEMORY_S"), f.gain, g("PHAN_GAIN_SIG"))
        if sol is not None:
            self.fault = self._identified(f, now, sol)

    def _reisolate(self, now: float) -> bool:
        """Move the fault to a thruster of the same torque signature when, over at least
        PHAN_REISO_S of samples since the latch, it explains them better by more than PHAN_GLR
        (likelihood ratio of the two (bias, gain) fits), at most PHAN_REISO_MAX times an arming."""
        g = self.tunables.get
        assert self.fault is not None and self._fit is not None
        if (not self._twins or self.reisolations >= g("PHAN_REISO_MAX")
                or now - self._twin_since < g("PHAN_REISO_S")):
            return False
        memory, sig = g("PHAN_ID_MEMORY_S"), g("PHAN_GAIN_SIG")
        mine = self._fit.residual(now, memory, sig)
        if mine is None:
            return False
        best, best_gain = None, 0.0
        for k, twin in self._twins.items():
            theirs = twin.residual(now, memory, sig)
            if theirs is not None and mine[0] - theirs[0] > max(best_gain, g("PHAN_GLR")):
                best, best_gain = k, mine[0] - theirs[0]
        if best is None:
            return False
        old = self.fault
        sol = self._twins[best].solve(now, memory, 1.0, sig)
        if sol is None:
            return False
        self.reisolations += 1
        i = old.thruster
        self.fault = self._identified(replace(
            old, thruster=best, detected_at=now,
            reason=(f"model: re-isolated from thruster {i} (same torque signature): thruster {best} "
                    f"explains the motion better by a likelihood ratio of {best_gain:.0f} > PHAN_GLR "
                    f"{g('PHAN_GLR'):g} over {now - self._twin_since:.0f} s; its ESC status agrees with "
                    "the command")), now, sol)
        # Every fit starts again, after the hold-off (the estimator now corrects the state error the
        # wrong model built up): hypotheses are compared over the same samples only.
        self._fit = GainBiasFit(self._tcm[:, best - 1], self._w, NUISANCE_PRIOR)
        self.restart(now)
        self._start_twins(now + g("PHAN_HOLDOFF_S"), best, self._exclude)  # i among them: undoable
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
        nu = np.stack([s[1] for s in self._window]) * sw[None, :, None]  # n x 6 x 3
        return _Sums(nu.sum(axis=0), q.sum(axis=0), np.einsum("kai,kaj->ij", nu, nu),
                     np.einsum("kai,ka->i", nu, q), float(np.einsum("ka,ka->", q, q)))

    def _bound(self, i: int, which: str, gain: float, bias: float) -> float:
        """Delivered-thrust bound: the command's Table II bound through gain and bias."""
        v = self.vehicle.thrust_min[i - 1] if which == "lo" else self.vehicle.thrust_max[i - 1]
        return gain * float(v) + bias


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


def _glr(s: _Sums, cols: FloatArray, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per thruster (8): the likelihood ratio of "thrust error on i" against nuisance only, the fitted
    error (N) and its σ; ``cols`` the whitened TCM (6 x 8), ``n`` samples in the window.

    Adding one regressor to a least-squares fit lowers its residual sum of squares by rhs² / info,
    with info its Schur complement after the nuisance: that drop is the likelihood ratio T.
    """
    prior = np.diag(1.0 / NUISANCE_PRIOR**2)
    a_nn = s.nn + prior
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
