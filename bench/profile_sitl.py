"""Profile one SITL mission: the pool plan flown by the real FC (armed and started at t = 0).

    python bench/profile_sitl.py                      # stage table + CPU/wall ratios
    py-spy record -r 1000 -o prof.txt -f raw -- python bench/profile_sitl.py   # sampled profile

Prints the FC's mean cost per stage (µs a tick), the simulator's own cost, and vehicle seconds per
CPU second of the process. No ground station: the plan is loaded from the file and the mission
started by in-process commands, so the run is the simulator and the flight controller only.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import can

ROOT = Path(__file__).resolve().parents[1]

from odin_fc.app import FcConfig, FlightController  # noqa: E402
from odin_fc.messages import CommandKind, OperatorCommand  # noqa: E402
from sim_bridge.launcher import LaunchConfig, run_sitl  # noqa: E402
from sim_bridge.simulator import SimConfig  # noqa: E402

PLAN = ROOT / "plans" / "pool-stpp2-failed23-ct1.75.json"


class _StartingFC(FlightController):
    """The real FC, armed and started by an in-process command once it has an estimate."""

    started = False

    def _run(self, now: float, cpu0: float | None = None) -> None:
        super()._run(now, cpu0)
        if not self.started and self.estimate is not None:
            self.started = True
            for kind in (CommandKind.ARM, CommandKind.START_MISSION):
                if not self.submit(OperatorCommand(now, kind, "bench")).accepted:
                    raise RuntimeError(f"{kind.name} refused at t = {now:.2f} s")


def mission(duration: float, bus: str, fc_mode: str = "thread", plan: Path = PLAN) -> dict[str, Any]:
    """Fly ``plan`` for ``duration`` vehicle seconds; the summary plus the FC's stage costs."""
    made: list[FlightController] = []

    def factory(b: can.BusABC) -> FlightController:
        fc = _StartingFC(FcConfig(can=bus, plan_file=plan), b)
        made.append(fc)
        return fc

    config = LaunchConfig(sim=SimConfig(duration=duration, seed=1), can=f"{bus}:profile", fc=fc_mode)
    c0 = time.process_time()
    summary = run_sitl(config, fc_factory=factory)
    summary["process_cpu_s"] = time.process_time() - c0
    fc = made[0]
    summary["fc_stage_us"] = fc.stage_cost()
    summary["fc_cost"] = fc.cost.summary()
    summary["fc_mode_end"] = fc.executor.mode.name
    summary["fc_final_estimate"] = fc.estimate.state.tolist() if fc.estimate is not None else None
    return summary


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--bus", default="local")
    parser.add_argument("--fc", default="inline", help="inline (default), thread or process")
    parser.add_argument("--plan", type=Path, default=PLAN)
    args = parser.parse_args()
    s = mission(args.duration, args.bus, args.fc, args.plan)
    ticks = s["ticks"]
    print(f"{s['vehicle_time_s']:.1f} vehicle s, {ticks} ticks, mode at end {s['fc_mode_end']}")
    print(f"x real time: wall {s['realtime_multiple']:.1f}, CPU {s['realtime_multiple_cpu']:.1f}; "
          f"sim {s['sim_cost_per_tick_us']:.0f} µs/tick (wall)")
    print("FC µs/tick: " + ", ".join(f"{k} {v:.0f}" for k, v in s["fc_stage_us"].items())
          + f"; total (CPU) {s['fc_cost'].get('mean_us', 0):.0f}")
    print("final state", json.dumps([round(v, 4) for v in s["final_state"]]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
