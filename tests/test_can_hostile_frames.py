"""Hostile CAN frames from a foreign node at the simulator's ESCs and at the flight controller.

Every id (the DBC's, the rest of the 11-bit space, extended 29-bit ids), DLC 0..8, CAN FD frames
up to 64 bytes, remote and error frames, random payloads. The simulator must never raise, and its
ESC state may change only as the real ESCs' would: on a well-formed THRUSTER_CMD (standard id, data
frame, 4 bytes) to that ESC, which a real ESC obeys whoever sent it. The flight controller's CAN rx
must count what it refuses and never raise (tests/test_fc_frames.py covers classic frames).
"""

from __future__ import annotations

import random
from itertools import count

import can
import numpy as np

from odin_fc.protocol.can import open_bus
from odin_fc.protocol.can.codec import load_database
from sim_bridge import simulator as sim_module
from sim_bridge.simulator import SimConfig, Simulator

_n = count()
IDS = [m.frame_id for m in load_database().messages]
CMD_IDS = dict(sim_module._CMD_INDEX)
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


def hostile_frame(rng: random.Random) -> can.Message:
    """One frame of any kind a foreign node (or a broken controller) can put on the bus."""
    r = rng.random()
    fid = rng.choice(IDS) if r < 0.7 else rng.randrange(0x800) if r < 0.9 else rng.randrange(2**29)
    extended = fid > 0x7FF or rng.random() < 0.05
    fd = rng.random() < 0.15
    n = rng.choice(FD_LENGTHS) if fd else rng.randrange(9)
    kind = rng.random()
    remote = kind < 0.05 and not fd
    return can.Message(arbitration_id=fid, data=b"" if remote else rng.randbytes(n), is_extended_id=extended,
                       is_remote_frame=remote, is_error_frame=0.05 <= kind < 0.1, is_fd=fd,
                       dlc=n if remote else None)


def well_formed_command(msg: can.Message) -> int | None:
    """The ESC index (0..7) a real ESC would obey ``msg`` as, else None."""
    ok = not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame) and len(msg.data) == 4
    return CMD_IDS.get(msg.arbitration_id) if ok else None


def fuzz_simulator(frames: int, seed: int) -> tuple[list[str], list[str], Simulator]:
    """(exceptions, ESC changes no real ESC would make) over ``frames`` hostile frames."""
    bus = open_bus(f"local:hostile-{next(_n)}")
    sim = Simulator(SimConfig(duration=10.0), bus)
    rng = random.Random(seed)
    errors: list[str] = []
    wrong: list[str] = []
    try:
        for k in range(frames):
            msg = hostile_frame(rng)
            before = (list(sim.esc.setpoint), list(sim.esc.armed), list(sim.esc.last_counter))
            try:
                sim._handle(msg, k * 0.001)
            except Exception as exc:
                errors.append(f"{msg}: {exc!r}")
                continue
            after = (list(sim.esc.setpoint), list(sim.esc.armed), list(sim.esc.last_counter))
            index = well_formed_command(msg)
            changed = [i for i in range(8) if any(b[i] != a[i] for b, a in zip(before, after, strict=True))]
            if changed and changed != [index]:
                wrong.append(f"{msg} changed ESC {changed}")
        return errors, wrong, sim
    finally:
        bus.shutdown()


def test_hostile_frames_never_crash_the_simulator_nor_move_an_esc_unasked():
    errors, wrong, sim = fuzz_simulator(20_000, seed=1)
    assert errors == [] and wrong == []
    assert sim.esc.commands_received > 300  # well-formed commands to the ESCs were in the mix (obeyed)
    # The physics still advances with what the ESCs were told, and stays finite.
    assert np.all(np.isfinite(sim.esc.advance(20.0, sim.faults.update(20.0))))


def test_the_frame_harness_notices_a_decoder_without_its_checks(monkeypatch):
    """The harness can fail: a decoder that skips the length/kind checks (the DBC unpacker pads a
    short frame) takes short, long, FD, remote and error frames as commands."""
    specs = sim_module.decode.__globals__["_specs"]

    def careless(msg):
        spec = specs()[1].get(msg.arbitration_id)
        return None if spec is None else (spec.name, spec.unpack(msg.data))

    monkeypatch.setattr(sim_module, "decode", careless)
    errors, wrong, _ = fuzz_simulator(3_000, seed=1)
    assert wrong and not errors


def test_fd_remote_and_error_frames_never_raise_inside_the_fc(tmp_path):
    from test_fc_app import _plan

    from odin_fc.app import FcConfig, FlightController
    from odin_fc.plan import save_plan

    spec = f"local:hostile-fc-{next(_n)}"
    hw = open_bus(spec)
    fc = FlightController(FcConfig(can=spec, plan_file=save_plan(_plan(), tmp_path / "p.json"),
                                   log_dir=tmp_path / "logs"))
    rng = random.Random(2)
    try:
        for _ in range(5_000):
            fc.handle_frame(hostile_frame(rng))
        assert fc.frame_errors.get("error", 0) == 0, fc.frame_errors
        assert fc.frame_errors["malformed"] > 100 and fc.unknown_frames > 100
    finally:
        fc.close()
        hw.shutdown()
    # Every frame went to can.log as what it was: python-can reads the whole log back.
    back = list(can.LogReader(str(tmp_path / "logs" / "can.log")))
    assert len(back) >= 5_000
    assert sum(m.is_fd for m in back) > 300 and sum(m.is_error_frame for m in back) > 100
