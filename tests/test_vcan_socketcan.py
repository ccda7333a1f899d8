"""SocketCAN for real, on ``socketcan:vcan0`` (``vcan``-marked; CI runs them in a guest, tests/vcan_vm.py).

- every DBC frame (commands, ESC status, sensors, lockstep) round trips through the kernel, decoded
  alike by our codec, by cantools, and as seen by ``candump -L``;
- the pool mission with the FC as its own process on vcan0 ends within the tolerances of the same
  mission on ``virtual`` (tests/test_mission_run.py); ``candump -L vcan0`` taken throughout it and the
  FC's own can.log, both decoded by ``python -m cantools decode``, agree frame for frame;
- the frame rates of that mission, counted in what the FC received from vcan0, are the ones the bus
  load is computed from;
- a ``cangen`` flood (random ids, DLCs and payloads at the bus's limit for 10 s) plus replayed
  (stale-counter) and truncated ESC status frames on vcan1 during a second mission: the FC survives,
  flags no thruster, and counts (fc.log) and reports (STATUSTEXT) every frame it refused;
- two boxes: the simulator and the FC in separate network namespaces joined by a vxcan pair.

The runs are started together (each lockstep pair keeps about one guest CPU busy, and the guest's
Python start-ups take minutes), then each test waits for its own.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from can_logs import cantools_decode, match_per_id, read_log

from odin_fc.protocol.can import decode, encode, load_database, open_bus
from odin_fc.protocol.can.bus import socketcan_available
from odin_fc.protocol.can.busload import bus_load

pytestmark = pytest.mark.vcan

REPO = Path(__file__).resolve().parents[1]
POOL_PLAN = REPO / "plans" / "pool-stpp2-failed23-ct1.75.json"
FLOOD_PLAN = REPO / "plans" / "min-time.json"  # shorter (17 s): the flood needs a mission, not this one
IFACE = "vcan0"
FLOOD_IFACE = "vcan1"  # the flood mission's bus: the pool mission's own bus stays clean
SPEC = f"socketcan:{IFACE}"
MARK_ID = 0x7FF  # not in the DBC: a marker frame that tells a capture is listening


@pytest.fixture(scope="module")
def vcan0() -> str:
    """The SocketCAN bus spec of vcan0 (skipped where there is none; a failure in the VM step)."""
    if not socketcan_available(IFACE):
        pytest.skip(f"no SocketCAN {IFACE} here (vcan test: python -m tests.vcan_vm runs them in a guest)")
    return SPEC


class Candump:
    """``candump -L IFACE`` into a file, known to listen before ``__enter__`` returns."""

    def __init__(self, path: Path, iface: str = IFACE) -> None:
        self.path = path
        self.iface = iface
        self.proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> Candump:
        self._file = open(self.path, "wb")
        # line-buffered (else the marker waits for a 4 KiB block); an 8 MiB socket buffer so a
        # flood or a slow guest does not make the kernel drop frames before candump reads them
        cmd = ["stdbuf", "-oL", "candump", "-L", "-r", str(8 << 20), self.iface]
        self.proc = subprocess.Popen(cmd, stdout=self._file,
                                     stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
        bus = open_bus(f"socketcan:{self.iface}")
        try:
            deadline = time.monotonic() + 30
            while MARK_ID_TEXT not in self.path.read_text(errors="replace"):
                if self.proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"candump did not start: {self.proc.stderr.read()!r}"
                                       if self.proc.stderr else "candump did not start")
                bus.send(encode_marker())
                time.sleep(0.2)
        finally:
            bus.shutdown()
        return self

    def __exit__(self, *exc: object) -> None:
        assert self.proc is not None
        # A closing marker, waited for: everything sent before it has then been written. Without it
        # SIGINT could stop candump before it read the last frame from its socket (seen in the guest
        # on a loaded host: the last of 120 frames missing from the capture).
        marks = self.path.read_text(errors="replace").count(MARK_ID_TEXT)
        bus = open_bus(f"socketcan:{self.iface}")
        try:
            deadline = time.monotonic() + 30
            while (self.proc.poll() is None and time.monotonic() < deadline
                   and self.path.read_text(errors="replace").count(MARK_ID_TEXT) <= marks):
                bus.send(encode_marker())
                time.sleep(0.2)
        finally:
            bus.shutdown()
        self.proc.send_signal(signal.SIGINT)  # candump flushes and exits on SIGINT
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._file.close()

    def frames(self) -> list[tuple[str, str]]:
        """The captured (ID, DATA) pairs, markers left out."""
        out = []
        for line in self.path.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 3:
                ident, _, data = parts[2].partition("#")
                if int(ident, 16) != MARK_ID:
                    out.append((ident, data))
        return out


MARK_ID_TEXT = f"{MARK_ID:03X}#"


def encode_marker():  # type: ignore[no-untyped-def]
    import can

    return can.Message(arbitration_id=MARK_ID, data=b"\x00", is_extended_id=False)


def _random_values(message, rng: random.Random, k: int) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """Signal values on the signal's grid (offset + n·scale) in its DBC range; k=0 min, 1 max."""
    values: dict[str, float] = {}
    for sig in message.signals:
        lo = sig.minimum if sig.minimum is not None else sig.offset
        hi = sig.maximum if sig.maximum is not None else sig.offset + sig.scale * (2 ** sig.length - 1)
        n_lo = math.ceil((lo - sig.offset) / sig.scale - 1e-9)
        n_hi = math.floor((hi - sig.offset) / sig.scale + 1e-9)
        n = n_lo if k == 0 else n_hi if k == 1 else rng.randint(n_lo, n_hi)
        values[sig.name] = sig.offset + n * sig.scale
    return values


