"""The flight controller survives any CAN traffic: a real SITL mission under a flood of random frames.

A second sender on the mission's bus (its own python-can ``virtual`` bus object on the same channel,
in a thread) answers every ``SITL_SYNC`` with a burst of random frames: every id of the DBC (sensor,
ESC status, thruster command, both lockstep frames) plus unknown ids, random payloads, and one frame
in four with a random DLC. Issue 13: random payloads on the four sensor ids killed the FC within
1.5 s (filterpy ``ValueError: array must not contain infs or NaNs``); here the FC must serve every
tick of the mission, keep a finite estimate, and say why it refused what it refused.
"""

from __future__ import annotations

import threading
from itertools import count

import numpy as np
import pytest
from test_fc_sitl import ScriptLink, manual_plan

from odin_fc.app import FcConfig, FlightController
from odin_fc.link.plan_store import PlanStore
from odin_fc.messages import CommandKind, FaultEvidence, Mode
from odin_fc.model import default_params
from odin_fc.protocol.can import open_bus
from odin_fc.protocol.can.codec import SITL_SYNC_ID, encode_thruster_command, load_database
from sim_bridge.launcher import LaunchConfig, SitlVehicle
from sim_bridge.simulator import SimConfig

_channels = count()
SENSOR_IDS = (0x301, 0x311, 0x312, 0x321)
P = default_params()


class Flooder:
    """Sends ``burst`` random frames after every SITL_SYNC it sees (so the flood follows the vehicle
    clock, whatever the machine's load), half of them on the four sensor ids."""

    def __init__(self, spec: str, seed: int, burst: int) -> None:
        self.bus = open_bus(spec)
        self.rng = np.random.default_rng(seed)
        self.burst = burst
        self.ids = [m.frame_id for m in load_database().messages]
        self.lengths = {m.frame_id: m.length for m in load_database().messages}
        self.sent = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, name="flooder", daemon=True)

    def __enter__(self) -> Flooder:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(5)
        self.bus.shutdown()

    def _frame(self):
        import can

        rng = self.rng
        r = rng.random()
        if r < 0.5:
            fid = int(rng.choice(SENSOR_IDS))
        elif r < 0.95:
            fid = int(rng.choice(self.ids))
        else:
            fid = int(rng.integers(0, 0x800))  # mostly ids not in the DBC
        dlc = self.lengths.get(fid, 8) if rng.random() < 0.75 else int(rng.integers(0, 9))
        data = rng.integers(0, 256, dlc, dtype=np.uint8).tobytes()
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False)

    def _run(self) -> None:
        while not self.stop.is_set():
            msg = self.bus.recv(0.05)  # also keeps this bus's queue from growing without bound
            if msg is None or msg.arbitration_id != SITL_SYNC_ID:
                continue
            for _ in range(self.burst):
                self.bus.send(self._frame())
                self.sent += 1


def fly_flooded(duration: float, burst: int, seed: int = 7):
    store = PlanStore()
    store.replace(manual_plan())
    link = ScriptLink([(0.5, CommandKind.ARM), (1.0, CommandKind.START_MISSION)])
    holder: dict[str, FlightController] = {}

    def factory(bus):
        fc = FlightController(FcConfig(), bus=bus, link=link, plans=store)
        fc.params.set("SETTLE_HOLD_S", 3.0)
        holder["fc"] = fc
        return fc

    spec = f"virtual:flood-{next(_channels)}"
    vehicle = SitlVehicle(LaunchConfig(sim=SimConfig(duration=duration, seed=seed), can=spec),
                          fc_factory=factory)
    with Flooder(spec, seed, burst) as flood:
        summary = vehicle.run()
    assert vehicle.result is not None
    return holder["fc"], link, vehicle.result.truth, summary, flood


@pytest.fixture(scope="module")
def flooded():
    return fly_flooded(40.0, burst=4)


def test_fc_serves_every_tick_of_a_flooded_mission(flooded):
    fc, link, truth, summary, flood = flooded
    assert flood.sent > 4 * 1500  # the flood really ran (4 frames after each of the 2000 ticks)
    assert summary["ticks"] == 2000 and fc.cost.ticks == summary["ticks"]  # one FC step per tick
    # The mission went on: armed, dived, and the estimate is alive and finite at the end.
    modes = [m for _, m in link.modes]
    assert modes[:3] == [Mode.DISARMED, Mode.ARMED, Mode.DIVE], modes
    assert fc.estimate is not None and fc.estimate.time > 39.0
    assert np.all(np.isfinite(fc.estimate.state)) and np.all(np.isfinite(fc.estimate.sigma))
    # The estimate tracks the truth in depth despite the flood (the refused frames did not reach it).
    t = truth.time[: truth.rows]
    z = truth.state[: truth.rows, 2]
    assert abs(fc.estimate.state[2] - z[int(np.searchsorted(t, fc.estimate.time))]) < 0.1


