"""`odin-sim` end to end with the real flight controller: in a thread and as a separate process."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim_bridge.cli import main
from sim_bridge.truth import load_truth

#: A batch run: as fast as possible, no ground link, no fault endpoint, nothing kept (the defaults
#: are ArduSub-style real time with fixed loopback ports: tests/test_sim_vehicle_start.py).
BATCH = ["--fast", "--mavlink", "none", "--fault-endpoint", "none", "--state-dir", "none"]


@pytest.mark.parametrize(("fc", "mode"), [((), "inline"), (("--fc", "thread"), "thread")])
def test_vehicle_with_fc_inline_by_default_or_in_a_thread(tmp_path, capsys, fc, mode):
    out = tmp_path / "run"
    code = main(["vehicle", *BATCH, "--can", "local:cli-test", "--duration", "2", "--seed", "3",
                 "--out", str(out), "--fault", "6:dead@1", *fc])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks"] == 100 and summary["fc_mode"] == mode
    assert summary["commands_received"] == 8 * 100  # the FC sent its 8 commands every tick
    assert summary["faults"] == ["6:dead@1"]
    truth = load_truth(out / "truth.npz")
    assert (truth["fault"][truth["time"] > 1.0, 5] == 1).all()
    assert "fc_cost_per_tick" in summary
    assert "run folder" in capsys.readouterr().out


def test_lean_logs_keep_the_exact_truth_only(tmp_path, capsys):
    """Campaigns of thousands of runs keep truth.npz (what the ground station judges by), not the
    40 MB of can.log and truth.csv a mission writes; full stays the default."""
    out = tmp_path / "lean"
    code = main(["vehicle", *BATCH, "--can", "local:cli-lean", "--duration", "1", "--out", str(out),
                 "--logs", "lean"])
    assert code == 0, capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["summary.json", "truth.npz"]
    assert json.loads((out / "summary.json").read_text())["files"] == {"truth": ["truth.npz"]}
    assert load_truth(out / "truth.npz")["time"][-1] == pytest.approx(1.0)
    with pytest.raises(SystemExit) as bad:
        main(["vehicle", *BATCH, "--duration", "1", "--out", str(tmp_path / "x"), "--logs", "some"])
    assert bad.value.code == 2


def test_vehicle_with_fc_as_a_separate_process(tmp_path, capsys):
    out = tmp_path / "proc"
    code = main(["vehicle", *BATCH, "--fc", "process", "--duration", "1", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["can"].startswith("remote:ws://127.0.0.1:")
    assert summary["ticks"] == 50 and summary["commands_received"] >= 8 * 50
    assert (out / "fc.log").exists() and (out / "can_server.log").exists()
    truth = load_truth(out / "truth.npz")
    assert np.isfinite(truth["state"]).all()


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["vehicle", "--fault", "9:dead"], "1..8"),
        (["vehicle", "--fault", "1:melted@3"], "unknown kind"),
        (["vehicle", "--speedup", "-2"], "must be > 0"),
        (["vehicle", "--fast", "--realtime"], "not allowed with"),
    ],
)
def test_bad_arguments_exit_2_with_the_reason(argv, words, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert words in capsys.readouterr().err


def test_bad_bus_exits_2_with_the_reason(tmp_path, capsys):
    code = main(["vehicle", *BATCH, "--can", "serial:/dev/ttyS0", "--duration", "1",
                 "--out", str(tmp_path / "x")])
    assert code == 2
    assert "unknown kind 'serial'" in capsys.readouterr().err


def test_bad_rates_exit_2_with_the_reason(tmp_path, capsys):
    code = main(["vehicle", *BATCH, "--can", "local:rates", "--imu-rate", "70", "--duration", "1",
                 "--out", str(tmp_path / "x")])
    assert code == 2
    assert "imu_rate=70 Hz must divide the physics rate 200 Hz" in capsys.readouterr().err
