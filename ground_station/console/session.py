"""The operator console's session: one connection to a running vehicle, its events, the step commands.

A :class:`ConsoleSession` keeps the connection (and with it the 1 Hz GCS heartbeat, so the vehicle's
link-loss failsafe FS_LINK_S stays quiet for as long as the console runs), follows the telemetry
with :class:`~ground_station.mission.monitor.TelemetryMonitor`, prints events as they happen
(mode changes, every STATUSTEXT once, thrusters the vehicle declares unusable, a periodic status
line) and executes one command line at a time (:data:`HELP`). Every command that waits (upload,
replan, wait) keeps reading telemetry and heartbeating while it waits.

The simulator's fault endpoint (SITL) is a second connection, opened at the first ``fault``.
"""

from __future__ import annotations

import shlex
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, TextIO

from ground_station.commands.link import mode_label, status_line
from ground_station.link import (
    DEFAULT_FAULT_URL,
    CommandOutcome,
    GroundConnection,
    LinkError,
    abort,
    arm,
    cancel_upload,
    download_plan,
    param_get,
    param_list,
    param_set,
    prepare_upload,
    resume,
    start_mission,
    upload_plan,
)
from ground_station.link.faults import ALIASES, KINDS, parse_fault_command, send_fault
from ground_station.mission.monitor import TelemetryMonitor
from odin_fc.plan import Plan, PlanError, load_plan, save_plan
from odin_fc.protocol.faults import FaultError
from odin_fc.protocol.modes import Mode

HELP = f"""commands (one per line; '#' starts a comment):
  status                      one status line now
  upload PLAN                 upload a plan file (it is also the target of 'replan')
  download [FILE]             read the stored plan back (and save it)
  arm | disarm                arm or disarm
  start                       dive, settle, play the stored plan
  abort                       thrusters to zero: the vehicle surfaces by buoyancy
  resume                      resume playback (after a replan in FAULT_HOLD, or from LINK_HOLD)
  replan [PLAN] [+N,M]        replan from the vehicle's state to PLAN's target (default: the plan
                              uploaded in this session) without its failed thrusters (+N,M: more),
                              upload it; then 'resume'
  fault N KIND[=ARGS]         SITL thruster fault, N = 1..8 (0 = all); KIND: {', '.join(KINDS)}
                              (MAVLink FAILURE_TYPE names too: {', '.join(ALIASES)})
  param list | get NAME | set NAME VALUE
  mode [NAME]                 the current mode; with NAME, the command that leads there: ARMED (arm),
                              DISARMED (disarm), DIVE (start), PLAYBACK (resume), ABORT (abort)
  wait SECONDS                let time pass (events still print)
  wait-for MODE [SECONDS]     wait until the vehicle is in MODE (default at most 120 s)
  help | quit"""

#: ``mode NAME``: the vehicle changes mode on its own; these are the operator commands leading to one.
MODE_COMMANDS = {"ARMED": "arm", "DISARMED": "disarm", "DIVE": "start", "PLAYBACK": "resume",
                 "ABORT": "abort"}


#: Wall seconds without the vehicle's heartbeat (1 Hz) before the console says so.
HEARTBEAT_LOST_S = 3.0


class CommandError(Exception):
    """A console command that could not be done; the message says why."""


