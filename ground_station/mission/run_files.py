"""The SITL vehicle's run files, read back by the ground station as plain files (no simulator import).

The simulator writes them into the vehicle's run folder (``odin-sim vehicle --out``); the ground
station only reads them, with numpy, as an operator's script would.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def load_truth(path: str | Path) -> dict[str, np.ndarray]:
    """Read a ``truth.npz`` (per-tick ground truth: time, state, thrust, current, fault, ...) as a dict."""
    with np.load(Path(path)) as data:
        return {k: data[k] for k in data.files}
