"""The mission report's content (verdict first, consumption, failures, labels, captions, plan ids in
hex) and the page as a browser shows it: report.html opened in headless Chromium, every image loaded,
the verdict on the page, a screenshot taken."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ground_station.report import MissionRecord, write_report
from ground_station.report.figures import label_levels
from ground_station.report.recovery import RecoveryInfo, ReplanSegment
from ground_station.report.verdict import classify, honest_outcome
from odin_fc.model import VehicleModel, default_params
from odin_fc.plan import Plan

P = default_params()


@pytest.fixture(autouse=True)
def _headless(monkeypatch, tmp_path):
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")


def _plan(thrust: float, seconds: float, failed: tuple[int, ...] = ()) -> Plan:
    t = np.array([0.0, seconds / 2, seconds / 2, seconds])
    g = np.zeros((4, 8))
    g[:2, [0, 6]] = -thrust  # forward surge
    g[:2, [2, 4]] = thrust
    g[:, [f - 1 for f in failed]] = 0.0
    draft = Plan(t, g, "manual", np.zeros(12), np.zeros(12), failed=failed, params_sha256=P.sha256)
    times, states = VehicleModel(P).simulate(np.zeros(12), draft.thrust_at, seconds, 0.05)
    out = np.isin(np.arange(1, 9), failed)
    bounds = (np.where(out, 0.0, P.thrust_min), np.where(out, 0.0, P.thrust_max)) if failed else None
    return Plan(t, g, "manual", np.zeros(12), states[-1], failed=failed, params_sha256=P.sha256,
                predicted_times=times, predicted_states=states, thrust_bounds=bounds)


def recovered_record(final_offset: float) -> MissionRecord:
    """A synthetic recovered mission: the original plan, thruster 5 stuck at 2.5 N at t = 14 s
    (detected 0.06 s later), a replan from the hold, the vehicle ending ``final_offset`` m off."""
    original = _plan(3.0, 10.0)
    replan = _plan(2.0, 8.0, failed=(6,))
    dt = 0.02
    times = np.arange(0.0, 40.0 + 1e-9, dt)
    states = np.zeros((times.size, 12))
    states[:, 2] = np.clip(times / 5.0, 0.0, 1.0)  # dives to 1 m
    t_play, t_fault, t_resume = 10.0, 14.0, 20.0
    end_xy = np.array([original.xT[0] + final_offset, original.xT[1]])
    moving = times >= t_play
    frac = np.clip((times[moving] - t_play) / 18.0, 0.0, 1.0)  # arrives at the mission end, 28 s
    states[moving, 0] = frac * end_xy[0]
    states[moving, 1] = frac * end_xy[1]
    states[moving, 2] = 1.0 + frac * original.xT[2]
    thrust = np.zeros((times.size, 8))
    setpoint = np.zeros((times.size, 8))
    setpoint[moving, 4] = 3.0
    thrust[moving, 4] = 3.0
    faulted = times >= t_fault
    thrust[faulted, 4] = 2.5
    fault = np.zeros((times.size, 8), dtype=np.int8)
    fault[faulted, 4] = 2  # stuck (sim_bridge.faults.FAULT_CODES)
    ident = {"thruster": 5, "kind": "stuck", "gain": 0.0, "gain_sigma": None, "bias_N": 2.47,
             "bias_sigma_N": 0.05, "thrust_min_N": 2.47, "thrust_max_N": 2.47, "detected_s": t_fault + 0.06,
             "evidence_s": t_fault + 0.02, "reported_s": t_fault + 0.07, "evidence": ["stuck"],
             "text": "thruster 5 stuck at +2.47 ± 0.05 N [+2.47, +2.47] N, detected t=14.060 s (stuck)"}
    anchor = states[int(t_resume / dt)].copy()
    seg = ReplanSegment(replan, t_resume, t_resume + replan.duration, (6,), "stpp", 3.0, 0.2, 3.5, 14.1,
                        anchor=anchor, faults=[ident])
    info = RecoveryInfo(target=np.asarray(original.xT), detections=[(t_fault + 0.06, 5, ident["text"])],
                        segments=[seg], mission_end=t_resume + replan.duration)
    phases = [(0.0, "DISARMED"), (0.5, "ARMED"), (0.52, "DIVE"), (5.0, "SETTLE"), (t_play, "PLAYBACK"),
              (14.06, "FAULT_HOLD"), (t_resume, "PLAYBACK"), (28.0, "PLAN_END_HOLD")]
    return MissionRecord(original, times, states, thrust, P.current(thrust), playback_start=t_play,
                         playback_end=14.06, phases=phases, events=[(0.5, "DISARMED -> ARMED")],
                         faults=[(t_fault, 5, "stuck")], outcome="completed: recovered from the thruster "
                         "failure, new plan played to the end", recovery=info, truth_fault=fault,
                         truth_setpoint=setpoint, identifications=[ident], injected=["5:stuck=2.5@4"],
                         tolerance=0.3)


def test_verdicts_are_honest():
    assert classify("completed: plan played to the end", 0.2, 1.0, 0.3) == "reached"
    assert classify("completed: plan played to the end", 3.87, 1.0, 0.3) == "missed"
    assert classify("completed: plan played to the end", None, 1.0, 0.3) == "missed"
    assert classify("surfaced (failsafe): x", None, 0.1, 0.3) == "surfaced"
    assert classify("surfaced (failsafe): x", None, 0.9, 0.3) == "failed"
    assert classify("aborted by the vehicle", 0.0, 1.0, 0.3) == "failed"
    text = honest_outcome("completed: recovered from the thruster failure", "missed", 3.87, 0.5)
    assert text.startswith("missed:") and "3.87 m from the target" in text and "recovered" in text


def test_report_leads_with_the_verdict_consumption_and_failures(tmp_path):
    record = recovered_record(final_offset=1.5)
    summary = write_report(record, tmp_path / "r")
    doc = json.loads((tmp_path / "r" / "report.json").read_text())
    assert list(doc)[:4] == ["verdict", "verdict_meaning", "outcome", "consumption_total_As"]
    assert doc["verdict"] == "missed" and doc["outcome"].startswith("missed:")
    assert doc["mission_position_error_m"] == pytest.approx(1.5, abs=0.05)
    expected = float(np.sum(record.truth_current.sum(axis=1)[1:] * 0.02))
    assert doc["consumption_total_As"] == pytest.approx(expected, rel=1e-6)
    (row,) = doc["failures"]
    assert row["thruster"] == 5 and row["injected_as"] == "5:stuck=2.5@4"
    assert row["onset_s"] == pytest.approx(13.98, abs=0.03) and row["detected_s"] == pytest.approx(14.06)
    assert "stuck at +2.47" in row["identified_as"] and row["true_thrust_N"] == pytest.approx(2.5)
    assert doc["plan_id"] == f"{record.plan.plan_id:#010x}"
    seg = doc["recovery"]["replanned_segments"][0]
    assert seg["plan_id"] == f"{record.recovery.segments[0].plan.plan_id:#010x}"
    assert "stuck at +2.47" in seg["planned_with"]
    page = (tmp_path / "r" / "report.html").read_text()
    head = page[:page.index("<h2>Failures</h2>")]
    assert "Verdict: <b>MISSED</b>" in head and "Total consumption of the whole mission [A·s]" in head
    assert "Failed thrusters assumed by the original plan" in head
    # Human labels, never raw keys; plan ids in hex only.
    assert "planned_vs_actual_consumption_planned_As" not in page and "_As<" not in page
    assert str(record.plan.plan_id) not in re.sub(r"0x[0-9a-f]{8}", "", page)
    # Every figure: a file, and a caption that says what it is (not the file stem).
    captions = re.findall(r"<figcaption>(.*?)</figcaption>", page)
    images = re.findall(r'<img src="([^"]+)"', page)
    assert len(captions) == len(images) == len(summary["figures"]) == 8
    assert all((tmp_path / "r" / name).stat().st_size > 5000 for name in images)
    for name, caption in zip(images, captions, strict=True):
        assert caption.split(". ", 1)[1] != Path(name).stem and len(caption) > 30
    wanted = {"top_view.png", "consumption_mission.png", "pose_replan1.png", "thrusts_replan1.png"}
    assert wanted <= set(images)


def test_a_recovered_mission_within_tolerance_is_reached(tmp_path):
    summary = write_report(recovered_record(final_offset=0.1), tmp_path / "r")
    assert summary["verdict"] == "reached" and summary["outcome"].startswith("completed")


def test_mode_labels_close_in_time_get_their_own_row():
    rows = label_levels([0.0, 0.5, 0.52, 5.0, 10.0, 14.06, 14.1, 20.0], span=40.0)
    assert rows[1] != rows[2]  # ARMED and DIVE, 0.02 s apart
    assert rows[5] != rows[6]
    assert rows[0] == rows[3] == 0  # far apart: the top row again


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


#: Injected into a copy of the page: after load, record each image's state in the DOM (what
#: ``--dump-dom`` prints once the page's scripts have run).
_PROBE = """<script>
window.addEventListener("load", () => {
  const rows = Array.from(document.images).map(
    i => `${i.getAttribute("src")}|${i.complete}|${i.naturalWidth}`);
  const out = document.createElement("pre");
  out.id = "odin-probe";
  const verdict = (document.getElementById("verdict") || {}).textContent;
  out.textContent = "IMAGES\\n" + rows.join("\\n") + "\\nVERDICT " + verdict;
  document.body.appendChild(out);
});
</script>"""


def test_report_page_in_headless_chromium(tmp_path):
    browser = _chromium()
    if browser is None:
        if os.environ.get("ODIN_REQUIRE_CHROMIUM") or os.environ.get("CI"):
            pytest.fail("Chromium is required here (CI installs it: apt-get install -y chromium)")
        pytest.skip("Chromium is not installed (apt-get install -y chromium)")
    out = tmp_path / "r"
    write_report(recovered_record(final_offset=1.5), out)
    probe = out / "probe.html"
    probe.write_text((out / "report.html").read_text().replace("</body>", _PROBE + "</body>"))
    flags = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
             f"--user-data-dir={tmp_path / 'profile'}", "--allow-file-access-from-files"]
    dom = subprocess.run([*flags, "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()],
                         capture_output=True, text=True, timeout=120, check=True).stdout
    found = re.search(r'<pre id="odin-probe">IMAGES\n(.*?)\nVERDICT (.*?)</pre>', dom, re.S)
    assert found, dom[-2000:]
    rows = [line.split("|") for line in found.group(1).splitlines()]
    assert len(rows) == 8
    for src, complete, width in rows:
        assert complete == "true" and int(width) > 100, f"{src} did not load"
    assert "MISSED" in found.group(2)
    shot = tmp_path / "report.png"
    page = (out / "report.html").as_uri()
    subprocess.run([*flags, "--window-size=1280,2400", f"--screenshot={shot}", page],
                   capture_output=True, timeout=120, check=True)
    assert shot.stat().st_size > 20_000
    # Keep a copy to look at (pytest's tmp dir; ODIN_SCREENSHOT_DIR to keep it elsewhere).
    keep = os.environ.get("ODIN_SCREENSHOT_DIR")
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, Path(keep) / "report.png")
