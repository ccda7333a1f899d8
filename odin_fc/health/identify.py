"""Fault identification: what a thruster the monitor declared faulty actually delivers.

Detection (:mod:`odin_fc.health.monitor`) says *that* a thruster misbehaves; this says *how*, as the
one model every later stage uses (allocator, hold decision, the ground station's replanner)::

    delivered = gain · command + bias, clamped to [thrust_min, thrust_max]

Per thruster the identifier keeps the last ``BUFFER`` fresh status frames as pairs (e, r): e the
output the ESC lag model expects from the command (the monitor's ``expected``), r the thrust the ESC
reports. At the detection it takes the frames since the first inconsistent one
(``evidence_since``) and keeps adding every new frame to running sums, so the estimate refines
while the vehicle holds; each call of :meth:`ThrusterIdentifier.identify` classifies from them:

==========  ===============================================================================
silent      the monitor's kind (no fresh status): nothing to fit; not used
dead        r does not follow e (slope ≈ 0) and its mean is ≈ 0 N
stuck       r does not follow e and its mean is not 0: bias = mean(r) ± its standard error
weak        r ∝ e (line through 0, no significant intercept), slope in (0, 0.95): the gain
            ± its least-squares standard error
unknown     anything else (r follows e with an offset, an ESC fault bit with a healthy-looking
            thrust, too few frames): not used
==========  ===============================================================================

"Does not follow" needs excitation: when e stayed (almost) constant since the evidence began, a weak
thruster looks exactly like a stuck one (r constant at gain·e). It is then called stuck (the safe
reading: its thrust is a disturbance and it is commanded 0) and the change of command that follows
(0 instead of e) is the excitation that tells the two apart at the next frames; the
identification then changes and is published again.

Excitation is the command's spread summed over the evidence (Σ(e − ē)², what the slope's standard
error depends on), not its spread per frame: once the command has moved, the slope is known for
good, however long the command then stays steady. (A per-frame spread shrinks as 1/√n: a weak
thruster held at a steady command for 23 s went back to "stuck", was commanded 0 again, and its
identification flipped every 23 s for the rest of the mission; Monte Carlo case R00121.)
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from odin_fc.messages import FaultEvidence, ThrusterFault, ThrusterFaultKind
from odin_fc.model.params import N_THRUSTERS, VehicleParams

if TYPE_CHECKING:  # the monitor owns an identifier: no import cycle at run time
    from odin_fc.health.monitor import ThrusterHealth

#: Frames kept per thruster before a detection (2 s at 50 Hz): the evidence window's start is in it.
BUFFER = 100
#: Spread (std, N) of the expected output below which the slope cannot be told from 0 (no excitation),
#: over the fewest frames a slope is fitted from (``MIN_FIT_FRAMES``): the evidence is excited when
#: Σ(e − ē)² ≥ MIN_FIT_FRAMES · MIN_EXCITATION², i.e. the slope's standard error is at most
#: NOISE_FLOOR / (√MIN_FIT_FRAMES · MIN_EXCITATION) ≈ 0.12 for noise at the floor.
MIN_EXCITATION = 0.1
#: Frames a slope is fitted from at the least (two points and one degree of freedom for the residual).
MIN_FIT_FRAMES = 3
#: Floor of the residual std (N): the DBC's thrust resolution and the lag model's small timing error.
NOISE_FLOOR = 0.02
#: |mean thrust| (N) at or below which a thruster that does not follow its command is dead.
DEAD_THRUST = 0.1
#: Slopes at or below this (or within 3σ of 0) do not follow the command.
MIN_GAIN = 0.05
#: A weak thruster's slope is below this (at or above it, the thruster would look healthy).
MAX_WEAK_GAIN = 0.95
#: An intercept within max(3σ, this) N of 0 counts as none (weak has no bias).
BIAS_EPS = 0.15

#: The monitor's FaultKind values (a StrEnum) -> evidence bits.
_EVIDENCE = {"esc-flags": FaultEvidence.ESC_FLAGS, "stuck": FaultEvidence.STUCK,
             "thrust": FaultEvidence.THRUST, "current": FaultEvidence.CURRENT, "silent": FaultEvidence.SILENT,
             "foreign": FaultEvidence.FOREIGN}


@dataclass
class _Sums:
    """Running sums of (e, r) pairs: least squares in O(1) per frame."""

    n: int = 0
    se: float = 0.0
    sr: float = 0.0
    see: float = 0.0
    ser: float = 0.0
    srr: float = 0.0

    def add(self, e: float, r: float) -> None:
        self.n += 1
        self.se += e
        self.sr += r
        self.see += e * e
        self.ser += e * r
        self.srr += r * r


@dataclass
class _Thruster:
    recent: deque[tuple[float, float, float]] = field(default_factory=lambda: deque(maxlen=BUFFER))
    sums: _Sums | None = None  # from the detection's evidence on; None while healthy
    health: ThrusterHealth | None = None


class ThrusterIdentifier:
    """Per-thruster identification from the (expected, reported) thrust of every fresh status frame."""

    def __init__(self, vehicle: VehicleParams) -> None:
        self._lo = [float(v) for v in vehicle.thrust_min]
        self._hi = [float(v) for v in vehicle.thrust_max]
        self._t = [_Thruster() for _ in range(N_THRUSTERS)]

    def observe(self, thruster: int, time: float, expected: float, reported: float) -> None:
        """One fresh status frame of ``thruster`` (1..8): the lag model's output and the ESC's report."""
        tr = self._t[thruster - 1]
        tr.recent.append((time, expected, reported))
        if tr.sums is not None:
            tr.sums.add(expected, reported)

    def start(self, health: ThrusterHealth) -> None:
        """The monitor declared ``health.thruster`` faulty: fit from its evidence's first frame on."""
        tr = self._t[health.thruster - 1]
        tr.health = health
        tr.sums = _Sums()
        since = health.evidence_since if health.evidence_since is not None else -math.inf
        for t, e, r in tr.recent:
            if t >= since - 1e-9:
                tr.sums.add(e, r)

    def reset(self) -> None:
        """Forget every identification (disarm)."""
        for tr in self._t:
            tr.sums, tr.health = None, None

    def identify(self, thruster: int, now: float) -> ThrusterFault | None:
        """The current identification of ``thruster`` (None while it is not declared faulty)."""
        tr = self._t[thruster - 1]
        h = tr.health
        if h is None or tr.sums is None:
            return None
        assert h.kind is not None and h.detected_at is not None
        evidence = _EVIDENCE[str(h.kind)]
        since = h.evidence_since if h.evidence_since is not None else h.detected_at
        i = thruster - 1
        lo, hi = self._lo[i], self._hi[i]

        def fault(kind: ThrusterFaultKind, gain: float, gsig: float, bias: float, bsig: float,
                  tmin: float, tmax: float, why: str) -> ThrusterFault:
            return ThrusterFault(now, thruster, kind, evidence, gain, gsig, bias, bsig, tmin, tmax,
                                 h.detected_at or now, since, f"{h.reason}; identified {why}")

        nan = math.nan
        s = tr.sums
        if str(h.kind) == "silent":
            return fault(ThrusterFaultKind.SILENT, 0.0, nan, nan, nan, 0.0, 0.0,
                         "silent: delivery unknown, not used")
        if str(h.kind) == "foreign":  # it delivers whatever the other node asks
            return fault(ThrusterFaultKind.UNKNOWN, nan, nan, nan, nan, 0.0, 0.0,
                         "unknown: commanded by another node, not used")
        if s.n < 2:
            return fault(ThrusterFaultKind.UNKNOWN, nan, nan, nan, nan, 0.0, 0.0,
                         f"unknown: {s.n} frame(s) of evidence")
        n = s.n
        mean_e, mean_r = s.se / n, s.sr / n
        sxx = max(s.see - n * mean_e * mean_e, 0.0)
        syy = max(s.srr - n * mean_r * mean_r, 0.0)
        sxy = s.ser - n * mean_e * mean_r
        std_r = max(math.sqrt(syy / max(n - 1, 1)), NOISE_FLOOR)
        mean_sigma = std_r / math.sqrt(n)
        excited = n >= MIN_FIT_FRAMES and sxx >= MIN_FIT_FRAMES * MIN_EXCITATION ** 2
        gain = gain_sigma = nan
        if excited:
            gain = sxy / sxx
            bias = mean_r - gain * mean_e
            rss = max(syy - gain * sxy, 0.0)
            s_res = max(math.sqrt(rss / (n - 2)), NOISE_FLOOR)
            gain_sigma = s_res / math.sqrt(sxx)
            bias_sigma = s_res * math.sqrt(1.0 / n + mean_e * mean_e / sxx)
        if not excited or abs(gain) <= max(3.0 * gain_sigma, MIN_GAIN):
            # It does not follow the command: dead or stuck at its mean thrust.
            if abs(mean_r) <= DEAD_THRUST + 2.0 * mean_sigma:
                return fault(ThrusterFaultKind.DEAD, 0.0, gain_sigma, 0.0, mean_sigma, 0.0, 0.0,
                             f"dead: {mean_r:+.2f} N over {n} frames")
            stuck = min(max(mean_r, lo), hi)
            note = "" if excited else " (command steady: could be weak, refined when it changes)"
            return fault(ThrusterFaultKind.STUCK, 0.0, gain_sigma, stuck, mean_sigma, stuck, stuck,
                         f"stuck at {stuck:.2f} ± {mean_sigma:.2f} N over {n} frames{note}")
        # It follows the command: a line through the origin (weak) if the intercept is not significant.
        g0 = s.ser / s.see if s.see > 0 else nan
        if abs(bias) <= max(3.0 * bias_sigma, BIAS_EPS) and MIN_GAIN < g0 < MAX_WEAK_GAIN:
            rss0 = max(s.srr - g0 * s.ser, 0.0)
            s0 = max(math.sqrt(rss0 / (n - 1)), NOISE_FLOOR)
            g0_sigma = s0 / math.sqrt(s.see)
            return fault(ThrusterFaultKind.WEAK, g0, g0_sigma, 0.0, bias_sigma, g0 * lo, g0 * hi,
                         f"weak: gain {g0:.3f} ± {g0_sigma:.3f} over {n} frames")
        return fault(ThrusterFaultKind.UNKNOWN, gain, gain_sigma, bias, bias_sigma, 0.0, 0.0,
                     f"unknown: thrust {gain:.2f} x command {bias:+.2f} N over {n} frames, not used")
