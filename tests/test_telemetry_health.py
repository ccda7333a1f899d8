"""Issue 12 items 9 and 12: SYS_STATUS sensor health from frame arrival; SCALED_PRESSURE temperature."""

from __future__ import annotations

import pytest

from odin_fc.app import FcConfig, FlightController
from odin_fc.link.telemetry import LinkCounters, TelemetryStreamer
from odin_fc.model.params import default_params
from odin_fc.protocol.can.codec import encode
from odin_fc.protocol.mavlink import dialect as load_dialect

D = load_dialect()
P = default_params()


class Capture:
    """A file-like sink for a pymavlink sender; parses back what was sent."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def write(self, data: bytes) -> None:
        self.buf += data

    def messages(self, kind: str) -> list:
        parser = D.MAVLink(None)
        out = [m for m in (parser.parse_buffer(bytes(self.buf)) or []) if m.get_type() == kind]
        self.buf.clear()
        return out


def sensor_frames(k: int, t: float) -> list:
    return [
        encode("SENSOR_DEPTH", Pressure=P.pressure_at_depth(1.0), Temperature=19.99, Counter=k, timestamp=t),
        encode("SENSOR_ATTITUDE", Roll=0.0, Pitch=0.0, Yaw=0.2, Counter=k, timestamp=t),
        encode("SENSOR_GYRO", P=0.0, Q=0.0, R=0.0, Counter=k, timestamp=t),
        encode("SENSOR_ACCEL", Ax=0.0, Ay=0.0, Az=-9.8, Counter=k, timestamp=t),
    ]


@pytest.fixture
def fc():
    controller = FlightController(FcConfig(can="virtual:health-test", mavlink=None))
    yield controller
    controller.close()


def test_sensor_that_fell_silent_is_reported_unhealthy(fc):
    sink = Capture()
    mav = D.MAVLink(sink, 1, 1)
    streamer = TelemetryStreamer(mav, D, LinkCounters(), lambda: None, {"SYS_STATUS": 50.0,
                                                                       "SCALED_PRESSURE": 50.0})
    every = (D.MAV_SYS_STATUS_SENSOR_3D_GYRO | D.MAV_SYS_STATUS_SENSOR_3D_ACCEL
             | D.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | D.MAV_SYS_STATUS_AHRS)
    t = 0.0
    for k in range(10):
        t = k * 0.02
        for frame in sensor_frames(k, t):
            fc.handle_frame(frame)
        fc.step(t)
    streamer.publish(fc.telemetry(), t)
    status = sink.messages("SYS_STATUS")[-1]
    assert status.onboard_control_sensors_health & every == every
    # The depth sensor stops; the others go on. After SENSOR_TIMEOUT_S its bit must clear.
    for k in range(10, 60):
        t = k * 0.02
        for frame in sensor_frames(k, t)[1:]:
            fc.handle_frame(frame)
        fc.step(t)
    streamer.publish(fc.telemetry(), t + 0.001)
    status = sink.messages("SYS_STATUS")[-1]
    health = status.onboard_control_sensors_health
    assert not health & D.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, "silent for 1 s, still 'healthy'"
    assert health & D.MAV_SYS_STATUS_SENSOR_3D_GYRO and health & D.MAV_SYS_STATUS_AHRS
    assert status.onboard_control_sensors_present & D.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE


def test_scaled_pressure_carries_the_water_temperature(fc):
    sink = Capture()
    streamer = TelemetryStreamer(D.MAVLink(sink, 1, 1), D, LinkCounters(), lambda: None,
                                 {"SCALED_PRESSURE": 50.0})
    for frame in sensor_frames(1, 0.0):
        fc.handle_frame(frame)
    fc.step(0.02)
    streamer.publish(fc.telemetry(), 0.02)
    msg = sink.messages("SCALED_PRESSURE")[-1]
    assert msg.temperature == 1999  # cdegC, as the frame says 19.99 °C
    assert msg.press_abs == pytest.approx(P.pressure_at_depth(1.0) / 100, rel=1e-4)
