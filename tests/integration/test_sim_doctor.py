"""``uavfuse doctor`` against a real router and stand-in agents in another process."""

from __future__ import annotations

import os
import re
import subprocess
import sys

from tests.conftest import ROOT, SITES, free_port, stop_process, uavfuse_cmd

ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
PAPER = str(SITES / "paper.toml")


def _agents(endpoint: str, yaw_error_deg: float, *extra: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "tests.integration.doctor_fake_agents", endpoint, PAPER,
                          str(yaw_error_deg), *extra], cwd=ROOT, env=ENV, stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def _doctor(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(uavfuse_cmd("doctor", *args), cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)


def _offset(stdout: str) -> float:
    m = re.search(r"calibration cam0: .* = ([0-9.]+) px over (\d+) pairs", stdout)
    assert m, stdout
    assert int(m.group(2)) >= 5
    return float(m.group(1))


def test_good_pose_passes_calibration_and_lists_missing_fusion(router):
    agents = _agents(router, 0.0)
    try:
        res = _doctor("--site", PAPER, "--connect", router, "--listen", "2.5")
    finally:
        stop_process(agents)
    out = res.stdout
    assert "[ ok ] camera cam0 on lab: alive" in out and "[ ok ] radar rad0 on lab: alive" in out
    assert "[MISS] fusion service: NOT alive" in out
    assert "[ ok ] camera cam0 on lab: model cam.onnx" in out and "[ ok ] radar rad0 on lab: model radar.onnx" in out
    assert _offset(out) < 10.0 and "[ ok ] calibration cam0" in out
    assert res.returncode == 5  # the fusion service is missing


def test_wrong_camera_yaw_is_flagged(router):
    agents = _agents(router, 3.0)  # camera mounted 3 degrees off what the site file says
    try:
        res = _doctor("--site", PAPER, "--connect", router, "--listen", "2.5")
    finally:
        stop_process(agents)
    assert "[FAIL] calibration cam0" in res.stdout and "POSE WRONG" in res.stdout
    assert _offset(res.stdout) > 20.0
    assert res.returncode == 5


def test_unreachable_router_and_bad_config(tmp_path):
    res = _doctor("--site", PAPER, "--connect", f"tcp/127.0.0.1:{free_port()}", "--listen", "0.5")
    assert res.returncode == 3 and "[FAIL] router" in res.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text(open(PAPER).read().replace("fps = 10.0", "fps = -1.0"))
    res = _doctor("--site", str(bad))
    assert res.returncode == 2 and "cameras.0.fps" in res.stdout


def test_a_radar_whose_scores_cannot_tell_classes_apart_fails(router):
    agents = _agents(router, 0.0, "--uniform-radar")
    try:
        res = _doctor("--site", PAPER, "--connect", router, "--listen", "2.5")
    finally:
        stop_process(agents)
    assert "[FAIL] scores rad0: all" in res.stdout and "uniform class scores" in res.stdout, res.stdout
    assert "[FAIL] scores cam0" not in res.stdout
    assert res.returncode == 5


def test_an_agent_running_without_its_model_fails(router):
    agents = _agents(router, 0.0, "--no-model")
    try:
        res = _doctor("--site", PAPER, "--connect", router, "--listen", "0.5")
    finally:
        stop_process(agents)
    assert "[FAIL] camera cam0 on lab: running WITHOUT its model" in res.stdout, res.stdout
    assert "[ ok ] radar rad0 on lab: model radar.onnx" in res.stdout
    assert res.returncode == 5
