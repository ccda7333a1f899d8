"""Issue 10's mission-level speed targets, as a user runs them: the pool mission and the 26-case campaign.

    python bench/bench_missions.py                  # the pool mission (1 warm-up + 3 runs), then the campaign
    python bench/bench_missions.py --no-campaign    # the pool mission only (~1 min)

- **Pool mission** (target ≤ 2 s wall after warm-up): ``odin-gs mission run
  plans/pool-stpp2-failed23-ct1.75.json`` as a subprocess with an empty HOME, once to warm up (the OS
  file cache, ``__pycache__``, CasADi's compiled functions), then ``--repeat`` times. Per run: the
  whole command's wall time, and the mission's own (``timing.json``: the flight from the vehicle's
  start to its end, without Python's start-up and the report), of which how much the ground station
  spent waiting for the simulator.
- **The 26-case campaign** (target ≤ 60 s on 2 cores, the default replanner): ``odin-gs campaign
  --workers 2`` (the default table, and the default plan: the paper's mission, planned first), its
  whole wall time.

Wall times on a shared machine move with its load: the load average before and after is in the
JSON (``bench/results/missions.json``) with every run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
POOL = ROOT / "plans" / "pool-stpp2-failed23-ct1.75.json"
POOL_TARGET_S, CAMPAIGN_TARGET_S = 2.0, 60.0


def _odin_gs(args: list[str], out: Path) -> float:
    """Run ``odin-gs ARGS --out OUT`` with an empty HOME; its wall time (s). Fails loudly."""
    env = dict(os.environ, HOME=tempfile.mkdtemp(prefix="odin-bench-home-"), MPLBACKEND="Agg")
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "ground_station.cli", *args, "--out", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=3600)
    wall = time.perf_counter() - t0
    if done.returncode not in (0, 4):  # 0 reached, 4 surfaced: both are flights that ended as designed
        raise RuntimeError(f"odin-gs {' '.join(args)} exited {done.returncode}:\n{done.stdout[-2000:]}"
                           f"\n{done.stderr[-2000:]}")
    return wall


def pool_runs(repeat: int, base: Path) -> list[dict[str, Any]]:
    """The pool mission, once to warm up and then ``repeat`` times."""
    runs = []
    for k in range(repeat + 1):
        out = base / f"pool-{k}"
        wall = _odin_gs(["mission", "run", str(POOL)], out)
        timing = json.loads((out / "timing.json").read_text())
        mission = json.loads((out / "mission.json").read_text())
        row = {"warm_up": k == 0, "command_wall_s": wall, "mission_wall_s": timing["wall_s"],
               "waiting_for_simulator_wall_s": timing.get("waiting_for_simulator_wall_s"),
               "verdict": mission.get("verdict")}
        print(f"pool mission {'warm-up' if k == 0 else f'run {k}'}: command {wall:.2f} s wall, mission "
              f"{row['mission_wall_s']:.2f} s (waiting for the simulator "
              f"{row['waiting_for_simulator_wall_s'] or 0:.2f} s), {row['verdict']}", flush=True)
        runs.append(row)
    return runs


def campaign_run(base: Path) -> dict[str, Any]:
    """The default 26-case campaign on 2 workers."""
    out = base / "campaign"
    wall = _odin_gs(["campaign", "--workers", "2"], out)
    summary = json.loads((out / "campaign.json").read_text())
    cases, safe = int(summary["cases"]), int(summary["safe"])
    print(f"26-case campaign, 2 workers: {wall:.1f} s wall ({cases} cases, {safe} safe)", flush=True)
    return {"command_wall_s": wall, "cases": cases, "safe": safe}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=3, help="pool missions after the warm-up (default 3)")
    parser.add_argument("--no-campaign", action="store_true", help="skip the 26-case campaign")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "missions.json")
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error(f"--repeat must be >= 1, got {args.repeat}")
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="odin-bench-missions-") as tmp:
        runs = pool_runs(args.repeat, Path(tmp))
        campaign = None if args.no_campaign else campaign_run(Path(tmp))
    load_after = os.getloadavg()
    timed = [r for r in runs if not r["warm_up"]]
    pool_median = statistics.median(r["command_wall_s"] for r in timed)
    mission_median = statistics.median(r["mission_wall_s"] for r in timed)
    print(f"pool mission, median of {len(timed)} after the warm-up: command {pool_median:.2f} s wall, "
          f"mission {mission_median:.2f} s; target <= {POOL_TARGET_S:g} s: "
          f"{'met' if pool_median <= POOL_TARGET_S else 'NOT met'} (command), "
          f"{'met' if mission_median <= POOL_TARGET_S else 'NOT met'} (mission)")
    if campaign is not None:
        ok = campaign["command_wall_s"] <= CAMPAIGN_TARGET_S
        print(f"26-case campaign: {campaign['command_wall_s']:.1f} s; target <= {CAMPAIGN_TARGET_S:g} s: "
              f"{'met' if ok else 'NOT met'}")
    print(f"load average {load_before[0]:.2f} before, {load_after[0]:.2f} after ({os.cpu_count()} CPUs)")
    result = {"machine": platform.machine(), "processor": platform.processor(),
              "python": platform.python_version(), "cpu_count": os.cpu_count(),
              "load_average_before": load_before, "load_average": load_after,
              "pool": {"runs": runs, "command_wall_median_s": pool_median,
                       "mission_wall_median_s": mission_median, "target_s": POOL_TARGET_S},
              "campaign": None if campaign is None else {**campaign, "target_s": CAMPAIGN_TARGET_S}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
