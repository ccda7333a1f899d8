"""``odin-gs mission run``: one SITL mission end to end, over MAVLink only.

Start the SITL vehicle → wait for its heartbeat → upload the plan → arm → start → follow the
dive, settle and playback (inject the requested faults at their playback times) → let it hold
at plan end → disarm → stop the vehicle → write the run folder and the report.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from ground_station.link.connection import GroundConnection, LinkError
from ground_station.link.operations import (
    FAILURE_TYPES,
    FAILURE_UNIT_SYSTEM_MOTOR,
    abort,
    arm,
    command_long,
    start_mission,
)
from ground_station.link.transfer import PlanRejectedError, upload_plan
from ground_station.mission.monitor import TelemetryMonitor
from ground_station.mission.vehicle_process import VehicleProcess, VehicleProcessConfig
from ground_station.report import MissionRecord, write_report
from odin_fc.messages import Mode
from odin_fc.plan import Plan
from sim_bridge.faults import FaultEvent, FaultKind
from sim_bridge.truth import load_truth

#: Exit codes of ``odin-gs mission run``.
EXIT_COMPLETED = 0
EXIT_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_REJECTED = 3

_END_MODES = (Mode.PLAN_END_HOLD, Mode.SURFACE)


@dataclass
class MissionOptions:
    """Everything ``mission run`` is told."""

    plan_path: Path
    plan: Plan
    out: Path
    faults: list[FaultEvent] = field(default_factory=list)  # times are seconds after playback start
    speedup: float | None = None
    seed: int = 0
    signing_key: bytes | None = None
    can: str = "virtual:odin"
    fc: str = "thread"
    end_hold: float = 5.0  # vehicle s to keep recording after plan end
    dive_timeout: float = 120.0  # vehicle s from start to playback at most
    heartbeat_timeout: float = 60.0  # wall s for the vehicle to come up


@dataclass
class MissionOutcome:
    """How the mission ended, and where its files are."""

    exit_code: int
    outcome: str
    out: Path
    summary: dict[str, Any] = field(default_factory=dict)


def default_run_folder(plan_path: Path) -> Path:
    """runs/<UTC time>-<plan name>."""
    stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{stamp}-{plan_path.stem}"


def _fault_params(event: FaultEvent) -> tuple[str, float, float]:
    """The MAV_CMD_INJECT_FAILURE failure type and params 4, 5 for one simulator fault."""
    spec = event.spec
    if spec is None:
        return "ok", 0.0, 0.0
    kind = spec.kind
    if kind == FaultKind.DEAD:
        return "off", 0.0, 0.0
    if kind == FaultKind.STUCK:
        return "stuck", float(spec.thrust), 0.0
    if kind == FaultKind.WEAK:
        return "slow", float(spec.gain), 0.0
    if kind == FaultKind.PHANTOM:
        return "wrong", float(spec.gain), float(spec.bias)
    return "delayed", 0.0, 0.0  # silent


class MissionRunner:
    """Runs one mission; ``on_update(monitor, status)`` is called a few times a second for display."""

    def __init__(self, options: MissionOptions,
                 on_update: Callable[[TelemetryMonitor, str], None] | None = None) -> None:
        self.options = options
        self.on_update = on_update or (lambda _m, _s: None)
        self.monitor = TelemetryMonitor()
        self.injected: list[tuple[float, int, str]] = []
        self.status = "starting the SITL vehicle"

    def run(self) -> MissionOutcome:
        """Fly the mission and write the run folder; never raises for a mission that went wrong."""
        opts = self.options
        opts.out.mkdir(parents=True, exist_ok=True)
        vcfg = VehicleProcessConfig(out=opts.out / "vehicle", speedup=opts.speedup, seed=opts.seed,
                                    can=opts.can, fc=opts.fc)
        outcome, code = "failed", EXIT_FAILED
        vehicle = VehicleProcess(vcfg).start()
        try:
            with GroundConnection(vcfg.vehicle_url, signing_key=opts.signing_key,
                                  tlog=opts.out / "telemetry.tlog") as gc, \
                 GroundConnection(vcfg.fault_url, signing_key=opts.signing_key,
                                  target_component=0) as fault_gc:
                outcome, code = self._fly(gc, fault_gc, vehicle)
        except PlanRejectedError as exc:
            outcome, code = f"plan rejected by the vehicle: {exc}", EXIT_REJECTED
        except LinkError as exc:
            outcome = f"link failure: {exc}"
            tail = vehicle.log_tail()
            if tail:
                outcome += f"\nvehicle log (last lines):\n{tail}"
        finally:
            self._set_status("stopping the vehicle")
            vehicle.stop()
        summary = self._write(outcome)
        return MissionOutcome(code, outcome, opts.out, summary)

    # --- the flight -------------------------------------------------------------------------------

    def _set_status(self, text: str) -> None:
        self.status = text
        self.on_update(self.monitor, text)

    def _pump(self, gc: GroundConnection, seconds: float) -> None:
        """Read telemetry for ``seconds`` of wall time (the monitor sees it through its hook)."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            gc.recv(max(0.0, deadline - time.monotonic()))

    def _watch(self, gc: GroundConnection) -> None:
        """Feed every message the connection receives to the monitor, whoever reads it."""

        def hook(_conn: Any, msg: Any) -> None:
            if msg.get_type() != "BAD_DATA":
                self.monitor.handle(msg)

        gc.conn.message_hooks.append(hook)

    def _fly(self, gc: GroundConnection, fault_gc: GroundConnection,
             vehicle: VehicleProcess) -> tuple[str, int]:
        opts, mon = self.options, self.monitor
        self._watch(gc)
        self._set_status("waiting for the vehicle's heartbeat")
        hb = gc.wait_heartbeat(timeout=opts.heartbeat_timeout)
        mon.vehicle_system, mon.vehicle_component = hb.get_srcSystem(), hb.get_srcComponent()
        fault_gc.target_system = mon.vehicle_system
        self._set_status(f"uploading {opts.plan.n_knots} knots")
        up = upload_plan(gc, opts.plan)
        self._set_status(f"plan {up.plan_id:#010x} on board ({up.seconds:.2f} s); arming")
        for step, command in (("arm", lambda: arm(gc, True)), ("start", lambda: start_mission(gc))):
            result = command()
            if not result.accepted:
                return f"{step} refused: {result.result_name} {gc.last_text()}", EXIT_REJECTED
        self._set_status("mission started")
        pending = sorted(opts.faults, key=lambda e: e.time)
        started_wall = time.monotonic()
        while True:
            self._pump(gc, 0.01)
            if not vehicle.alive():
                return f"the vehicle process ended unexpectedly\n{vehicle.log_tail()}", EXIT_FAILED
            if mon.mode_is(Mode.ABORT):
                return "aborted by the vehicle: " + (mon.events[-1][1] if mon.events else ""), EXIT_FAILED
            if mon.mode_is(Mode.DISARMED) and time.monotonic() - started_wall > 2.0:
                return "the vehicle disarmed during the mission", EXIT_FAILED
            play_start = mon.first_time_in(Mode.PLAYBACK)
            if play_start is None:
                if mon.vehicle_time > opts.dive_timeout:
                    abort(gc)
                    return (f"no playback after {opts.dive_timeout:g} s: dive/settle did not converge",
                            EXIT_FAILED)
                self._set_status(f"{_mode(mon)}: diving to depth and settling")
                continue
            into = mon.vehicle_time - play_start
            while pending and into >= pending[0].time:
                event = pending.pop(0)
                failure, p4, p5 = _fault_params(event)
                params = (FAILURE_UNIT_SYSTEM_MOTOR, FAILURE_TYPES[failure], event.thruster, p4, p5)
                res = command_long(fault_gc, fault_gc.d.MAV_CMD_INJECT_FAILURE, params)
                self.injected.append((mon.vehicle_time, event.thruster, event.describe()))
                note = f"injected {event.describe()}: {res.result_name}"
                mon.events.append((mon.vehicle_time, note))
            end = mon.first_time_in(Mode.PLAN_END_HOLD) or mon.first_time_in(Mode.SURFACE)
            if end is not None and mon.vehicle_time >= end + opts.end_hold:
                arm(gc, False)
                return "completed: plan played to the end", EXIT_COMPLETED
            if into > opts.plan.duration + opts.dive_timeout:
                abort(gc)
                return "playback never ended", EXIT_FAILED
            self._set_status(f"{_mode(mon)}: {into:6.2f} / {opts.plan.duration:.2f} s of the plan")

    # --- the run folder ---------------------------------------------------------------------------

    def _write(self, outcome: str) -> dict[str, Any]:
        opts, mon = self.options, self.monitor
        vehicle_dir = opts.out / "vehicle"
        truth_path = vehicle_dir / "truth.npz"
        summary: dict[str, Any] = {"outcome": outcome, "plan": str(opts.plan_path)}
        if truth_path.exists():
            truth = load_truth(truth_path)
            t_tel, depth_tel, att_tel = mon.series()
            record = MissionRecord(
                plan=opts.plan,
                truth_time=truth["time"], truth_state=truth["state"],
                truth_thrust=truth["thrust"], truth_current=truth["current"],
                playback_start=mon.first_time_in(Mode.PLAYBACK),
                playback_end=mon.first_time_in(Mode.PLAN_END_HOLD) or mon.first_time_in(Mode.SURFACE),
                phases=mon.phases, events=mon.events, faults=self.injected,
                telemetry_time=t_tel, telemetry_depth=depth_tel, telemetry_attitude=att_tel,
                outcome=outcome,
            )
            summary.update(write_report(record, opts.out / "report"))
        else:
            summary["report"] = "no ground truth was written by the vehicle: no report"
        for name in ("can.log", "summary.json"):
            if (vehicle_dir / name).exists():
                summary.setdefault("files", []).append(f"vehicle/{name}")
        summary["consumed_As_telemetry"] = mon.consumed
        summary["events"] = [{"time": t, "text": s} for t, s in mon.events]
        (opts.out / "mission.json").write_text(json.dumps(summary, indent=1, default=_json_default),
                                               encoding="utf-8")
        return summary


def _mode(mon: TelemetryMonitor) -> str:
    from ground_station.mission.monitor import mode_name

    return "no heartbeat" if mon.mode is None else mode_name(mon.mode)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
