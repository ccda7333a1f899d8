"""Stage 5: the thruster driver, ThrustCommand -> eight THRUSTER_CMD frames; ESC status -> ThrusterStatus.

- Each command frame carries the setpoint (N), the arm flag and a rolling 8-bit counter per
  thruster (+1 a frame; the ESC drops a frame that repeats the counter as stale).
- Status frames become :class:`ThrusterStatus` messages (latest per thruster). A status frame that
  repeats the previous Counter of its ESC is stale (docs/can-protocol.md: a frozen ESC keeps sending
  the same frame): it is counted (``stale_status``) and not used, so an ESC that only repeats itself
  goes silent for the health monitor. A frame whose thrust is outside the thruster's Table II bounds
  by more than ``ESC_CHK_MARGIN`` cannot be a real reading (a corrupt or spoofed frame): it is dropped
  and counted (``rejected_status``).
- The consumed charge (A·s, the paper's criterion) is integrated from the ESC-reported currents
  (zero-order hold between status frames) while armed; it restarts at each arming.
- Whether a thruster is faulty is not decided here: the health stage (:mod:`odin_fc.health`)
  checks every status frame against the command (ESC fault bits, thrust, current, stuck, silence).
"""

from __future__ import annotations

from collections.abc import Mapping

import can
import numpy as np

from odin_fc.ground_link import ParameterSource
from odin_fc.messages import ThrustCommand, ThrusterStatus
from odin_fc.model import VehicleParams, default_params
from odin_fc.model.params import N_THRUSTERS
from odin_fc.protocol.can.codec import message_codec, thruster_command_name, thruster_of


class ThrusterDriver:
    """Owns the command counters, the latest ESC statuses and the charge integral."""

    def __init__(self, tunables: ParameterSource, vehicle: VehicleParams | None = None) -> None:
        self.tunables = tunables
        v = vehicle or default_params()
        self._lo = [float(x) for x in v.thrust_min]
        self._hi = [float(x) for x in v.thrust_max]
        self._counter = [0] * N_THRUSTERS
        self._status_counter: list[int | None] = [None] * N_THRUSTERS
        self.stale_status = [0] * N_THRUSTERS  # status frames repeating the previous counter
        self.rejected_status = [0] * N_THRUSTERS  # implausible status frames dropped
        self.status: list[ThrusterStatus | None] = [None] * N_THRUSTERS
        self.consumed_charge = 0.0  # A·s since arming
        self._charge_time: float | None = None
        self._armed_since: float | None = None
        self.frames_sent = 0
        # One codec per thruster, looked up once: a tick encodes eight frames.
        self._codecs = [message_codec(thruster_command_name(i + 1)) for i in range(N_THRUSTERS)]
        for codec in self._codecs:
            if codec.signal_names != ("Setpoint", "Arm", "Counter"):  # positional below
                raise RuntimeError(f"{codec.name} signals in the DBC are {codec.signal_names}")
        self.verdict = ""  # of the last status frame handled: "fresh", "stale" or "implausible"

    # --- commands -----------------------------------------------------------------------------

    def frames(self, cmd: ThrustCommand) -> list[can.Message]:
        """The eight command frames for ``cmd`` (thrusters 1..8), counters advanced."""
        arm = bool(cmd.armed)
        arm_value = 1 if arm else 0
        counters, t = self._counter, cmd.time
        # Python floats, as float() of each element gave.
        setpoints = np.asarray(cmd.thrust, dtype=float).tolist() if arm else [0.0] * N_THRUSTERS
        out = []
        for i, codec in enumerate(self._codecs):
            c = counters[i]
            counters[i] = (c + 1) & 0xFF
            out.append(codec.encode(setpoints[i], arm_value, c, timestamp=t))
        self.frames_sent += len(out)
        return out

    # --- status -------------------------------------------------------------------------------

    def handle(self, name: str, signals: Mapping[str, float], now: float) -> bool:
        """Take one decoded frame; False when it is not an ESC status frame.

        True for every status frame; :attr:`verdict` says whether it was used ("fresh") or dropped
        ("stale": repeated counter, "implausible": thrust or current impossible).
        """
        i = thruster_of(name)
        if i is None or not name.startswith("THRUSTER_STATUS_"):
            return False
        self.handle_status(i, signals, now)
        return True

    def handle_status(self, i: int, signals: Mapping[str, float], now: float) -> str:
        """Take the decoded ``THRUSTER_STATUS_i`` frame of thruster ``i`` (1..8); returns (and keeps in
        :attr:`verdict`) "fresh", "stale" or "implausible" (the FC's router knows the id already)."""
        counter = int(signals["Counter"])
        if self._status_counter[i - 1] == counter:
            self.stale_status[i - 1] += 1  # a frozen ESC repeats its last frame: not news
            self.verdict = "stale"
            return "stale"
        thrust, current = float(signals["Thrust"]), float(signals["Current"])
        margin = self.tunables.get("ESC_CHK_MARGIN")
        # Only the thrust: a current beyond the law is real evidence (a stall, OVERCURRENT) for the
        # health monitor, not a reason to drop the frame.
        if not self._lo[i - 1] - margin <= thrust <= self._hi[i - 1] + margin:
            self.rejected_status[i - 1] += 1
            self.verdict = "implausible"
            return "implausible"  # its counter is not kept: a corrupt frame cannot make the next one stale
        self._status_counter[i - 1] = counter
        self.verdict = "fresh"
        flags = int(signals["FaultFlags"])
        self.status[i - 1] = ThrusterStatus(
            time=now, thruster=i, thrust=thrust, rpm=float(signals["Rpm"]),
            current=current, temperature=float(signals["Temperature"]),
            fault_flags=flags, counter=counter,
        )
        return "fresh"

    def total_current(self) -> float:
        """Sum of the latest ESC currents (A)."""
        return float(sum(s.current for s in self.status if s is not None))

    def update(self, now: float, armed: bool) -> None:
        """Once per tick: integrate the charge (while armed) and track the arming time."""
        if armed and self._armed_since is None:
            self._armed_since = now
            self.consumed_charge = 0.0
            self._charge_time = now
        elif not armed:
            self._armed_since = None
        if self._charge_time is not None:
            self.consumed_charge += self.total_current() * max(0.0, now - self._charge_time)
        self._charge_time = now if armed else None
