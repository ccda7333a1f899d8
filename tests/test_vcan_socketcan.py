"""SocketCAN for real, on ``socketcan:vcan0`` (``vcan``-marked; CI runs them in a guest, tests/vcan_vm.py).

- every DBC frame (commands, ESC status, sensors, lockstep) round trips through the kernel, decoded
  alike by our codec, by cantools, and as seen by ``candump -L``;
- the pool mission with the FC as its own process on vcan0 ends within the tolerances of the same
  mission on ``virtual`` (tests/test_mission_run.py);
- the frame rates of that mission, counted on vcan0, are the ones the bus load is computed from.
"""

from __future__ import annotations

import json
import math
import random
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from odin_fc.protocol.can import decode, encode, load_database, open_bus
from odin_fc.protocol.can.bus import socketcan_available
from odin_fc.protocol.can.busload import bus_load

pytestmark = pytest.mark.vcan

REPO = Path(__file__).resolve().parents[1]
POOL_PLAN = REPO / "plans" / "pool-stpp2-failed23-ct1.75.json"
IFACE = "vcan0"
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


GUEST_START_S = 900.0  # wall s for the vehicle and its FC process to come up (minutes in a TCG guest)


def _fly(out: Path, home: Path) -> tuple[int, dict]:  # type: ignore[type-arg]
    """Run the pool mission on vcan0 with the FC as its own process; returns (exit code, report).

    In-process through MissionRunner (what ``odin-gs mission run`` calls) so that the start-up
    timeouts can be given: in a software-emulated guest, importing the FC takes minutes."""
    from ground_station.mission.runner import MissionOptions, MissionRunner
    from odin_fc.plan import load_plan

    options = MissionOptions(plan_path=POOL_PLAN, plan=load_plan(POOL_PLAN), out=out, can=SPEC,
                             fc="process", end_hold=1.0, heartbeat_timeout=GUEST_START_S)
    result: list[object] = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ODIN_FC_START_TIMEOUT", str(GUEST_START_S))  # read by the vehicle process's CLI
        mp.setenv("HOME", str(home))
        mp.setenv("MPLBACKEND", "Agg")
        flying = threading.Thread(target=lambda: result.append(MissionRunner(options).run()), daemon=True)
        flying.start()
        flying.join(1800)
    assert result, "the mission did not end within 30 min"
    outcome = result[0]
    report_path = out / "report" / "report.json"
    assert report_path.exists(), f"mission: {outcome}"
    return outcome.exit_code, json.loads(report_path.read_text())  # type: ignore[attr-defined]


def _assert_like_on_virtual(code: int, report: dict, out: Path) -> None:  # type: ignore[type-arg]
    """The tolerances of the same mission on `virtual` (tests/test_mission_run.py)."""
    assert code == 0, report.get("outcome")
    assert report["outcome"].startswith("completed"), report["outcome"]
    assert report["position_error_m"] < 0.10
    assert report["attitude_error_deg"] < 2.0
    assert report["consumption_actual_As"] == pytest.approx(report["consumption_planned_As"], rel=0.02)
    summary = json.loads((out / "vehicle" / "summary.json").read_text())
    assert summary["can"] == SPEC and summary["fc_mode"] == "process"


@pytest.fixture(scope="module")
def vcan_mission(vcan0, tmp_path_factory) -> Iterator[tuple[int, dict, Path, Candump]]:  # type: ignore[type-arg]
    """The pool mission on vcan0 (FC process), with ``candump -L vcan0`` running throughout."""
    base = tmp_path_factory.mktemp("vcan-mission")
    out = base / "run"
    start = time.monotonic()
    with Candump(base / "candump.log") as dump:
        code, report = _fly(out, base)
    wall = time.monotonic() - start
    print(f"\npool mission on {vcan0} (FC process): exit {code}, {wall:.1f} s wall, "
          f"position error {report['position_error_m']:.4f} m, attitude error "
          f"{report['attitude_error_deg']:.3f} deg, consumption {report['consumption_actual_As']:.2f} "
          f"of {report['consumption_planned_As']:.2f} A·s planned")
    yield code, report, out, dump


def test_pool_mission_with_the_fc_process_on_vcan_ends_as_on_virtual(vcan_mission):
    code, report, out, _ = vcan_mission
    _assert_like_on_virtual(code, report, out)


def _log_frames(path: Path) -> list[tuple[float, str, str]]:
    """(time, ID, DATA) of every line of a candump -L log (ours adds T/R: ignored)."""
    frames = []
    for line in path.read_text().splitlines():
        stamp, _, frame, *_ = line.split()
        ident, _, data = frame.partition("#")
        frames.append((float(stamp.strip("()")), ident, data))
    return frames


def test_bus_load_measured_on_vcan_is_the_computed_one(vcan_mission):
    from test_can_busload import default_rates

    _, _, out, _ = vcan_mission
    frames = _log_frames(out / "vehicle" / "can.log")
    t0, t1 = 1.0, frames[-1][0] - 1.0  # whole seconds away from the start and the end
    counts: dict[str, int] = {}
    for t, ident, _ in frames:
        if t0 <= t < t1:
            counts[ident] = counts.get(ident, 0) + 1
    db = load_database()
    measured = {db.get_message_by_frame_id(int(i, 16)).name: n / (t1 - t0) for i, n in counts.items()}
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
