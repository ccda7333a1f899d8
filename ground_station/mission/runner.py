"""``odin-gs mission run``: one SITL mission end to end, over MAVLink only.

Start the SITL vehicle → wait for its heartbeat → upload the plan → arm → start → follow the
dive, settle and playback → let it hold at plan end → disarm → stop the vehicle → write the run
folder and the report. The simulator applies the requested faults itself, on the vehicle clock,
relative to the mission events it sees on CAN (playback start, FAULT_HOLD, resume).

By default the ground station is part of the SITL lockstep (ground_station.link.clock): vehicle
time advances only as far as it grants, so every upload, command and heartbeat lands on a defined
tick, a replan costs a modelled number of vehicle seconds (``replan_latency``), and the same plan,
faults, seed and options give the same ``truth.npz`` and ``mission.json``, bit for bit. With
``lockstep=False`` (``--realtime``) it runs on the wall clock against a free-running simulator.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from ground_station.link.clock import ClockError, GroundClock, LockstepClock
from ground_station.link.connection import GroundConnection, LinkError
from ground_station.link.operations import arm, param_set, start_mission, surface
from ground_station.link.transfer import PlanRejectedError, upload_plan
from ground_station.mission.monitor import TelemetryMonitor
from ground_station.mission.recovery import Recovery, RecoveryRecord
from ground_station.mission.replan import DEFAULT_REPLANNER, REPLANNERS
from ground_station.mission.replan_service import ReplanService
from ground_station.mission.run_files import load_truth
from ground_station.mission.vehicle_process import VehicleProcess, VehicleProcessConfig
from ground_station.report import MissionRecord, write_report
from ground_station.report.recovery import FAULT_NAMES, RecoveryInfo, ReplanSegment, fault_onsets
from ground_station.report.verdict import SURFACED_DEPTH, classify, honest_outcome
from odin_fc.plan import Plan
from odin_fc.protocol.faults import FaultEvent
from odin_fc.protocol.modes import Mode

#: A failsafe ascent is followed for as long as it makes progress: at least SURFACING_PROGRESS_M
#: up in every SURFACING_WINDOW_S of vehicle time (a crippled vehicle rising on 0.25 N spare thrust
#: climbs about 1 cm/s and needs minutes), and for at most SURFACING_LIMIT_S in all.
SURFACING_WINDOW_S = 60.0
SURFACING_PROGRESS_M = 0.05
SURFACING_LIMIT_S = 1800.0

#: Exit codes of ``odin-gs mission run`` (README "Exit codes", `odin-gs mission run --help`).
EXIT_COMPLETED = 0  # verdict "reached": the last plan played to the end, within tolerance of the target
EXIT_FAILED = 1  # verdict "failed": aborted, no playback, vehicle or link failure, failsafe not surfaced
EXIT_BAD_INPUT = 2  # the plan file or an option is wrong: nothing was flown
EXIT_REJECTED = 3  # the vehicle refused the plan, a parameter, arming or the start
EXIT_SURFACED = 4  # verdict "surfaced": a failsafe gave the target up and brought the vehicle up safely
EXIT_MISSED = 5  # verdict "missed": the last plan played to the end but ended outside the tolerance
EXIT_CODES_HELP = ("exit codes: 0 reached the target (within --tolerance); 1 failed (aborted, no playback, "
                   "vehicle or link failure); 2 bad input; 3 refused by the vehicle (plan, parameter, arm, "
                   "start); 4 surfaced by a failsafe (target given up, vehicle safe); 5 missed (the plan "
                   "played to the end but the vehicle ended outside --tolerance of the target)")

_END_MODES = (Mode.PLAN_END_HOLD, Mode.SURFACE)


@dataclass
class MissionOptions:
    """Everything ``mission run`` is told."""

    plan_path: Path
    plan: Plan
    out: Path
    faults: list[FaultEvent] = field(default_factory=list)  # anchored: see odin_fc.protocol.faults.Anchor
    speedup: float | None = None
    lockstep: bool = True  # the ground station in the SITL lockstep (False: wall clock, --realtime)
    # Vehicle seconds a replan takes as the vehicle sees it (lockstep): a number, or "measured" for
    # the real solve time x the speed-up (1 when unpaced), which makes runs machine-dependent.
    replan_latency: float | str = 3.0
    seed: int = 0
    signing_key: bytes | None = None
    can: str = "local:odin"
    fc: str = "inline"
    end_hold: float = 5.0  # vehicle s to keep recording after plan end
    dive_timeout: float = 120.0  # vehicle s from start to playback at most
    heartbeat_timeout: float = 60.0  # wall s for the vehicle to come up
    replanner: str = DEFAULT_REPLANNER  # after a thruster failure: "stpp" (the planner) or "rollout"
    frame_drop: float = 0.0  # CAN frame loss probability in the simulator
    model_mismatch: str = ""  # simulator's drag/added-mass scaling, e.g. "drag=1.1,added_mass=0.9"
    target_tolerance: float = 0.5  # m: final position error (truth) within this = target reached
    # Recoveries (replan + resume) before the ground station gives the target up and surfaces the
    # vehicle: a fault whose identification keeps changing must not keep it under water for ever.
    max_recoveries: int = 5
    # Closing replans (counted among the recoveries): when a plan ends and the vehicle's own estimate
    # is farther than half the target tolerance from the target, replan from there once more. Half:
    # the other half is left to what the estimate cannot see (dead-reckoned x, y).
    closing_replans: int = 2
    # "full": the vehicle's can.log, truth.npz and truth.csv, and the report's figures; "lean": truth.npz,
    # mission.json and report.json/html without figures (campaigns; a case's reproduce command is full).
    artifacts: str = "full"
    # Vehicle parameters set over MAVLink before arming (e.g. FS_REPLAN_S for a slow replanner).
    vehicle_params: dict[str, float] = field(default_factory=dict)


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


class MissionRunner:
    """Runs one mission; ``on_update(monitor, status)`` is called a few times a second for display."""

    def __init__(self, options: MissionOptions,
                 on_update: Callable[[TelemetryMonitor, str], None] | None = None,
                 replanner: ReplanService | None = None) -> None:
        """``replanner``: a running replanner process to use (and leave running), e.g. one per campaign
        worker, so each mission does not start and compile its own."""
        self.options = options
        self.on_update = on_update or (lambda _m, _s: None)
        self.monitor = TelemetryMonitor()
        self.recoveries: list[RecoveryRecord] = []
        self._replanner: ReplanService | None = replanner
        self._own_replanner = replanner is None
        self.status = "starting the SITL vehicle"
        self.clock: GroundClock | None = None  # the connection's, once connected
        self.timing: dict[str, Any] = {}  # wall-clock figures: timing.json, not mission.json
        self._wall_start = time.monotonic()

    def run(self) -> MissionOutcome:
        """Fly the mission and write the run folder; never raises for a mission that went wrong."""
        opts = self.options
        opts.out.mkdir(parents=True, exist_ok=True)
        extra: tuple[str, ...] = ("--frame-drop", repr(opts.frame_drop)) if opts.frame_drop > 0 else ()
        if opts.model_mismatch:
            extra += ("--model-mismatch", opts.model_mismatch)
        if opts.artifacts == "lean":
            extra += ("--logs", "lean")
        vcfg = VehicleProcessConfig(out=opts.out / "vehicle", speedup=opts.speedup, seed=opts.seed,
                                    can=opts.can, fc=opts.fc, gated=opts.lockstep,
                                    faults=tuple(e.describe() for e in opts.faults), extra_args=extra,
                                    signing_key=opts.signing_key)
        outcome, code = "failed", EXIT_FAILED
        # Its own process, so that a solve (which holds the GIL) never stalls this process's link
        # (replan_service.py). Started now, to build and compile while the vehicle dives, when the
        # mission has faults to recover from or runs on the wall clock. Otherwise on first need
        # (_recover): in the lockstep the vehicle's clock waits for the ground station, so a late
        # start costs wall time only, and most fault-free missions never replan (its build: ~14 s CPU).
        if opts.replanner not in REPLANNERS:  # said now, not at the first fault
            raise ValueError(f"replanner: '{opts.replanner}' is not one of {', '.join(REPLANNERS)}")
        if self._replanner is None:
            if opts.faults or not opts.lockstep:
                self._replanner = ReplanService(opts.replanner, opts.out / "replanner.log")
        elif self._replanner.name != opts.replanner:
            raise ValueError(f"replanner: the mission asks {opts.replanner!r}, the one given is "
                             f"{self._replanner.name!r}")
        try:
            vehicle = VehicleProcess(vcfg).start_ready(opts.heartbeat_timeout)
        except BaseException:
            if self._own_replanner and self._replanner is not None:  # nothing left behind
                self._replanner.close()
            raise
        vcfg = vehicle.config  # the ports it really listens on
        try:
            # The simulator's own component (clock, fault injection) is test equipment on loopback,
            # not the vehicle: it does not sign, so neither does this connection.
            with GroundConnection(vcfg.fault_url, target_component=0) as fault_gc:
                clock: GroundClock | None = None
                if opts.lockstep:
                    self._set_status("waiting for the simulator's clock")
                    lockstep = LockstepClock(fault_gc)
                    lockstep.start(timeout=opts.heartbeat_timeout)
                    clock = self.clock = lockstep
                with GroundConnection(vcfg.vehicle_url, signing_key=opts.signing_key,
                                      tlog=opts.out / "telemetry.tlog", clock=clock) as gc:
                    self.clock = gc.clock
                    outcome, code = self._fly(gc, fault_gc, vehicle)
        except PlanRejectedError as exc:
            outcome, code = f"plan rejected by the vehicle: {exc}", EXIT_REJECTED
        except (LinkError, ClockError) as exc:
            outcome = f"link failure: {exc}"
            tail = vehicle.log_tail()
            if tail:
                outcome += f"\nvehicle log (last lines):\n{tail}"
        finally:
            self._set_status("stopping the vehicle")
            owned = self._replanner if self._own_replanner else None
            if owned is not None:  # ends while the vehicle writes its folder
                owned.stop()
            vehicle.stop()
            if owned is not None:
                owned.close()
        summary = self._write(outcome)
        if code == EXIT_COMPLETED and summary.get("verdict") == "missed":
            code = EXIT_MISSED  # played to the end, but not where it should be: not a success
        return MissionOutcome(code, str(summary.get("outcome", outcome)), opts.out, summary)

    # --- the flight -------------------------------------------------------------------------------

    def _set_status(self, text: str) -> None:
        self.status = text
        self.on_update(self.monitor, text)

    def _pump(self, gc: GroundConnection, seconds: float) -> None:
        """Let ``seconds`` pass on the mission's clock, reading telemetry (the monitor sees it)."""
        gc.clock.pump(gc, seconds)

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
        for name, value in opts.vehicle_params.items():
            self._set_status(f"setting {name} = {value:g}")
            got = param_set(gc, name, value)
            if abs(got - value) > 1e-6 * max(1.0, abs(value)):
                why = f"the vehicle refused {name} = {value:g} (kept {got:g}): {gc.last_text()}"
                return why, EXIT_REJECTED
        self._set_status(f"uploading {opts.plan.n_knots} knots")
        up = upload_plan(gc, opts.plan)
        self._set_status(f"plan {up.plan_id:#010x} on board ({up.seconds:.2f} s); arming")
        for step, command in (("arm", lambda: arm(gc, True)), ("start", lambda: start_mission(gc))):
            result = command()
            if not result.accepted:
                return f"{step} refused: {result.result_name} {gc.last_text()}", EXIT_REJECTED
        self._set_status("mission started")
        clock = gc.clock
        started = clock.now()
        current_plan = opts.plan
        plan_started: float | None = None  # vehicle time the plan being flown started
        handled_holds = 0
        closed_end = -math.inf  # the plan end a closing replan was last considered for
        # Lockstep: grants of up to 0.5 s, stopped early at each mode change; wall: poll often.
        poll_step = 0.5 if clock.lockstep else 0.01
        wait = 0.0
        while True:
            self._pump(gc, wait)
            wait = poll_step
            if not vehicle.alive():
                return f"the vehicle process ended unexpectedly\n{vehicle.log_tail()}", EXIT_FAILED
            failsafe = self._failsafe_text()
            if mon.mode_is(Mode.ABORT):
                if failsafe:
                    return self._wait_surfaced(gc, f"surfaced (failsafe): {failsafe}")
                return "aborted by the vehicle: " + (mon.events[-1][1] if mon.events else ""), EXIT_FAILED
            if mon.mode_is(Mode.SURFACE, Mode.DISARMED) and failsafe:
                return self._wait_surfaced(gc, f"surfaced (failsafe): {failsafe}")
            if mon.mode_is(Mode.DISARMED) and clock.now() - started > 2.0:
                return "the vehicle disarmed during the mission", EXIT_FAILED
            play_start = mon.first_time_in(Mode.PLAYBACK)
            # A failure during the dive: the vehicle holds at the end of the settle, its plan frame
            # anchored there, and waits for a replan like any FAULT_HOLD.
            if play_start is None and not mon.mode_is(Mode.FAULT_HOLD):
                if mon.vehicle_time > opts.dive_timeout:
                    return self._give_up(gc, f"no playback after {opts.dive_timeout:g} s: dive/settle "
                                             "did not converge")
                self._set_status(f"{_mode(mon)}: diving to depth and settling")
                continue
            plan_started = play_start if plan_started is None else plan_started
            holds = [t for t, text in mon.events if "-> FAULT_HOLD" in text]
            if mon.mode_is(Mode.FAULT_HOLD) and len(holds) > handled_holds:
                handled_holds = len(holds)
                if len(self.recoveries) >= opts.max_recoveries:
                    return self._give_up(gc, f"{len(self.recoveries)} recoveries did not finish the "
                                             "mission (--max-recoveries)")
                rec = self._recover(gc, holds[-1], current_plan)
                self.recoveries.append(rec)
                if not rec.succeeded or rec.replan is None:
                    return self._give_up(gc, f"recovery failed: {rec.error}")
                current_plan = rec.replan.plan
                plan_started = rec.resume_time
                continue
            end = self._plan_end_time()
            if end is not None and plan_started is not None and end < plan_started - 1e-9:
                end = None  # the end of an earlier plan: a closing replan is playing now
            if end is not None and end > closed_end and self._closing_due(end):
                closed_end = end
                rec = self._recover(gc, end, current_plan, hold=Mode.PLAN_END_HOLD)
                self.recoveries.append(rec)
                if rec.succeeded and rec.replan is not None:
                    current_plan = rec.replan.plan
                    plan_started = rec.resume_time
                    continue
                # A closing replan that failed leaves the vehicle in its plan-end hold: the mission ends.
            if end is not None and mon.vehicle_time < end + opts.end_hold:
                wait = min(poll_step, max(end + opts.end_hold - mon.vehicle_time, 1e-3))
            if end is not None and mon.vehicle_time >= end + opts.end_hold - 1e-9:
                arm(gc, False)
                if any(r.kind == "fault" for r in self.recoveries):
                    return "completed: recovered from the thruster failure, new plan played to the end", \
                        EXIT_COMPLETED
                if self.recoveries:
                    return "completed: plan played to the end, then a closing replan", EXIT_COMPLETED
                return "completed: plan played to the end", EXIT_COMPLETED
            budget = current_plan.duration + opts.dive_timeout
            if plan_started is not None and mon.vehicle_time - plan_started > budget:
                return self._give_up(gc, "playback never ended")
            self._set_status(f"{_mode(mon)}: {mon.vehicle_time - (plan_started or 0.0):6.2f} / "
                             f"{current_plan.duration:.2f} s of the plan")

    def _closing_due(self, end: float) -> bool:
        """Whether the plan that ended at ``end`` needs a closing replan: the vehicle holds at the plan
        end, its own estimate (ODOMETRY, mission frame, newer than ``end``) is more than half the target
        tolerance from the target, and closing replans and recoveries are left.

        Why: a fault the vehicle identified late (or not at all: a small phantom) bends the open-loop
        plan, and the estimate, driven by the measured attitude and depth, sees much of it; plans are
        open loop, so only a new plan from the current estimate takes that error out. Half the
        tolerance: the other half is what the estimate cannot see (its dead-reckoned x, y drift).
        """
        opts, mon = self.options, self.monitor
        closings = sum(1 for r in self.recoveries if r.kind == "closing")
        if (closings >= opts.closing_replans or len(self.recoveries) >= opts.max_recoveries
                or not mon.mode_is(Mode.PLAN_END_HOLD)):
            return False
        odo = mon.odometry
        if odo is None or odo[0] < end:
            return False
        off = float(np.linalg.norm(odo[1][0:3] - np.asarray(opts.plan.xT, dtype=float)[0:3]))
        if off <= 0.5 * opts.target_tolerance:
            return False
        mon.events.append((mon.vehicle_time, f"closing replan: the vehicle's estimate ended {off:.2f} m from "
                           f"the target (> half the tolerance, {0.5 * opts.target_tolerance:g} m)"))
        return True

    def _failsafe_text(self) -> str:
        """The vehicle's failsafe reason, if it took one ("" otherwise)."""
        for _t, text in reversed(self.monitor.events):
            if "FAILSAFE" in text:
                return text.split("FAILSAFE", 1)[1].lstrip(" :")
        return ""

    def _plan_end_time(self) -> float | None:
        """Vehicle time the last plan ended into PLAN_END_HOLD or a plan-end SURFACE."""
        for t, text in reversed(self.monitor.events):
            plan_end_surface = "PLAYBACK -> SURFACE" in text and "FAILSAFE" not in text
            if "PLAYBACK -> PLAN_END_HOLD" in text or plan_end_surface:
                return t
        return None

    def _give_up(self, gc: GroundConnection, why: str) -> tuple[str, int]:
        """The ground station gives the target up: the vehicle surfaces, by its closed-loop SURFACE
        or, when it already took one, by its own failsafe. Surfaced is a safe end; a vehicle that
        refuses or does not reach the surface is a failure."""
        failsafe = self._failsafe_text()
        if failsafe:
            return self._wait_surfaced(gc, f"surfaced (failsafe): {failsafe}")
        self._set_status(f"giving the target up ({why}): surfacing")
        result = surface(gc)
        if not result.accepted:
            if self.monitor.mode_is(Mode.ABORT):
                return self._wait_surfaced(gc, f"surfaced (aborted, rising by buoyancy): {why}")
            return f"{why}; the vehicle refused SURFACE: {gc.last_text()}", EXIT_FAILED
        return self._wait_surfaced(gc, f"surfaced (the ground station gave the target up): {why}")

    def _wait_surfaced(self, gc: GroundConnection, outcome: str) -> tuple[str, int]:
        """Follow a failsafe ascent until the vehicle is at the surface (depth telemetry), or it stops
        rising, or SURFACING_LIMIT_S passes (:class:`AscentWatch`)."""
        mon = self.monitor
        watch = AscentWatch(mon.vehicle_time, mon.depth)
        step = 0.5 if gc.clock.lockstep else 0.05
        while True:
            self._pump(gc, step)
            verdict = watch.observe(mon.vehicle_time, mon.depth)
            if verdict == "surfaced":
                self._pump(gc, 0.3)
                return outcome + f" ({watch.why})", EXIT_SURFACED
            if verdict == "stalled":
                return outcome + f" ({watch.why})", EXIT_FAILED
            self._set_status(f"{_mode(mon)}: rising, depth {mon.depth:.2f} m")

    def _recover(self, gc: GroundConnection, hold_time: float, plan: Plan,
                 hold: Mode = Mode.FAULT_HOLD) -> RecoveryRecord:
        opts = self.options
        self._set_status(f"{hold.name}: replanning")
        if self._replanner is None:
            self._replanner = ReplanService(opts.replanner, opts.out / "replanner.log")
        recovery = Recovery(gc, self.monitor, self._replanner, opts.plan.xT,
                            tuple(opts.plan.failed), lambda s: self._pump(gc, s), status=self._set_status,
                            latency=self._replan_latency if gc.clock.lockstep else None,
                            clock=gc.clock.now, hold=hold)
        rec = recovery.run(hold_time)
        self.timing.setdefault("replan_solve_wall_s", []).append(rec.solve_wall_seconds)
        text = (f"recovery: {rec.method or opts.replanner} replan without {list(rec.failed)} in "
                f"{rec.replan_seconds or 0:.2f} s, upload {rec.upload_seconds or 0:.2f} s, "
                f"total {rec.total_seconds or 0:.2f} s" if rec.succeeded else f"recovery failed: {rec.error}")
        self.monitor.events.append((gc.clock.now() if gc.clock.lockstep else self.monitor.vehicle_time, text))
        return rec

    def _replan_latency(self, solve_wall_s: float) -> float:
        """Vehicle seconds a replan takes, as the vehicle sees it (lockstep)."""
        latency = self.options.replan_latency
        if latency == "measured":
            return solve_wall_s * (self.options.speedup or 1.0)
        return float(latency)

    # --- the run folder ---------------------------------------------------------------------------

    def _write(self, outcome: str) -> dict[str, Any]:
        opts, mon = self.options, self.monitor
        vehicle_dir = opts.out / "vehicle"
        truth_path = vehicle_dir / "truth.npz"
        summary: dict[str, Any] = {"outcome": outcome, "plan": str(opts.plan_path)}
        if truth_path.exists():
            truth = load_truth(truth_path)
            t_tel, depth_tel, _ = mon.series()
            play_start = mon.first_time_in(Mode.PLAYBACK)
            info = self._recovery_info()
            onsets = fault_onsets(truth["time"], truth["fault"]) if "fault" in truth else []
            # The injection times from the simulator's truth (the ground only knows when it asked).
            faults = [(t, i, FAULT_NAMES.get(code, str(code))) for t, i, code in onsets]
            record = MissionRecord(
                plan=opts.plan,
                truth_time=truth["time"], truth_state=truth["state"],
                truth_thrust=truth["thrust"], truth_current=truth["current"],
                playback_start=play_start,
                playback_end=self._first_playback_end(play_start),
                phases=mon.phases, events=mon.events, faults=faults,
                telemetry_time=t_tel, telemetry_depth=depth_tel,
                outcome=outcome, recovery=info, truth_fault=truth.get("fault"),
                truth_setpoint=truth.get("setpoint"),
                identifications=[f.to_dict() for f in mon.fault_reports],
                injected=[e.describe() for e in opts.faults], tolerance=opts.target_tolerance,
            )
            summary["fault_onsets"] = [[float(t), int(i), k] for t, i, k in faults]
            summary.update(write_report(record, opts.out / "report", draw=opts.artifacts == "full"))
            summary.update(self._classify(outcome, summary, truth))
        else:
            summary["report"] = "no ground truth was written by the vehicle: no report"
            summary["verdict"] = "failed"
        for name in ("can.log", "fc/can.log", "summary.json"):
            if (vehicle_dir / name).exists():
                summary.setdefault("files", []).append(f"vehicle/{name}")
        summary["consumed_As_telemetry"] = mon.consumed
        summary["events"] = [{"time": t, "text": s} for t, s in mon.events]
        summary["clock"] = "lockstep" if opts.lockstep else "wall"
        (opts.out / "mission.json").write_text(json.dumps(summary, indent=1, default=_json_default),
                                               encoding="utf-8")
        # What depends on the machine stays out of mission.json (identical run to run in lockstep).
        timing = dict(self.timing, wall_s=time.monotonic() - self._wall_start)
        if isinstance(self.clock, LockstepClock):
            timing.update(grants=self.clock.grants, waiting_for_simulator_wall_s=self.clock.wall_waiting)
        (opts.out / "timing.json").write_text(json.dumps(timing, indent=1, default=_json_default),
                                              encoding="utf-8")
        return summary


    def _first_playback_end(self, play_start: float | None) -> float | None:
        """When the first plan stopped playing (fault hold, plan end, abort)."""
        if play_start is None:
            return None
        for t, text in self.monitor.events:
            if "PLAYBACK ->" in text and t >= play_start:
                return t
        return None

    def _recovery_info(self) -> RecoveryInfo:
        mon = self.monitor
        segments = []
        for rec in self.recoveries:
            if not rec.succeeded or rec.replan is None:
                continue
            start = self._playback_start_after(rec.resume_time or rec.hold_time)
            end = None
            for t, text in mon.events:
                if "PLAYBACK ->" in text and start is not None and t > start:
                    end = t
                    break
            began = start if start is not None else (rec.resume_time or 0.0)
            segments.append(ReplanSegment(rec.replan.plan, began, end, rec.failed, rec.method,
                                          rec.replan_seconds, rec.upload_seconds, rec.total_seconds,
                                          rec.hold_time, anchor=rec.state,
                                          faults=[f.to_dict() for f in rec.faults]))
        return RecoveryInfo(target=np.asarray(self.options.plan.xT, dtype=float),
                            detections=list(mon.detections), segments=segments,
                            failures=[r.error for r in self.recoveries if not r.succeeded],
                            mission_end=self._plan_end_time())

    def _playback_start_after(self, t: float) -> float | None:
        """The vehicle's own time of the first '-> PLAYBACK' event at or after ~``t``."""
        for when, text in self.monitor.events:
            if when >= t - 1.0 and ("FAULT_HOLD -> PLAYBACK" in text or "PLAN_END_HOLD -> PLAYBACK" in text):
                return when
        return None

    def _classify(self, outcome: str, summary: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any]:
        """The verdict (ground_station/report/verdict.py, as the report has it), with the numbers the
        campaign tabulates."""
        opts = self.options
        final_depth = float(truth["state"][-1, 2])
        err = summary.get("mission_position_error_m")
        verdict = summary.get("verdict") or classify(outcome, err, final_depth, opts.target_tolerance)
        if verdict == "surfaced":
            err = None  # the target was given up: a distance to it means nothing
        return {"verdict": verdict, "outcome": honest_outcome(outcome, verdict, err, opts.target_tolerance),
                "final_depth_m": final_depth, "final_position_error_m": err,
                "consumption_total_As": summary.get("consumption_total_As"),
                "recoveries": [{"failed": list(r.failed), "method": r.method, "replan_s": r.replan_seconds,
                                "upload_s": r.upload_seconds, "total_s": r.total_seconds,
                                "resumed": r.succeeded, "error": r.error, "notes": r.notes}
                               for r in self.recoveries]}


