"""Plan upload speed over MAVLink on loopback (medians), clean and at 30 % packet loss.

    python bench/bench_upload.py            # 20 clean + 10 lossy uploads per case, ~1 min
    python bench/bench_upload.py --quick    # fewer repetitions, for CI

Cases (the numbers go to bench/results/upload.json):

1. ``fc-50hz``: the real flight controller (odin_fc.app, free-running at its default 50 Hz, no
   simulator) owns the link; a ground station uploads a 200-knot plan. This is the acceptance
   case (median <= 0.3 s).
2. ``link-1khz``: the vehicle link alone, polled at 1 kHz: the protocol's own cost.
3. ``fc-50hz-loss30``: as 1, through a relay dropping 30 % of the packets in each direction.
4. ``fc-50hz-10000``: a 10 000-knot plan (the format's limit), clean.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the plan maker and fake vehicle loop live with the tests

from test_mavlink_fixtures import free_port, make_plan, running_vehicle  # noqa: E402

from ground_station.link import GroundConnection, upload_plan  # noqa: E402
from ground_station.link.lossy_relay import LossyRelay  # noqa: E402
from odin_fc.app import FcConfig, FlightController  # noqa: E402

LIMIT_S = 0.3


@contextmanager
def fc_vehicle(state_dir: Path) -> Iterator[int]:
    """The real flight controller, free-running at 50 Hz on a private virtual CAN bus; yields the port."""
    port = free_port()
    fc = FlightController(FcConfig(can=f"virtual:bench-upload-{port}", mavlink=f"udpin:127.0.0.1:{port}",
                                   lockstep=False, state_dir=state_dir))
    stop = threading.Event()
    thread = threading.Thread(target=fc.run_free, args=(stop,), daemon=True)
    thread.start()
    try:
        yield port
    finally:
        stop.set()
        thread.join(5)
        fc.close()


def measure(port: int, n_knots: int, repeats: int, loss: float = 0.0) -> dict[str, Any]:
    """Upload ``repeats`` different plans; return the timing statistics."""
    times: list[float] = []
    attempts: list[int] = []
    relay = LossyRelay(("127.0.0.1", port), loss=loss, seed=1).start() if loss else None
    url = f"udpout:127.0.0.1:{relay.port if relay else port}"
    try:
        with GroundConnection(url) as gc:
            gc.wait_heartbeat(10)
            for i in range(repeats):
                plan = make_plan(n_knots, seed=100 + i, duration=max(30.0, n_knots * 0.06))
                start = time.perf_counter()
                result = upload_plan(gc, plan)
                times.append(time.perf_counter() - start)
                attempts.append(result.attempts)
                assert result.plan_id == plan.plan_id
    finally:
        if relay is not None:
            relay.stop()
    return {
        "n_knots": n_knots, "loss": loss, "repeats": repeats,
        "median_s": statistics.median(times), "min_s": min(times), "max_s": max(times),
        "mean_attempts": statistics.mean(attempts),
    }


def main() -> int:
    """Run the cases, print a table, write bench/results/upload.json."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "upload.json")
    args = parser.parse_args()
    clean, lossy = (5, 3) if args.quick else (20, 10)
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        with fc_vehicle(Path(tmp) / "fc") as port:
            results["fc-50hz"] = measure(port, 200, clean)
            results["fc-50hz-loss30"] = measure(port, 200, lossy, loss=0.3)
            results["fc-50hz-10000"] = measure(port, 10_000, 1 if args.quick else 3)
        with running_vehicle(Path(tmp), rate=1000.0) as vehicle:
            results["link-1khz"] = measure(vehicle.link.address[1], 200, clean)
    report = {
        "machine": {"python": platform.python_version(), "platform": platform.platform()},
        "limit_s": LIMIT_S,
        "pass": results["fc-50hz"]["median_s"] <= LIMIT_S,
        "cases": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"{'case':<16} {'knots':>6} {'loss':>5} {'median s':>9} {'min s':>7} {'max s':>7} {'attempts':>8}")
    for name, r in results.items():
        print(f"{name:<16} {r['n_knots']:>6} {r['loss']:>5.0%} {r['median_s']:>9.3f} {r['min_s']:>7.3f} "
              f"{r['max_s']:>7.3f} {r['mean_attempts']:>8.2f}")
    print(f"200-knot upload to the 50 Hz flight controller: median {results['fc-50hz']['median_s']:.3f} s "
          f"({'<=' if report['pass'] else '>'} {LIMIT_S} s) -> {args.out}")
    return 0 if report["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
