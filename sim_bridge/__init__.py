"""ODIN SITL bridge: the simulated vehicle (dynamics, ESCs, sensors, faults)."""
