"""Stage 5: the thruster driver (ThrustCommand -> CAN command frames; ESC status -> ThrusterStatus)."""

from odin_fc.driver.thrusters import HARD_FAULTS, ThrusterDriver

__all__ = ["HARD_FAULTS", "ThrusterDriver"]
