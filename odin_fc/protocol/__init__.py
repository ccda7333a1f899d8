"""Wire protocols of the ODIN vehicle: CAN (thrusters, sensors, SITL lockstep) and MAVLink (ground link)."""