class AscentWatch:
    """Judges a failsafe ascent from depth telemetry: surfaced, stalled (too little progress in a
    window, no depth telemetry, or the time limit), or still rising."""

    def __init__(self, start: float, depth: float, window: float = SURFACING_WINDOW_S,
                 progress: float = SURFACING_PROGRESS_M, limit: float = SURFACING_LIMIT_S) -> None:
        self.start, self.window, self.progress, self.limit = start, window, progress, limit
        self._window_start, self._window_depth = start, depth
        self.why = ""

    def observe(self, now: float, depth: float) -> str:
        """"surfaced", "stalled" (``why`` says how) or "rising"."""
        if not math.isnan(depth) and depth <= SURFACED_DEPTH:
            self.why = f"at the surface after {now - self.start:.0f} s"
            return "surfaced"
        if now - self.start >= self.limit:
            self.why = f"still at {depth:.2f} m after {self.limit:g} s"
            return "stalled"
        if math.isnan(self._window_depth):
            self._window_depth = depth
        if now - self._window_start >= self.window:
            rise = self._window_depth - depth
            if not rise >= self.progress:  # NaN (no depth telemetry) is no progress either
                self.why = f"stopped rising at {depth:.2f} m: {rise:+.2f} m in the last {self.window:g} s"
                return "stalled"
            self._window_start, self._window_depth = now, depth
        return "rising"


def _mode(mon: TelemetryMonitor) -> str:
    from ground_station.mission.monitor import mode_name

    return "no heartbeat" if mon.mode is None else mode_name(mon.mode)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)
