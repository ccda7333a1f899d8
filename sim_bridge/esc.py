"""The eight simulated ESCs: command frames in, thrust out, status frames back (docs/can-protocol.md).

Each ESC, like a real one:

- takes ``THRUSTER_CMD_i`` frames; a frame that repeats the previous Counter is stale and ignored;
- clamps the setpoint to its Table II bounds and follows it through a first-order lag;
- goes to zero thrust (through the same lag) when Arm drops or when no valid command came for
  longer than the timeout (200 ms by default); the timeout is checked at control-tick boundaries;
- draws current per the paper's current law (the coefficients of ``vehicle.json``);
- reports ``THRUSTER_STATUS_i`` (thrust estimate, rpm, current, board temperature, fault flags).

The bank holds the eight ESCs in per-thruster lists indexed 0..7 (it runs every control tick,
so it avoids per-call numpy overhead); thruster *numbers* (1..8) appear only in frame names.
Within a period the lagged output is a closed form (exponential), so the substep thrusts and the
period means are computed without stepping.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can
import numpy as np

from odin_fc.model.params import N_THRUSTERS, FloatArray, VehicleParams
from odin_fc.protocol.can.codec import EscFault, encode, thruster_status_name
from sim_bridge.faults import FaultArrays

_STATUS_NAMES = tuple(thruster_status_name(i) for i in range(1, N_THRUSTERS + 1))
# Plain ints: IntFlag arithmetic is slow in a per-tick loop.
_OVERCURRENT, _OVERTEMP, _CMD_TIMEOUT, _DISARMED = (int(EscFault.OVERCURRENT), int(EscFault.OVERTEMP),
                                                     int(EscFault.CMD_TIMEOUT), int(EscFault.DISARMED))
_MISMATCH, _STALE, _CLAMPED = int(EscFault.MISMATCH), int(EscFault.STALE_COUNTER), int(EscFault.CLAMPED)


@dataclass(frozen=True)
class EscConfig:
    """ESC behaviour; defaults as documented in docs/can-protocol.md."""

    time_constant: float = 0.1  # s, first-order lag from setpoint to thrust
    timeout: float = 0.2  # s without a valid command -> zero thrust
    status_rate: float = 25.0  # Hz, status frames per ESC (>= 20 Hz)
    rpm_per_sqrt_newton: float = 700.0  # nominal rpm = k·sign(γ)·sqrt(|γ|)
    mismatch_abs: float = 0.25  # N
    mismatch_rel: float = 0.10  # fraction of the expected thrust
    overcurrent_limit: float = 9.5  # A
    overtemp_limit: float = 80.0  # °C
    temp_rise_per_amp: float = 0.5  # °C per A above the water temperature, at equilibrium
    temp_time_constant: float = 30.0  # s

    def __post_init__(self) -> None:
        for name in ("time_constant", "timeout", "status_rate", "temp_time_constant"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"ESC config: {name} must be > 0, got {value}")


class EscBank:
    """Eight ESCs on one bus, stepped once per control period of ``substeps`` RK4 substeps.

    Per-thruster state is kept in Python lists: the loop over 8 thrusters × a few substeps is
    cheaper in plain floats than numpy's per-call cost on 8-element arrays (it runs every tick).
    """

    def __init__(
        self,
        params: VehicleParams,
        config: EscConfig,
        period: float,
        substeps: int,
        water_temperature: float = 20.0,
    ) -> None:
        self.params = params
        self.config = config
        self.lo = [float(v) for v in params.thrust_min]
        self.hi = [float(v) for v in params.thrust_max]
        self._k_neg = float(params.current_per_newton_negative)
        self._k_pos = float(params.current_per_newton_positive)
        self.period = period
        self.substeps = substeps
        self.water_temperature = water_temperature
        h = period / substeps
        decay = math.exp(-h / config.time_constant)
        # Lag factors at each substep midpoint (the thrust held over that RK4 substep) and at the end.
        self._mid = [decay ** (j + 0.5) for j in range(substeps)]
        self._mid_mean = sum(self._mid) / substeps
        self._mid_column = np.array(self._mid).reshape(-1, 1)
        self._end = decay**substeps
        self._temp_decay = math.exp(-period / config.temp_time_constant)
        n = N_THRUSTERS
        self.output = [0.0] * n  # lagged, clamped setpoint: what a healthy thruster would give
        self.setpoint = [0.0] * n  # last valid setpoint, N (unclamped)
        self.target = [0.0] * n  # what the ESC drove towards over the last period
        self.armed = [False] * n
        self.last_command_time = [-math.inf] * n
        self.last_counter = [-1] * n
        self.stale = [False] * n
        self.clamped = [False] * n
        self.energized = [False] * n
        self.timed_out = [True] * n
        self.temperature = [water_temperature] * n
        self.status_counter = 0
        # End-of-period values (for status frames) and period means (for the truth).
        self.true_thrust = [0.0] * n
        self.reported_thrust = [0.0] * n
        self.current = [0.0] * n
        self.mean_true_thrust = [0.0] * n
        self.mean_current = [0.0] * n
        self.delivered = np.zeros((substeps, n))  # thrust per substep, N (handed to the physics)
        self.commands_received = 0
        self.stale_commands = 0

    def command(self, index: int, setpoint: float, arm: int, counter: int, time: float) -> None:
        """Apply a decoded ``THRUSTER_CMD`` frame to ESC ``index`` (0..7) received at vehicle ``time``."""
        self.commands_received += 1
        if counter == self.last_counter[index]:
            self.stale[index] = True
            self.stale_commands += 1
            return
        self.last_counter[index] = counter
        self.stale[index] = False
        self.setpoint[index] = float(setpoint)
        self.armed[index] = bool(arm)
        self.last_command_time[index] = time
        self.clamped[index] = not self.lo[index] <= setpoint <= self.hi[index]

    def _amps(self, thrust: float) -> float:
        # Scalar twin of VehicleParams.current (same coefficients; tests/test_esc.py checks them equal).
        return -self._k_neg * thrust if thrust <= 0.0 else self._k_pos * thrust

    def advance(self, time: float, faults: FaultArrays) -> FloatArray:
        """Thrust (substeps x 8, N) delivered over the period starting at vehicle ``time``.

        Updates the ESC state to the end of the period. What the water sees, per fault:
        dead 0; stuck the stuck thrust (within bounds); otherwise gain × asked + bias while
        energised (healthy: gain 1, bias 0). Current follows the delivered thrust, except for a
        phantom (calibration) error, where the motor load is the one asked.
        """
        cfg = self.config
        mid, end, amps = self._mid, self._end, self._amps
        mid_first, mid_last, mid_mean = mid[0], mid[-1], self._mid_mean
        offset = [0.0] * N_THRUSTERS  # delivered thrust over the period = offset + slope · mid[j]
        slope = [0.0] * N_THRUSTERS
        for i in range(N_THRUSTERS):
            timed_out = (time - self.last_command_time[i]) > cfg.timeout + 1e-9
            energized = self.armed[i] and not timed_out
            self.timed_out[i] = timed_out
            self.energized[i] = energized
            lo, hi = self.lo[i], self.hi[i]
            sp = self.setpoint[i]
            target = (lo if sp < lo else hi if sp > hi else sp) if energized else 0.0
            self.target[i] = target
            gap = self.output[i] - target
            phantom = faults.phantom[i]
            if faults.dead[i]:
                a0 = a1 = 0.0
            elif faults.stuck[i]:
                a0, a1 = min(max(faults.stuck_thrust[i], lo), hi), 0.0
            else:
                gain = faults.gain[i]
                a0 = gain * target + (faults.bias[i] if energized else 0.0)
                a1 = gain * gap
            offset[i], slope[i] = a0, a1
            self.mean_true_thrust[i] = a0 + a1 * mid_mean
            # The motor load: what was asked for a phantom (calibration) error, else what is delivered.
            c0, c1 = (target, gap) if phantom else (a0, a1)
            first, last = c0 + c1 * mid_first, c0 + c1 * mid_last
            if first * last >= 0.0:  # one side of zero all period: the current law is linear there
                mean_amps = amps(c0 + c1 * mid_mean)
            else:
                mean_amps = sum(amps(c0 + c1 * m) for m in mid) / len(mid)
            self.mean_current[i] = mean_amps
            out = target + gap * end
            self.output[i] = out
            true = a0 + a1 * end
            self.true_thrust[i] = true
            self.current[i] = amps(c0 + c1 * end)
            # Phantom: the ESC believes it delivers what was asked.
            self.reported_thrust[i] = out if phantom else true
            rise = self.water_temperature + cfg.temp_rise_per_amp * mean_amps
            self.temperature[i] = rise + (self.temperature[i] - rise) * self._temp_decay
        np.multiply(self._mid_column, slope, out=self.delivered)
        self.delivered += offset
        return self.delivered

    def fault_flags(self) -> list[int]:
        """FaultFlags of each ESC now (bits of :class:`EscFault`)."""
        cfg = self.config
        flags = []
        for i in range(N_THRUSTERS):
            expected = self.output[i]
            f = 0
            if self.current[i] > cfg.overcurrent_limit:
                f |= _OVERCURRENT
            if self.temperature[i] > cfg.overtemp_limit:
                f |= _OVERTEMP
            if self.timed_out[i]:
                f |= _CMD_TIMEOUT
            if not self.armed[i]:
                f |= _DISARMED
            if abs(self.reported_thrust[i] - expected) > cfg.mismatch_abs + cfg.mismatch_rel * abs(expected):
                f |= _MISMATCH
            if self.stale[i]:
                f |= _STALE
            if self.clamped[i]:
                f |= _CLAMPED
            flags.append(f)
        return flags

    def status_frames(self, time: float, faults: FaultArrays) -> list[can.Message]:
        """The status frames of every ESC that is not silent, stamped ``time``."""
        counter = self.status_counter
        self.status_counter = (counter + 1) & 0xFF
        k = self.config.rpm_per_sqrt_newton
        flags = self.fault_flags()
        frames = []
        for i in range(N_THRUSTERS):
            if faults.silent[i]:
                continue
            thrust = self.reported_thrust[i]
            frames.append(
                encode(
                    _STATUS_NAMES[i],
                    timestamp=time,
                    Thrust=thrust,
                    Rpm=math.copysign(k * math.sqrt(abs(thrust)), thrust),
                    Current=self.current[i],
                    Temperature=self.temperature[i],
                    FaultFlags=flags[i],
                    Counter=counter,
                )
            )
        return frames
