"""Mission reports: planned vs actual figures, HTML page and JSON summary."""

from ground_station.report.mission import (
    MissionRecord,
    PlaybackComparison,
    compare_playback,
    to_plan_frame,
    write_report,
)

__all__ = ["MissionRecord", "PlaybackComparison", "compare_playback", "to_plan_frame", "write_report"]
