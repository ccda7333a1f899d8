"""Gain and bias of a latched phantom thruster, from the unexplained wrench (odin_fc.health.phantom).

After the latch the estimator is driven with the model delivered = g_m·c + b_m of thruster i (c: the
command the FC gave its ESC, through the ESC lag). What the motion still shows is
``q = TCMᵢ·((g − g_m)·c + (b − b_m)) + nuisance + noise``; adding the model's part back gives a
sample in *absolute* terms::

    y = q + TCMᵢ·(g_m·c + b_m) = TCMᵢ·b + TCMᵢ·c·g + N·ν + noise

(N: the drag / added-mass nuisance regressors, ν their relative errors), so every sample keeps its
meaning when the model changes, and the fit can use all of them, not one window. The normal
equations of (b, g, ν) are summed per window (a *chunk*, ``PHAN_WINDOW_S``) and the chunks are
weighted by exp(−age / ``PHAN_ID_MEMORY_S``) (forgetting: a slowly changing fault is followed).

A steady command carries no information on the gain (b and g·c are then the same regressor): a
prior of ±``PHAN_GAIN_SIG`` around the last published gain keeps it there, and the bias takes the
rest. The gain moves only when the data alone know it to ±PHAN_GAIN_SIG / 2 or better (the command
varied over the memory: a playback), else it stays put: in a closed-loop hold the little evidence
there is is biased by the loop, and a prior re-centred at every solve let the gain walk away on it
(seen: 1.0 → 0.57 → 0.92 over 100 s of FAULT_HOLD, truth 0.71). The nuisance has the detector's
prior (±15 %).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from odin_fc.model.params import FloatArray

#: Published gains are kept within this range (a phantom delivers, scaled; 0 would be a dead one).
GAIN_RANGE = (0.2, 1.5)
#: The gain moves only when the data alone know it this many times better (in information) than its
#: prior: σ_data ≤ PHAN_GAIN_SIG / 2. Less, and it stays at its last value (see ``solve``).
MIN_GAIN_INFO = 4.0
#: Chunks weighing less than this (exp(−age / memory)) are forgotten.
MIN_WEIGHT = 1e-3

_B, _G = 0, 1  # parameter order: bias, gain, then the three nuisance coefficients
_N_PAR = 5


@dataclass(frozen=True)
class GainBias:
    """One solution of the fit: delivered = gain·command + bias (N), with 1-σ."""

    gain: float
    gain_sigma: float
    bias: float
    bias_sigma: float
    samples: float  # effective number of samples (forgetting-weighted)
    command_spread: float  # weighted std (N) of the command over them: the gain's excitation


@dataclass
class _Chunk:
    end: float  # vehicle time of its last sample
    aa: FloatArray  # 5 x 5 normal matrix (whitened)
    ay: FloatArray  # 5
    n: int
    sc: float  # Σ c, Σ c² (for the excitation figure)
    scc: float
    yy: float = 0.0  # Σ yᵀy (whitened): the residual of a fit, to compare hypotheses


class GainBiasFit:
    """Forgetting least squares of (bias, gain, nuisance) of one thruster over absolute samples; with
    a 6 x m ``tcm_column``, of m thrusters at once (biases, then gains, then the nuisance: the
    hypothesis "all of them", compared through :meth:`residual` and solved by :meth:`solve_all`)."""

    def __init__(self, tcm_column: FloatArray, weights: FloatArray, nuisance_prior: FloatArray) -> None:
        sw = np.sqrt(np.asarray(weights, dtype=float))
        col = np.asarray(tcm_column, dtype=float)
        self._m = 1 if col.ndim == 1 else col.shape[1]
        self._n_par = 2 * self._m + 3
        self._col = col * sw if col.ndim == 1 else col * sw[:, None]  # whitened TCMᵢ (6, or 6 x m)
        self._sw = sw
        self._nu_prior = 1.0 / np.asarray(nuisance_prior, dtype=float) ** 2
        self._chunks: list[_Chunk] = []
        self._open: _Chunk | None = None

    def add(self, time: float, q: FloatArray, nuisance: FloatArray, command: float | FloatArray,
            modelled: float | FloatArray) -> None:
        """One sample: the unexplained wrench ``q`` (6), the nuisance regressors (6 x 3), the command
        and the thrust the model had thruster i deliver for it (both after the ESC lag; m of each
        for m thrusters)."""
        m, n_par = self._m, self._n_par
        x = np.empty((6, n_par))
        if m == 1:
            x[:, _B] = self._col
            x[:, _G] = self._col * command
            y = q * self._sw + self._col * modelled
            first = float(command)
        else:
            x[:, :m] = self._col
            x[:, m:2 * m] = self._col * np.asarray(command, dtype=float)[None, :]
            y = q * self._sw + self._col @ np.asarray(modelled, dtype=float)
            first = float(np.asarray(command)[0])  # the excitation figure is the first thruster's
        x[:, 2 * m:] = nuisance * self._sw[:, None]
        ch = self._open
        if ch is None:
            ch = self._open = _Chunk(time, np.zeros((n_par, n_par)), np.zeros(n_par), 0, 0.0, 0.0)
        ch.aa += x.T @ x
        ch.ay += x.T @ y
        ch.yy += float(y @ y)
        ch.n += 1
        ch.sc += first
        ch.scc += first * first
        ch.end = time

    def close_chunk(self) -> None:
        """End the open chunk (once a window): it joins the fit."""
        if self._open is not None and self._open.n > 0:
            self._chunks.append(self._open)
        self._open = None

    def drop_since(self, time: float) -> None:
        """Forget the open chunk and every chunk that ended after ``time`` (samples another fault,
        found only now, made look unexplained)."""
        self._open = None
        self._chunks = [c for c in self._chunks if c.end <= time]

    def reset(self) -> None:
        """Forget everything."""
        self._chunks.clear()
        self._open = None

    def residual(self, now: float, memory: float, gain_sigma: float) -> tuple[float, float] | None:
        """(weighted residual sum of squares, weighted samples) of the best (bias, gain, nuisance) fit
        over the chunks, the gain with a weak prior around 1 (±``gain_sigma`` × 3): how well "this
        thruster is the phantom" explains the samples. Two fits fed the same samples, each in its own
        hypothesis' absolute terms, compare by the difference: a likelihood ratio (whitened samples)."""
        sol = self._weak_prior_fit(now, memory, gain_sigma)
        return None if sol is None else (sol[0], sol[1])

    def solve_all(self, now: float, memory: float, gain_sigma: float) -> list[GainBias] | None:
        """Each thruster's (gain, bias) of the fit :meth:`residual` judges (gains with the weak prior
        around 1, kept within GAIN_RANGE): the starting models when "all of them" wins."""
        sol = self._weak_prior_fit(now, memory, gain_sigma)
        if sol is None:
            return None
        _, n, theta, cov = sol
        m, lo, hi = self._m, *GAIN_RANGE
        return [GainBias(min(max(float(theta[m + j]), lo), hi), math.sqrt(cov[m + j, m + j]),
                         float(theta[j]), math.sqrt(cov[j, j]), n, 0.0) for j in range(m)]

    def _weak_prior_fit(self, now: float, memory: float,
                        gain_sigma: float) -> tuple[float, float, FloatArray, FloatArray] | None:
        """(residual, weighted samples, parameters, their covariance) with the gains' prior N(1, (3σ)²)."""
        chunks = [c for c in self._chunks if math.exp(-(now - c.end) / memory) >= MIN_WEIGHT]
        if not chunks:
            return None
        aa = np.zeros((self._n_par, self._n_par))
        ay = np.zeros(self._n_par)
        yy = n = 0.0
        for c in chunks:
            w = math.exp(-(now - c.end) / memory)
            aa += w * c.aa
            ay += w * c.ay
            yy += w * c.yy
            n += w * c.n
        m = self._m
        aa[2 * m:, 2 * m:] += np.diag(self._nu_prior)
        prior = 1.0 / (3.0 * gain_sigma) ** 2
        gains = np.arange(m, 2 * m)
        aa[gains, gains] += prior
        ay[gains] += prior  # centred at gain 1
        try:
            theta = np.linalg.solve(aa, ay)
        except np.linalg.LinAlgError:
            return None
        cov = np.linalg.inv(aa) if m > 1 else np.zeros((self._n_par, self._n_par))
        # The minimum of |y − Xθ|² + prior·Σ(g − 1)²: the priors' own constant counts, so fits of
        # different numbers of thrusters compare fairly.
        residual = float(yy + m * prior - ay @ theta)
        return residual, n, np.asarray(theta, dtype=float), np.asarray(cov, dtype=float)

    def solve(self, now: float, memory: float, prior_gain: float, gain_sigma: float) -> GainBias | None:
        """The current estimate (None before the first chunk): chunks weighted by their age, the gain
        with a prior N(prior_gain, gain_sigma²), the nuisance with its prior."""
        assert self._m == 1, "solve() fits one thruster; solve_all() several"
        self._chunks = [c for c in self._chunks if math.exp(-(now - c.end) / memory) >= MIN_WEIGHT]
        if not self._chunks:
            return None
        aa = np.zeros((_N_PAR, _N_PAR))
        ay = np.zeros(_N_PAR)
        n = sc = scc = 0.0
        for c in self._chunks:
            w = math.exp(-(now - c.end) / memory)
            aa += w * c.aa
            ay += w * c.ay
            n, sc, scc = n + w * c.n, sc + w * c.sc, scc + w * c.scc
        aa[2:, 2:] += np.diag(self._nu_prior)
        keep = [k for k in range(_N_PAR) if k != _G]
        sub = aa[np.ix_(keep, keep)]
        try:
            sub_inv = np.linalg.inv(sub)
        except np.linalg.LinAlgError:
            return None
        # What the data alone say about the gain (its information after bias and nuisance).
        info = float(aa[_G, _G] - aa[keep, _G] @ sub_inv @ aa[keep, _G])
        prior = 1.0 / gain_sigma**2
        aa[_G, _G] += prior
        ay[_G] += prior_gain / gain_sigma**2
        cov = np.linalg.inv(aa)
        theta = cov @ ay
        gain = float(theta[_G])
        lo, hi = GAIN_RANGE
        if info < MIN_GAIN_INFO * prior or not lo <= gain <= hi:
            # Too little excitation (a hold, a steady command): the gain stays where it was and the bias
            # takes the error at the operating point; without this the prior, re-centred at every
            # solve, let the gain walk away on the little (closed-loop biased) evidence there is. Or
            # outside what a phantom can be: fixed at the edge. The rest is fitted for that gain.
            gain = prior_gain if info < MIN_GAIN_INFO * prior else min(max(gain, lo), hi)
            rest = sub_inv @ (ay[keep] - aa[keep, _G] * gain)
            theta = np.insert(rest, _G, gain)
            cov = np.insert(np.insert(sub_inv, _G, 0.0, axis=0), _G, 0.0, axis=1)
            cov[_G, _G] = 1.0 / (info + prior)
        mean = sc / n
        spread = math.sqrt(max(scc / n - mean * mean, 0.0))
        return GainBias(gain, math.sqrt(cov[_G, _G]), float(theta[_B]), math.sqrt(cov[_B, _B]), n, spread)
