"""Ground side of the typed fault identification: ODIN_THRUSTER_FAULT (real MAVLink bytes through
pymavlink's parser) into the monitor and the recovery's delivered-thrust bounds; STATUSTEXT is
never parsed for faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ground_station.mission.faults import ThrusterFault, delivered_bounds, fault_from_message, thruster_bounds
from ground_station.mission.monitor import TelemetryMonitor
from ground_station.mission.recovery import Recovery
from odin_fc.model import default_params
from odin_fc.protocol.mavlink import dialect

P = default_params()
NAN = float("nan")


class FakeVehicle:
    """Sends what a flight controller sends, as MAVLink 2 bytes, and parses them back as a ground
    station's connection would (system 1, component 1)."""

    def __init__(self) -> None:
        d = dialect()
        self.d = d
        self.tx = d.MAVLink(None, srcSystem=1, srcComponent=1)
        self.rx = d.MAVLink(None)
        self.rx.robust_parsing = True

    def _through_the_wire(self, msg) -> object:
        data = msg.pack(self.tx)
        parsed = self.rx.parse_buffer(data)
        assert parsed and len(parsed) == 1
        return parsed[0]

    def fault(self, thruster: int, kind: str, *, gain=NAN, bias=NAN, lo=NAN, hi=NAN, detected=8.0,
              now=8.05, gain_sigma=NAN, bias_sigma=NAN, evidence: int = 2) -> object:
        code = getattr(self.d, f"ODIN_THRUSTER_FAULT_KIND_{kind.upper()}")
        stamps = (int(now * 1e6), int(detected * 1e6), int((detected - 0.03) * 1e6))
        msg = self.tx.odin_thruster_fault_encode(*stamps, thruster, code, evidence, gain, gain_sigma, bias,
                                                 bias_sigma, lo, hi)
        return self._through_the_wire(msg)

    def text(self, text: str) -> object:
        return self._through_the_wire(self.tx.statustext_encode(2, text.encode()))


@pytest.fixture
def vehicle() -> FakeVehicle:
    return FakeVehicle()


def test_a_stuck_report_becomes_a_typed_fault_with_its_bounds(vehicle):
    msg = vehicle.fault(3, "stuck", gain=0.0, bias=2.5, bias_sigma=0.04, lo=2.5, hi=2.5, evidence=2 | 4)
    fault = fault_from_message(msg)
    assert fault is not None
    assert (fault.thruster, fault.kind) == (3, "stuck")
    assert fault.bias == pytest.approx(2.5) and fault.bias_sigma == pytest.approx(0.04)
    assert fault.detected == pytest.approx(8.0) and fault.evidence_time == pytest.approx(7.97)
    assert fault.evidence == ("stuck", "thrust")
    assert "stuck at +2.50 ± 0.04 N" in fault.describe()
    assert thruster_bounds(P, fault) == pytest.approx((2.5, 2.5))


def test_malformed_reports_are_ignored(vehicle):
    assert fault_from_message(vehicle.fault(9, "dead")) is None  # no thruster 9
    msg = vehicle.fault(2, "dead")
    msg.kind = 77  # not an ODIN_THRUSTER_FAULT_KIND
    assert fault_from_message(msg) is None
    mon = TelemetryMonitor()
    mon.handle(vehicle.fault(0, "stuck", bias=1.0, lo=1.0, hi=1.0))
    assert mon.faults == {} and mon.unusable == set()


@pytest.mark.parametrize(("kind", "fields", "expected"), [
    ("dead", {"gain": 0.0, "bias": 0.0, "lo": 0.0, "hi": 0.0}, (0.0, 0.0)),
    ("silent", {}, (0.0, 0.0)),  # nothing known: not usable, whatever it delivers
    ("unknown", {"lo": -3.0, "hi": 3.0}, (0.0, 0.0)),
    ("stuck", {"gain": 0.0, "bias": -2.0}, (-2.0, -2.0)),  # bounds missing: from the bias
    ("stuck", {"bias": 40.0, "lo": 40.0, "hi": 40.0}, (P.thrust_max[4], P.thrust_max[4])),  # within Table II
    ("weak", {"gain": 0.5, "bias": 0.0}, (0.5 * P.thrust_min[4], 0.5 * P.thrust_max[4])),
    ("weak", {"gain": 0.5, "lo": 0.5 * P.thrust_min[4], "hi": 0.5 * P.thrust_max[4]},
     (0.5 * P.thrust_min[4], 0.5 * P.thrust_max[4])),
])
def test_bounds_of_each_kind(vehicle, kind, fields, expected):
    fault = fault_from_message(vehicle.fault(5, kind, **fields))
    assert fault is not None
    assert thruster_bounds(P, fault) == pytest.approx(expected)


