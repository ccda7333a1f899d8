"""Shared helpers for the MAVLink link tests (a vehicle loop with a fake executor), and their checks.

The real flight controller (odin_fc.app) drives ``MavlinkLink`` the same way: once per tick
``poll`` → execute commands → ``reply`` → ``publish``. Here a small fake executor stands in, so the
link is tested on its own.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ground_station.link.lossy_relay import LossyRelay
from odin_fc.ground_link import ParameterSource, VehicleTelemetry
from odin_fc.link import LinkConfig, MavlinkLink, PlanStore
from odin_fc.messages import (
    SENSOR_NAMES,
    CommandKind,
    CommandResult,
    ExecutorStatus,
    Mode,
    OperatorCommand,
    SensorSample,
    SensorStatus,
    StateEstimate,
    ThrustCommand,
    ThrusterStatus,
)
from odin_fc.model.params import default_params
from odin_fc.plan import Plan

P = default_params()


def free_port() -> int:
    """A free UDP port on loopback."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_plan(n_knots: int = 200, failed: tuple[int, ...] = (3,), seed: int = 1,
              duration: float = 30.0) -> Plan:
    """A valid plan with random thrusts within bounds (failed thrusters at 0), float64 values."""
    rng = np.random.default_rng(seed)
    times = np.linspace(0.0, duration, n_knots)
    thrusts = rng.uniform(P.thrust_min * 0.9, P.thrust_max * 0.9, size=(n_knots, 8))
    for f in failed:
        thrusts[:, f - 1] = 0.0
    return Plan(knot_times=times, knot_thrusts=thrusts, criterion="stpp-min-consumption",
                x0=np.zeros(12), xT=np.array([5.0, 4.0, 1.0] + [0.0] * 9), failed=failed,
                params_sha256=P.sha256, c_t=1.75, p=2, junction=1.2)


class FakeExecutor:
    """Modes enough to answer commands the way the real executor does (accept/deny with a reason)."""

    def __init__(self, plans: PlanStore) -> None:
        self.plans = plans
        self.mode = Mode.DISARMED
        self.handled: list[CommandKind] = []

    def handle(self, cmd: OperatorCommand) -> CommandResult:
        self.handled.append(cmd.kind)
        if cmd.kind == CommandKind.ARM:
            if self.mode != Mode.DISARMED:
                return CommandResult(False, "already armed")
            self.mode = Mode.ARMED
        elif cmd.kind == CommandKind.DISARM:
            self.mode = Mode.DISARMED
        elif cmd.kind == CommandKind.START_MISSION:
            if self.mode != Mode.ARMED:
                return CommandResult(False, "not armed")
            if self.plans.current() is None:
                return CommandResult(False, "no plan stored")
            self.mode = Mode.DIVE
        elif cmd.kind == CommandKind.ABORT:
            self.mode = Mode.ABORT
        elif cmd.kind == CommandKind.SURFACE:
            self.mode = Mode.SURFACE
        else:
            return CommandResult(False, "not in FAULT_HOLD")
        return CommandResult(True)

    def telemetry(self, now: float) -> VehicleTelemetry:
        state = np.zeros(12)
        state[2], state[3], state[4], state[5] = 1.5, 0.01, -0.02, 0.3
        plan = self.plans.current()
        status = ExecutorStatus(now, self.mode, plan.plan_id if plan else None, 0.0)
        statuses = tuple(ThrusterStatus(now, i + 1, 1.0, 600.0, 0.5, 20.0, 0, 7) for i in range(8))
        return VehicleTelemetry(
            time=now, status=status,
            estimate=StateEstimate(now, state, np.full(12, 0.01)),
            sensors=SensorSample(now, depth=1.5, pressure=P.pressure_at_depth(1.5), gyro=np.zeros(3),
                                 accel=np.zeros(3), attitude=state[3:6].copy()),
            command=ThrustCommand(now, np.arange(8, dtype=float) * 0.5, self.mode != Mode.DISARMED),
            thrusters=statuses, consumed_charge=12.5, current=4.0,
            sensor_health=tuple(SensorStatus(n) for n in SENSOR_NAMES),  # all healthy
            water_temperature=19.99,
        )


class VehicleLoop:
    """Runs a MavlinkLink + FakeExecutor loop in a thread at ``rate`` Hz (like the FC's tick)."""

    def __init__(self, link: MavlinkLink, executor: FakeExecutor, rate: float = 100.0) -> None:
        self.link = link
        self.executor = executor
        self.rate = rate
        self.errors: list[BaseException] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vehicle-loop", daemon=True)

    def _run(self) -> None:
        t0 = time.monotonic()
        try:
            while not self._stop.is_set():
                now = time.monotonic() - t0
                for cmd in self.link.poll(now):
                    self.link.reply(cmd, self.executor.handle(cmd))
                self.link.publish(self.executor.telemetry(now))
                time.sleep(1.0 / self.rate)
        except BaseException as exc:  # surfaced by the test through .errors
            self.errors.append(exc)

    def start(self) -> VehicleLoop:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.link.close()


@contextmanager
def running_vehicle(tmp_path: Path, rate: float = 100.0, parameters: ParameterSource | None = None,
                    **config: Any) -> Iterator[VehicleLoop]:
    """A vehicle link on a free loopback port with a plan store in ``tmp_path``; stopped at exit."""
    store = PlanStore(tmp_path / "plan.json")
    port = free_port()
    link = MavlinkLink(store, parameters, LinkConfig(endpoint=f"udpin:127.0.0.1:{port}", **config))
    loop = VehicleLoop(link, FakeExecutor(store), rate).start()
    try:
        yield loop
    finally:
        loop.stop()
        assert not loop.errors, loop.errors


def vehicle_url(loop: VehicleLoop) -> str:
    """The udpout URL a ground station uses to reach ``loop``'s link."""
    return f"udpout:127.0.0.1:{loop.link.address[1]}"


# --- checks of the helpers themselves ------------------------------------------------------------


def test_fake_plan_is_valid():
    from odin_fc.plan import validate_plan

    validate_plan(make_plan())


def test_lossy_relay_drops_about_the_asked_fraction():
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(0.5)
    with LossyRelay(sink.getsockname(), loss=0.3, seed=7) as relay:
        src = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        got = 0
        for batch in range(20):  # small batches, drained in between: no kernel buffer overflows
            for i in range(50):
                src.sendto(b"x%d" % (batch * 50 + i), ("127.0.0.1", relay.port))
            time.sleep(0.02)
            try:
                while True:
                    sink.settimeout(0.05)
                    sink.recvfrom(100)
                    got += 1
            except TimeoutError:
                pass
        src.close()
    sink.close()
    assert 600 <= got <= 800, got
    assert relay.dropped["up"] + relay.forwarded["up"] == 1000
