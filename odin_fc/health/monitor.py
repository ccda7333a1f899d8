"""Thruster fault detection from ESC status frames and the thrust the flight controller commanded.

Per thruster, per received ``THRUSTER_STATUS`` frame (50 Hz), the monitor compares what the ESC
reports with what it was asked, through a model of the ESC's first-order lag (``HLTH_TAU``):

=================  ========================================================================  ===============
fault kind         evidence                                                                  frames in a row
=================  ========================================================================  ===============
``esc-flags``      the ESC raises a hardware fault bit (overcurrent, overtemp, mismatch,      ``HLTH_FLAG_N``
                   internal)
``stuck``          the reported thrust moves less than ``HLTH_STUCK_EPS`` from one frame to   ``HLTH_STUCK_N``
                   the next while the expected output moves at least ``HLTH_STUCK_DLT``
``thrust``         |reported − expected| > ``HLTH_THR_ABS`` + ``HLTH_THR_REL``·|expected|     ``HLTH_MIS_N``
``current``        |current − Amps(expected)| > ``HLTH_CUR_ABS`` + ``HLTH_CUR_REL``·Amps     ``HLTH_MIS_N``
``silent``         no fresh status frame for more than ``HLTH_SILENT_S`` while armed: none   (time)
                   at all, or only frames repeating the previous Counter (a frozen ESC; the
                   driver drops them as stale, :meth:`HealthMonitor.observe_stale`)
``foreign``        ``HLTH_FOREIGN_N`` command frames from another node within one second      (count)
=================  ========================================================================  ===============

Commands from another node. CAN has no sender address: an ESC obeys any frame on its command id,
so a babbling or hostile node (a ``cangen`` flood hits the ids too) can move a thruster for a tick
before the flight controller's next command takes it back. The flight controller sees those frames
on the bus (:meth:`HealthMonitor.observe_foreign`); the setpoint of each one joins the lag model's
envelope for as long as a lost command would (``LOST_COMMANDS`` + 1 ticks), so the thruster's
brief excursion is not taken for a failure. A thruster that another node keeps commanding is not
under this controller's command any more, and is declared failed (``foreign``).

Consecutive means consecutive *received* frames: a frame lost on the bus neither confirms nor
clears the evidence, so frame loss delays a detection by one status period per lost frame but
cannot create one (except silence: ``HLTH_SILENT_S`` is the trade-off between latency and the
chance that several frames in a row are lost; docs/fault-recovery.md has the numbers).

The checks run only while armed and past a grace time after arming (``HLTH_GRACE_S``: the
ESCs need a moment to answer and spin up; arming happens at the surface, before the dive).
A detection latches until the vehicle is disarmed: a thruster that misbehaved once is not
trusted again in the same dive.

What this cannot see: a thruster whose ESC believes it delivers what it was asked ("phantom
thrust", a calibration error). Its status frames are, by construction, consistent with the
command; only the vehicle's motion shows it, and horizontal motion has no onboard sensor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from odin_fc.ground_link import ParameterSource
from odin_fc.health.identify import ThrusterIdentifier
from odin_fc.messages import ThrustCommand, ThrusterFault, ThrusterStatus
from odin_fc.model.params import N_THRUSTERS, VehicleParams
from odin_fc.protocol.can.codec import EscFault

#: Command frames in a row that may be lost without a thrust/current mismatch (at 5 % independent loss,
#: three in a row happen once in 8000 ticks per thruster, and must then last 3 status frames).
LOST_COMMANDS = 2
#: ESC fault bits that mean the thruster cannot be trusted (the others are states, not failures).
HARD_FAULTS = int(EscFault.OVERCURRENT | EscFault.OVERTEMP | EscFault.MISMATCH | EscFault.INTERNAL)


class FaultKind(StrEnum):
    """Why a thruster was declared failed."""

    ESC_FLAGS = "esc-flags"
    STUCK = "stuck"
    THRUST = "thrust"
    CURRENT = "current"
    SILENT = "silent"
    FOREIGN = "foreign"


@dataclass(frozen=True)
class ThrusterHealth:
    """The health of one thruster (1..8) as of ``time``."""

    time: float
    thruster: int
    healthy: bool
    kind: FaultKind | None = None  # None while healthy
    reason: str = ""
    detected_at: float | None = None  # vehicle time of the detection (latched)
    evidence_since: float | None = None  # time of the first inconsistent frame of the detection


@dataclass
class _Track:
    """Per-thruster detector state."""

    last_frame: float = -math.inf
    flag_streak: int = 0
    thrust_streak: int = 0
    current_streak: int = 0
    stuck_streak: int = 0
    evidence_since: float | None = None
    previous: tuple[float, float] | None = None  # (reported, expected) of the previous frame
    fault: ThrusterHealth | None = None
    stale: int = 0  # stale (repeated-counter) frames since the last fresh one
    foreign: list[float] = field(default_factory=list)  # times of recent commands from another node


class _FrameLimits(NamedTuple):
    """The per-frame check's parameters, read once per update."""

    thr_abs: float
    thr_rel: float
    cur_abs: float
    cur_rel: float
    stuck_eps: float
    stuck_dlt: float
    stuck_n: int
    flag_n: int
    mis_n: int