def test_every_dbc_frame_round_trips_through_the_kernel(vcan0, tmp_path):
    db = load_database()
    rng = random.Random(13)
    sent = []
    with Candump(tmp_path / "candump.log") as dump:
        a, b = open_bus(vcan0), open_bus(vcan0)
        try:
            for message in db.messages:
                for k in range(12):
                    values = _random_values(message, rng, k)
                    frame = encode(message.name, **values)
                    a.send(frame)
                    got = b.recv(timeout=2.0)
                    assert got is not None, f"{message.name}: nothing received on {vcan0}"
                    assert (got.arbitration_id, got.dlc, bytes(got.data)) == (
                        message.frame_id, message.length, bytes(frame.data)), message.name
                    assert not got.is_extended_id and not got.is_error_frame
                    name, ours = decode(got)
                    theirs = db.decode_message(got.arbitration_id, got.data, decode_choices=False)
                    assert name == message.name
                    for sig in message.signals:
                        tol = sig.scale / 2
                        assert ours[sig.name] == pytest.approx(values[sig.name], abs=tol), (name, sig.name)
                        assert theirs[sig.name] == pytest.approx(values[sig.name], abs=tol), (name, sig.name)
                    sent.append((f"{message.frame_id:03X}", bytes(frame.data).hex().upper()))
        finally:
            a.shutdown()
            b.shutdown()
    assert len(sent) == 12 * len(db.messages)
    assert dump.frames() == sent  # the kernel's own tool saw exactly these frames, in order


