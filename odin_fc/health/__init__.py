"""Thruster health: ESC status frames + the thrust commanded -> one ThrusterHealth per thruster.

A pipeline stage of its own (between the driver, which decodes ESC status frames, and the
executor, which reacts to failures): see :mod:`odin_fc.health.monitor`.
"""

from odin_fc.health.identify import ThrusterIdentifier
from odin_fc.health.monitor import FaultKind, HealthMonitor, ThrusterHealth

__all__ = ["FaultKind", "HealthMonitor", "ThrusterHealth", "ThrusterIdentifier"]
