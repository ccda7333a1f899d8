"""SITL speed and real-time jitter.

    python bench/bench_sitl.py              # full: 60 s runs x3 (median), 20 s real-time run, ~5 min
    python bench/bench_sitl.py --quick      # short runs, once each, for CI
    python bench/bench_sitl.py --repeat 5   # more repetitions (the machine may be shared: noisy)

Cases (all on one machine, the numbers go to bench/results/sitl.json):

1. ``sim-only``: the simulator against an inline scripted FC (pre-encoded command frames handed back
   synchronously, no thread, no bus): the simulator's own cost per tick.
2. ``stub-thread/<bus>``: the simulator against a scripted FC in a thread (the test stub).
3. ``fc-thread/<bus>``: the simulator and the real flight controller (odin_fc.app) in a thread.
4. ``fc-inline/<bus>``: the same in the simulator's thread (``--fc inline``, the default).
5. ``mission/<bus>``: the full stack flying the pool plan (armed at start), FC inline; ``mission/local``
   (the default bus and FC mode) is the headline.
6. ``fc-process``: the real flight controller as a separate process over python-can-remote. Its
   CPU ratio counts the FC process's start-up (imports, about a CPU second); the row also has
   ``realtime_multiple_cpu_steady``, without it (from runs of two lengths).

"x rt (CPU)" is vehicle seconds per CPU second of *all* processes of the run (this one and its
children: the FC process and the python-can-remote server in case 6).
5. ``realtime``: real FC in a thread, paced at real time: control-loop jitter at 50 Hz.
6. ``pacer-only``: the same pacer with no work at all, for as long: the jitter this machine gives
   any 50 Hz sleep loop right now (the floor under case 5).

Each speed case runs ``--repeat`` times, the cases interleaved (round-robin, so that a change in
the machine's load hits every case alike); a row reports the median run (and the min/max of the
speed). The load average is recorded before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # the scripted FC stub lives with the tests

from test_sim_fcstub import ScriptedFC, hold  # noqa: E402

from odin_fc.protocol.can.codec import SITL_SYNC_ID, encode, encode_thruster_command  # noqa: E402
from sim_bridge.launcher import LaunchConfig, run_sitl  # noqa: E402
from sim_bridge.simulator import SimConfig, Simulator  # noqa: E402

PLAN = ROOT / "plans" / "pool-stpp2-failed23-ct1.75.json"


def _cpu_all() -> float:
    """CPU seconds of this process and of its children that ended (the FC process, the CAN server)."""
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + child.ru_utime + child.ru_stime


def _with_cpu(run: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """Run a case; its row gets the CPU-time multiple over all processes (realtime_multiple_cpu)."""
    c0 = _cpu_all()
    row = run()
    cpu = _cpu_all() - c0
    row["cpu_all_s"] = cpu
    row["realtime_multiple_cpu_sim_process"] = row.get("realtime_multiple_cpu")
    row["realtime_multiple_cpu"] = row["vehicle_s"] / cpu if cpu > 0 else None
    return row

THRUST = np.array([0.5, -3.0, -0.5, -3.0, 0.5, -3.0, -0.5, -3.0])


class InlineFCBus(can.BusABC):
    """A bus that *is* a scripted FC: on SITL_SYNC it queues pre-encoded commands and FC_SYNC."""

    def __init__(self, ticks: int) -> None:
        super().__init__(channel="inline")
        self.channel_info = "inline scripted FC"
        self._queue: deque[can.Message] = deque()
        self._cmds = [[encode_thruster_command(i, float(THRUST[i - 1]), True, c) for i in range(1, 9)]
                      for c in range(256)]
        self._syncs = [encode("FC_SYNC", Tick=k) for k in range(ticks + 1)]
        self._tick = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == SITL_SYNC_ID:
            k = self._tick
            self._tick += 1
            self._queue.extend(self._cmds[k & 0xFF])
            self._queue.append(self._syncs[k])

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self._queue.popleft() if self._queue else None), False


def sim_only(duration: float) -> dict[str, Any]:
    sim_cfg = SimConfig(duration=duration, seed=1)
    ticks = round(duration / sim_cfg.period)
    bus = InlineFCBus(ticks)
    sim = Simulator(sim_cfg, bus)
    t0, c0 = time.perf_counter(), time.process_time()
    result = sim.run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    bus.shutdown()
    return {"case": "sim-only", "vehicle_s": duration, "wall_s": wall, "realtime_multiple": duration / wall,
            "realtime_multiple_cpu": duration / cpu, "sim_us_per_tick": wall / ticks * 1e6,
            "sim_cpu_us_per_tick": cpu / ticks * 1e6, "frames_sent": result.summary["frames_sent"]}


def breakdown() -> dict[str, float]:
    """Microbenchmarks of the simulator's per-tick pieces (µs per call, best of 5)."""
    import timeit

    from odin_fc.protocol.can import load_database, open_bus
    from odin_fc.protocol.can.codec import decode, message_codec
    from odin_fc.protocol.can.logger import CandumpLogger

    def best(fn: Any, n: int = 2000) -> float:
        return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6

    bus = InlineFCBus(10)
    sim = Simulator(SimConfig(duration=1.0), bus)
    faults = sim.faults.update(0.0)
    for i in range(8):
        sim.esc.command(i, float(THRUST[i]), 1, 1, 0.0)
    x = np.zeros(12)
    gam = np.zeros((sim.substeps, 8))
    status = encode("THRUSTER_STATUS_1", Thrust=1.0, Rpm=700, Current=0.3, Temperature=20, FaultFlags=0,
                    Counter=1)
    cmd = encode_thruster_command(1, 1.0, True, 1)
    a, b = open_bus("virtual:bd"), open_bus("virtual:bd")
    la, lb = open_bus("local:bd"), open_bus("local:bd")
    log = CandumpLogger(Path(os.devnull))
    status_codec = message_codec("THRUSTER_STATUS_1")
    status_dbc = load_database().get_message_by_name("THRUSTER_STATUS_1")
    status_values = {"Thrust": 1.0, "Rpm": 700, "Current": 0.3, "Temperature": 20, "FaultFlags": 0,
                     "Counter": 1}
    cmd_dbc = load_database().get_message_by_name("THRUSTER_CMD_1")
    cmd_data = bytes(cmd.data)
    out = {
        # What the codec replaced: cantools' own encode/decode of the same frames (reference only).
        "cantools_encode_status": best(lambda: status_dbc.encode(status_values, strict=False)),
        "cantools_decode_command": best(lambda: cmd_dbc.decode(cmd_data, decode_choices=False)),
        "encode_status_frame": best(lambda: encode("THRUSTER_STATUS_1", Thrust=1.0, Rpm=700, Current=0.3,
                                                   Temperature=20, FaultFlags=0, Counter=1)),
        "encode_status_positional": best(lambda: status_codec.encode(1.0, 700, 0.3, 20, 0, 1, timestamp=1.0)),
        "decode_command_frame": best(lambda: decode(cmd)),
        "virtual_send_recv": best(lambda: (a.send(status), b.recv(0))),
        "local_send_recv": best(lambda: (la.send(status), lb.recv(0))),
        "log_frame": best(lambda: log.log(status, 1.0, received=False)),
        "esc_advance": best(lambda: sim.esc.advance(0.0, faults)),
        "esc_status_frames_8": best(lambda: sim.esc.status_frames(0.0, faults), 500),
        "physics_period": best(lambda: sim.physics.advance(x, gam)),
        "sensors_period": best(lambda: sim.sensors.sample_period(1, np.zeros((sim.substeps, 12)), x), 500),
    }
    for bus_ in (a, b, la, lb, bus):
        bus_.shutdown()
    log.close()
    return out