def test_vcan_has_no_controller_so_no_error_states_or_bus_off(vcan0):
    """What vcan can show of CAN errors: an error frame a node sends travels like any frame (the FC
    counts it, tests/test_fc_frames.py); bus-off and error counters need a CAN controller, which vcan
    has not (docs/can-protocol.md: tested on a real can0 only)."""
    import can

    a = can.Bus(interface="socketcan", channel=IFACE)
    b = can.Bus(interface="socketcan", channel=IFACE)
    try:
        try:
            a.send(can.Message(arbitration_id=0x4, is_error_frame=True, data=bytes(8), is_extended_id=False))
            sent = "sent"
        except (can.CanError, OSError) as exc:
            sent = f"refused: {exc}"
        got = b.recv(timeout=2.0)
    finally:
        a.shutdown()
        b.shutdown()
    if sent == "sent":  # then it arrives as an error frame (python-can's sockets take all error classes)
        assert got is not None and got.is_error_frame, got
    details = subprocess.run(["ip", "-details", "link", "show", IFACE], capture_output=True, text=True,
                             check=True).stdout
    assert "vcan" in details and "ERROR-ACTIVE" not in details and "bitrate" not in details, details
    bitrate = subprocess.run(["ip", "link", "set", IFACE, "type", "can", "bitrate", "1000000"],
                             capture_output=True, text=True)
    assert bitrate.returncode != 0  # vcan is not a CAN controller: no bitrate, no error state
    print(f"\nerror frame on {IFACE}: {sent}, received as {got!r}; bitrate: {bitrate.stderr.strip()!r}")


GUEST_START_S = 900.0  # wall s for the vehicle and its FC process to come up (minutes in a TCG guest)
RUN_WAIT_S = 2400.0  # wall s a test waits for its background run
RUN_TIMEOUT = pytest.mark.timeout(RUN_WAIT_S + 120)  # pytest-timeout's 900 s default is per test


class Background:
    """A run in a thread, started once; :meth:`result` waits for it and re-raises its error."""

    def __init__(self, name: str, target: Callable[[], Any]) -> None:
        self.name = name
        self._target = target
        self._out: list[Any] = []
        self._err: list[BaseException] = []
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.wall = math.nan

    def _run(self) -> None:
        start = time.monotonic()
        try:
            self._out.append(self._target())
        except BaseException as exc:  # kept for result()
            self._err.append(exc)
        finally:
            self.wall = time.monotonic() - start

    def start(self) -> Background:
        self._thread.start()
        return self

    def result(self) -> Any:
        self._thread.join(RUN_WAIT_S)
        assert not self._thread.is_alive(), f"{self.name}: not done within {RUN_WAIT_S:.0f} s"
        if self._err:
            raise self._err[0]
        return self._out[0]


@dataclass
class MissionRun:
    """One mission flown on SocketCAN, with ``candump -L`` of its bus taken throughout."""

    code: int
    report: dict[str, Any]
    mission: dict[str, Any]
    out: Path
    candump: Path
    wall: float
    extra: dict[str, Any] = field(default_factory=dict)


def _fly(plan_path: Path, spec: str, out: Path) -> tuple[int, dict[str, Any], dict[str, Any]]:
    """A mission with the FC as its own process on ``spec``; returns (exit code, report, mission.json).

    In-process through MissionRunner (what ``odin-gs mission run`` calls) so that the start-up
    timeouts can be given: in a software-emulated guest, importing the FC takes minutes."""
    from ground_station.mission.runner import MissionOptions, MissionRunner
    from odin_fc.plan import load_plan

    # lean: no report figures and no simulator-side can.log (minutes each in the emulated guest);
    # the FC's own can.log, which these tests read, is kept
    options = MissionOptions(plan_path=plan_path, plan=load_plan(plan_path), out=out, can=spec,
                             fc="process", end_hold=1.0, heartbeat_timeout=GUEST_START_S,
                             artifacts="lean")
    outcome = MissionRunner(options).run()
    report_path = out / "report" / "report.json"
    assert report_path.exists(), f"mission: {outcome}"
    mission = json.loads((out / "mission.json").read_text())
    return outcome.exit_code, json.loads(report_path.read_text()), mission


