"""When to tell the ground station about a thruster identification (ODIN_THRUSTER_FAULT).

The identification of a latched fault is recomputed every tick (it refines as frames arrive); this
decides what is *news*: a new fault, a changed identification (another kind or evidence, or a gain or
bias moved by more than a tenth), or a cleared one (a HEALTHY report). Each piece of news is a
:class:`ThrusterFault` for the link to send at once and an operator event (STATUSTEXT). The link
repeats every latched fault at 1 Hz on its own (VehicleTelemetry.thruster_faults).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from odin_fc.messages import FaultEvidence, ThrusterFault, ThrusterFaultKind, VehicleEvent

SEV_CRITICAL, SEV_WARNING, SEV_NOTICE = 2, 4, 5


def healthy_report(now: float, previous: ThrusterFault) -> ThrusterFault:
    """The HEALTHY report that follows a cleared fault of ``previous.thruster``."""
    return ThrusterFault(now, previous.thruster, ThrusterFaultKind.HEALTHY, FaultEvidence.NONE, 1.0, math.nan,
                         0.0, math.nan, math.nan, math.nan, previous.detected_at, previous.evidence_since,
                         "cleared")


def describe(f: ThrusterFault) -> str:
    """One line for the operator: thruster, kind, the estimate and its bounds."""
    kind = f.kind.name.lower()
    if f.kind == ThrusterFaultKind.STUCK:
        what = f"stuck at {f.bias:.2f} +/- {f.bias_sigma:.2f} N"
    elif f.kind in (ThrusterFaultKind.WEAK, ThrusterFaultKind.PHANTOM):
        what = (f"{kind}: gain {f.gain:.2f} +/- {f.gain_sigma:.2f}, "
                f"bias {f.bias:+.2f} +/- {f.bias_sigma:.2f} N")
    else:
        what = kind
    return f"thruster {f.thruster} identified {what}, bounds [{f.thrust_min:.2f}, {f.thrust_max:.2f}] N"


class FaultReporter:
    """Keeps the last published identification per thruster; :meth:`update` returns the news."""

    def __init__(self) -> None:
        self.published: dict[int, ThrusterFault] = {}

    def update(self, now: float, faults: Iterable[ThrusterFault]
               ) -> tuple[list[ThrusterFault], list[VehicleEvent]]:
        """(reports to send now, events) for the identifications ``faults`` in force at ``now``."""
        current = {f.thruster: f for f in faults}
        reports: list[ThrusterFault] = []
        events: list[VehicleEvent] = []
        for i, f in sorted(current.items()):
            old = self.published.get(i)
            if f.same_identification(old):
                continue
            self.published[i] = f
            reports.append(f)
            verb = "re-identified" if old is not None else "fault:"
            events.append(VehicleEvent(now, SEV_CRITICAL if old is None else SEV_WARNING,
                                       f"{verb} {describe(f)} (detected t={f.detected_at:.3f} s)"))
        for i in sorted(set(self.published) - set(current)):
            old = self.published.pop(i)
            reports.append(healthy_report(now, old))
            events.append(VehicleEvent(now, SEV_NOTICE, f"thruster {i} fault cleared: healthy"))
        return reports, events
