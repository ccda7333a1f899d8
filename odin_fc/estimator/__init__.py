"""Stage 2: the state estimator (extended Kalman filter around the one vehicle model)."""

from odin_fc.estimator.ekf import StateEstimator, wrap_angle

__all__ = ["StateEstimator", "wrap_angle"]
