"""ODIN ground station: optimal thrust planner, mission runner and reports."""