def _mission(plan_path: Path, iface: str, base: Path,
             during: Callable[[Path], dict[str, Any]] | None = None) -> MissionRun:
    """Fly ``plan_path`` on ``iface`` under candump; ``during(out)`` runs alongside (the flood)."""
    base.mkdir(parents=True, exist_ok=True)
    out = base / "run"
    start = time.monotonic()
    extra: dict[str, Any] = {}
    with Candump(base / "candump.log", iface) as dump:
        if during is None:
            code, report, mission = _fly(plan_path, f"socketcan:{iface}", out)
        else:
            side = Background(f"{iface}-during", lambda: during(out)).start()
            code, report, mission = _fly(plan_path, f"socketcan:{iface}", out)
            extra = side.result()
    return MissionRun(code, report, mission, out, dump.path, time.monotonic() - start, extra)


def _describe(run: MissionRun, iface: str) -> str:
    r = run.report
    if "position_error_m" not in r:  # no playback result (e.g. a failsafe ended it): say how it ended
        return (f"mission on {iface} (FC process): exit {run.code}, {run.wall:.1f} s wall, verdict "
                f"{r.get('verdict')!r}, outcome {r.get('outcome', run.mission.get('outcome'))!r}")
    return (f"mission on {iface} (FC process): exit {run.code}, {run.wall:.1f} s wall, position error "
            f"{r['position_error_m']:.4f} m, attitude error {r['attitude_error_deg']:.3f} deg, consumption "
            f"{r['consumption_actual_As']:.2f} of {r['consumption_planned_As']:.2f} A·s planned, "
            f"outcome {r['outcome']!r}")


# --- the flood (runs alongside the second mission) -------------------------------------------------

BUS_BITRATE = 1_000_000
FLOOD_S = 10.0
#: cangen's gap (ms) for the bus's limit: random DLCs average 4 bytes, 47 + 32 = 79 bits a frame,
#: so 1 Mbit/s carries ~12 700 frames/s; our own frames use ~11 %: the flood takes the rest (~11 000).
FLOOD_GAP_MS = 0.09


def _wait_for_ticks(out: Path, ticks: int, timeout: float) -> None:
    """Until the FC's own log shows it answering ``ticks`` lockstep ticks (its FC_SYNC frames)."""
    log = out / "vehicle" / "fc" / "can.log"
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.exists() and log.read_bytes().count(b" 7F1#") >= ticks:
            return
        time.sleep(1.0)
    raise AssertionError(f"the FC did not answer {ticks} ticks within {timeout:.0f} s ({log})")


def _flood(out: Path) -> dict[str, Any]:
    """Once the mission flies: 10 s of cangen (random everything), and meanwhile ESC status frames
    replayed (same counter: stale) and cut short (bad DLC)."""
    import can

    _wait_for_ticks(out, 400, GUEST_START_S)  # 8 s of vehicle time: diving
    # only the ESC status ids (a kernel filter: this Python must not read the whole flood)
    bus = can.Bus(interface="socketcan", channel=FLOOD_IFACE, receive_own_messages=False,
                  can_filters=[{"can_id": 0x180, "can_mask": 0x7F0, "extended": False}])
    counts: dict[str, Any] = {"stale_sent": 0, "short_sent": 0}
    try:
        # -i: keep going when the queue is full (ENOBUFS) rather than exit; the count is candump's
        gen = subprocess.Popen(["cangen", FLOOD_IFACE, "-g", str(FLOOD_GAP_MS), "-I", "r", "-L", "r",
                                "-D", "r", "-i"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        end = time.monotonic() + FLOOD_S
        k = 0
        while time.monotonic() < end:
            msg = bus.recv(0.1)
            if msg is None or not 0x181 <= msg.arbitration_id <= 0x188 or msg.dlc != 8:
                continue
            k += 1
            if k % 5 == 0:  # the same frame again: its counter repeats (a stale ESC status)
                bus.send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data, is_extended_id=False))
                counts["stale_sent"] += 1
            elif k % 7 == 0:  # the same id, 5 bytes: a bad DLC
                bus.send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data[:5],
                                     is_extended_id=False))
                counts["short_sent"] += 1
        counts["cangen_ran_until_stopped"] = gen.poll() is None  # it did not die early
        gen.send_signal(signal.SIGINT)
        try:
            _, err = gen.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            gen.kill()
            _, err = gen.communicate()
        counts["cangen_exit"] = gen.returncode
        counts["cangen_stderr"] = err.decode(errors="replace")[-500:]
    finally:
        bus.shutdown()
    return counts


