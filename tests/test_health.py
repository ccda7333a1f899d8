"""Thruster health monitor (odin_fc/health) against the simulator's own ESC model.

The rig replays the lockstep order of one control tick without a bus: fault update, status frames
of the ESCs (encoded and decoded through the CAN database, so quantisation is real), the FC side
(health update, command), the ESCs take the command and advance one period. Frame loss is applied
to both directions with a seeded generator. Latencies are in vehicle seconds, not wall time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

from odin_fc.health import FaultKind, HealthMonitor
from odin_fc.messages import ThrustCommand, ThrusterStatus
from odin_fc.model import default_params
from odin_fc.parameters import Parameters
from odin_fc.protocol.can import decode
from odin_fc.protocol.can.codec import thruster_of
from sim_bridge.esc import EscBank, EscConfig
from sim_bridge.faults import FaultInjector, FaultSpec

P = default_params()
PERIOD, SUB = 0.02, 4
ARM_AT = 0.0


def mission_like_command(t: float) -> np.ndarray:
    """Thrusts like a dive/playback: verticals carrying ~3 N plus slow manoeuvres, some steps."""
    verticals = -0.75 - 1.2 * math.sin(0.4 * t)
    horizontal = 2.0 * math.sin(0.25 * t) + (1.5 if int(t / 7.0) % 2 else -1.5)
    cmd = np.array([horizontal, verticals, -horizontal, verticals, horizontal, verticals, -horizontal,
                    verticals])
    return np.clip(cmd, P.thrust_min, P.thrust_max)


@dataclass
class Run:
    detections: dict[int, tuple[float, FaultKind, str]] = field(default_factory=dict)
    dropped: int = 0
    frames: int = 0
    monitor: HealthMonitor | None = None  # the monitor at the end of the run (its identifications)


def fly(seconds: float, faults: list[tuple[float, int, FaultSpec]] = (), drop: float = 0.0, seed: int = 0,
        command=mission_like_command, params: Parameters | None = None,
        lose_status: tuple[int, float, float] | None = None,
        foreign: dict[int, tuple[int, float]] | None = None, tell_monitor: bool = True) -> Run:
    """Fly the rig; ``lose_status`` = (thruster, t0, t1) loses that ESC's status frames in [t0, t1);
    ``foreign`` = {tick: (thruster, setpoint)}: another node's command reaches that ESC after ours
    in that tick (the monitor hears of it in the next one, if ``tell_monitor``)."""
    config = EscConfig()
    esc = EscBank(P, config, PERIOD, SUB)
    status_every = round(1.0 / (PERIOD * config.status_rate))
    inj = FaultInjector()
    for t, thruster, spec in faults:
        inj.schedule(t, thruster, spec)
    mon = HealthMonitor(params or Parameters(), P)
    rng = np.random.default_rng(seed)
    run = Run(monitor=mon)
    now_rx = 0.0  # the FC stamps frames with its previous tick time, as odin_fc.app does
    heard: tuple[int, float] | None = None
    for k in range(round(seconds / PERIOD)):
        t = k * PERIOD
        fa = inj.update(t)
        if heard is not None and tell_monitor:
            mon.observe_foreign(heard[0], heard[1], True, now_rx)
        heard = None
        if k % status_every == 0:
            for frame in esc.status_frames(t, fa):
                run.frames += 1
                if drop and rng.random() < drop:
                    run.dropped += 1
                    continue
                name, sig = decode(frame)
                if lose_status and thruster_of(name) == lose_status[0] and \
                        lose_status[1] <= t < lose_status[2]:
                    run.dropped += 1
                    continue
                mon.observe_status(ThrusterStatus(now_rx, thruster_of(name), sig["Thrust"], sig["Rpm"],
                                                  sig["Current"], sig["Temperature"],
                                                  int(sig["FaultFlags"]), int(sig["Counter"])))
        armed = t >= ARM_AT
        for h in mon.update(t, armed):
            if not h.healthy and h.thruster not in run.detections:
                run.detections[h.thruster] = (h.detected_at, h.kind, h.reason)
        thrust = command(t) if armed else np.zeros(8)
        for i in run.detections:  # the allocator leaves a failed thruster at zero
            thrust[i - 1] = 0.0
        cmd = ThrustCommand(t, thrust, armed)
        for i in range(8):
            if drop and rng.random() < drop:
                continue
            esc.command(i, float(thrust[i]), int(armed), k & 0xFF, t)
        mon.observe_command(cmd)
        if foreign and k in foreign:
            heard = foreign[k]
            esc.command(heard[0] - 1, heard[1], 1, (k + 128) & 0xFF, t)
        esc.advance(t, fa)
        now_rx = t
    return run


def test_another_nodes_command_is_expected_output_not_a_failure():
    """Foreign commands (full thrust, the other way) on thrusters 2 and 5, each obeyed for a tick:
    told about them, the monitor widens its envelope; not told, it declares healthy ESCs failed."""
    ticks = {300: (2, float(P.thrust_max[1])), 420: (5, float(P.thrust_min[4])),
             421: (5, float(P.thrust_min[4])), 600: (2, float(P.thrust_min[1]))}
    assert fly(16.0, foreign=ticks).detections == {}
    blind = fly(16.0, foreign=ticks, tell_monitor=False)
    assert set(blind.detections) == {2, 5}, blind.detections
    assert {kind for _, kind, _ in blind.detections.values()} == {FaultKind.THRUST}


def test_a_thruster_another_node_keeps_commanding_is_declared_foreign():
    every_tick = {k: (6, 1.0) for k in range(400, 420)}  # 10 within 0.2 s: HLTH_FOREIGN_N
    run = fly(16.0, foreign=every_tick)
    assert set(run.detections) == {6}
    when, kind, reason = run.detections[6]
    assert kind == FaultKind.FOREIGN and "another node" in reason
    assert when == pytest.approx(409 * PERIOD)  # the 10th, heard a tick after it was sent


FAULT_AT = 12.0  # during a manoeuvre: every thruster is asked > 0.5 N then


def latency(run: Run, thruster: int) -> float:
    assert thruster in run.detections, f"thruster {thruster} not detected: {run.detections}"
    return run.detections[thruster][0] - FAULT_AT


@pytest.mark.parametrize("thruster", [1, 6])
def test_dead_thruster_is_detected_within_200_ms(thruster):
    run = fly(16.0, [(FAULT_AT, thruster, FaultSpec.dead())])
    assert set(run.detections) == {thruster}
    assert 0.0 < latency(run, thruster) <= 0.2


def test_silent_esc_is_detected_within_200_ms():
    run = fly(16.0, [(FAULT_AT, 3, FaultSpec.silent())])
    assert set(run.detections) == {3}
    assert run.detections[3][1] == FaultKind.SILENT
    assert 0.0 < latency(run, 3) <= 0.2


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_dead_and_silent_latency_with_5_percent_frame_loss(seed):
    run = fly(16.0, [(FAULT_AT, 2, FaultSpec.dead()), (FAULT_AT, 7, FaultSpec.silent())], drop=0.05,
              seed=seed)
    assert set(run.detections) == {2, 7}
    assert latency(run, 7) <= 0.2
    # A lost status frame costs one status period (20 ms): at most one lost in the streak here.
    assert latency(run, 2) <= 0.2 + 0.02


def test_status_rate_and_silence_threshold_tolerate_six_lost_frames_in_a_row():
    """50 Hz status and HLTH_SILENT_S = 0.15 s: six consecutive lost frames of one ESC (p⁶ at 5 %
    loss) are not a failure; the false-silence rate is then ≈ p⁷ · 400 frames/s (docs/fault-recovery.md)."""
    assert EscConfig().status_rate == 50.0
    period = 1.0 / EscConfig().status_rate
    six = fly(8.0, lose_status=(4, 5.0, 5.0 + 6 * period - 1e-9))
    assert six.dropped == 6
    assert six.detections == {}
    nine = fly(8.0, lose_status=(4, 5.0, 5.0 + 9 * period - 1e-9))
    assert set(nine.detections) == {4}
    assert nine.detections[4][1] == FaultKind.SILENT


def test_stuck_and_weak_thrusters_are_detected_with_their_kind():
    run = fly(20.0, [(FAULT_AT, 4, FaultSpec.stuck(2.5)), (FAULT_AT, 5, FaultSpec.weak(0.5))])
    assert set(run.detections) == {4, 5}
    assert latency(run, 4) <= 0.2  # stuck far from the command: thrust off at once
    assert latency(run, 5) <= 1.0  # weak: seen once the command is large enough
    assert run.detections[5][1] in (FaultKind.THRUST, FaultKind.ESC_FLAGS, FaultKind.CURRENT)


def junction_command(t: float) -> np.ndarray:
    """Hold, then from FAULT_AT a 1.2 s linear junction of thruster 2 from −1 N to −4 N (an STPP switch)."""
    cmd = np.array([0.0, -1.0, 0.0, -0.75, 0.0, -0.75, 0.0, -0.5])
    cmd[1] = -1.0 - 3.0 * min(max((t - FAULT_AT) / 1.2, 0.0), 1.0)
    return cmd


def test_output_frozen_at_its_value_during_a_junction_is_detected():
    # The ESC output freezes where it is (at the value commanded then) while the command ramps.
    run = fly(16.0, [(FAULT_AT, 2, FaultSpec.stuck(-1.0))], command=junction_command)
    assert set(run.detections) == {2}
    assert run.detections[2][1] in (FaultKind.STUCK, FaultKind.THRUST, FaultKind.ESC_FLAGS)
    assert latency(run, 2) <= 0.5


def test_stuck_rule_alone_catches_a_flat_output():
    params = Parameters()
    for name, value in (("HLTH_THR_ABS", 20.0), ("HLTH_CUR_ABS", 20.0), ("HLTH_FLAG_N", 100)):
        params.set(name, value)  # switch the other rules off: only the flat-output rule remains
    run = fly(16.0, [(FAULT_AT, 2, FaultSpec.stuck(-1.0))], params=params, command=junction_command)
    assert run.detections[2][1] == FaultKind.STUCK and "stuck" in run.detections[2][2]
    assert latency(run, 2) <= 0.3
    healthy = fly(16.0, params=params, command=junction_command)
    assert healthy.detections == {}


def test_phantom_thrust_is_invisible_in_the_esc_status():
    run = fly(30.0, [(5.0, 6, FaultSpec.phantom(0.7, 0.4))])
    assert run.detections == {}


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_no_false_alarm_in_a_mission_length_run_with_5_percent_frame_loss(seed):
    run = fly(120.0, drop=0.05, seed=seed)
    assert run.dropped > 0.03 * run.frames  # the loss really happened
    assert run.detections == {}


def test_no_check_while_disarmed_and_reset_at_disarm():
    def command(t: float) -> np.ndarray:
        return mission_like_command(t)

    mon_params = Parameters()
    run = fly(5.0, [(0.0, 1, FaultSpec.dead())], params=mon_params, command=command)
    assert 1 in run.detections  # armed from t = 0, past the grace time
    global ARM_AT
    ARM_AT, old = 1e9, ARM_AT  # never armed
    try:
        run = fly(5.0, [(0.0, 1, FaultSpec.dead()), (0.0, 2, FaultSpec.silent())])
        assert run.detections == {}
    finally:
        ARM_AT = old


def jumpy_hold_command(t: float) -> np.ndarray:
    """A closed-loop hold's commands at their worst: the allocator switching between solutions, a
    different set of thrusts every tick (steps up to ~3 N), around the buoyancy hold."""
    k = round(t / PERIOD)
    rng = np.random.default_rng(k)
    cmd = np.array([0.0, -0.75, 0.0, -0.75, 0.0, -0.75, 0.0, -0.75]) + rng.uniform(-1.5, 1.5, 8)
    return np.clip(cmd, P.thrust_min, P.thrust_max)


def test_a_lost_command_during_a_jumpy_hold_is_not_a_thrust_mismatch():
    # A lost THRUSTER_CMD leaves the ESC on the previous setpoint for a tick: the monitor accepts a
    # frame between the lag model of the command and of the previous one (FAULT_HOLD false alarm).
    for seed in range(8):
        run = fly(30.0, drop=0.05, seed=seed, command=jumpy_hold_command)
        assert run.detections == {}, (seed, run.detections)


def test_the_lost_command_tolerance_is_what_prevents_those_alarms(monkeypatch):
    # Without the envelope (collapsed onto the nominal lag output), the same runs raise alarms.
    original = HealthMonitor._propagate

    def without_envelope(self, now):
        original(self, now)
        self._env_lo[:] = self._expected
        self._env_hi[:] = self._expected

    monkeypatch.setattr(HealthMonitor, "_propagate", without_envelope)
    alarms = sum(bool(fly(30.0, drop=0.05, seed=seed, command=jumpy_hold_command).detections)
                 for seed in range(8))
    assert alarms > 0
