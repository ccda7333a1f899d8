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
from odin_fc.protocol.can.codec import EscFault, message_codec, thruster_status_name
from sim_bridge.faults import FaultArrays

_STATUS_NAMES = tuple(thruster_status_name(i) for i in range(1, N_THRUSTERS + 1))
_STATUS_SIGNALS = ("Thrust", "Rpm", "Current", "Temperature", "FaultFlags", "Counter")
# Plain ints: IntFlag arithmetic is slow in a per-tick loop.
_OVERCURRENT, _OVERTEMP, _CMD_TIMEOUT, _DISARMED = (int(EscFault.OVERCURRENT), int(EscFault.OVERTEMP),
                                                     int(EscFault.CMD_TIMEOUT), int(EscFault.DISARMED))
_MISMATCH, _STALE, _CLAMPED = int(EscFault.MISMATCH), int(EscFault.STALE_COUNTER), int(EscFault.CLAMPED)


@dataclass(frozen=True)
class EscConfig:
    """ESC behaviour; defaults as documented in docs/can-protocol.md."""

    time_constant: float | None = None  # s, first-order lag; None: the vehicle's (vehicle.json)
    timeout: float = 0.2  # s without a valid command -> zero thrust
    status_rate: float = 50.0  # Hz, status frames per ESC (>= 20 Hz); 50: see docs/fault-recovery.md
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
            if value is None and name == "time_constant":
                continue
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
        self._amps = params.current_of  # the current law (odin_fc.model)
        self.period = period
        self.substeps = substeps
        self.water_temperature = water_temperature
        h = period / substeps
        tau = config.time_constant if config.time_constant is not None else params.esc_time_constant
        decay = math.exp(-h / tau)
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
        self._status_codecs = tuple(message_codec(name) for name in _STATUS_NAMES)
        for codec in self._status_codecs:
            if codec.signal_names != _STATUS_SIGNALS:  # the DBC is the authority on the order
                raise RuntimeError(f"{codec.name} signals in the DBC are {codec.signal_names}, "
                                   f"the ESC sends {_STATUS_SIGNALS}")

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

    def advance(self, time: float, faults: FaultArrays) -> FloatArray:
        """Thrust (substeps x 8, N) delivered over the period starting at vehicle ``time``.

        Updates the ESC state to the end of the period. What the water sees, per fault:
        dead 0; stuck the stuck thrust (within bounds); otherwise gain × asked + bias while
        energised (healthy: gain 1, bias 0). Current follows the delivered thrust, except for a
        phantom (calibration) error, where the motor load is the one asked.
        """
        cfg = self.config
        mid, end = self._mid, self._end
        mid_first, mid_last, mid_mean = mid[0], mid[-1], self._mid_mean
        amps = self._amps
        timeout = cfg.timeout + 1e-9
        water, rise_per_amp, temp_decay = self.water_temperature, cfg.temp_rise_per_amp, self._temp_decay
        # Plain-list locals: this loop runs 8 times a tick and attribute look-ups were a third of it.
        last_cmd, armed, setpoint, output = self.last_command_time, self.armed, self.setpoint, self.output
        timed_out_l, energized_l, target_l = self.timed_out, self.energized, self.target
        mean_true, mean_current, true_l = self.mean_true_thrust, self.mean_current, self.true_thrust
        current_l, reported_l, temperature = self.current, self.reported_thrust, self.temperature
        offset = [0.0] * N_THRUSTERS  # delivered thrust over the period = offset + slope · mid[j]
        slope = [0.0] * N_THRUSTERS
        for i, lo, hi, dead, stuck, stuck_thrust, gain, bias, phantom in zip(
                range(N_THRUSTERS), self.lo, self.hi, faults.dead, faults.stuck, faults.stuck_thrust,
                faults.gain, faults.bias, faults.phantom, strict=True):
            timed_out = (time - last_cmd[i]) > timeout
            energized = armed[i] and not timed_out
            timed_out_l[i] = timed_out
            energized_l[i] = energized
            sp = setpoint[i]
            target = (lo if sp < lo else hi if sp > hi else sp) if energized else 0.0
            target_l[i] = target
            gap = output[i] - target
            if dead:
                a0 = a1 = 0.0
            elif stuck:
                a0, a1 = min(max(stuck_thrust, lo), hi), 0.0
            else:
                a0 = gain * target + (bias if energized else 0.0)
                a1 = gain * gap
            offset[i], slope[i] = a0, a1
            mean_true[i] = a0 + a1 * mid_mean
            # The motor load: what was asked for a phantom (calibration) error, else what is delivered.
            c0, c1 = (target, gap) if phantom else (a0, a1)
            first, last = c0 + c1 * mid_first, c0 + c1 * mid_last
            if first * last >= 0.0:  # one side of zero all period: the current law is linear there
                mean_amps = amps(c0 + c1 * mid_mean)
            else:
                mean_amps = sum(amps(c0 + c1 * m) for m in mid) / len(mid)
            mean_current[i] = mean_amps
            out = target + gap * end
            output[i] = out
            true = a0 + a1 * end
            true_l[i] = true
            current_l[i] = amps(c0 + c1 * end)
            # Phantom: the ESC believes it delivers what was asked.
            reported_l[i] = out if phantom else true
            rise = water + rise_per_amp * mean_amps
            temperature[i] = rise + (temperature[i] - rise) * temp_decay
        np.multiply(self._mid_column, slope, out=self.delivered)
        self.delivered += offset
        return self.delivered

    def fault_flags(self) -> list[int]:
        """FaultFlags of each ESC now (bits of :class:`EscFault`)."""
        cfg = self.config
        over_amps, over_temp = cfg.overcurrent_limit, cfg.overtemp_limit
        mismatch_abs, mismatch_rel = cfg.mismatch_abs, cfg.mismatch_rel
        flags = []
        for expected, current, temperature, timed_out, armed, reported, stale, clamped in zip(
                self.output, self.current, self.temperature, self.timed_out, self.armed,
                self.reported_thrust, self.stale, self.clamped, strict=True):
            f = 0
            if current > over_amps:
                f |= _OVERCURRENT
            if temperature > over_temp:
                f |= _OVERTEMP
            if timed_out:
                f |= _CMD_TIMEOUT
            if not armed:
                f |= _DISARMED
            if abs(reported - expected) > mismatch_abs + mismatch_rel * abs(expected):
                f |= _MISMATCH
            if stale:
                f |= _STALE
            if clamped:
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
        silent, codecs = faults.silent, self._status_codecs
        copysign, sqrt = math.copysign, math.sqrt
        for i in range(N_THRUSTERS):
            if silent[i]:
                continue
            thrust = self.reported_thrust[i]
            # Positional, in DBC order: Thrust, Rpm, Current, Temperature, FaultFlags, Counter.
            frames.append(codecs[i].encode(thrust, copysign(k * sqrt(abs(thrust)), thrust), self.current[i],
                                           self.temperature[i], flags[i], counter, timestamp=time))
        return frames
