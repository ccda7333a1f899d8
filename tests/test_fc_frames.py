"""Hostile frames at the flight controller: SITL_SYNC with a wrong tick, frozen ESCs, random traffic."""

from __future__ import annotations

import threading
from itertools import count

import can
import numpy as np
import pytest
from test_fc_app import P, _plan

from odin_fc.app import FcConfig, FlightController
from odin_fc.health import FaultKind
from odin_fc.messages import CommandKind, OperatorCommand
from odin_fc.protocol.can.bus import open_bus
from odin_fc.protocol.can.codec import FC_SYNC_ID, decode, encode, load_database, thruster_status_name

_n = count()


@pytest.fixture
def rig(tmp_path):
    """An FC on a local bus with a 'hardware' bus beside it, a plan in its store."""
    from odin_fc.plan import save_plan

    plan_file = save_plan(_plan(), tmp_path / "manual.json")
    spec = f"local:fc-frames-{next(_n)}"
    hw = open_bus(spec)
    fc = FlightController(FcConfig(can=spec, plan_file=plan_file))
    yield fc, hw
    fc.close()
    hw.shutdown()


# --- lockstep -------------------------------------------------------------------------------------


def _answers(hw: can.BusABC, wait: float) -> tuple[list[int], int]:
    """(FC_SYNC ticks, THRUSTER_CMD count) heard within ``wait`` s after the last frame."""
    ticks, cmds = [], 0
    while (msg := hw.recv(wait)) is not None:
        if msg.arbitration_id == FC_SYNC_ID:
            ticks.append(int(decode(msg)[1]["Tick"]))
            break
        cmds += int(0x101 <= msg.arbitration_id <= 0x108)  # not FC_STATUS, sent at changes and 1 Hz
    return ticks, cmds


def test_lockstep_accepts_tick_zero_then_only_the_next_tick(rig):
    fc, hw = rig
    stop = threading.Event()
    thread = threading.Thread(target=fc.run_lockstep, args=(stop, 10.0), daemon=True)
    thread.start()
    try:
        def sync(tick: int, period: int = 20_000, wait: float = 2.0) -> tuple[list[int], int]:
            hw.send(encode("SITL_SYNC", Tick=tick, PeriodUs=period))
            return _answers(hw, wait)

        assert sync(572, wait=0.3) == ([], 0)  # no tick before tick 0
        assert sync(0) == ([0], 8)  # tick 0: a step, eight commands, FC_SYNC(0)
        assert sync(0) == ([0], 0)  # the simulator repeating tick 0: answered, not stepped again
        assert sync(1, period=30_000, wait=0.3) == ([], 0)  # another period than tick 0's
        assert sync(1, period=4_000_000_000, wait=0.3) == ([], 0)  # an absurd period
        assert sync(1) == ([1], 8)
        assert sync(3_000_000_000, wait=0.3) == ([], 0)  # a random tick
        assert sync(1_000, wait=0.3) == ([], 0)
        assert sync(2) == ([2], 8)
        assert fc.now == pytest.approx(0.04) and fc.cost.ticks == 3
        assert fc.frame_errors["sync"] == 5 and fc.sync_repeats == 1
        events = [e.text for e in fc.telemetry().events]
        assert "CAN: 1 frame(s) refused as sync (latest: SITL_SYNC refused: tick 572 before tick 0)" in events
    finally:
        stop.set()
        thread.join(5)


def test_lockstep_startup_in_process_mode_still_works(tmp_path):
    """The simulator as a separate FC process sees it: --fc process, a short run to its end."""
    from sim_bridge.launcher import LaunchConfig, SitlVehicle
    from sim_bridge.simulator import SimConfig

    config = LaunchConfig(sim=SimConfig(duration=1.0), can=f"virtual:fc-frames-proc-{next(_n)}",
                          fc="process", out=tmp_path)
    summary = SitlVehicle(config).run()
    assert summary["ticks"] == 50 and summary["commands_received"] >= 8 * 50


# --- a frozen ESC ---------------------------------------------------------------------------------


def _tick(fc: FlightController, hw: can.BusABC, k: int, frozen: int | None, freeze_at: int) -> None:
    hw.send(encode("SENSOR_DEPTH", Pressure=P.pressure_at_depth(0.3), Temperature=20.0, Counter=k))
    hw.send(encode("SENSOR_ATTITUDE", Roll=0.0, Pitch=0.0, Yaw=0.2, Counter=k))
    hw.send(encode("SENSOR_GYRO", P=0.0, Q=0.0, R=0.0, Counter=k))
    for i in range(1, 9):
        counter = min(k, freeze_at) if i == frozen else k  # the frozen ESC replays one frame
        hw.send(encode(thruster_status_name(i), Thrust=0.0, Rpm=0, Current=0.0, Temperature=20.0,
                       FaultFlags=0, Counter=counter))
    fc.step(0.02 * k)
    while hw.recv(0.0) is not None:  # the FC's commands
        pass