def _summarise(case: str, summary: dict[str, Any]) -> dict[str, Any]:
    row = {
        "case": case,
        "vehicle_s": summary["vehicle_time_s"],
        "wall_s": summary["wall_s"],
        "realtime_multiple": summary["realtime_multiple"],
        "realtime_multiple_cpu": summary["realtime_multiple_cpu"],
        "sim_us_per_tick": summary["sim_cost_per_tick_us"],
        "fc_response_p50_ms": summary["fc_response_p50_ms"],
        "fc_response_p99_ms": summary["fc_response_p99_ms"],
    }
    if "fc_cost_per_tick" in summary:
        row["fc_pipeline_us_mean"] = summary["fc_cost_per_tick"].get("mean_us")
        row["fc_pipeline_us_p99"] = summary["fc_cost_per_tick"].get("p99_us")
    pacing = summary["pacing"]
    for key in ("jitter_p50_ms", "jitter_p99_ms", "jitter_max_ms", "lateness_p99_ms"):
        if key in pacing:
            row[key] = pacing[key]
    return row


def stub_thread(duration: float, bus: str) -> dict[str, Any]:
    config = LaunchConfig(sim=SimConfig(duration=duration, seed=1), can=f"{bus}:bench-stub", fc="thread")
    summary = run_sitl(config, fc_factory=lambda b: ScriptedFC(b, hold(THRUST)))
    return _summarise(f"stub-thread/{bus}", summary)


