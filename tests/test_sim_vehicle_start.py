"""Issue 16: ``odin-sim vehicle`` starts like ArduSub's SITL (real time, until stopped, MAVLink out to
UDP 14550 plus a TCP server on 5760, a banner), and ``odin-gs`` connects to it by default."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

from sitl_process import sitl_vehicle

from ground_station.link import DEFAULT_VEHICLE_URL, GroundConnection, param_get, param_set
from sim_bridge.cli import _mavlink, _speedup, banner, build_parser


def _vehicle_args(*argv: str):
    return build_parser().parse_args(["vehicle", *argv])


def test_defaults_are_ardusub_style_and_the_ground_station_matches():
    args = _vehicle_args()
    assert _speedup(args) == 1.0 and args.duration is None  # real time, until stopped
    assert _mavlink(args) == "udpout:127.0.0.1:14550,tcpin:127.0.0.1:5760"
    assert args.fault_endpoint == "127.0.0.1:14560"
    assert args.state_dir == Path("runs") / "sitl-state"
    # the ground station's default is the other side of the vehicle's TCP server
    assert DEFAULT_VEHICLE_URL == "tcp:127.0.0.1:5760"
    assert _mavlink(_vehicle_args("--bind", "0.0.0.0")) == "udpout:127.0.0.1:14550,tcpin:0.0.0.0:5760"
    # the old behaviours stay behind flags
    fast = _vehicle_args("--fast", "--duration", "60", "--mavlink", "none", "--state-dir", "none")
    assert _speedup(fast) is None and fast.duration == 60.0 and _mavlink(fast) is None
    assert fast.state_dir is None
    assert _speedup(_vehicle_args("--speedup", "20")) == 20.0


def test_banner_names_endpoints_bus_state_plan_and_what_to_type():
    from sim_bridge.cli import _vehicle  # noqa: F401  (the banner is printed by it)
    from sim_bridge.launcher import LaunchConfig
    from sim_bridge.simulator import SimConfig

    cfg = LaunchConfig(sim=SimConfig(duration=None), mavlink="udpout:127.0.0.1:14550,tcpin:127.0.0.1:5760",
                       fault_endpoint="127.0.0.1:14560", state_dir=Path("runs/sitl-state"),
                       out=Path("runs/x"))
    text = banner(cfg, 1.0)
    for words in ("real time", "until Ctrl-C", "udpout:127.0.0.1:14550", "tcpin:127.0.0.1:5760",
                  "udpin:127.0.0.1:14560", cfg.can, "runs/sitl-state", "plan",
                  "odin-gs console", "mavproxy.py", "QGroundControl"):
        assert words in text, words
    assert "odin-gs console --url" not in text  # the default port: no option needed
    fast = banner(LaunchConfig(sim=SimConfig(duration=5.0), mavlink=None), None)
    assert "as fast as possible" in fast and "MAVLink    none" in fast and "Next" not in fast


def test_vehicle_runs_in_real_time_until_sigterm_and_keeps_its_state(tmp_path):
    with sitl_vehicle(tmp_path) as v:
        v.wait_for_line("Next, in another terminal")
        text = "\n".join(v.lines)
        assert f"tcpin:127.0.0.1:{v.tcp}" in text and f"udpout:127.0.0.1:{v.udp_out}" in text
        assert f"odin-gs console --url tcp:127.0.0.1:{v.tcp}" in text
        assert str(tmp_path / "state") in text
        # TCP server and UDP out both serve a ground station
        with GroundConnection(v.tcp_url) as gc:
            gc.wait_heartbeat(60)
            param_set(gc, "DIVE_DEPTH", 2.25)
        with GroundConnection(f"udpin:127.0.0.1:{v.udp_out}") as gc:
            hb = gc.wait_heartbeat(10)  # the vehicle sends first: a listening GCS connects by itself
            assert hb.type != gc.d.MAV_TYPE_GCS
        time.sleep(2.0)
        began = time.monotonic()
        v.proc.send_signal(signal.SIGTERM)
        assert v.proc.wait(timeout=30) == 0, "\n".join(v.lines)
        assert time.monotonic() - began < 30
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    # real time: vehicle time close to the wall time it ran (not 10x as fast as possible)
    assert 0.5 < summary["realtime_multiple"] < 1.5, summary["realtime_multiple"]
    assert summary["vehicle_time_s"] > 1.5  # it ran until SIGTERM: at least the 2 s slept, at ~real time
    # restarted on the same state dir, the parameter is still set
    with sitl_vehicle(tmp_path) as v:
        v.wait_for_line("Next, in another terminal")
        with GroundConnection(v.tcp_url) as gc:
            gc.wait_heartbeat(60)
            assert param_get(gc, "DIVE_DEPTH") == 2.25
