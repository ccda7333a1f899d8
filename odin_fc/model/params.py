"""Vehicle parameters of ODIN, loaded from the one data file ``vehicle.json``.

Everything that knows a mass, a drag coefficient, a thruster bound or the thruster
configuration matrix (TCM) reads it from here: planner, simulator and estimator alike.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

N_THRUSTERS = 8
N_STATES = 12

#: Names of the twelve state components, in order (earth-frame z points down).
STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi", "u", "v", "w", "p", "q", "r")


class ParameterError(ValueError):
    """The vehicle parameter file is missing a field or holds a bad value."""


@dataclass(frozen=True, eq=False)
class VehicleParams:
    """Rigid-body, hydrodynamic and thruster parameters of the vehicle (SI units)."""

    gravity: float
    mass: float
    buoyancy_force: float  # rho * g * V, newtons
    center_of_buoyancy: FloatArray  # metres, body frame, relative to the CG
    mass_matrix_diag: FloatArray  # m + added mass, per body axis
    inertia_diag: FloatArray  # I + added inertia, per body axis
    linear_drag_linear: FloatArray
    linear_drag_cubic: FloatArray
    angular_drag_linear: FloatArray
    angular_drag_cubic: FloatArray
    tcm: FloatArray  # 6 x 8: (surge, sway, heave, roll, pitch, yaw) = TCM @ gamma
    thrust_min: FloatArray  # 8, newtons (negative)
    thrust_max: FloatArray  # 8, newtons (positive)
    current_per_newton_negative: float  # A per N when gamma <= 0
    current_per_newton_positive: float  # A per N when gamma >= 0
    esc_time_constant: float  # s, the ESC's first-order lag from setpoint to thrust
    tmin_reference: float  # fully actuated minimum time that defines T = cT * Tmin
    junction_duration: float  # default STPP junction length, seconds
    water_density: float  # kg/m³, for the pressure-to-depth conversion
    surface_pressure: float  # Pa, atmospheric pressure at the water surface
    sha256: str  # hash of the parameter file, stamped into every plan

    @property
    def net_weight(self) -> float:
        """m g - rho g V: negative, because ODIN is positively buoyant."""
        return self.mass * self.gravity - self.buoyancy_force

    def depth_from_pressure(self, pressure: float) -> float:
        """Depth in metres (positive down) from an absolute pressure in pascals."""
        return (pressure - self.surface_pressure) / (self.water_density * self.gravity)

    def pressure_at_depth(self, depth: float) -> float:
        """Absolute pressure in pascals at ``depth`` metres below the surface."""
        return self.surface_pressure + self.water_density * self.gravity * depth

    def current_of(self, thrust: float) -> float:
        """Current in amperes one thruster draws producing ``thrust`` newtons: the paper's law,
        linear on each side of zero (the one definition; :meth:`current` is its elementwise form)."""
        if thrust <= 0.0:
            return -self.current_per_newton_negative * thrust
        return self.current_per_newton_positive * thrust

    def current(self, thrust: FloatArray | float) -> FloatArray:
        """Current in amperes drawn by thrusters producing ``thrust`` newtons (elementwise
        :meth:`current_of`)."""
        g = np.asarray(thrust, dtype=float)
        return np.where(
            g <= 0.0,
            -self.current_per_newton_negative * g,
            self.current_per_newton_positive * g,
        )


def _vector(raw: dict[str, Any], key: str, length: int) -> FloatArray:
    try:
        value = np.asarray(raw[key], dtype=float)
    except KeyError as exc:
        raise ParameterError(f"vehicle parameters: missing field '{key}'") from exc
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"vehicle parameters: field '{key}' is not numeric") from exc
    if value.shape != (length,) or not np.all(np.isfinite(value)):
        raise ParameterError(f"vehicle parameters: field '{key}' must be {length} finite numbers")
    value.setflags(write=False)
    return value


def _scalar(raw: dict[str, Any], key: str) -> float:
    try:
        value = float(raw[key])
    except KeyError as exc:
        raise ParameterError(f"vehicle parameters: missing field '{key}'") from exc
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"vehicle parameters: field '{key}' is not a number") from exc
    if not np.isfinite(value):
        raise ParameterError(f"vehicle parameters: field '{key}' is not finite")
    return value


def _tcm(thr: dict[str, Any]) -> FloatArray:
    """Expand the symbolic TCM ("e1", "-e3", "0", ...) with its named constants."""
    constants = {name: float(v) for name, v in thr["tcm_constants"].items()}

    def entry(token: str) -> float:
        token = token.strip()
        sign = -1.0 if token.startswith("-") else 1.0
        name = token.lstrip("+-")
        if name in constants:
            return sign * constants[name]
        return sign * float(name)

    rows = [[entry(str(t)) for t in row] for row in thr["tcm"]]
    tcm = np.array(rows, dtype=float)
    if tcm.shape != (6, N_THRUSTERS):
        raise ParameterError("vehicle parameters: 'thrusters.tcm' must be 6 x 8")
    tcm.setflags(write=False)
    return tcm


def _positive(raw: dict[str, Any], key: str) -> float:
    value = _scalar(raw, key)
    if not value > 0.0:
        raise ParameterError(f"vehicle parameters: '{key}' must be > 0, got {value}")
    return value


def parse_params(text: str) -> VehicleParams:
    """Build :class:`VehicleParams` from the JSON text of a parameter file.

    Any malformed content raises :class:`ParameterError` naming it: a file a user hands in is
    checked at this boundary, whatever shape its JSON has."""
    try:
        raw = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ParameterError(f"vehicle parameters: not valid JSON ({exc})") from exc
    if not isinstance(raw, dict) or raw.get("format") != "odin-vehicle-params" or raw.get("version") != 1:
        raise ParameterError("vehicle parameters: expected format 'odin-vehicle-params' version 1")
    try:
        return _parse(raw, text)
    except ParameterError:
        raise
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        # A section of the wrong shape (a list where an object belongs, a missing TCM constant...).
        raise ParameterError(f"vehicle parameters: malformed ({type(exc).__name__}: {exc})") from exc


def _parse(raw: dict[str, Any], text: str) -> VehicleParams:
    thr = raw.get("thrusters")
    if not isinstance(thr, dict):
        raise ParameterError("vehicle parameters: missing field 'thrusters'")
    thrust_min = _vector(thr, "thrust_min", N_THRUSTERS)
    thrust_max = _vector(thr, "thrust_max", N_THRUSTERS)
    if np.any(thrust_min >= 0) or np.any(thrust_max <= 0):
        raise ParameterError("vehicle parameters: thrust_min must be < 0 < thrust_max")
    mass = _scalar(raw, "mass")
    ref = raw.get("reference", {})
    env = raw.get("environment", {})
    return VehicleParams(
        gravity=_scalar(raw, "gravity"),
        mass=mass,
        buoyancy_force=_scalar(raw, "buoyancy_force"),
        center_of_buoyancy=_vector(raw, "center_of_buoyancy_mm", 3) / 1000.0,
        mass_matrix_diag=mass + _vector(raw, "added_mass", 3),
        inertia_diag=_vector(raw, "inertia", 3) + _vector(raw, "added_inertia", 3),
        linear_drag_linear=_vector(raw, "linear_drag_linear", 3),
        linear_drag_cubic=_vector(raw, "linear_drag_cubic", 3),
        angular_drag_linear=_vector(raw, "angular_drag_linear", 3),
        angular_drag_cubic=_vector(raw, "angular_drag_cubic", 3),
        tcm=_tcm(thr),
        thrust_min=thrust_min,
        thrust_max=thrust_max,
        current_per_newton_negative=_scalar(thr, "current_per_newton_negative"),
        current_per_newton_positive=_scalar(thr, "current_per_newton_positive"),
        esc_time_constant=_positive(thr, "esc_time_constant"),
        tmin_reference=_scalar(ref, "tmin_fully_actuated"),
        junction_duration=_scalar(ref, "junction_duration"),
        water_density=_scalar(env, "water_density"),
        surface_pressure=_scalar(env, "surface_pressure"),
        sha256=hashlib.sha256(text.encode()).hexdigest(),
    )


def load_params(path: str | Path | None = None) -> VehicleParams:
    """Load a parameter file; with no path, the vehicle's own ``vehicle.json``."""
    if path is None:
        return default_params()
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(f"vehicle parameters: {path} is not UTF-8 text (byte {exc.start})") from exc
    return parse_params(text)


@lru_cache(maxsize=1)
def default_params() -> VehicleParams:
    """The embedded ODIN parameters (Tables I and II of the paper)."""
    text = resources.files("odin_fc.model").joinpath("vehicle.json").read_text(encoding="utf-8")
    return parse_params(text)