def fc_thread(duration: float, bus: str, speedup: float | None = None,
              case: str | None = None, mode: str = "thread") -> dict[str, Any]:
    config = LaunchConfig(sim=SimConfig(duration=duration, seed=1, speedup=speedup), can=f"{bus}:bench-fc",
                          fc=mode)
    return _summarise(case or f"fc-{mode}/{bus}", run_sitl(config))


def mission(duration: float, bus: str) -> dict[str, Any]:
    """The full stack flying the pool plan (the real FC inline, armed and started at its first estimate)."""
    from profile_sitl import mission as fly  # bench/profile_sitl.py

    summary = fly(duration, bus, "inline", PLAN)
    row = _summarise(f"mission/{bus}", summary)
    row["fc_pipeline_us_mean"] = summary["fc_cost"].get("mean_us")
    row["fc_stage_us"] = summary["fc_stage_us"]
    return row


def pacer_only(duration: float) -> dict[str, Any]:
    """The simulator's pacer alone at real time: the machine's own jitter floor for a 50 Hz loop."""
    from sim_bridge.clock import Pacer

    pacer = Pacer(0.02, 1.0)
    ticks = round(duration / 0.02)
    for k in range(ticks + 1):
        pacer.wait_for_tick(k)
    stats = pacer.stats()
    return {"case": "pacer-only", "vehicle_s": duration, "wall_s": stats["wall_s"],
            "realtime_multiple": stats["speedup"], "realtime_multiple_cpu": None, "sim_us_per_tick": None,
            **{k: stats[k] for k in ("jitter_p50_ms", "jitter_p99_ms", "jitter_max_ms", "lateness_p99_ms")}}


def fc_process(duration: float) -> dict[str, Any]:
    config = LaunchConfig(sim=SimConfig(duration=duration, seed=1), can="virtual:bench", fc="process")
    return _summarise("fc-process/remote", run_sitl(config))


def fc_process_steady(duration: float, repeat: int) -> dict[str, Any]:
    """``--fc process`` without its start-up: the CPU of all processes for ``duration`` more vehicle
    seconds, from runs of ``duration`` and ``2 * duration`` (each the median of ``repeat``). The
    process's imports and set-up (about a CPU second) dominate a short run's CPU ratio."""
    short = statistics.median(_with_cpu(lambda: fc_process(duration))["cpu_all_s"] for _ in range(repeat))
    long = statistics.median(_with_cpu(lambda: fc_process(2 * duration))["cpu_all_s"] for _ in range(repeat))
    extra = long - short
    return {"steady_cpu_s_per_vehicle_s": extra / duration,
            "realtime_multiple_cpu_steady": duration / extra if extra > 0 else None}


