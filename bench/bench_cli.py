"""How fast ``odin-gs --help`` answers (target: <= 0.5 s), and what it used to cost.

    python bench/bench_cli.py            # 7 runs of each case, medians -> bench/results/cli_help.json

Cases, each a fresh ``python`` process (wall and CPU time of the child, medians):

- ``help``: ``odin-gs --help`` as typed (``python -m ground_station.cli --help``): the lazy parser,
  which imports no command module;
- ``eager``: the same help text built with every command module imported
  (``build_parser("*")``), which is what ``--help`` did before the CLI became lazy;
- ``entry``: the installed ``odin-gs --help`` console script, when there is one on PATH (with
  this tree first on PYTHONPATH);
- ``python``: an empty interpreter start, the floor of both.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = {
    "help": [sys.executable, "-m", "ground_station.cli", "--help"],
    "eager": [sys.executable, "-c",
              "from ground_station.cli import build_parser; build_parser('*').format_help()"],
    "python": [sys.executable, "-c", "pass"],
}
if shutil.which("odin-gs"):
    CASES["entry"] = [str(shutil.which("odin-gs")), "--help"]


def _once(cmd: list[str]) -> tuple[float, float]:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    began = time.perf_counter()
    subprocess.run(cmd, env=env, stdout=subprocess.DEVNULL, check=True)
    wall = time.perf_counter() - began
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> int:
    """Run the cases, print and save the medians."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "cli_help.json")
    args = parser.parse_args()
    results = {}
    for name, cmd in CASES.items():
        _once(cmd)  # warm the file cache
        walls, cpus = zip(*(_once(cmd) for _ in range(args.runs)), strict=True)
        results[name] = {"wall_median_s": statistics.median(walls), "cpu_median_s": statistics.median(cpus),
                         "wall_min_s": min(walls), "runs": args.runs}
        print(f"{name:<7} wall median {results[name]['wall_median_s']:.3f} s  "
              f"cpu median {results[name]['cpu_median_s']:.3f} s", flush=True)
    help_ = results["help"]
    results["target"] = {"wall_s": 0.5, "met": help_["wall_median_s"] <= 0.5,
                         "eager_over_lazy_cpu": results["eager"]["cpu_median_s"] / help_["cpu_median_s"]}
    doc = {"benchmark": "cli_help", "results": results, "load_avg": os.getloadavg(),
           "machine": {"python": platform.python_version(), "platform": platform.platform(),
                       "cpus": os.cpu_count()}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(f"target <= 0.5 s: {'met' if results['target']['met'] else 'NOT met'}; load {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
