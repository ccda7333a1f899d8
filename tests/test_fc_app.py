"""The FlightController application: frames in, one pipeline step per tick, frames out."""

from __future__ import annotations

import threading
from itertools import count

import numpy as np
import pytest

from odin_fc.app import FcConfig, FlightController
from odin_fc.messages import CommandKind, Mode, OperatorCommand
from odin_fc.model import default_params
from odin_fc.plan import Plan, save_plan
from odin_fc.protocol.can.bus import open_bus
from odin_fc.protocol.can.codec import decode, encode, thruster_status_name

P = default_params()
_n = count()


def _plan() -> Plan:
    g = np.array([0, -0.75, 0, -0.75, 0, -0.75, 0, -0.75])
    return Plan(knot_times=np.array([0.0, 5.0]), knot_thrusts=np.vstack([g, g]), criterion="manual",
                x0=np.zeros(12), xT=np.zeros(12))


@pytest.fixture
def rig(tmp_path):
    """An FC on a local bus with a 'hardware' bus beside it; the plan file is loaded at start."""
    plan_file = save_plan(_plan(), tmp_path / "manual.json")
    spec = f"local:fc-app-{next(_n)}"
    hw = open_bus(spec)
    fc = FlightController(FcConfig(can=spec, state_dir=tmp_path / "state", plan_file=plan_file))
    yield fc, hw
    fc.close()
    hw.shutdown()


def _sensors(hw, depth: float, k: int) -> None:
    hw.send(encode("SENSOR_DEPTH", Pressure=P.pressure_at_depth(depth), Temperature=20.0, Counter=k))
    hw.send(encode("SENSOR_ATTITUDE", Roll=0.0, Pitch=0.0, Yaw=0.2, Counter=k))
    hw.send(encode("SENSOR_GYRO", P=0.0, Q=0.0, R=0.0, Counter=k))
    hw.send(encode("SENSOR_ACCEL", Ax=0.0, Ay=0.0, Az=-9.8, Counter=k))
    for i in range(1, 9):
        hw.send(encode(thruster_status_name(i), Thrust=0.0, Rpm=0, Current=0.25, Temperature=20.0,
                       FaultFlags=0, Counter=k))


def _commands(hw) -> list[dict]:
    out = []
    while (msg := hw.recv(0.0)) is not None:
        decoded = decode(msg)
        if decoded and decoded[0].startswith("THRUSTER_CMD_"):
            out.append(decoded[1])
    return out


def test_tick_reads_sensors_and_sends_eight_commands(rig):
    fc, hw = rig
    _sensors(hw, 0.3, 0)
    fc.step(0.0)
    assert fc.estimate is not None and fc.estimate.state[2] == pytest.approx(0.3, abs=1e-3)
    cmds = _commands(hw)
    assert len(cmds) == 8 and all(c["Arm"] == 0 for c in cmds)
    assert fc.cost.ticks == 1


def test_arm_and_start_through_submit_use_the_loaded_plan(rig):
    fc, hw = rig
    assert fc.plans.current() is not None
    for k in range(3):
        _sensors(hw, 0.3, k)
        fc.step(0.02 * k)
    assert fc.submit(OperatorCommand(0.05, CommandKind.ARM, "test")).accepted
    assert fc.submit(OperatorCommand(0.05, CommandKind.START_MISSION, "test")).accepted
    _commands(hw)
    for k in range(3, 53):
        _sensors(hw, 0.3, k)
        fc.step(0.02 * k)
    cmds = _commands(hw)[-8:]
    assert fc.executor.mode == Mode.DIVE
    assert all(c["Arm"] == 1 for c in cmds)
    # Diving: the vertical thrusters (2, 4, 6, 8) push down (negative thrust).
    assert sum(cmds[i]["Setpoint"] for i in (1, 3, 5, 7)) < -3.0
    tel = fc.telemetry()
    assert tel.status.mode == Mode.DIVE and tel.current == pytest.approx(2.0)
    assert tel.consumed_charge == pytest.approx(2.0 * 1.0, rel=0.05)  # 2 A for about 1 s armed
    assert tel.thrusters[0] is not None and len(tel.thrusters) == 8


