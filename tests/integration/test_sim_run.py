"""``uavfuse sim run``: real router, agents, fusion, recorder and playback processes.

Radar-only runs (``--without camera``) keep most of these tests independent of the trained camera
model; one runs the demo scenario with its cameras and checks the fused class.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.conftest import ROOT, SITES, uavfuse_cmd

ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
pytestmark = pytest.mark.slow


def _scenario(tmp_path: Path, duration_s: float) -> Path:
    p = tmp_path / "short.toml"
    p.write_text(f"""
[scenario]
name = "short"
site = "{SITES / 'paper.toml'}"
duration_s = {duration_s}
seed = 4
radar_dwell_rate_hz = 2.0
camera_fps = 2.0
[[targets]]
class = "helicopter"
params = {{ blades = 2, blade_length_m = 0.3, rate_hz = 30.0 }}
trajectory = {{ type = "hover", center_enu_m = [0.0, 3.4, 2.0], sway_m = 0.1 }}
""")
    return p


def _procs_in(run_dir: Path) -> list[int]:
    """Live processes whose working directory is the run folder (every child of a run)."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            if Path(os.readlink(f"/proc/{d}/cwd")).resolve() == run_dir.resolve():
                with open(f"/proc/{d}/stat") as f:
                    if f.read().rsplit(")", 1)[1].split()[0] != "Z":
                        out.append(int(d))
        except OSError:
            continue
    return out


def _start(tmp_path, duration_s, *extra):
    run_dir = tmp_path / "run"
    p = subprocess.Popen(uavfuse_cmd("sim", "run", str(_scenario(tmp_path, duration_s)), "--without", "camera",
                                     "--run-dir", str(run_dir), "--no-progress", "--json", *extra),
                         cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return p, run_dir


def _wait_playing(run_dir: Path, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        logs = list((run_dir / "logs").glob("play-*.log")) if (run_dir / "logs").is_dir() else []
        if logs and all("playing" in f.read_text() for f in logs):
            return
        time.sleep(0.2)
    raise TimeoutError("playback never started")


def test_radar_only_run_summarises_and_leaves_nothing(tmp_path):
    p, run_dir = _start(tmp_path, 4.0)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err[-2000:]
    s = json.loads(out)
    run = s["run"]
    assert run["crashed"] is None and not run["interrupted"]
    assert set(run["processes"]) >= {"router", "recorder", "radar-rad0", "fusion", "play-cam0", "play-rad0"}
    assert run["processes"]["play-rad0"] == "exited 0"
    assert s["messages"].get("radar_detections", 0) >= 4  # the radar agent processed the played dwells
    assert s["sensors"]["rad0"]["messages_received"] >= 4
    assert "fusion" in run["statuses"] and "error" not in run["statuses"]["fusion"]
    truth = (run_dir / "truth-rad0.jsonl").read_text().splitlines()
    assert json.loads(truth[0])["header"] and len(truth) - 1 == s["sensors"]["rad0"]["ticks"]
    assert _procs_in(run_dir) == []


def test_ctrl_c_tears_everything_down(tmp_path):
    p, run_dir = _start(tmp_path, 60.0, "--report", str(tmp_path / "report"))
    _wait_playing(run_dir)
    assert len(_procs_in(run_dir)) >= 5
    p.send_signal(signal.SIGINT)
    t = time.monotonic()
    out, err = p.communicate(timeout=30)
    assert time.monotonic() - t < 15
    assert json.loads(out)["run"]["interrupted"] is True
    assert p.returncode == 130  # exitcodes.INTERRUPTED: not 0, as if the run had finished
    md = (tmp_path / "report" / "summary.md").read_text()
    assert "(INTERRUPTED: partial)" in md.splitlines()[0] and "RUN INTERRUPTED" in md
    time.sleep(0.3)
    assert _procs_in(run_dir) == []


def test_a_crashed_child_is_named_and_the_rest_stopped(tmp_path):
    p, run_dir = _start(tmp_path, 60.0)
    _wait_playing(run_dir)
    victim = None
    for pid in _procs_in(run_dir):
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            if b"radar\x00--site" in f.read():
                victim = pid
    assert victim is not None
    os.kill(victim, signal.SIGKILL)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 1
    crashed = json.loads(out)["run"]["crashed"]
    assert crashed.startswith("radar-rad0") and "killed by SIGKILL" in crashed
    time.sleep(0.3)
    assert _procs_in(run_dir) == []


def test_the_demo_scenario_fuses_the_right_class(tmp_path):
    """``make demo``'s scenario, first 20 s, cameras and radars as real processes: the fused class is right
    on >= 90 % of the matched alerts (the paper's bar). The cameras alone are right on 36-57 % of their
    detections of these <8 px targets; a camera made confidently wrong there (the crop verifier's class
    opinion on such boxes, 2026-12-21) took the site's ``max`` rule over the radars: 52 %."""
    demo = (ROOT / "deploy" / "scenarios" / "city-demo.toml").read_text()
    assert 'duration_s = 40.0' in demo and 'site = "../sites/demo.toml"' in demo
    scen = tmp_path / "demo20.toml"
    scen.write_text(demo.replace("duration_s = 40.0", "duration_s = 20.0")
                    .replace('site = "../sites/demo.toml"', f'site = "{SITES / "demo.toml"}"'))
    p = subprocess.run(uavfuse_cmd("sim", "run", str(scen), "--run-dir", str(tmp_path / "run"), "--no-progress",
                                   "--json"), cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, p.stderr[-2000:]
    fused = json.loads(p.stdout)["evaluation"]["fused"]
    assert fused["alerts_matched"] >= 30 and fused["detection_rate"] >= 0.8, fused
    assert fused["fraction_correct"] >= 0.90, fused