@pytest.mark.parametrize("frozen", [None, 4])
def test_an_esc_repeating_one_status_frame_goes_silent_after_hlth_silent_s(rig, frozen):
    fc, hw = rig
    freeze_at = 100  # 2 s: armed at 0.1 s, past the 1 s grace
    for k in range(5):
        _tick(fc, hw, k, frozen, freeze_at)
    assert fc.submit(OperatorCommand(0.1, CommandKind.ARM, "test")).accepted
    detected = None
    for k in range(5, 140):
        _tick(fc, hw, k, frozen, freeze_at)
        if detected is None and fc.health.faults():
            detected = 0.02 * k
    if frozen is None:  # the control case: the same script with a live ESC 4 raises nothing
        assert detected is None and fc.driver.stale_status == [0] * 8
        return
    assert fc.driver.stale_status[3] == 140 - 1 - freeze_at
    assert fc.frame_errors["status-stale"] == fc.driver.stale_status[3]
    assert list(fc.health.faults()) == [4]
    silent_s = fc.params.get("HLTH_SILENT_S")
    # The last fresh frame was read at the tick before freeze_at (frames carry the time they are read).
    assert detected is not None and silent_s < detected - 0.02 * (freeze_at - 1) <= silent_s + 0.041
    health = fc.health.health[3]
    assert health.kind is FaultKind.SILENT and "frozen ESC" in health.reason, health.reason


# --- random traffic -------------------------------------------------------------------------------


def test_random_frames_of_every_kind_never_raise_inside_the_fc(rig):
    """Every DBC id and others, random data and DLC, extended, remote and error frames, between
    ticks: nothing is swallowed as an internal error, and the estimate stays finite."""
    fc, hw = rig
    rng = np.random.default_rng(21)
    ids = [m.frame_id for m in load_database().messages]
    for k in range(300):
        for _ in range(6):
            fid = int(rng.choice(ids)) if rng.random() < 0.8 else int(rng.integers(0, 0x800))
            data = rng.integers(0, 256, int(rng.integers(0, 9)), dtype=np.uint8).tobytes()
            kind = rng.random()
            fc.handle_frame(can.Message(arbitration_id=fid, data=data, is_extended_id=kind < 0.05,
                                        is_remote_frame=0.05 <= kind < 0.1,
                                        is_error_frame=0.1 <= kind < 0.15))
        _tick(fc, hw, k, None, 10_000)
    assert fc.frame_errors.get("error", 0) == 0, fc.frame_errors
    assert fc.frame_errors["malformed"] > 100 and fc.unknown_frames > 10
    assert fc.estimate is not None and np.all(np.isfinite(fc.estimate.state))


# --- reports --------------------------------------------------------------------------------------


def test_sys_status_health_bit_is_cleared_for_a_refused_sensor():
    from odin_fc.ground_link import VehicleTelemetry
    from odin_fc.link.telemetry import LinkCounters, TelemetryStreamer
    from odin_fc.messages import ExecutorStatus, Mode, SensorFault, SensorSample, SensorStatus
    from odin_fc.protocol.mavlink import dialect

    d = dialect()
    sent = []

    class Mav:
        def __getattr__(self, name):
            return lambda *a, **k: sent.append((name, a))

    streamer = TelemetryStreamer(Mav(), d, LinkCounters(), lambda: None, {"SYS_STATUS": 2.0})
    reading = SensorSample(1.0, depth=1.0, pressure=1.1e5, gyro=np.zeros(3), accel=np.zeros(3),
                           attitude=np.zeros(3))
    bits = {"depth": d.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE, "gyro": d.MAV_SYS_STATUS_SENSOR_3D_GYRO,
            "accel": d.MAV_SYS_STATUS_SENSOR_3D_ACCEL, "attitude": d.MAV_SYS_STATUS_AHRS}
    # Refused, silent (no accepted reading: frames stopped) and not reported at all: not healthy.
    cases = [(None, None)] + [(n, f) for n in bits for f in (SensorFault.RANGE, SensorFault.SILENT, None)]
    for bad, fault in cases:
        health = tuple(SensorStatus(n) if n != bad else SensorStatus(n, False, fault, "refused", 3, 0.5)
                       for n in bits if not (n == bad and fault is None))
        tel = VehicleTelemetry(time=1.0, status=ExecutorStatus(1.0, Mode.DIVE, None, 0.0), estimate=None,
                               sensors=reading, command=None, thrusters=(None,) * 8, consumed_charge=0.0,
                               current=0.0, sensor_health=health)
        sent.clear()
        streamer._send_sys_status(tel)
        (args,) = [a for name, a in sent if name == "sys_status_send"]
        present, healthy = args[0], args[2]
        for name, bit in bits.items():
            assert present & bit
            assert bool(healthy & bit) == (name != bad), (bad, name)


def test_driver_drops_stale_and_implausible_status_frames():
    from odin_fc.driver import ThrusterDriver
    from odin_fc.parameters import Parameters

    drv = ThrusterDriver(Parameters(), P)

    def status(counter: int, thrust: float = -1.0) -> str:
        frame = {"Thrust": thrust, "Rpm": -700, "Current": 0.44, "Temperature": 20.0, "FaultFlags": 0,
                 "Counter": counter}
        assert drv.handle("THRUSTER_STATUS_3", frame, 0.0)
        return drv.verdict

    assert status(7) == "fresh" and drv.status[2].thrust == -1.0
    assert status(7) == "stale"  # the same counter again: a frozen ESC
    assert status(8, thrust=-30.0) == "implausible"  # thruster 3 cannot push beyond -18.56 - 2 N
    assert status(8, thrust=9.5) == "implausible"  # nor pull beyond 7.16 + 2 N
    assert status(8) == "fresh"  # the implausible frames' counter 8 was not kept
    assert drv.status[2].counter == 8 and drv.stale_status[2] == 1 and drv.rejected_status[2] == 2
