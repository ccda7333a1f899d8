"""Mission reports: the verdict, the failures, planned vs actual figures, HTML page and JSON summary.

Modules: record (the run's data, playback comparison), figures, recovery (failures and replanned
segments), verdict (the one outcome vocabulary), mission (the page and report.json).
"""

from ground_station.report.mission import write_report
from ground_station.report.record import MissionRecord, PlaybackComparison, compare_playback, to_plan_frame
from ground_station.report.verdict import SAFE_VERDICTS, VERDICTS, classify

__all__ = ["SAFE_VERDICTS", "VERDICTS", "MissionRecord", "PlaybackComparison", "classify", "compare_playback",
           "to_plan_frame", "write_report"]
