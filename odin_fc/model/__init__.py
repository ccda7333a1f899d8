"""The one ODIN vehicle model: parameters, dynamics and thruster geometry."""

from odin_fc.model.dynamics import VehicleModel, dynamics_function, rk2_step, rk4_step
from odin_fc.model.params import (
    N_STATES,
    N_THRUSTERS,
    STATE_NAMES,
    ParameterError,
    VehicleParams,
    default_params,
    load_params,
)
from odin_fc.model.thrusters import controllability, hold_wrench, thrust_bounds

__all__ = [
    "N_STATES",
    "N_THRUSTERS",
    "STATE_NAMES",
    "ParameterError",
    "VehicleModel",
    "VehicleParams",
    "controllability",
    "default_params",
    "dynamics_function",
    "hold_wrench",
    "load_params",
    "rk2_step",
    "rk4_step",
    "thrust_bounds",
]
