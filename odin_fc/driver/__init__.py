"""Stage 5: the thruster driver (ThrustCommand -> CAN command frames; ESC status -> ThrusterStatus)."""

from odin_fc.driver.thrusters import ThrusterDriver

__all__ = ["ThrusterDriver"]
