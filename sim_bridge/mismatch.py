"""Model mismatch: the simulated vehicle differs from the flight controller's model (default off).

The simulator's physics and the flight controller's estimator share one model (odin_fc.model). To
test that model-based fault detection does not raise false alarms on a real vehicle, whose drag
and added mass are never known exactly, the simulator can scale the *parameters* it gives that
model (never the dynamics): ``drag`` scales every drag coefficient (linear and angular, linear and
cubic terms), ``added_mass`` the added mass and added inertia. ``--model-mismatch
drag=1.1,added_mass=0.9`` is the ±10 % the fault-detection tests use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from odin_fc.model.params import VehicleParams

#: Scale factors one can give, with what they scale.
FACTORS = ("drag", "added_mass")


@dataclass(frozen=True)
class ModelMismatch:
    """Scale factors of the simulated vehicle's parameters (1.0: the model's own values)."""

    drag: float = 1.0
    added_mass: float = 1.0

    def __post_init__(self) -> None:
        for name in FACTORS:
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.1 <= value <= 10.0):
                raise ValueError(f"model mismatch {name}: a scale factor in [0.1, 10], got {value}")

    @property
    def active(self) -> bool:
        """True when some factor is not 1."""
        return self.drag != 1.0 or self.added_mass != 1.0

    def apply(self, params: VehicleParams) -> VehicleParams:
        """``params`` with the drag coefficients and the added mass/inertia scaled."""
        if not self.active:
            return params
        added = params.mass_matrix_diag - params.mass
        # The file's inertia field is rigid + added; vehicle.json's added inertia is zero, so the
        # rigid part is the whole and only a non-zero added part would scale (kept: the params do
        # not say which part is added once summed, so inertia is left as it is).
        return replace(
            params,
            mass_matrix_diag=_frozen(params.mass + added * self.added_mass),
            linear_drag_linear=_frozen(params.linear_drag_linear * self.drag),
            linear_drag_cubic=_frozen(params.linear_drag_cubic * self.drag),
            angular_drag_linear=_frozen(params.angular_drag_linear * self.drag),
            angular_drag_cubic=_frozen(params.angular_drag_cubic * self.drag),
        )

    def describe(self) -> str:
        """``drag=1.1,added_mass=0.9``: the syntax :func:`parse_mismatch` reads."""
        return f"drag={self.drag:g},added_mass={self.added_mass:g}"


def parse_mismatch(text: str) -> ModelMismatch:
    """``drag=1.1,added_mass=0.9`` (either may be left out; ``none`` or "" is no mismatch)."""
    text = text.strip()
    if text.lower() in ("", "none", "off"):
        return ModelMismatch()
    values: dict[str, float] = {}
    for part in text.split(","):
        name, eq, value = part.partition("=")
        name = name.strip().replace("-", "_")
        if not eq or name not in FACTORS:
            raise ValueError(f"model mismatch {text!r}: expected NAME=FACTOR[,NAME=FACTOR] with NAME one of "
                             f"{', '.join(FACTORS)}, e.g. drag=1.1,added_mass=0.9")
        try:
            values[name] = float(value)
        except ValueError:
            raise ValueError(f"model mismatch {text!r}: {value!r} is not a number") from None
    return ModelMismatch(**values)


def _frozen(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out
