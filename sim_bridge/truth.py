"""Ground truth of a SITL run: the full state and what the thrusters really did, once per tick.

Row 0 is t = 0; row k is the end of control period k−1 (vehicle time k·period). Thrust and
current are the means over the period that ends at the row's time (so consumption is
Σ current · period), setpoints and arming are what the ESCs applied over that period.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from odin_fc.model.params import N_STATES, N_THRUSTERS, STATE_NAMES, FloatArray


class TruthRecorder:
    """Per-tick arrays that grow in chunks; :meth:`save` writes ``truth.npz`` and ``truth.csv``."""

    _FIELDS = (("state", N_STATES, float), ("thrust", N_THRUSTERS, float), ("current", N_THRUSTERS, float),
               ("setpoint", N_THRUSTERS, float), ("armed", N_THRUSTERS, bool),
               ("fault", N_THRUSTERS, np.int8), ("esc_flags", N_THRUSTERS, np.int16))

    def __init__(self, ticks: int | None, period: float) -> None:
        self.period = period
        capacity = (ticks + 1) if ticks is not None and ticks < 1 << 16 else 1 << 12
        self.time = np.zeros(capacity)
        self.state = np.zeros((capacity, N_STATES))
        self.thrust = np.zeros((capacity, N_THRUSTERS))  # N, delivered (mean over the period)
        self.current = np.zeros((capacity, N_THRUSTERS))  # A (mean over the period)
        self.setpoint = np.zeros((capacity, N_THRUSTERS))  # N, clamped target the ESC applied
        self.armed = np.zeros((capacity, N_THRUSTERS), dtype=bool)
        self.fault = np.zeros((capacity, N_THRUSTERS), dtype=np.int8)  # sim_bridge.faults.FAULT_CODES
        self.esc_flags = np.zeros((capacity, N_THRUSTERS), dtype=np.int16)  # FaultFlags the ESCs would send
        self.rows = 1

    def _grow(self) -> None:
        capacity = 2 * len(self.time)
        self.time = np.resize(self.time, capacity)
        for name, width, dtype in self._FIELDS:
            old = getattr(self, name)
            new = np.zeros((capacity, width), dtype=dtype)
            new[: len(old)] = old
            setattr(self, name, new)

    def record(
        self,
        row: int,
        time: float,
        state: FloatArray,
        thrust: FloatArray | list[float],
        current: FloatArray | list[float],
        setpoint: FloatArray | list[float],
        armed: np.ndarray | list[bool],
        fault: np.ndarray | tuple[int, ...],
        esc_flags: np.ndarray | list[int],
    ) -> None:
        """Fill row ``row`` (1, 2, ... in order)."""
        if row >= len(self.time):
            self._grow()
        self.time[row] = time
        self.state[row] = state
        self.thrust[row] = thrust
        self.current[row] = current
        self.setpoint[row] = setpoint
        self.armed[row] = armed
        self.fault[row] = fault
        self.esc_flags[row] = esc_flags
        self.rows = row + 1

    def consumption(self) -> float:
        """Σᵢ ∫ Ampsᵢ dt over the recorded run, in A·s (the paper's criterion)."""
        return float(self.current[1 : self.rows].sum() * self.period)

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded rows as named arrays."""
        n = self.rows
        return {
            "time": self.time[:n],
            "state": self.state[:n],
            "thrust": self.thrust[:n],
            "current": self.current[:n],
            "setpoint": self.setpoint[:n],
            "armed": self.armed[:n],
            "fault": self.fault[:n],
            "esc_flags": self.esc_flags[:n],
        }

    def save(self, folder: Path, with_csv: bool = True) -> tuple[Path, Path | None]:
        """Write ``truth.npz`` (exact) and ``truth.csv`` (one row per tick, for people and spreadsheets;
        ``with_csv=False``: not, as in a lean campaign run whose npz has the same numbers)."""
        folder.mkdir(parents=True, exist_ok=True)
        arrays = self.arrays()
        npz = folder / "truth.npz"
        payload = {"period": np.array(self.period), "state_names": np.array(STATE_NAMES), **arrays}
        np.savez_compressed(npz, **payload)  # type: ignore[arg-type]  # numpy's stub mistypes **kwds
        if not with_csv:
            return npz, None
        path = folder / "truth.csv"
        header = (["time"] + list(STATE_NAMES)
                  + [f"{name}{i}" for name in ("thrust", "current", "setpoint", "armed", "fault", "esc_flags")
                     for i in range(1, N_THRUSTERS + 1)])
        with open(path, "w", newline="", encoding="ascii") as fh:
            writer = csv.writer(fh)
            writer.writerow(header)
            for k in range(self.rows):
                writer.writerow(
                    [repr(float(arrays["time"][k]))]
                    + [repr(float(v)) for v in arrays["state"][k]]
                    + [repr(float(v)) for v in arrays["thrust"][k]]
                    + [repr(float(v)) for v in arrays["current"][k]]
                    + [repr(float(v)) for v in arrays["setpoint"][k]]
                    + [int(v) for v in arrays["armed"][k]]
                    + [int(v) for v in arrays["fault"][k]]
                    + [int(v) for v in arrays["esc_flags"][k]]
                )
        return npz, path


def load_truth(path: str | Path) -> dict[str, np.ndarray]:
    """Read a ``truth.npz`` back (a plain dict of arrays)."""
    with np.load(Path(path)) as data:
        return {k: data[k] for k in data.files}
