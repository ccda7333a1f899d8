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
- :meth:`ThrusterDriver.faults` is the original, flags-and-silence-only watchdog (a thruster is
  faulty when its ESC raises a hardware fault bit in several consecutive status frames, or sends
  no status for ESC_TIMEOUT_S while armed). The flight controller now uses the health stage
  instead (:mod:`odin_fc.health`: the same rules plus thrust/current/stuck checks against the
  command, with parameters); this method stays for tools and tests that use the driver alone.
"""

from __future__ import annotations

from collections.abc import Mapping

import can
import numpy as np

from odin_fc.ground_link import ParameterSource
from odin_fc.messages import ThrustCommand, ThrusterStatus
from odin_fc.model import VehicleParams, default_params
from odin_fc.model.params import N_THRUSTERS
from odin_fc.protocol.can.codec import EscFault, encode_thruster_command, thruster_of

#: ESC fault bits that mean the thruster cannot be trusted (the others are states, not failures).
HARD_FAULTS = EscFault.OVERCURRENT | EscFault.OVERTEMP | EscFault.MISMATCH | EscFault.INTERNAL
_HARD_FAULT_BITS = int(HARD_FAULTS)  # a plain int: IntFlag's & costs ~1 µs a frame
#: Consecutive status frames with a hard fault before the thruster is reported faulty.
FAULT_PERSISTENCE = 3
#: After arming, give the ESCs this long (s) to answer before the status watchdog applies.
ARM_GRACE = 0.5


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
        self._fault_streak = [0] * N_THRUSTERS
        self._last_status_time = [-np.inf] * N_THRUSTERS
        self.consumed_charge = 0.0  # A·s since arming
        self._charge_time: float | None = None
        self._armed_since: float | None = None
        self.frames_sent = 0
        self.verdict = ""  # of the last status frame handled: "fresh", "stale" or "implausible"

    # --- commands -----------------------------------------------------------------------------

    def frames(self, cmd: ThrustCommand) -> list[can.Message]:
        """The eight command frames for ``cmd`` (thrusters 1..8), counters advanced."""
        out = []
        arm = bool(cmd.armed)
        for i in range(N_THRUSTERS):
            c = self._counter[i]
            self._counter[i] = (c + 1) & 0xFF
            setpoint = float(cmd.thrust[i]) if arm else 0.0
            out.append(encode_thruster_command(i + 1, setpoint, arm, c, timestamp=cmd.time))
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
        counter = int(signals["Counter"])
        if self._status_counter[i - 1] == counter:
            self.stale_status[i - 1] += 1  # a frozen ESC repeats its last frame: not news
            self.verdict = "stale"
            return True
        thrust, current = float(signals["Thrust"]), float(signals["Current"])
        margin = self.tunables.get("ESC_CHK_MARGIN")
        # Only the thrust: a current beyond the law is real evidence (a stall, OVERCURRENT) for the
        # health monitor, not a reason to drop the frame.
        if not self._lo[i - 1] - margin <= thrust <= self._hi[i - 1] + margin:
            self.rejected_status[i - 1] += 1
            self.verdict = "implausible"
            return True  # its counter is not kept: a corrupt frame cannot make the next real one stale
        self._status_counter[i - 1] = counter
        self.verdict = "fresh"
        flags = int(signals["FaultFlags"])
        self.status[i - 1] = ThrusterStatus(
            time=now, thruster=i, thrust=thrust, rpm=float(signals["Rpm"]),
            current=current, temperature=float(signals["Temperature"]),
            fault_flags=flags, counter=counter,
        )
        self._last_status_time[i - 1] = now
        self._fault_streak[i - 1] = self._fault_streak[i - 1] + 1 if flags & _HARD_FAULT_BITS else 0
        return True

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

    def faults(self, now: float) -> dict[int, str]:
        """Thrusters (1..8) that look faulty now, with the reason."""
        out: dict[int, str] = {}
        timeout = self.tunables.get("ESC_TIMEOUT_S")
        watching = self._armed_since is not None and now - self._armed_since > ARM_GRACE
        for k in range(N_THRUSTERS):
            st = self.status[k]
            if self._fault_streak[k] >= FAULT_PERSISTENCE and st is not None:
                names = [f.name or "" for f in EscFault if st.fault_flags & f & HARD_FAULTS]
                out[k + 1] = f"ESC reports {'+'.join(names).lower()} (flags 0x{st.fault_flags:02X})"
            elif watching and now - self._last_status_time[k] > timeout:
                out[k + 1] = f"no ESC status for more than {timeout:.2f} s"
        return out