def test_monitor_keeps_the_latest_identification_and_its_news(vehicle):
    mon = TelemetryMonitor()
    mon.handle(vehicle.fault(3, "stuck", gain=0.0, bias=2.4, lo=2.4, hi=2.4, detected=8.0, now=8.05))
    for k in range(3):  # the 1 Hz repeats of a latched fault are not news
        mon.handle(vehicle.fault(3, "stuck", gain=0.0, bias=2.4, lo=2.4, hi=2.4, detected=8.0, now=9.0 + k))
    assert mon.unusable == {3} and list(mon.faults) == [3]
    assert len(mon.fault_reports) == 1
    assert mon.detections == [(pytest.approx(8.0), 3, mon.faults[3].describe())]
    mon.handle(vehicle.fault(3, "stuck", gain=0.0, bias=2.5, lo=2.5, hi=2.5, detected=8.0, now=12.0))
    assert len(mon.fault_reports) == 2 and mon.faults[3].bias == pytest.approx(2.5)
    assert len(mon.detections) == 1  # one detection, refined identification
    mon.handle(vehicle.fault(3, "healthy", detected=8.0, now=20.0))
    assert mon.faults == {} and mon.unusable == set() and mon.fault_reports[-1].kind == "healthy"


def test_statustext_is_shown_never_parsed_for_faults(vehicle):
    mon = TelemetryMonitor()
    mon.handle(vehicle.text("[30.48] thruster 6 unusable: thrust: 0.00 N reported (detected t=30.480 s)"))
    assert mon.events and "thruster 6 unusable" in mon.events[-1][1]
    assert mon.unusable == set() and mon.faults == {} and mon.detections == []


def test_recovery_plans_with_the_identified_bounds(vehicle):
    mon = TelemetryMonitor()
    mon.handle(vehicle.fault(3, "stuck", gain=0.0, bias=2.5, lo=2.5, hi=2.5))
    mon.handle(vehicle.fault(6, "weak", gain=0.5, gain_sigma=0.03, bias=0.0,
                             lo=0.5 * P.thrust_min[5], hi=0.5 * P.thrust_max[5]))
    rec = Recovery(gc=None, monitor=mon, replanner=None, target=np.zeros(12), plan_failed=(8,),  # type: ignore[arg-type]
                   pump=lambda s: None, params=P)
    assert rec._failed_now() == (8,)  # stuck 3 and weak 6 are planned at what they deliver, not failed
    lo, hi = rec._bounds_now()
    np.testing.assert_allclose(lo[[2, 5, 7]], [2.5, 0.5 * P.thrust_min[5], 0.0])
    np.testing.assert_allclose(hi[[2, 5, 7]], [2.5, 0.5 * P.thrust_max[5], 0.0])
    healthy = [0, 1, 3, 4, 6]
    np.testing.assert_allclose(lo[healthy], np.asarray(P.thrust_min)[healthy])
    # No identification (a vehicle that only flags ESC_INFO): the failed set at 0 N, as before.
    plain = TelemetryMonitor()
    plain.handle(vehicle._through_the_wire(vehicle.tx.esc_info_encode(
        4, 0, 1, 8, 1, 0, [0, 64, 0, 0], [0] * 4, [0] * 4)))
    rec2 = Recovery(gc=None, monitor=plain, replanner=None, target=np.zeros(12), plan_failed=(),  # type: ignore[arg-type]
                    pump=lambda s: None, params=P)
    assert rec2._failed_now() == (6,) and rec2._bounds_now() is None


def test_delivered_bounds_combines_failed_and_identified():
    stuck = ThrusterFault(2, "stuck", 0.0, NAN, -2.0, 0.05, -2.0, -2.0, 5.0, 4.9, 5.1)
    lo, hi = delivered_bounds(P, [stuck], failed=(2, 7))
    assert (lo[1], hi[1]) == (-2.0, -2.0) and (lo[6], hi[6]) == (0.0, 0.0)
    assert math.isclose(lo[0], P.thrust_min[0]) and math.isclose(hi[0], P.thrust_max[0])