class HealthMonitor:
    """Turns ESC statuses and commands into :class:`ThrusterHealth`; one object per vehicle.

    Call order per control tick: :meth:`observe_status` for each status frame received, then
    :meth:`update` (before the executor runs), then :meth:`observe_command` with the tick's
    command (after the allocator).
    """

    def __init__(self, tunables: ParameterSource, vehicle: VehicleParams) -> None:
        self.tunables = tunables
        self.vehicle = vehicle
        self._lo = [float(v) for v in vehicle.thrust_min]
        self._hi = [float(v) for v in vehicle.thrust_max]
        self._tracks = [_Track() for _ in range(N_THRUSTERS)]
        self.identifier = ThrusterIdentifier(vehicle)
        self._pending: list[ThrusterStatus] = []
        self._expected = [0.0] * N_THRUSTERS  # modelled ESC output at the time of the last update
        # The envelope of that output if up to LOST_COMMANDS command frames in a row were lost (the
        # ESC kept an older setpoint meanwhile): a frame inside it is consistent. Without it a lost
        # command in a jumpy closed-loop hold (FAULT_HOLD, 5 % loss) made a healthy thruster look
        # mismatched.
        self._env_lo = [0.0] * N_THRUSTERS
        self._env_hi = [0.0] * N_THRUSTERS
        self._command = [0.0] * N_THRUSTERS  # setpoint in force since the last command (0 disarmed)
        self._recent = [[0.0] for _ in range(N_THRUSTERS)]  # the last LOST_COMMANDS + 1 setpoints
        # Setpoints another node sent, with the commands of ours still to come before the ESC
        # surely follows us again: they widen the envelope like a lost command of ours would.
        self._foreign_sp: list[list[tuple[float, int]]] = [[] for _ in range(N_THRUSTERS)]
        self._command_time: float | None = None
        self._armed_since: float | None = None
        self._now = 0.0
        # The detections as of the last update (or reset): `health` is built from them on demand,
        # so a tick does not build eight healthy ThrusterHealth objects nobody reads.
        self._snapshot: tuple[ThrusterHealth | None, ...] = (None,) * N_THRUSTERS
        self._snapshot_time = 0.0
        self._health: tuple[ThrusterHealth, ...] | None = None

    @property
    def health(self) -> tuple[ThrusterHealth, ...]:
        """The health of thrusters 1..8 as of the last :meth:`update` (or :meth:`reset`)."""
        if self._health is None:
            t = self._snapshot_time
            self._health = tuple(h if h is not None else ThrusterHealth(t, k + 1, True)
                                 for k, h in enumerate(self._snapshot))
        return self._health

    def _take_snapshot(self, now: float) -> None:
        self._snapshot = tuple(tr.fault for tr in self._tracks)
        self._snapshot_time = now
        self._health = None

    # --- inputs -------------------------------------------------------------------------------

    def observe_status(self, status: ThrusterStatus) -> None:
        """One decoded ESC status frame (it is checked at the next :meth:`update`)."""
        self._pending.append(status)

    def observe_stale(self, thruster: int) -> None:
        """A status frame of ``thruster`` (1..8) that repeated the previous counter (not used)."""
        self._tracks[thruster - 1].stale += 1

    def observe_foreign(self, thruster: int, setpoint: float, armed: bool, now: float) -> None:
        """A command frame for ``thruster`` (1..8) that this controller did not send.

        The ESC may have followed ``setpoint`` (0 if the frame disarms it) until our next command
        reached it: the setpoint widens the envelope of the expected output, and enough of them in
        one second declare the thruster commanded by another node.
        """
        k = thruster - 1
        sp = min(max(float(setpoint), self._lo[k]), self._hi[k]) if armed and math.isfinite(setpoint) else 0.0
        self._foreign_sp[k].append((sp, LOST_COMMANDS + 1))
        tr = self._tracks[k]
        tr.foreign = [t for t in tr.foreign if now - t < 1.0] + [now]
        if tr.fault is None and self._armed_since is not None and len(tr.foreign) >= int(
                self.tunables.get("HLTH_FOREIGN_N")):
            self._declare(tr, thruster, now, FaultKind.FOREIGN, tr.foreign[0],
                          f"{len(tr.foreign)} command frames from another node within 1 s: the thruster "
                          f"is not under this controller's command")

    def observe_command(self, cmd: ThrustCommand) -> None:
        """The command sent this tick: the ESC output now moves towards it (first-order lag)."""
        thrust = np.asarray(cmd.thrust, dtype=float).tolist() if cmd.armed else [0.0] * N_THRUSTERS
        for i in range(N_THRUSTERS):
            self._command[i] = min(max(thrust[i], self._lo[i]), self._hi[i])  # the ESC clamps too
            recent = self._recent[i]
            recent.append(self._command[i])
            if len(recent) > LOST_COMMANDS + 1:
                del recent[0]
            if self._foreign_sp[i]:  # one more command of ours sent: a foreign setpoint ages
                self._foreign_sp[i] = [(f, n - 1) for f, n in self._foreign_sp[i] if n > 1]
        self._command_time = cmd.time

    def reset(self) -> None:
        """Forget every detection (at disarm: the operator may inspect and re-arm)."""
        for k, tr in enumerate(self._tracks):
            self._tracks[k] = _Track(last_frame=tr.last_frame)
            self._foreign_sp[k] = []
        self._take_snapshot(self._now)
        self.identifier.reset()

    # --- the tick -----------------------------------------------------------------------------

    def update(self, now: float, armed: bool) -> tuple[ThrusterHealth, ...]:
        """Check the frames received since the last call against the expected output at ``now``."""
        self.check(now, armed)
        return self.health

    def check(self, now: float, armed: bool) -> None:
        """:meth:`update` without building its result (the FC's tick reads :meth:`identified`)."""
        self._now = now
        self._propagate(now)
        if armed and self._armed_since is None:
            self._armed_since = now
        elif not armed:
            if self._armed_since is not None:
                self.reset()
            self._armed_since = None
        grace = self.tunables.get("HLTH_GRACE_S")
        watching = self._armed_since is not None and now - self._armed_since > grace
        pending, self._pending = self._pending, []
        limits = self._frame_limits() if watching and pending else None
        for st in pending:
            tr = self._tracks[st.thruster - 1]
            tr.last_frame = max(tr.last_frame, st.time)
            tr.stale = 0
            self.identifier.observe(st.thruster, st.time, self._expected[st.thruster - 1], st.thrust)
            if limits is not None and tr.fault is None:
                self._check_frame(tr, st, now, limits)
        if watching:
            assert self._armed_since is not None
            silent_after = self.tunables.get("HLTH_SILENT_S")
            # An ESC not heard at all since arming is a start-up failure: it gets the grace time
            # plus the longer ESC_TIMEOUT_S (ESC boot), not the in-flight silence limit.
            startup_deadline = self._armed_since + grace + self.tunables.get("ESC_TIMEOUT_S")
            for k, tr in enumerate(self._tracks):
                if tr.fault is not None:
                    continue
                if tr.last_frame >= self._armed_since:
                    if now - tr.last_frame > silent_after:
                        frozen = (f", only {tr.stale} stale frames repeating the last counter (frozen ESC)"
                                  if tr.stale else "")
                        self._declare(tr, k + 1, now, FaultKind.SILENT, tr.last_frame,
                                      f"no fresh ESC status for {now - tr.last_frame:.2f} s "
                                      f"(> HLTH_SILENT_S {silent_after:.2f} s){frozen}")
                elif now > startup_deadline:
                    frozen = (f", only {tr.stale} stale frames repeating the last counter (frozen ESC)"
                              if tr.stale else "")
                    self._declare(tr, k + 1, now, FaultKind.SILENT, self._armed_since,
                                  f"no fresh ESC status since arming {now - self._armed_since:.2f} s ago"
                                  f"{frozen}")
        self._take_snapshot(now)

    def faults(self) -> dict[int, str]:
        """Thrusters (1..8) declared failed, with a sentence saying why."""
        return {h.thruster: h.reason for h in self.health if not h.healthy}

    def identified(self) -> tuple[ThrusterFault, ...]:
        """The identification of every thruster declared failed, as of the last :meth:`update`."""
        out = []
        for h in self._snapshot:  # only the detections: healthy entries are never built here
            if h is not None:
                fault = self.identifier.identify(h.thruster, self._now)
                if fault is not None:
                    out.append(fault)
        return tuple(out)

    # --- detectors ----------------------------------------------------------------------------

    def _propagate(self, now: float) -> None:
        if self._command_time is None:
            return
        dt = now - self._command_time
        if dt <= 0.0:
            return
        decay = math.exp(-dt / self.tunables.get("HLTH_TAU"))
        for i in range(N_THRUSTERS):
            c, e = self._command[i], self._expected[i]
            self._expected[i] = c + (e - c) * decay
            # The lag is monotone in its start: the envelope's ends follow the extreme setpoints.
            lo, hi = self._env_lo[i], self._env_hi[i]
            targets = self._recent[i] + [f for f, _ in self._foreign_sp[i]] if self._foreign_sp[i] \
                else self._recent[i]
            self._env_lo[i] = min([r + (lo - r) * decay for r in targets])  # (a list: cheaper than
            self._env_hi[i] = max([r + (hi - r) * decay for r in targets])  # a generator here)
        self._command_time = now

    def _amps(self, thrust: float) -> float:
        return self.vehicle.current_of(thrust)  # the model's one current law

    def _amp_range(self, lo: float, hi: float) -> tuple[float, float]:
        """Range of the current law over thrusts in [lo, hi] (its minimum, 0 A, is at 0 N)."""
        a, b = self._amps(lo), self._amps(hi)
        return (0.0 if lo <= 0.0 <= hi else min(a, b)), max(a, b)

    def _frame_limits(self) -> _FrameLimits:
        # Read once per update, not ten times per frame: parameters change between ticks only.
        g = self.tunables.get
        return _FrameLimits(g("HLTH_THR_ABS"), g("HLTH_THR_REL"), g("HLTH_CUR_ABS"), g("HLTH_CUR_REL"),
                            g("HLTH_STUCK_EPS"), g("HLTH_STUCK_DLT"), int(g("HLTH_STUCK_N")),
                            int(g("HLTH_FLAG_N")), int(g("HLTH_MIS_N")))

    def _check_frame(self, tr: _Track, st: ThrusterStatus, now: float, lim: _FrameLimits) -> None:
        i = st.thruster
        expected = self._expected[i - 1]
        env_lo, env_hi = self._env_lo[i - 1], self._env_hi[i - 1]
        bad_frame = False
        # 1. The ESC's own hardware fault bits.
        if st.fault_flags & HARD_FAULTS:
            tr.flag_streak += 1
            bad_frame = True
        else:
            tr.flag_streak = 0
        # 2. Reported thrust against the lag model of the command.
        tol = lim.thr_abs + lim.thr_rel * abs(expected)
        if _outside(st.thrust, env_lo, env_hi) > tol:
            tr.thrust_streak += 1
            bad_frame = True
        else:
            tr.thrust_streak = 0
        # 3. Current against the current law of the expected thrust.
        amps = self._amps(expected)
        amp_lo, amp_hi = self._amp_range(env_lo, env_hi)
        if _outside(st.current, amp_lo, amp_hi) > lim.cur_abs + lim.cur_rel * amps:
            tr.current_streak += 1
            bad_frame = True
        else:
            tr.current_streak = 0
        # 4. A stuck output: the reported thrust does not move from frame to frame while the
        # expected output does (a lost command only delays the ESC by a tick: it breaks the streak).
        prev = tr.previous
        tr.previous = (st.thrust, expected)
        if prev is not None and (abs(st.thrust - prev[0]) <= lim.stuck_eps
                                 and abs(expected - prev[1]) >= lim.stuck_dlt):
            tr.stuck_streak += 1
            bad_frame = True
        else:
            tr.stuck_streak = 0
        if bad_frame:
            tr.evidence_since = st.time if tr.evidence_since is None else tr.evidence_since
        else:
            tr.evidence_since = None
        since = tr.evidence_since if tr.evidence_since is not None else st.time
        if tr.stuck_streak >= lim.stuck_n:
            self._declare(tr, i, now, FaultKind.STUCK, since,
                          f"output stuck at {st.thrust:.2f} N for {tr.stuck_streak} frames while the "
                          f"command moved (now {expected:.2f} N expected)")
            return
        if tr.flag_streak >= lim.flag_n:
            names = [f.name or "" for f in EscFault if st.fault_flags & f & HARD_FAULTS]
            self._declare(tr, i, now, FaultKind.ESC_FLAGS, since,
                          f"ESC reports {'+'.join(names).lower()} (flags 0x{st.fault_flags:02X})")
        elif tr.thrust_streak >= lim.mis_n:
            self._declare(tr, i, now, FaultKind.THRUST, since,
                          f"thrust {st.thrust:.2f} N reported, {expected:.2f} N expected")
        elif tr.current_streak >= lim.mis_n:
            self._declare(tr, i, now, FaultKind.CURRENT, since,
                          f"current {st.current:.2f} A, {amps:.2f} A expected for {expected:.2f} N")

    def _declare(self, tr: _Track, thruster: int, now: float, kind: FaultKind, since: float,
                 reason: str) -> None:
        tr.fault = ThrusterHealth(now, thruster, False, kind, f"{kind.value}: {reason}", now, since)
        self.identifier.start(tr.fault)


def _outside(value: float, a: float, b: float) -> float:
    """How far ``value`` lies outside the interval between ``a`` and ``b`` (0 inside)."""
    lo, hi = (a, b) if a <= b else (b, a)
    return lo - value if value < lo else value - hi if value > hi else 0.0
