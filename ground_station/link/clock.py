"""The clock the ground station times the vehicle by: the wall clock, or the SITL lockstep clock.

- :class:`WallClock`: a real vehicle, or a simulator running on its own (``--realtime``): time
  passes whatever we do, waiting is ``select`` on the socket.
- :class:`LockstepClock`: a simulator started with ``--clock gated``. Vehicle time advances only
  when we grant it (``ODIN_SIM_STEP`` to the simulator's MAVLink component); the simulator answers
  with ``ODIN_SIM_CLOCK`` when it stops, after every message of the ticks before has been sent, so
  we read all of them before deciding anything. Every upload, command and heartbeat then lands on
  a defined vehicle tick, timeouts are vehicle seconds, and a mission is the same on any machine.

Both give :meth:`now` (seconds on that clock), :meth:`idle` (let a little time pass while waiting
for an answer) and :meth:`pump` (let time pass while reading telemetry).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:  # connection.py imports this module
    from ground_station.link.connection import GroundConnection


class ClockError(Exception):
    """The simulator's clock does not answer, or its run has ended."""


class GroundClock(Protocol):
    """What the ground-station code needs of a clock."""

    lockstep: bool

    def now(self) -> float:
        """Seconds on this clock (vehicle seconds in lockstep, monotonic wall seconds otherwise)."""

    def stamp(self) -> float:
        """A UNIX time for logs (.tlog): wall time, or the run's start plus vehicle time in lockstep."""

    def idle(self, conn: Any, seconds: float) -> None:
        """Let up to ``seconds`` pass while waiting for data on ``conn`` (a mavutil connection)."""

    def pump(self, gc: GroundConnection, seconds: float) -> None:
        """Let ``seconds`` pass, reading everything ``gc`` receives (its hooks see each message)."""

    def keepalive(self) -> None:
        """Tell the vehicle we are still here without letting any time pass (a long solve)."""


class WallClock:
    """Real time: the vehicle runs whatever we do."""

    lockstep = False

    def now(self) -> float:
        """Monotonic wall seconds."""
        return time.monotonic()

    def stamp(self) -> float:
        """UNIX time."""
        return time.time()

    def idle(self, conn: Any, seconds: float) -> None:
        """Wait for data on the socket, at most ``seconds``."""
        conn.select(max(seconds, 0.0))

    def pump(self, gc: GroundConnection, seconds: float) -> None:
        """Read telemetry for ``seconds`` of wall time."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            gc.recv(max(0.0, deadline - time.monotonic()))

    def keepalive(self) -> None:
        """Nothing to do: on the wall clock the heartbeat says it (the pump sends it)."""


@dataclass(frozen=True)
class ClockStop:
    """Where the simulator's clock stopped (an ODIN_SIM_CLOCK message)."""

    seq: int
    time: float  # vehicle s: every tick before it has run
    tick: int
    state: int  # ODIN_SIM_CLOCK_STATE
    fc_mode: int | None


#: Grants in a row answered without any vehicle time passing before :meth:`LockstepClock.pump` gives up.
MAX_STALLED_GRANTS = 50