# --- two boxes --------------------------------------------------------------------------------------

SIM_NS, FC_NS = "odin-sim-box", "odin-fc-box"
TWO_BOX_S = 4.0  # vehicle s of lockstep across the vxcan pair


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, timeout=60)


def _two_boxes(base: Path) -> dict[str, Any]:
    """The simulator in one network namespace on vxcan0, the FC in another on vxcan1."""
    for ns in (SIM_NS, FC_NS):
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)  # a previous run's
        _ip("netns", "add", ns)
    try:
        subprocess.run(["modprobe", "vxcan"], capture_output=True)
        _ip("link", "add", "vxcan0", "netns", SIM_NS, "type", "vxcan", "peer", "name", "vxcan1",
            "netns", FC_NS)
        _ip("-n", SIM_NS, "link", "set", "vxcan0", "up")
        _ip("-n", FC_NS, "link", "set", "vxcan1", "up")
        links = {ns: subprocess.run(["ip", "-n", ns, "-br", "link"], capture_output=True, text=True,
                                    check=True).stdout for ns in (SIM_NS, FC_NS)}
        epoch = time.time()
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
        sim_out, fc_out = base / "sim", base / "fc"
        sim = subprocess.Popen(["ip", "netns", "exec", SIM_NS, sys.executable, "-m", "sim_bridge.cli",
                                "vehicle", "--can", "socketcan:vxcan0", "--fc", "none",
                                # a batch run (the defaults are ArduSub-style: real time, MAVLink, state)
                                "--fast", "--mavlink", "none", "--fault-endpoint", "none",
                                "--state-dir", "none",
                                "--duration", str(TWO_BOX_S), "--out", str(sim_out),
                                "--sync-timeout", str(GUEST_START_S),
                                "--fc-start-timeout", str(GUEST_START_S), "--log-epoch", repr(epoch)],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
        fc = subprocess.Popen(["ip", "netns", "exec", FC_NS, sys.executable, "-m", "odin_fc.cli", "run",
                               "--can", "socketcan:vxcan1", "--log-dir", str(fc_out), "--log-epoch",
                               repr(epoch), "--sync-timeout", str(GUEST_START_S)],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
        try:
            sim_text = sim.communicate(timeout=2 * GUEST_START_S)[0].decode(errors="replace")
        finally:
            fc.send_signal(signal.SIGTERM)  # the simulator is done: the FC stops on a signal
            try:
                fc_text = fc.communicate(timeout=120)[0].decode(errors="replace")
            except subprocess.TimeoutExpired:
                fc.kill()
                fc_text = fc.communicate()[0].decode(errors="replace")
        return {"sim_exit": sim.returncode, "sim_text": sim_text[-3000:], "fc_text": fc_text[-3000:],
                "links": links, "sim_out": sim_out, "fc_out": fc_out}
    finally:
        for ns in (SIM_NS, FC_NS):  # deleting a namespace deletes its end of the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


# --- the runs, started together ----------------------------------------------------------------------


#: Which run each fixture or test needs (only the selected tests' runs are started: ``-k flood``).
RUN_OF = {"vcan_mission": "pool", "flood_mission": "flood",
          "test_two_boxes_the_simulator_and_the_fc_in_network_namespaces_joined_by_vxcan": "two_box"}


@pytest.fixture(scope="module")
def runs(vcan0, tmp_path_factory, request) -> Iterator[dict[str, Background]]:
    """The pool mission (vcan0), the flood mission (vcan1) and the two-box run, all at once (those
    the selected tests need)."""
    wanted = {RUN_OF[n] for item in request.session.items
              for n in (*getattr(item, "fixturenames", ()), item.name) if n in RUN_OF}
    base = tmp_path_factory.mktemp("vcan-runs")
    home = base / "home"
    home.mkdir()
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ODIN_FC_START_TIMEOUT", str(GUEST_START_S))  # read by the vehicle process's CLI
        mp.setenv("HOME", str(home))
        mp.setenv("MPLBACKEND", "Agg")
        started = {
            "pool": Background("pool", lambda: _mission(POOL_PLAN, IFACE, base / "pool")),
            "flood": Background("flood", lambda: _mission(FLOOD_PLAN, FLOOD_IFACE, base / "flood", _flood)),
        }
        if os.geteuid() == 0 and shutil.which("ip"):
            started["two_box"] = Background("two-box", lambda: _two_boxes(base / "two-box"))
        started = {name: run for name, run in started.items() if name in wanted}
        for run in started.values():
            run.start()
        yield started
        for run in started.values():
            run._thread.join(RUN_WAIT_S)  # no run outlives the module (their processes would linger)


@pytest.fixture(scope="module")
def vcan_mission(runs) -> MissionRun:
    run: MissionRun = runs["pool"].result()
    print("\npool " + _describe(run, IFACE))
    return run


def _assert_like_on_virtual(run: MissionRun) -> None:
    """The tolerances of the same mission on `virtual` (tests/test_mission_run.py)."""
    report = run.report
    assert run.code == 0, report.get("outcome")
    assert report["outcome"].startswith("completed"), report["outcome"]
    assert report["position_error_m"] < 0.10
    assert report["attitude_error_deg"] < 2.0
    assert report["consumption_actual_As"] == pytest.approx(report["consumption_planned_As"], rel=0.02)
    summary = json.loads((run.out / "vehicle" / "summary.json").read_text())
    assert summary["can"] == SPEC and summary["fc_mode"] == "process"


@RUN_TIMEOUT
def test_pool_mission_with_the_fc_process_on_vcan_ends_as_on_virtual(vcan_mission):
    _assert_like_on_virtual(vcan_mission)


@RUN_TIMEOUT
def test_bus_load_measured_on_vcan_is_the_computed_one(vcan_mission):
    from test_can_busload import default_rates

    out = vcan_mission.out
    epoch = json.loads((out / "vehicle" / "summary.json").read_text())["can_log_epoch"]
    # the FC's own log: every frame on the bus once it listens (the candump test below checks that)
    frames = read_log(out / "vehicle" / "fc" / "can.log")
    t0, t1 = epoch + 1.0, frames[-1].time - 1.0  # whole seconds away from the start and the end
    counts: dict[int, int] = {}
    for f in frames:
        if t0 <= f.time < t1:
            counts[f.ident] = counts.get(f.ident, 0) + 1
    db = load_database()
    measured = {db.get_message_by_frame_id(i).name: n / (t1 - t0) for i, n in counts.items()}
    expected = default_rates(sitl=True)
    assert set(measured) == set(expected)
    for name, rate in expected.items():
        if name == "FC_STATUS":  # 1 Hz, plus one frame at each of the mission's few mode changes
            assert rate * 0.97 <= measured[name] <= rate + 12 / (t1 - t0), measured[name]
            continue
        assert measured[name] == pytest.approx(rate, rel=0.03), name
    load = bus_load(measured)
    print(f"\nmeasured on {IFACE}: {load.frames_per_s:.0f} frames per vehicle second, "
          f"{100 * load.load:.1f} % of 1 Mbit/s ({100 * load.load_worst:.1f} % with worst-case stuffing)")
    assert load.load == pytest.approx(bus_load(expected).load, rel=0.03)


@RUN_TIMEOUT
def test_candump_of_the_mission_is_the_fcs_own_log_frame_for_frame(vcan_mission, tmp_path):
    out = vcan_mission.out
    fc_log = out / "vehicle" / "fc" / "can.log"
    assert fc_log.exists(), "the mission gave the FC no log folder"
    # candump's capture through the cantools CLI: every frame on the bus is a DBC message. The FC's
    # log is compared with it byte for byte per id, so it decodes alike (tests/test_can_tooling.py
    # decodes both logs of a run; in the emulated guest one decode of ~70 000 lines takes minutes).
    bus = cantools_decode(vcan_mission.candump, tmp_path, skip_ids=[MARK_ID])
    fc = read_log(fc_log)
    unknown = [f for f in bus if not f.decoded or f.decoded.startswith("Unknown")]
    assert not unknown, unknown[:5]
    # The FC joins while the simulator repeats tick 0 (every 0.5 s until it answers): frames sent
    # before it listened are on the bus only, at most one per repeat and id. Nothing else may be
    # missing, and candump (running before and after) must have every frame the FC logged.
    repeats = sum(1 for f in bus if f.ident == 0x7F0 and f.decoded.startswith("SITL_SYNC(Tick: 0,"))
    match = match_per_id(bus, fc, key="data", max_missing=repeats, max_extra=0)
    print(f"\ncandump -L {IFACE}: {len(bus)} frames; the FC's can.log: {len(fc)}; matched {match.matched}; "
          f"bus only (before the FC listened; {repeats} tick 0 repeats): {sum(match.missing.values())}")
    assert not match.problems, match.problems[:10]
    assert match.matched == len(fc)
    # and each node's direction: the FC sent the commands (T), received the rest (R)
    assert {f.ident for f in fc if f.direction == "T"} == {*range(0x101, 0x109), 0x500, 0x7F1}


@pytest.fixture(scope="module")
def flood_mission(runs) -> MissionRun:
    run: MissionRun = runs["flood"].result()
    print("\nflood " + _describe(run, FLOOD_IFACE) + f"; injected {run.extra}")
    return run


def _fc_frame_report(out: Path) -> dict[str, int]:
    """The FC's closing line in fc.log: "CAN frames refused: N (kind n, ...); unknown ids U; ..."."""
    text = (out / "vehicle" / "fc.log").read_text(errors="replace")
    line = [ln for ln in text.splitlines() if "CAN frames refused:" in ln]
    assert line, f"no frame report in fc.log:\n{text[-2000:]}"
    kinds = re.search(r"refused: \d+ \(([^)]*)\)", line[-1])
    assert kinds is not None, line[-1]
    counts = {k: int(n) for k, n in re.findall(r"([\w-]+) (\d+)", kinds.group(1))}
    counts["unknown ids"] = int(re.search(r"unknown ids (\d+)", line[-1]).group(1))  # type: ignore[union-attr]
    return counts


@RUN_TIMEOUT
def test_the_fc_survives_a_cangen_flood_and_counts_what_it_refused(flood_mission, tmp_path):
    run = flood_mission
    extra = run.extra
    report, mission = run.report, run.mission
    # no crash: the FC flew the mission to its end, and no thruster was flagged
    texts = [e["text"] for e in mission["events"]]
    assert run.code == 0 and report.get("outcome", "").startswith("completed"), \
        (report.get("outcome", mission.get("outcome")), texts[-10:])
    assert not [t for t in texts if "unusable" in t or "FAULT_HOLD" in t], texts
    assert report["position_error_m"] < 0.5  # it still got where it was going (target tolerance)
    # the flood happened: cangen ran until stopped (it exits 1 on SIGINT), and its frames are on the bus
    assert extra["cangen_ran_until_stopped"], extra
    bus = read_log(run.candump, skip_ids=[MARK_ID])
    fc = read_log(run.out / "vehicle" / "fc" / "can.log")
    db_ids = {m.frame_id: m.length for m in load_database().messages}
    on_bus_unknown = sum(1 for f in bus if f.ident not in db_ids)
    assert on_bus_unknown > FLOOD_S * 100, on_bus_unknown  # thousands of random ids
    # the FC received every frame on its bus (its log matches candump's per id: no kernel drops);
    # candump's markers share 0x7FF with whatever cangen sent there: that id is left out of both
    repeats = sum(1 for f in bus if f.ident == 0x7F0 and f.data.startswith("00000000"))
    match = match_per_id(bus, [f for f in fc if f.ident != MARK_ID], max_missing=repeats, max_extra=0)
    assert not match.problems, match.problems[:10]
    # ... and counted each refused one: unknown ids, and known ids with a wrong length
    received = [f for f in fc if f.direction == "R"]
    unknown = sum(1 for f in received if f.ident not in db_ids)
    malformed = sum(1 for f in received if f.ident in db_ids and len(f.data) // 2 != db_ids[f.ident])
    counts = _fc_frame_report(run.out)
    print(f"\nflood on {FLOOD_IFACE}: {len(bus)} frames on the bus ({on_bus_unknown} with ids not in the "
          f"DBC: ~{on_bus_unknown / FLOOD_S / 0.94:.0f} cangen frames/s), {unknown} unknown ids and "
          f"{malformed} bad-DLC frames received by the FC; its report: {counts}")
    assert counts["unknown ids"] == counts.get("unknown", 0) == unknown
    assert counts.get("malformed", 0) == malformed >= extra["short_sent"]
    # A replay is stale only if it lands before the ESC's next frame: in the emulated guest some land
    # after it (seen: 5 of 7), and then they repeat an older counter, which is not "the previous one".
    assert 0 < counts.get("status-stale", 0) <= extra["stale_sent"] + on_bus_unknown, (counts, extra)
    # ... and reported them over MAVLink (STATUSTEXT at the 1st, 10th, 100th ... of a kind)
    for kind in ("unknown", "malformed", "status-stale"):
        assert any(f"refused as {kind}" in t for t in texts), (kind, texts[-20:])


@RUN_TIMEOUT
def test_two_boxes_the_simulator_and_the_fc_in_network_namespaces_joined_by_vxcan(runs):
    if "two_box" not in runs:
        pytest.skip("needs root and iproute2 (ip netns) to create the namespaces")
    got = runs["two_box"].result()
    assert got["sim_exit"] == 0, got["sim_text"]
    # each end of the pair lives in its own namespace, and neither in this one
    assert "vxcan0" in got["links"][SIM_NS] and "vxcan1" not in got["links"][SIM_NS]
    assert "vxcan1" in got["links"][FC_NS] and "vxcan0" not in got["links"][FC_NS]
    assert not Path("/sys/class/net/vxcan0").exists() and not Path("/sys/class/net/vxcan1").exists()
    summary = json.loads((got["sim_out"] / "summary.json").read_text())
    ticks = round(TWO_BOX_S / 0.02)
    assert summary["ticks"] == ticks and summary["commands_received"] >= 8 * ticks, summary
    # every frame crossed the pair: the FC's log is the simulator's, frame for frame, per id
    sim = read_log(got["sim_out"] / "can.log")
    fc = read_log(got["fc_out"] / "can.log")
    repeats = sum(1 for f in sim if f.ident == 0x7F0 and f.data.startswith("00000000"))
    match = match_per_id(sim, fc, max_missing=repeats, max_extra=1)
    assert not match.problems, (match.problems[:10], got["fc_text"][-1000:])
    print(f"\ntwo boxes over vxcan: {ticks} ticks, {len(sim)} frames in the simulator's log, "
          f"{len(fc)} in the FC's, {match.matched} matched; runs {runs['two_box'].wall:.1f} s wall")
