"""The lockstep loop: determinism, the water surface, ESC timeout on the bus, the run folder."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from test_sim_fcstub import ScriptedFC, hold, run_with_stub

from odin_fc.model import default_params
from odin_fc.protocol.can import DBC_PATH, EscFault
from sim_bridge.clock import SimClock
from sim_bridge.faults import parse_fault
from sim_bridge.launcher import LaunchConfig, SitlVehicle, run_sitl
from sim_bridge.simulator import SimConfig, SimError, Simulator
from sim_bridge.truth import load_truth

P = default_params()
DIVE = np.array([0.5, -3.0, -0.5, -3.0, 0.5, -3.0, -0.5, -3.0])  # down plus a little yaw


def test_same_seed_same_truth_bit_for_bit():
    a, _ = run_with_stub(hold(DIVE), duration=3.0, seed=7)
    b, _ = run_with_stub(hold(DIVE), duration=3.0, seed=7)
    for key, value in a.truth.arrays().items():
        assert np.array_equal(value, b.truth.arrays()[key]), key
    assert a.summary["final_state"] == b.summary["final_state"]


def test_seed_changes_sensor_noise_not_physics():
    a, fa = run_with_stub(hold(DIVE), duration=1.0, seed=1)
    b, fb = run_with_stub(hold(DIVE), duration=1.0, seed=2)
    assert np.array_equal(a.truth.state, b.truth.state)  # the stub ignores the sensors
    gyro_a = [s["P"] for _, n, s in fa.received if n == "SENSOR_GYRO"]
    gyro_b = [s["P"] for _, n, s in fb.received if n == "SENSOR_GYRO"]
    # 100 Hz from t = 0; the samples of the last period would go out with a tick that never comes.
    assert len(gyro_a) == len(gyro_b) == 1 + 2 * 49
    assert gyro_a != gyro_b


def test_vehicle_floats_at_the_surface_without_thrust():
    result, _ = run_with_stub(hold(np.zeros(8), armed=False), duration=3.0)
    z = result.truth.state[:, 2]
    assert z.min() == 0.0 and z.max() == 0.0  # buoyant: pinned at the boundary, never above
    assert result.truth.consumption() == 0.0


def test_vehicle_dives_with_down_thrust_and_rises_back_when_it_stops():
    def script(t):
        return (DIVE, True) if t < 3.0 else (np.zeros(8), False)

    result, _ = run_with_stub(script, duration=40.0)
    z = result.truth.state[:, 2]
    t = result.truth.time
    w = result.truth.state[:, 8]
    assert z[t <= 3.0].max() > 0.15
    assert z.max() > z[t <= 3.0].max()  # 197 kg with added mass: it coasts on after the thrust stops
    assert (w[(t > 20.0) & (z > 0.05)] < 0).all()  # then rises (z down) by buoyancy alone
    assert z[-1] == 0.0 and w[-1] >= 0.0  # and stops at the surface


def test_depth_frames_measure_true_depth():
    result, fc = run_with_stub(hold(DIVE), duration=3.0, seed=3)
    depth = [(t, P.depth_from_pressure(s["Pressure"])) for t, n, s in fc.received if n == "SENSOR_DEPTH"]
    assert len(depth) == 75  # 25 Hz: t = 0, 0.04, ..., 2.96
    truth_t, truth_z = result.truth.time, result.truth.state[:, 2]
    err = [d - np.interp(t, truth_t, truth_z) for t, d in depth if t > 0.5]
    assert abs(np.mean(err)) < 0.002 and np.std(err) < 0.005  # 20 Pa noise = 2 mm


def test_accelerometer_reads_minus_g_floating():
    _, fc = run_with_stub(hold(np.zeros(8), armed=False), duration=1.0)
    az = [s["Az"] for t, n, s in fc.received if n == "SENSOR_ACCEL" and t > 0.5]
    assert np.mean(az) == pytest.approx(-P.gravity, abs=0.05)


def test_esc_timeout_when_commands_stop():
    # The FC keeps answering FC_SYNC but stops sending THRUSTER_CMD at t = 1 s.
    result, fc = run_with_stub(hold(DIVE), duration=2.0, send_commands=lambda t: t < 1.0)
    truth = result.truth.arrays()
    t = truth["time"]
    assert np.abs(truth["thrust"][(t > 0.8) & (t <= 1.0), 1]).min() > 2.5
    # Within the 200 ms timeout the ESC holds, then drives to zero.
    assert truth["armed"][(t > 1.0) & (t <= 1.18)].all()
    assert not truth["armed"][t > 1.25].any()
    assert np.abs(truth["thrust"][t > 1.9]).max() < 0.05
    late = [s for tt, s in fc.status(2) if tt > 1.3]
    assert late and all(s["FaultFlags"] & EscFault.CMD_TIMEOUT for s in late)


def test_repeated_counter_is_treated_as_stale():
    result, fc = run_with_stub(hold(DIVE), duration=1.0, repeat_counter=True)
    # Only the first command of each ESC is taken; the rest repeat its counter and are ignored,
    # so the ESCs time out after 200 ms.
    assert result.summary["stale_commands"] == 8 * (result.summary["ticks"] - 1)
    late = [s for t, s in fc.status(1) if t > 0.4]
    both = EscFault.STALE_COUNTER | EscFault.CMD_TIMEOUT
    assert all(s["FaultFlags"] & both == both for s in late)


def test_missing_fc_is_reported():
    from odin_fc.protocol.can import open_bus

    bus = open_bus("local:no-fc")
    try:
        sim = Simulator(SimConfig(duration=1.0, sync_timeout=0.3), bus)
        with pytest.raises(SimError, match="FC_SYNC"):
            sim.run()
    finally:
        bus.shutdown()


def test_clock_uses_integer_microseconds():
    clock = SimClock(0.02)
    assert clock.time(3_600 * 50) == 3600.0
    with pytest.raises(ValueError, match="microseconds"):
        SimClock(1e-7)


def test_launcher_writes_the_run_folder(tmp_path, monkeypatch):
    out = tmp_path / "run"

    def factory(bus):
        return ScriptedFC(bus, hold(DIVE))

    config = LaunchConfig(sim=SimConfig(duration=1.0, seed=5), can="local:launch-test", fc="thread",
                          out=out, faults=[parse_fault("2:dead@0.5")])
    summary = run_sitl(config, fc_factory=factory)
    assert (out / "can.log").exists() and (out / "truth.npz").exists() and (out / "truth.csv").exists()
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["ticks"] == summary["ticks"] == 50
    assert on_disk["faults"] == ["2:dead@0.5"] and on_disk["seed"] == 5
    truth = load_truth(out / "truth.npz")
    assert truth["state"].shape == (51, 12)
    assert (truth["fault"][truth["time"] > 0.5, 1] == 1).all()
    header = (out / "truth.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["time", "x", "y", "z"] and "thrust8" in header
    # cantools reads the candump log
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    decoded = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DBC_PATH)],
                             input=(out / "can.log").read_text(), capture_output=True, text=True,
                             timeout=120, check=True).stdout
    assert decoded.count("SITL_SYNC(") == 50 and decoded.count("FC_SYNC(") == 50
    assert decoded.count("THRUSTER_CMD_3(") == 50 and "THRUSTER_STATUS_8(" in decoded


def test_background_vehicle_can_be_stopped():
    def factory(bus):
        return ScriptedFC(bus, hold(np.zeros(8)))

    vehicle = SitlVehicle(LaunchConfig(sim=SimConfig(duration=None, speedup=5.0), can="local:bg"),
                          fc_factory=factory).start()
    import time

    time.sleep(0.5)
    vehicle.stop()
    summary = vehicle.wait(10)
    assert summary["stopped_early"] and 0 < summary["ticks"] < 10_000


def test_free_running_mode_takes_commands_as_they_come():
    # lockstep=False: the simulator does not wait for FC_SYNC; paced so the FC thread keeps up.
    result, _ = run_with_stub(hold(DIVE), duration=1.0, lockstep=False, speedup=4.0)
    assert result.summary["commands_received"] > 8 * 10
    t = result.truth.time
    assert np.abs(result.truth.thrust[t > 0.8, 1]).max() > 1.0


def test_other_traffic_does_not_hide_a_silent_fc():
    import threading
    import time

    from odin_fc.protocol.can import encode, open_bus

    spec = "local:chatty"
    bus, chatty = open_bus(spec), open_bus(spec)
    stop = threading.Event()

    def chatter():
        while not stop.is_set():
            chatty.send(encode("SENSOR_GYRO", P=0, Q=0, R=0, Counter=0))
            time.sleep(0.001)

    thread = threading.Thread(target=chatter, daemon=True)
    thread.start()
    try:
        sim = Simulator(SimConfig(duration=1.0, sync_timeout=0.3), bus)
        with pytest.raises(SimError, match=r"no FC_SYNC\(Tick=0\) within 0.3 s"):
            sim.run()
    finally:
        stop.set()
        thread.join(2)
        bus.shutdown()
        chatty.shutdown()


def _diving_real_fc():
    """The real flight controller with a stored one-knot plan, armed and started: it dives closed loop."""
    from odin_fc.app import FcConfig, FlightController
    from odin_fc.link.plan_store import PlanStore
    from odin_fc.messages import CommandKind, OperatorCommand
    from odin_fc.plan import Plan

    hold = np.array([0, -0.75, 0, -0.75, 0, -0.75, 0, -0.75])
    plan = Plan(knot_times=np.array([0.0, 4.0]), knot_thrusts=np.vstack([hold, hold]), criterion="manual",
                x0=np.zeros(12), xT=np.zeros(12))

    class Operator:
        """A ground link that arms at 0.2 s and starts the mission at 0.4 s (vehicle time)."""

        def __init__(self) -> None:
            self.script = [(0.2, CommandKind.ARM), (0.4, CommandKind.START_MISSION)]
            self.refused: list[str] = []

        def poll(self, now):
            due = [k for t, k in self.script if t <= now]
            self.script = [(t, k) for t, k in self.script if t > now]
            return [OperatorCommand(now, k, "test") for k in due]

        def reply(self, command, result):
            if not result.accepted:
                self.refused.append(result.reason)

        def publish(self, telemetry):
            pass

        def ground_silence(self):
            return None  # scripted: no link-loss failsafe

        def close(self):
            pass

    def factory(bus):
        store = PlanStore()
        store.replace(plan)
        return FlightController(FcConfig(), bus=bus, link=Operator(), plans=store)

    return factory


def test_real_flight_controller_runs_bit_for_bit_reproducibly(tmp_path):
    runs = []
    for n in range(2):
        spec = f"local:real-fc-{n}"
        out = tmp_path / f"run{n}"
        config = LaunchConfig(sim=SimConfig(duration=2.0, seed=11), can=spec, out=out,
                              faults=[parse_fault("5:phantom=0.7,0.2@0.5")], log_epoch=1.8e9)
        summary = run_sitl(config, fc_factory=_diving_real_fc())
        runs.append((load_truth(out / "truth.npz"), (out / "can.log").read_bytes(), summary))
    (ta, la, sa), (tb, lb, sb) = runs
    assert sa["final_state"] == sb["final_state"]
    assert sa["commands_received"] == 8 * 100
    assert ta["armed"].any() and np.abs(ta["setpoint"]).max() > 0.5  # it really drives the thrusters
    assert ta["state"][:, 2].max() > 0.0  # and leaves the surface
    for key in ta:
        assert np.array_equal(ta[key], tb[key]), key
    assert la == lb  # even the candump log, stamped with the (given) epoch + the vehicle clock


def test_external_fc_that_joins_late_gets_tick_zero_again(tmp_path):
    import time

    spec = "local:late-fc"
    config = LaunchConfig(sim=SimConfig(duration=0.5), can=spec, fc="none", out=tmp_path)
    vehicle = SitlVehicle(config).start()
    time.sleep(1.2)  # the simulator has sent tick 0 already, to nobody
    fc = ScriptedFC(spec, hold(DIVE))
    thread, stop = fc.start()
    try:
        summary = vehicle.wait(30)
    finally:
        stop.set()
        thread.join(5)
    assert summary["ticks"] == 25 and summary["startup_s"] > 1.0
    assert summary["commands_received"] >= 8 * 25
    assert fc.ticks >= 25  # it answered every tick (tick 0 possibly more than once)


def test_inline_and_threaded_flight_controller_fly_the_same_run(tmp_path):
    """fc="inline" only schedules the FC differently (in the simulator's thread): same frames, same run."""
    runs = {}
    for mode in ("inline", "thread"):
        out = tmp_path / mode
        config = LaunchConfig(sim=SimConfig(duration=2.0, seed=11), can=f"local:mode-{mode}", fc=mode,
                              out=out, faults=[parse_fault("5:phantom=0.7,0.2@0.5")], log_epoch=1.7e9)
        summary = run_sitl(config, fc_factory=_diving_real_fc())
        runs[mode] = (load_truth(out / "truth.npz"), (out / "can.log").read_bytes(), summary)
    (ta, la, sa), (tb, lb, sb) = runs["inline"], runs["thread"]
    assert sa["commands_received"] == sb["commands_received"] == 8 * 100
    assert ta["state"][:, 2].max() > 0.0 and np.abs(ta["setpoint"]).max() > 0.5  # a real, driven run
    for key in ta:
        assert np.array_equal(ta[key], tb[key]), key
    assert la == lb


def test_inline_fc_on_a_bus_that_is_not_in_process_gets_a_thread():
    assert LaunchConfig(can="socketcan:vcan0", fc="inline").fc == "thread"
    assert LaunchConfig(can="local:x").fc == "inline"  # the default
