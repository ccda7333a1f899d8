"""A tiny scripted flight controller for the simulator tests (tests only), and its own checks.

It does what the lockstep protocol asks of a flight controller: on SITL_SYNC(k) it sends the
eight THRUSTER_CMD frames for tick k from a script, then FC_SYNC(k). It also keeps the sensor and
status frames it received, so tests can look at what the "vehicle" reported.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections.abc import Callable

import can
import numpy as np
import pytest

from odin_fc.protocol.can import decode, encode, open_bus
from odin_fc.protocol.can.codec import encode_thruster_command

Script = Callable[[float], tuple[np.ndarray, bool]]
_RUNS = itertools.count()


def hold(thrust: np.ndarray | list[float], armed: bool = True) -> Script:
    """A script that asks the same thrusts all the time."""
    arr = np.asarray(thrust, dtype=float)
    return lambda t: (arr, armed)


class ScriptedFC:
    """Answers SITL_SYNC with scripted commands. ``send_commands(t)`` False skips the commands
    (FC_SYNC still goes out: a flight controller whose thruster driver died)."""

    def __init__(self, bus: str | can.BusABC, script: Script, *,
                 send_commands: Callable[[float], bool] | None = None, repeat_counter: bool = False) -> None:
        self.bus = open_bus(bus) if isinstance(bus, str) else bus
        self.script = script
        self.send_commands = send_commands or (lambda t: True)
        self.repeat_counter = repeat_counter
        self.counter = 0
        self.received: list[tuple[float, str, dict]] = []  # (vehicle time of the tick, name, signals)
        self.ticks = 0
        self.error: BaseException | None = None

    def run(self, stop: threading.Event) -> None:
        try:
            while not stop.is_set():
                msg = self.bus.recv(0.2)
                if msg is None:
                    continue
                decoded = decode(msg)
                if decoded is None:
                    continue
                name, sig = decoded
                if name != "SITL_SYNC":
                    self.received.append((msg.timestamp, name, sig))
                    continue
                t = sig["Tick"] * sig["PeriodUs"] * 1e-6
                thrust, armed = self.script(t)
                if self.send_commands(t):
                    for i in range(1, 9):
                        self.bus.send(encode_thruster_command(i, float(thrust[i - 1]), armed, self.counter,
                                                              timestamp=t))
                    if not self.repeat_counter:
                        self.counter = (self.counter + 1) & 0xFF
                self.bus.send(encode("FC_SYNC", timestamp=t, Tick=sig["Tick"]))
                self.ticks += 1
        except BaseException as exc:  # surfaced by the test
            self.error = exc
        finally:
            self.bus.shutdown()

    # The launcher's in-process FC interface (sim_bridge.launcher.LockstepFC).
    def run_lockstep(self, stop: threading.Event, timeout_s: float = math.inf) -> None:
        """Serve ticks until ``stop`` (no wall-clock give-up of its own: ``timeout_s`` is not used)."""
        self.run(stop)

    def close(self) -> None:
        """Nothing to free: :meth:`run` shuts its bus down when it ends."""

    def start(self) -> tuple[threading.Thread, threading.Event]:
        stop = threading.Event()
        thread = threading.Thread(target=self.run, args=(stop,), daemon=True)
        thread.start()
        return thread, stop

    def status(self, thruster: int) -> list[tuple[float, dict]]:
        return [(t, s) for t, n, s in self.received if n == f"THRUSTER_STATUS_{thruster}"]


def run_with_stub(script: Script, *, duration: float = 2.0, spec: str | None = None, faults=None,
                  log=None, send_commands=None, repeat_counter=False, **config):
    """Run the simulator in this thread against a ScriptedFC thread; returns (SimResult, ScriptedFC)."""
    from sim_bridge.simulator import SimConfig, Simulator

    spec = spec or f"local:stub-{next(_RUNS)}"
    fc = ScriptedFC(spec, script, send_commands=send_commands, repeat_counter=repeat_counter)
    bus = open_bus(spec)
    thread, stop = fc.start()
    try:
        sim = Simulator(SimConfig(duration=duration, **config), bus, faults=faults, log=log,
                        fc_alive=thread.is_alive)
        result = sim.run()
    finally:
        stop.set()
        thread.join(5)
        bus.shutdown()
    assert fc.error is None, fc.error
    return result, fc


def test_stub_answers_each_sync():
    spec = "local:stub-self-test"
    fc = ScriptedFC(spec, hold([1.0] * 8))
    sim_side = open_bus(spec)
    thread, stop = fc.start()
    try:
        for k in range(3):
            sim_side.send(encode("SITL_SYNC", Tick=k, PeriodUs=20000))
            names = []
            while True:
                msg = sim_side.recv(2.0)
                assert msg is not None, "stub did not answer"
                name, sig = decode(msg)
                names.append(name)
                if name == "FC_SYNC":
                    assert sig["Tick"] == k
                    break
            assert names == [f"THRUSTER_CMD_{i}" for i in range(1, 9)] + ["FC_SYNC"]
    finally:
        stop.set()
        thread.join(2)
        sim_side.shutdown()
    assert fc.error is None and fc.ticks == 3
    assert fc.counter == 3


if __name__ == "__main__":  # pragma: no cover
    pytest.main([__file__])
