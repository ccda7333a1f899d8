"""Replan a vehicle that is flying: from its current state, without its failed thrusters, and upload.

Used by ``odin-gs replan`` (one shot) and the console's ``replan``. The same steps as a mission's
recovery (ground_station/mission/recovery.py), on a vehicle started separately:

1. the state: the newest ODOMETRY (mission frame), once the hold has nearly stopped the vehicle
   (or after ``settle_time``), as the recovery takes it;
2. the failed set and bounds: what the vehicle reported (ODIN_THRUSTER_FAULT identifications, ESC_INFO failure
   flags), the target plan's own, and any the operator adds;
3. the solve, in the replanner's own process (:class:`ReplanService`) while this process keeps
   reading telemetry and sending the heartbeat, so the vehicle's FS_LINK_S never sees silence;
4. the upload (the vehicle validates it and keeps its old plan on any failure). Resuming is the
   caller's step.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ground_station.link.connection import GroundConnection, LinkError
from ground_station.link.transfer import UploadResult, upload_plan
from ground_station.mission.faults import replan_constraints
from ground_station.mission.monitor import TelemetryMonitor
from ground_station.mission.replan import Bounds, Replan, Replanner, replan
from odin_fc.model import default_params
from odin_fc.plan import Plan
from odin_fc.protocol.modes import Mode

SETTLE_SPEED = 0.02  # m/s and rad/s: the hold has stopped the vehicle


@dataclass(frozen=True)
class VehicleReplan:
    """A replan made from a vehicle's state and uploaded to it."""

    replan: Replan
    upload: UploadResult
    state_time: float  # vehicle s of the ODOMETRY the replan starts from


def constraints(monitor: TelemetryMonitor, target: Plan, extra: tuple[int, ...] = ()
                ) -> tuple[tuple[int, ...], Bounds | None]:
    """(thrusters left at 0 N, per-thruster bounds): the vehicle's identifications (a stuck, weak
    or phantom thruster is planned at what it delivers), failed in the target plan, or given."""
    return replan_constraints(default_params(), monitor.faults.values(), monitor.unusable,
                              set(target.failed) | set(extra))


def settled_state(monitor: TelemetryMonitor, pump: Callable[[float], None],
                  settle_time: float = 10.0) -> tuple[float, Any]:
    """The newest ODOMETRY once the vehicle has (nearly) stopped, or after ``settle_time`` wall s.

    LinkError if the vehicle sends no ODOMETRY at all.
    """
    deadline = time.monotonic() + settle_time
    while True:
        odo = monitor.odometry
        if odo is not None:
            state = odo[1]
            steady = (float(np.linalg.norm(state[6:9])) <= SETTLE_SPEED
                      and float(np.linalg.norm(state[9:12])) <= SETTLE_SPEED)
            if steady or time.monotonic() > deadline or not monitor.mode_is(Mode.FAULT_HOLD):
                return odo
        elif time.monotonic() > deadline:
            raise LinkError("no ODOMETRY from the vehicle: cannot replan")
        pump(0.05)


def replan_vehicle(gc: GroundConnection, monitor: TelemetryMonitor, target: Plan, replanner: Replanner,
                   pump: Callable[[float], None], *, extra_failed: tuple[int, ...] = (),
                   settle_time: float = 10.0,
                   status: Callable[[str], None] = lambda _s: None) -> VehicleReplan:
    """Replan from the vehicle's state to ``target.xT`` and upload; ReplanError/LinkError say why not."""
    state_time, state = settled_state(monitor, pump, settle_time)
    failed, bounds = constraints(monitor, target, extra_failed)
    kept = sorted(set(monitor.faults) - set(failed))
    status(f"replanning from t = {state_time:.2f} s without thrusters {list(failed)}"
           + (f", with {kept} at their identified thrust" if kept else "") + f" ({replanner.name})")
    box: dict[str, Any] = {}

    def work() -> None:
        try:
            box["result"] = replan(replanner, state, target.xT, failed, bounds=bounds)
        except Exception as exc:  # handed back below
            box["error"] = exc

    worker = threading.Thread(target=work, name="console-replan", daemon=True)
    worker.start()
    while worker.is_alive():
        pump(0.05)  # telemetry and the heartbeat go on while the replanner's process solves
    if "error" in box:
        raise box["error"]
    result: Replan = box["result"]
    status(f"{result.method}: {result.plan.n_knots} knots, {result.plan.duration:.1f} s, solved in "
           f"{result.seconds:.2f} s; uploading")
    up = upload_plan(gc, result.plan)
    return VehicleReplan(result, up, state_time)
