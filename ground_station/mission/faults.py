"""The vehicle's identification of its faulty thrusters, as the ground station reads it.

The flight controller reports each faulty thruster in the dialect message ODIN_THRUSTER_FAULT
(odin_fc/protocol/mavlink/odin.xml, id 50220): the kind (dead, stuck, weak, silent, phantom,
unknown), the delivered-thrust model ``gain * command + bias`` with standard deviations, the
bounds the thruster can deliver now, and the vehicle times of detection and first evidence. This
module turns that message into a :class:`ThrusterFault` (every field checked: the link is hostile)
and the faults into the per-thruster delivered-thrust bounds a replan uses
(:func:`delivered_bounds`): dead [0, 0], stuck at s [s, s], weak g x Table II. The replan's
failed set holds only the thrusters at 0 N (dead, silent, unknown); a stuck or weak one is planned
at its delivered thrust (:data:`MODELLED_KINDS`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from odin_fc.model import VehicleParams
from odin_fc.model.params import N_THRUSTERS, FloatArray

#: ODIN_THRUSTER_FAULT_KIND values (odin.xml) and the names reports use.
KIND_NAMES = {0: "healthy", 1: "dead", 2: "stuck", 3: "weak", 4: "silent", 5: "phantom", 6: "unknown"}
#: ODIN_FAULT_EVIDENCE bits (odin.xml) and their names.
EVIDENCE_NAMES = {1: "esc-flags", 2: "stuck", 4: "thrust", 8: "current", 16: "silent", 32: "model"}
#: Kinds whose delivered thrust is not known: planned at 0 N (not usable), whatever the bounds say.
_UNUSABLE_KINDS = ("dead", "silent", "unknown")
#: Kinds with a known delivery: planned within their bounds and *not* in the plan's failed set (the
#: flight controller's contract, odin_fc/executor/faults.plan_conflict: a stuck thruster's knots are
#: its thrust; failed means "held at 0 N").
MODELLED_KINDS = ("stuck", "weak", "phantom")


@dataclass(frozen=True)
class ThrusterFault:
    """One thruster's identification (one ODIN_THRUSTER_FAULT), times in vehicle seconds."""

    thruster: int  # 1..8
    kind: str  # one of KIND_NAMES' values
    gain: float  # NaN: unknown
    gain_sigma: float
    bias: float  # N; NaN: unknown
    bias_sigma: float
    thrust_min: float  # N, what it can deliver now
    thrust_max: float
    detected: float  # s, vehicle time of the (latched) detection
    evidence_time: float  # s, vehicle time of the first inconsistent observation
    report_time: float  # s, vehicle time of this report
    evidence: tuple[str, ...] = ()

    @property
    def healthy(self) -> bool:
        """True for a HEALTHY report (a cleared fault)."""
        return self.kind == "healthy"

    def describe(self) -> str:
        """One line a person reads, e.g. "thruster 3 stuck at +2.50 ± 0.05 N"."""
        def pm(value: float, sigma: float, unit: str = "") -> str:
            spread = f" ± {sigma:.2g}" if math.isfinite(sigma) else ""
            return f"{value:+.2f}{spread}{unit}" if math.isfinite(value) else "unknown"

        head = f"thruster {self.thruster} {self.kind}"
        if self.kind == "stuck":
            head += f" at {pm(self.bias, self.bias_sigma, ' N')}"
        elif self.kind in ("weak", "phantom"):
            head += f", gain {pm(self.gain, self.gain_sigma)}, bias {pm(self.bias, self.bias_sigma, ' N')}"
        bounds = (f" [{self.thrust_min:+.2f}, {self.thrust_max:+.2f}] N"
                  if math.isfinite(self.thrust_min) and math.isfinite(self.thrust_max) else "")
        seen = f" ({', '.join(self.evidence)})" if self.evidence else ""
        return f"{head}{bounds}, detected t={self.detected:.3f} s{seen}"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields (NaN as null)."""
        def num(v: float) -> float | None:
            return float(v) if math.isfinite(v) else None

        return {"thruster": self.thruster, "kind": self.kind, "gain": num(self.gain),
                "gain_sigma": num(self.gain_sigma), "bias_N": num(self.bias),
                "bias_sigma_N": num(self.bias_sigma),
                "thrust_min_N": num(self.thrust_min), "thrust_max_N": num(self.thrust_max),
                "detected_s": self.detected, "evidence_s": self.evidence_time, "reported_s": self.report_time,
                "evidence": list(self.evidence), "text": self.describe()}


def _float(msg: Any, name: str) -> float:
    try:
        value = float(getattr(msg, name))
    except (TypeError, ValueError, AttributeError):
        return math.nan
    return value


def fault_from_message(msg: Any) -> ThrusterFault | None:
    """The :class:`ThrusterFault` of one ODIN_THRUSTER_FAULT, or None when it is not well formed
    (thruster outside 1..8, unknown kind): a hostile or corrupt report changes nothing."""
    try:
        thruster, kind_code, evidence = int(msg.thruster), int(msg.kind), int(msg.evidence)
        detected, first = int(msg.detected_usec) / 1e6, int(msg.evidence_usec) / 1e6
        now = int(msg.time_usec) / 1e6
    except (TypeError, ValueError, AttributeError):
        return None
    if not 1 <= thruster <= N_THRUSTERS or kind_code not in KIND_NAMES:
        return None
    return ThrusterFault(
        thruster=thruster, kind=KIND_NAMES[kind_code],
        gain=_float(msg, "gain"), gain_sigma=_float(msg, "gain_sigma"),
        bias=_float(msg, "bias"), bias_sigma=_float(msg, "bias_sigma"),
        thrust_min=_float(msg, "thrust_min"), thrust_max=_float(msg, "thrust_max"),
        detected=detected, evidence_time=first, report_time=now,
        evidence=tuple(name for bit, name in EVIDENCE_NAMES.items() if evidence & bit),
    )


def thruster_bounds(params: VehicleParams, fault: ThrusterFault) -> tuple[float, float]:
    """Delivered-thrust bounds (N) of one faulty thruster for a replan, within Table II.

    The message's [thrust_min, thrust_max] when finite and ordered (the contract: dead [0, 0],
    stuck [s, s], weak g x Table II); else from the model fields (stuck: the bias; weak: gain x
    Table II); dead, silent, unknown, or nothing usable: [0, 0] (planned as not usable).
    """
    i = fault.thruster - 1
    tmin, tmax = float(params.thrust_min[i]), float(params.thrust_max[i])

    def clip(v: float) -> float:
        return min(max(v, tmin), tmax)

    if fault.kind == "healthy":
        return tmin, tmax
    if fault.kind in _UNUSABLE_KINDS:
        return 0.0, 0.0
    lo, hi = fault.thrust_min, fault.thrust_max
    if math.isfinite(lo) and math.isfinite(hi) and lo <= hi:
        return clip(lo), clip(hi)
    if fault.kind == "stuck" and math.isfinite(fault.bias):
        return clip(fault.bias), clip(fault.bias)
    if fault.kind in ("weak", "phantom") and math.isfinite(fault.gain):
        g = min(max(fault.gain, 0.0), 1.0)
        bias = fault.bias if math.isfinite(fault.bias) else 0.0
        lo_w, hi_w = sorted((clip(g * tmin + bias), clip(g * tmax + bias)))
        return lo_w, hi_w
    return 0.0, 0.0


def delivered_bounds(params: VehicleParams, faults: Iterable[ThrusterFault],
                     failed: Iterable[int] = ()) -> tuple[FloatArray, FloatArray]:
    """Per-thruster delivered-thrust bounds (lower (8,), upper (8,)): Table II, each fault's
    :func:`thruster_bounds`, and the ``failed`` thrusters without an identification at 0 N."""
    lo = np.array(params.thrust_min, dtype=float)
    hi = np.array(params.thrust_max, dtype=float)
    for i in failed:
        lo[i - 1] = hi[i - 1] = 0.0
    for fault in faults:
        lo[fault.thruster - 1], hi[fault.thruster - 1] = thruster_bounds(params, fault)
    return lo, hi


def replan_constraints(params: VehicleParams, faults: Iterable[ThrusterFault], unusable: Iterable[int],
                       plan_failed: Iterable[int] = ()) -> tuple[tuple[int, ...],
                                                                 tuple[FloatArray, FloatArray] | None]:
    """What a replan must respect: (failed set at 0 N, per-thruster bounds or None).

    Failed: thrusters reported unusable, faulty, or failed in the plan, except those identified as
    delivering something known (stuck, weak, phantom), which are planned within their bounds
    instead. Bounds: None when nothing is identified (Table II with the failed at 0 N). One rule
    for the mission's recovery and the operator's console.
    """
    faults = sorted(faults, key=lambda f: f.thruster)
    candidates = set(unusable) | {f.thruster for f in faults} | set(plan_failed)
    modelled = {f.thruster for f in faults if f.kind in MODELLED_KINDS}
    failed = tuple(sorted(candidates - modelled))
    if not faults:
        return failed, None
    return failed, delivered_bounds(params, faults, failed)