def test_arm_refused_without_a_plan(tmp_path):
    spec = f"local:fc-app-{next(_n)}"
    fc = FlightController(FcConfig(can=spec))
    try:
        r = fc.submit(OperatorCommand(0.0, CommandKind.ARM, "test"))
        assert not r.accepted and "no valid plan" in r.reason
    finally:
        fc.close()


def test_free_running_loop_ticks_until_stopped(rig):
    fc, hw = rig
    stop = threading.Event()
    result: list[int] = []
    th = threading.Thread(target=lambda: result.append(fc.run_free(stop)))
    th.start()
    for _ in range(500):  # at most ~5 s
        if fc.cost.ticks >= 3:
            break
        stop.wait(0.01)
    stop.set()
    th.join(5)
    assert result and result[0] >= 3
    assert len(_commands(hw)) == 8 * result[0]


class BrokenLink:
    """A ground link whose socket is gone: every call raises."""

    def poll(self, now):
        raise OSError("network unreachable")

    def reply(self, command, result):
        raise OSError("network unreachable")

    def publish(self, telemetry):
        raise OSError("network unreachable")

    def ground_silence(self):
        raise OSError("network unreachable")

    def close(self):
        pass


def test_a_failing_ground_link_does_not_stop_the_control_loop(tmp_path):
    spec = f"local:fc-app-{next(_n)}"
    hw = open_bus(spec)
    fc = FlightController(FcConfig(can=spec), link=BrokenLink())
    try:
        for k in range(3):
            _sensors(hw, 0.5, k)
            fc.step(0.02 * k)
        assert fc.cost.ticks == 3 and fc.link_errors == 9  # poll, ground_silence, publish: each tick
        assert len(_commands(hw)) == 24  # the thrusters were still commanded every tick
    finally:
        fc.close()
        hw.shutdown()


def test_can_log_records_both_directions(tmp_path):
    import can

    spec = f"local:fc-app-{next(_n)}"
    hw = open_bus(spec)
    fc = FlightController(FcConfig(can=spec, log_dir=tmp_path / "logs"))
    try:
        _sensors(hw, 0.5, 0)
        hw.send(can.Message(arbitration_id=0x555, data=b"\x01", is_extended_id=False))  # not in the DBC
        fc.step(0.0)
        assert fc.unknown_frames == 1
    finally:
        fc.close()
        hw.shutdown()
    lines = (tmp_path / "logs" / "can.log").read_text().splitlines()
    received = [ln for ln in lines if ln.endswith(" R")]
    sent = [ln for ln in lines if ln.endswith(" T")]
    assert len(received) == 13  # 4 sensor + 8 ESC status + the unknown frame
    assert len(sent) == 17  # 8 commands + FC_STATUS (first tick: a change) this tick, 8 zero-thrust at close


def test_silent_depth_sensor_aborts_the_dive(rig):
    fc, hw = rig
    for k in range(3):
        _sensors(hw, 0.3, k)
        fc.step(0.02 * k)
    assert fc.submit(OperatorCommand(0.05, CommandKind.ARM, "test")).accepted
    assert fc.submit(OperatorCommand(0.05, CommandKind.START_MISSION, "test")).accepted
    for k in range(3, 150):  # the depth sensor dies at tick 3, everything else keeps going
        hw.send(encode("SENSOR_ATTITUDE", Roll=0.0, Pitch=0.0, Yaw=0.2, Counter=k))
        fc.step(0.02 * k)
    assert fc.executor.mode == Mode.ABORT and "no state estimate" in fc.executor.reason
    assert all(c["Arm"] == 0 for c in _commands(hw)[-8:])
