"""Cost of the estimator step and of the whole FC tick (for before/after comparisons of the checks).

    python bench/bench_estimator.py             # estimator step, all four sensors, 2800 steps
    python bench/bench_estimator.py --mission   # + the FC's CPU per tick over a 30 s SITL mission

To compare two code trees on a shared machine, run this script alternately with ``PYTHONPATH`` set to
each tree (the one imported is printed) and compare the medians; nothing is written to disk.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np


def estimator_step(steps: int = 3000) -> dict[str, float]:
    """p50 / p90 wall µs of ``StateEstimator.step`` on a still vehicle with depth, attitude, gyro, accel."""
    from odin_fc.estimator import StateEstimator
    from odin_fc.messages import SensorSample
    from odin_fc.model import VehicleModel
    from odin_fc.parameters import Parameters

    est = StateEstimator(Parameters(), VehicleModel())
    rng = np.random.default_rng(0)
    est.set_thrust(np.array([0, -0.75, 0, -0.75, 0, -0.75, 0, -0.75]))
    level = np.array([0, 0, -9.8])
    samples = [SensorSample(k * 0.02, depth=1.0 + rng.normal(0, 0.002), attitude=rng.normal(0, 0.002, 3),
                            gyro=rng.normal(0, 0.002, 3), accel=level + rng.normal(0, 0.02, 3))
               for k in range(steps)]
    for s in samples[:200]:  # warm-up
        est.step(s)
    times = []
    for s in samples[200:]:
        t0 = time.perf_counter()
        est.step(s)
        times.append(time.perf_counter() - t0)
    return {"step_p50_us": statistics.median(times) * 1e6,
            "step_p90_us": float(np.percentile(times, 90)) * 1e6}


def mission_tick() -> dict[str, float]:
    """The FC's CPU µs per tick (p50, p99) and the estimator stage's mean wall µs over a 30 s mission."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_fc_sitl import fly, manual_plan

    fc, *_ = fly(manual_plan(), 30.0, {"SETTLE_HOLD_S": 5.0})
    s = fc.cost.summary()
    return {"tick_cpu_p50_us": s["p50_us"], "tick_cpu_p99_us": s["p99_us"],
            "estimator_stage_us": fc.stage_cost()["estimator"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", action="store_true", help="also time a 30 s SITL mission")
    args = parser.parse_args()
    import odin_fc

    out: dict[str, object] = {"odin_fc": str(Path(odin_fc.__file__).parent), **estimator_step()}
    if args.mission:
        out.update(mission_tick())
    print(json.dumps({k: round(v, 1) if isinstance(v, float) else v for k, v in out.items()}))


if __name__ == "__main__":
    main()