class ConsoleSession:
    """A console on an open connection ``gc``; :meth:`execute` runs one command line."""

    def __init__(self, gc: GroundConnection, *, out: TextIO, fault_url: str = DEFAULT_FAULT_URL,
                 replanner: str = "stpp", status_period: float = 5.0, run_dir: Path | None = None,
                 timeout: float = 5.0) -> None:
        self.gc = gc
        self.out = out
        self.fault_url = fault_url
        self.replanner_name = replanner
        self.status_period = status_period
        self.run_dir = run_dir or Path("runs") / datetime.now(UTC).strftime("console-%Y%m%d-%H%M%S")
        self.timeout = timeout
        self.monitor = TelemetryMonitor(vehicle_system=gc.target_system,
                                        vehicle_component=gc.target_component)
        self.plan: Plan | None = None  # the last plan uploaded: the target of a replan
        self.fault_gc: GroundConnection | None = None
        self.failures = 0
        self._replanner: Any = None  # a ReplanService, started when first needed
        self._texts_seen = gc.text_count
        self._fault_texts_seen = 0
        self._phases_seen = 0
        self._unusable_seen: set[int] = set()
        self._next_status = time.monotonic() + status_period if status_period > 0 else float("inf")
        self._replans = 0
        self._heard = time.monotonic()  # wall time of the vehicle's last heartbeat
        self._silent = False
        gc.conn.message_hooks.append(self._hook)

    # --- telemetry and events ----------------------------------------------------------------------

    def _hook(self, _conn: Any, msg: Any) -> None:
        if msg.get_type() == "BAD_DATA":
            return
        self.monitor.handle(msg)
        if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == self.gc.target_system \
                and msg.get_srcComponent() == self.gc.target_component:
            self._heard = time.monotonic()

    def say(self, text: str) -> None:
        """One line of output."""
        print(text, file=self.out, flush=True)

    def pump(self, seconds: float) -> None:
        """Let ``seconds`` pass reading telemetry (heartbeat included), then print what happened."""
        deadline = time.monotonic() + seconds
        while True:
            self.gc.recv(max(0.0, min(0.05, deadline - time.monotonic())))
            if self.fault_gc is not None:
                self.fault_gc.drain()
            self.show_events()
            if time.monotonic() >= deadline:
                return

    def show_events(self) -> None:
        """Print the new mode changes, texts and unusable thrusters; the status line when it is due."""
        gc, mon = self.gc, self.monitor
        for _stamp, severity, text in gc.new_texts(self._texts_seen):
            self.say(f"[{_severity(gc, severity)}] {text}")
        self._texts_seen = gc.text_count
        if self.fault_gc is not None:
            for _stamp, severity, text in self.fault_gc.new_texts(self._fault_texts_seen):
                self.say(f"[{_severity(gc, severity)}] {text}")
            self._fault_texts_seen = self.fault_gc.text_count
        for when, name in mon.phases[self._phases_seen:]:
            self.say(f"t={when:8.2f} s  mode {name}")
            if name == Mode.FAULT_HOLD.name:
                self._start_replanner()  # compile while the operator reads the events
        self._phases_seen = len(mon.phases)
        new = mon.unusable - self._unusable_seen
        if new:
            self.say(f"thrusters unusable (reported by the vehicle): {sorted(mon.unusable)}")
            self._unusable_seen |= new
        silent_for = time.monotonic() - self._heard
        if silent_for >= HEARTBEAT_LOST_S and not self._silent:
            self._silent = True
            self.say(f"no heartbeat from the vehicle for {silent_for:.0f} s "
                     "(link down, or the vehicle stopped)")
        elif silent_for < HEARTBEAT_LOST_S and self._silent:
            self._silent = False
            self.say("vehicle heartbeat back")
        if time.monotonic() >= self._next_status:
            self._next_status = time.monotonic() + self.status_period
            self.say(status_line(gc))

    # --- commands ----------------------------------------------------------------------------------

    def execute(self, line: str) -> bool:
        """Run one command line; False when the session should end (quit)."""
        try:
            words = shlex.split(line, comments=True)
        except ValueError as exc:
            self._error(str(exc))
            return True
        if not words:
            return True
        name, args = words[0].lower(), words[1:]
        if name in ("quit", "exit"):
            return False
        handler = self._handlers().get(name)
        if handler is None:
            self._error(f"unknown command '{name}' (help lists them)")
            return True
        try:
            handler(args)
        except (CommandError, LinkError, PlanError, FaultError, ValueError) as exc:
            self._error(f"{name}: {exc}")
        except Exception as exc:  # a replanner failure etc.: the session (and its heartbeat) goes on
            self._error(f"{name}: {type(exc).__name__}: {exc}")
        self.show_events()
        return True

    def _handlers(self) -> dict[str, Callable[[list[str]], None]]:
        """Command word -> handler (the words HELP lists)."""
        return {
            "help": self._cmd_help,
            "status": self._cmd_status,
            "upload": self._cmd_upload,
            "download": self._cmd_download,
            "arm": self._cmd_arm,
            "disarm": self._cmd_disarm,
            "start": self._cmd_start,
            "abort": self._cmd_abort,
            "resume": self._cmd_resume,
            "fault": self._cmd_fault,
            "param": self._cmd_param,
            "mode": self._cmd_mode,
            "wait": self._cmd_wait,
            "wait-for": self._cmd_wait_for,
            "replan": self._cmd_replan,
        }

    def _error(self, text: str) -> None:
        self.failures += 1
        self.say(f"error: {text}")

    def _outcome(self, what: str, outcome: CommandOutcome) -> None:
        if not outcome.accepted:
            raise CommandError(f"{outcome.result_name}" + (f" ({outcome.reason})" if outcome.reason else ""))
        self.say(f"{what}: accepted")

    def _cmd_help(self, _args: list[str]) -> None:
        self.say(HELP)

    def _cmd_status(self, _args: list[str]) -> None:
        self.say(status_line(self.gc))

    def _cmd_upload(self, args: list[str]) -> None:
        if len(args) != 1:
            raise CommandError("give one plan file")
        plan = load_plan(args[0])
        wire = prepare_upload(plan)
        try:
            result = upload_plan(self.gc, wire)
        except KeyboardInterrupt:
            cancel_upload(self.gc)
            raise
        self.plan = plan
        self.say(f"plan {result.plan_id:08x} stored on the vehicle: {result.n_knots} knots in "
                 f"{result.seconds:.2f} s")

    def _cmd_download(self, args: list[str]) -> None:
        wire = download_plan(self.gc)
        if wire is None:
            self.say("the vehicle has no plan stored")
            return
        self.say(f"plan {wire.plan_id:08x}: {wire.n_knots} knots, {float(wire.times[-1]):.2f} s, "
                 f"failed thrusters {', '.join(map(str, wire.failed)) or 'none'}")
        if args:
            from odin_fc.model.params import default_params
            from odin_fc.protocol.mavlink.plan_items import plan_from_wire

            save_plan(plan_from_wire(wire, default_params(), note="downloaded by odin-gs console"), args[0])
            self.say(f"wrote {args[0]}")

    def _cmd_arm(self, _args: list[str]) -> None:
        self._outcome("arm", arm(self.gc, True))

    def _cmd_disarm(self, _args: list[str]) -> None:
        self._outcome("disarm", arm(self.gc, False))

    def _cmd_start(self, _args: list[str]) -> None:
        self._outcome("start", start_mission(self.gc))

    def _cmd_abort(self, _args: list[str]) -> None:
        self._outcome("abort", abort(self.gc))

    def _cmd_resume(self, _args: list[str]) -> None:
        self._outcome("resume", resume(self.gc))

    def _cmd_fault(self, args: list[str]) -> None:
        if len(args) == 1 and ":" in args[0]:  # also N:KIND, as --fault writes it
            args = args[0].split(":", 1)
        if len(args) != 2:
            raise CommandError("usage: fault N KIND[=ARGS]")
        try:
            thruster = int(args[0])
        except ValueError:
            raise CommandError(f"thruster must be a number, got {args[0]!r}") from None
        fault = parse_fault_command(thruster, args[1])
        if self.fault_gc is None:
            gc = GroundConnection(self.fault_url, target_component=0)
            try:
                gc.wait_heartbeat(self.timeout)
            except LinkError:
                gc.close()
                raise
            self.fault_gc = gc
            self._fault_texts_seen = gc.text_count
        who = "all thrusters" if thruster == 0 else f"thruster {thruster}"
        self._outcome(f"fault {fault.kind} on {who}", send_fault(self.fault_gc, fault))

    def _cmd_param(self, args: list[str]) -> None:
        action = args[0] if args else ""
        if action == "list" and len(args) == 1:
            for name, value in param_list(self.gc).items():
                self.say(f"{name:<16} {value:g}")
        elif action == "get" and len(args) == 2:
            self.say(f"{args[1]} {param_get(self.gc, args[1]):g}")
        elif action == "set" and len(args) == 3:
            began = self.gc.clock.stamp()
            value = float(args[2])
            now = param_set(self.gc, args[1], value)
            if now != value:
                reason = self.gc.last_text(began)
                raise CommandError(f"{args[1]} stays {now:g}" + (f": {reason}" if reason else ""))
            self.say(f"{args[1]} = {now:g}")
        else:
            raise CommandError("usage: param list | param get NAME | param set NAME VALUE")

    def _cmd_mode(self, args: list[str]) -> None:
        if not args:
            hb = self.gc.latest.get("HEARTBEAT")
            self.say("mode unknown (no heartbeat yet)" if hb is None
                     else f"mode {mode_label(self.gc, hb.custom_mode)}")
            return
        wanted = args[0].upper()
        if wanted not in MODE_COMMANDS:
            raise CommandError(f"no command leads to {wanted}: the vehicle enters its other modes itself "
                               f"(choose one of {', '.join(MODE_COMMANDS)})")
        self.execute(MODE_COMMANDS[wanted])

    def _cmd_wait(self, args: list[str]) -> None:
        if len(args) != 1:
            raise CommandError("usage: wait SECONDS")
        self.pump(_seconds(args[0]))

    def _cmd_wait_for(self, args: list[str]) -> None:
        if not 1 <= len(args) <= 2:
            raise CommandError("usage: wait-for MODE [SECONDS]")
        try:
            mode = Mode[args[0].upper()]
        except KeyError:
            names = ", ".join(m.name for m in Mode)
            raise CommandError(f"unknown mode {args[0]!r} (one of {names})") from None
        limit = _seconds(args[1]) if len(args) == 2 else 120.0
        deadline = time.monotonic() + limit
        while not self.monitor.mode_is(mode):
            if time.monotonic() > deadline:
                raise CommandError(f"the vehicle is not in {mode.name} after {limit:g} s")
            self.pump(0.05)

    def _cmd_replan(self, args: list[str]) -> None:
        from ground_station.console.replan import replan_vehicle

        extra: tuple[int, ...] = ()
        target = self.plan
        for word in args:
            if word.startswith("+"):
                extra += tuple(int(x) for x in word[1:].split(",") if x)
            else:
                target = load_plan(word)
        if target is None:
            raise CommandError("no target: upload the mission's plan in this session, or give it "
                               "(replan PLAN)")
        self._start_replanner()
        done = replan_vehicle(self.gc, self.monitor, target, self._replanner, self.pump, extra_failed=extra,
                              status=self.say)
        self._replans += 1
        self.run_dir.mkdir(parents=True, exist_ok=True)
        path = save_plan(done.replan.plan, self.run_dir / f"replan-{self._replans}.json")
        self.say(f"plan {done.upload.plan_id:08x} stored on the vehicle ({done.upload.n_knots} knots, "
                 f"saved as {path}); 'resume' plays it")

    def _start_replanner(self) -> None:
        if self._replanner is None:
            from ground_station.mission.replan_service import ReplanService

            self.run_dir.mkdir(parents=True, exist_ok=True)
            self._replanner = ReplanService(self.replanner_name, self.run_dir / "replanner.log")

    def close(self) -> None:
        """Stop the replanner and close the fault connection (the caller closes ``gc``)."""
        if self._replanner is not None:
            self._replanner.close()
            self._replanner = None
        if self.fault_gc is not None:
            self.fault_gc.close()
            self.fault_gc = None


def _seconds(text: str) -> float:
    """A finite duration >= 0 (``nan`` would make a wait endless: every comparison with it is False)."""
    seconds = float(text)
    if not 0 <= seconds < float("inf"):
        raise CommandError(f"seconds must be a finite number >= 0, got {text}")
    return seconds


def _severity(gc: GroundConnection, value: int) -> str:
    entry = gc.d.enums["MAV_SEVERITY"].get(int(value))
    return str(entry.name).removeprefix("MAV_SEVERITY_") if entry is not None else str(value)