def test_refused_frames_are_counted_with_their_reasons(flooded):
    fc, link, _, _, _ = flooded
    kinds = fc.sensors.health.rejected_by_kind
    assert kinds.get("out-of-range", 0) > 100 and kinds.get("rate", 0) > 10, kinds
    assert all(n > 0 for n in fc.sensors.rejected.values()), fc.sensors.rejected  # every channel
    assert sum(fc.estimator.gate_rejections.values()) > 0, fc.estimator.gate_rejections
    errors = fc.frame_errors
    for kind in ("malformed", "foreign", "sync", "status-implausible"):
        assert errors.get(kind, 0) > 0, (kind, errors)
    assert fc.unknown_frames > 0
    # The operator is told (STATUSTEXT events): sensors unhealthy with the reason, frames refused.
    text = "\n".join(link.events)
    for sensor in ("depth", "attitude", "gyro", "accel"):
        assert f"sensor {sensor} unhealthy: " in text, sensor
    assert "refused as sync (latest: SITL_SYNC refused: " in text
    assert "refused as malformed" in text


def test_refused_sensors_clear_the_sys_status_health_bits(flooded):
    fc, _, _, _, _ = flooded
    tel = fc.telemetry()
    by_name = {h.sensor: h for h in tel.sensor_health}
    assert set(by_name) == {"depth", "attitude", "gyro", "accel"}
    # The flood ran to the end, so every channel had a refusal within SNS_UNHEALTHY_S (1 s).
    assert not any(h.healthy for h in by_name.values()), by_name
    assert all(h.reason and h.fault is not None for h in by_name.values())


# --- thruster commands from another node ------------------------------------------------------------

class CommandSquatter:
    """The FC's bus, with a second node that slips thruster commands in between the FC's own.

    CAN has no sender address: each simulated ESC obeys a frame on its command id whoever sent it,
    as a real one would. After a command frame of the FC, with probability ``rate``, the other node
    (its own bus object on the channel) sends a command for ``thruster`` (random if None) with a
    random setpoint; it lands before the FC's FC_SYNC, so the ESC follows it for that tick. From
    vehicle time ``start`` on; seeded, and in the FC's own thread: the same run every time.
    """

    def __init__(self, bus, spec: str, seed: int, rate: float, thruster: int | None = None,
                 start: float = 0.0) -> None:
        self._bus, self._other = bus, open_bus(spec)
        self.rng, self.rate, self.thruster, self.start = np.random.default_rng(seed), rate, thruster, start
        self.sent = 0

    def send(self, msg, timeout=None) -> None:
        self._bus.send(msg, timeout)
        if 0x101 <= msg.arbitration_id <= 0x108 and msg.timestamp >= self.start \
                and self.rng.random() < self.rate:
            i = self.thruster or int(self.rng.integers(1, 9))
            setpoint = float(self.rng.uniform(P.thrust_min[i - 1], P.thrust_max[i - 1]))
            self._other.send(encode_thruster_command(i, setpoint, True, int(self.rng.integers(0, 256))))
            self.sent += 1

    def shutdown(self) -> None:
        self._other.shutdown()
        self._bus.shutdown()

    def __getattr__(self, name: str):
        return getattr(self._bus, name)


def fly_squatted(duration: float, rate: float, thruster: int | None = None, seed: int = 3,
                 start: float = 0.0):
    store = PlanStore()
    store.replace(manual_plan())
    link = ScriptLink([(0.5, CommandKind.ARM), (1.0, CommandKind.START_MISSION)])
    holder: dict[str, object] = {}
    spec = f"virtual:squat-{next(_channels)}"

    def factory(bus):
        squat = CommandSquatter(bus, spec, seed, rate, thruster, start)
        fc = FlightController(FcConfig(), bus=squat, link=link, plans=store)
        fc.params.set("SETTLE_HOLD_S", 3.0)
        holder["fc"], holder["squat"] = fc, squat
        return fc

    vehicle = SitlVehicle(LaunchConfig(sim=SimConfig(duration=duration, seed=seed), can=spec),
                          fc_factory=factory)
    summary = vehicle.run()
    return holder["fc"], holder["squat"], link, summary


@pytest.mark.parametrize("seed", [3, 4])
def test_stray_commands_from_another_node_do_not_make_a_healthy_thruster_look_failed(seed):
    """A few foreign commands a second (a cangen flood on a real bus hits the command ids too): the
    ESCs follow each for a tick, the health monitor widens its envelope instead of flagging."""
    fc, squat, link, summary = fly_squatted(30.0, rate=0.004, seed=seed)
    ticks = summary["ticks"]
    assert squat.sent > 20  # ~1 a second, on random thrusters
    assert summary["commands_received"] >= 8 * (ticks - 1) + squat.sent  # the ESCs got them all
    assert fc.frame_errors.get("foreign", 0) >= squat.sent
    assert fc.health.faults() == {}, fc.health.faults()
    modes = [m for _, m in link.modes]
    assert Mode.PLAYBACK in modes and Mode.FAULT_HOLD not in modes and Mode.ABORT not in modes, modes


def test_a_thruster_that_another_node_keeps_commanding_is_declared_failed():
    fc, squat, link, _ = fly_squatted(20.0, rate=0.5, thruster=3, start=6.0)  # from the dive on
    assert squat.sent > 100  # 4 commands a tick from the other node, on thruster 3
    faults = fc.health.faults()
    assert list(faults) == [3] and faults[3].startswith("foreign: "), faults
    assert "not under this controller's command" in faults[3]
    assert fc.health.identified()[0].evidence == FaultEvidence.FOREIGN
    # the fault reaction ran: in the dive, the survivors can hold, so it goes on without thruster 3
    text = "\n".join(link.events)
    assert "thruster(s) [3] failed (3 unknown); the survivors can hold" in text, text[-2000:]
    assert fc.command is not None and fc.command.thrust[2] == 0.0  # the FC no longer drives it