class LockstepClock:
    """The SITL vehicle's clock, advanced by our grants over ``sim`` (the simulator's MAVLink component).

    ``period`` is the control tick (the smallest step :meth:`idle` grants), ``max_step`` the longest
    grant :meth:`pump` makes at once (so the heartbeat and the caller's checks run at least that
    often in vehicle time), ``answer_timeout`` the wall seconds to wait for the simulator's answer
    to one grant (the first one includes a flight-controller process starting up).
    """

    lockstep = True

    def __init__(self, sim: GroundConnection, period: float = 0.02, max_step: float = 0.5,
                 answer_timeout: float = 120.0) -> None:
        self.sim = sim
        self.period = period
        self.max_step = max_step
        self.answer_timeout = answer_timeout
        self._seq = 0
        self._sent: tuple[int, int] = (0, 0)  # (until_us, flags) of the newest grant
        self._time = 0.0
        self._epoch = time.time()
        self.last: ClockStop | None = None
        self.grants = 0
        self._stalled = 0  # grants in a row answered with no vehicle time passing
        self.wall_waiting = 0.0  # wall s spent waiting for the simulator (its share of the run)

    # --- GroundClock ------------------------------------------------------------------------------

    def now(self) -> float:
        """Vehicle seconds: where the simulator's clock stopped last."""
        return self._time

    def stamp(self) -> float:
        """The run's start (UNIX time) plus vehicle time."""
        return self._epoch + self._time

    def idle(self, conn: Any, seconds: float) -> None:
        """Waiting for an answer: run the vehicle one tick (or ``seconds``, if shorter... at least one)."""
        self.advance(self._time + max(min(seconds, self.period), 1e-6))

    def pump(self, gc: GroundConnection, seconds: float) -> None:
        """Run the vehicle ``seconds`` (in grants of at most ``max_step``), reading its telemetry.

        Stops early right after a tick in which the flight controller changed mode, so the caller
        sees the change at the tick it happened.
        """
        target = self._time + max(seconds, 0.0)
        while True:
            gc.drain()
            if self._time >= target - 1e-9:
                return
            stop = self.advance(min(target, self._time + self.max_step), pause_on_mode_change=True)
            gc.drain()
            if stop.state == self.sim.d.ODIN_SIM_CLOCK_STATE_PAUSED_ON_MODE_CHANGE:
                return

    def keepalive(self) -> None:
        """The newest grant once more: the simulator only re-sends its answer, no time passes.

        While we solve a replan the vehicle stands still for as long as the solve takes; this tells
        the simulator that the ground station driving its clock is still there (its gate timeout).
        """
        if self._seq:
            until_us, flags = self._sent
            self.sim.mav.odin_sim_step_send(self.sim.target_system, self.sim.target_component,
                                            self._seq, until_us, flags)

    # --- the grants -------------------------------------------------------------------------------

    def start(self, timeout: float = 60.0) -> ClockStop:
        """Wait for the simulator (a clock query, repeated), then let it run its first tick.

        The first tick waits for the flight controller to answer, so after this the vehicle's link
        is up and anything we send lands on a defined tick.
        """
        deadline = time.monotonic() + timeout
        while True:
            try:
                self._grant(self._time, pause_on_mode_change=False, wait=min(0.5, timeout))
                break
            except ClockError:
                if time.monotonic() > deadline:
                    raise ClockError(f"the simulator's clock on {self.sim.url} did not answer within "
                                     f"{timeout:g} s (is it started with --clock gated?)") from None
        # The first tick waits for the flight controller to start (a separate process may take
        # long to import, e.g. in an emulated guest): as long as the caller allows for start-up.
        return self._grant(self.period, False, max(timeout, self.answer_timeout))

    def advance(self, until: float, pause_on_mode_change: bool = False) -> ClockStop:
        """Let the vehicle run until vehicle time ``until`` (or a mode change); returns where it stopped.

        :class:`ClockError` when :data:`MAX_STALLED_GRANTS` grants in a row were answered without any
        vehicle time passing: every wait on this clock (``recv``, ``pump``) would otherwise last for
        ever with a simulator that answers but never runs."""
        before = self._time
        stop = self._grant(until, pause_on_mode_change, self.answer_timeout)
        self._stalled = self._stalled + 1 if until > before and self._time <= before else 0
        if self._stalled >= MAX_STALLED_GRANTS:
            raise ClockError(f"the simulator's clock stays at t = {self._time:.3f} s: {self._stalled} "
                             "grants in a row were answered without any time passing")
        return stop

    def _grant(self, until: float, pause_on_mode_change: bool, wait: float) -> ClockStop:
        d = self.sim.d
        self._seq += 1
        seq = self._seq
        flags = d.ODIN_SIM_STEP_PAUSE_ON_MODE_CHANGE if pause_on_mode_change else 0
        until_us = round(until * 1e6)
        self._sent = (until_us, flags)
        began = time.monotonic()
        sent = -1.0
        try:
            while True:
                now = time.monotonic()
                if now - sent >= 1.0:  # (re)send: a lost datagram must not hang the run
                    self.sim.mav.odin_sim_step_send(self.sim.target_system, self.sim.target_component,
                                                    seq, until_us, flags)
                    sent = now
                msg = self.sim.conn.recv_match(type="ODIN_SIM_CLOCK", blocking=True, timeout=0.2)
                if msg is not None and int(msg.seq) >= seq:
                    return self._stopped(msg)
                if msg is not None and int(msg.state) == d.ODIN_SIM_CLOCK_STATE_ENDED:
                    return self._stopped(msg)
                if time.monotonic() - began > wait:
                    raise ClockError(f"the simulator did not answer grant {seq} (t = {until:.3f} s) "
                                     f"within {wait:g} s")
        finally:
            self.wall_waiting += time.monotonic() - began
            self.grants += 1

    def _stopped(self, msg: Any) -> ClockStop:
        d = self.sim.d
        stop = ClockStop(int(msg.seq), int(msg.time_usec) * 1e-6, int(msg.tick), int(msg.state),
                         None if int(msg.fc_mode) == 255 else int(msg.fc_mode))
        self._time = max(self._time, stop.time)
        self.last = stop
        if stop.state == d.ODIN_SIM_CLOCK_STATE_ENDED:
            raise ClockError(f"the simulator's run has ended (t = {stop.time:.3f} s)")
        return stop
