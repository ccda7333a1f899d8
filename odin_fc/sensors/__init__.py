"""Stage 1: sensor input (decoded CAN sensor frames -> SensorSample)."""

from odin_fc.sensors.input import SENSOR_FRAMES, SensorHealth, SensorInput

__all__ = ["SENSOR_FRAMES", "SensorHealth", "SensorInput"]
