"""SITL missions from the ground station: launch, upload, fly, inject faults, report."""

from ground_station.mission.runner import MissionOptions, MissionOutcome, MissionRunner

__all__ = ["MissionOptions", "MissionOutcome", "MissionRunner"]