def _median_row(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The run with the median speed, plus the spread of the speed over all runs."""
    ordered = sorted(runs, key=lambda r: r["realtime_multiple"])
    row = dict(ordered[(len(ordered) - 1) // 2])
    speeds = [r["realtime_multiple"] for r in runs]
    row.update(runs=len(runs), realtime_multiple_median=statistics.median(speeds),
               realtime_multiple_min=min(speeds), realtime_multiple_max=max(speeds),
               realtime_multiple_cpu_median=statistics.median(r["realtime_multiple_cpu"] for r in runs),
               sim_us_per_tick_median=statistics.median(r["sim_us_per_tick"] for r in runs))
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="short runs, once each (CI)")
    parser.add_argument("--repeat", type=int, default=None, help="runs per speed case (default 3, quick 1)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "sitl.json")
    args = parser.parse_args()
    d = 10.0 if args.quick else 60.0
    rt = 5.0 if args.quick else 20.0
    repeat = args.repeat if args.repeat is not None else (1 if args.quick else 3)
    if repeat < 1:
        parser.error(f"--repeat must be >= 1, got {repeat}")
    load_before = os.getloadavg()
    parts = breakdown()
    print("per-call costs, µs: " + ", ".join(f"{k} {v:.1f}" for k, v in parts.items()))
    cases: list[Callable[[], dict[str, Any]]] = [
        lambda: sim_only(d), lambda: stub_thread(d, "local"),
        lambda: fc_thread(d, "virtual"), lambda: fc_thread(d, "virtual", mode="inline"),
        lambda: fc_thread(d, "local", mode="inline"), lambda: mission(d, "virtual"),
        lambda: mission(d, "local"), lambda: fc_process(d / 2)]
    samples: list[list[dict[str, Any]]] = [[] for _ in cases]
    for _ in range(repeat):  # round-robin: load changes hit every case alike
        for runs, case in zip(samples, cases, strict=True):
            runs.append(_with_cpu(case))
    rows = [_median_row(runs) for runs in samples]
    steady = fc_process_steady(d / 2, repeat)
    for r in rows:
        if r["case"] == "fc-process/remote":
            r.update(steady)
    rows.append(fc_thread(rt, "virtual", speedup=1.0, case="realtime", mode="inline"))
    rows.append(pacer_only(rt))
    load_after = os.getloadavg()
    print(f"{repeat} run(s) per case, median shown; load average {load_before[0]:.2f} before, "
          f"{load_after[0]:.2f} after ({os.cpu_count()} CPUs)")
    print(f"{'case':22s} {'x realtime':>10s} {'x rt (CPU)':>10s} {'sim µs/tick':>11s} {'FC µs/tick':>10s} "
          f"{'jitter p99 ms':>13s}")
    for r in rows:
        fc_cost = r.get("fc_pipeline_us_mean")
        jit = r.get("jitter_p99_ms")
        fc_text = f"{fc_cost:.0f}" if fc_cost else "-"
        jit_text = f"{jit:.3f}" if jit is not None else "-"
        cpu_x, sim_us = r["realtime_multiple_cpu"], r["sim_us_per_tick"]
        cpu_text = f"{cpu_x:.1f}" if cpu_x is not None else "-"
        sim_text = f"{sim_us:.0f}" if sim_us is not None else "-"
        print(f"{r['case']:22s} {r['realtime_multiple']:10.1f} {cpu_text:>10s} "
              f"{sim_text:>11s} {fc_text:>10s} {jit_text:>13s}")
    by_case = {r["case"]: r for r in rows}
    head, alone = by_case.get("mission/local"), by_case.get("sim-only")
    if head and alone:
        print(f"full stack (pool mission, default bus local:, FC inline): "
              f"{head['realtime_multiple_cpu']:.1f}x real time in CPU terms (all processes), "
              f"{head['realtime_multiple']:.1f}x wall; simulator alone "
              f"{alone['realtime_multiple_cpu']:.1f}x CPU, {alone['realtime_multiple']:.1f}x wall")
    proc = by_case.get("fc-process/remote")
    if proc and proc.get("realtime_multiple_cpu_steady"):
        print(f"--fc process over python-can-remote: {proc['realtime_multiple']:.1f}x wall, "
              f"{proc['realtime_multiple_cpu']:.1f}x CPU with the FC process's start-up, "
              f"{proc['realtime_multiple_cpu_steady']:.1f}x CPU without it (target >= 50x)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.platform(), "python": platform.python_version(), "cpu_count": os.cpu_count(),
            "load_average": load_after, "load_average_before": load_before, "repeat": repeat,
            "breakdown_us": parts, "rows": rows, "runs": samples}
    args.out.write_text(json.dumps(meta, indent=2) + "\n")
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
