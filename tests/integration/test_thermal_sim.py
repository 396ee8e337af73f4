"""Thermal cameras in the simulated deployment: the right detector or none, and the whole run.

The thermal camera of ``deploy/sites/paper-thermal.toml`` must be served by a detector whose
card says ``modality = "thermal"``: with only the visible detector in the model directory its
agent refuses to start (exit 6) instead of running the visible model on thermal frames. The
end-to-end run needs the thermal detector (issue 19); until one is shipped it is skipped, and
says so.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from common import exitcodes
from tests.conftest import ROOT, SITES, uavfuse_cmd

VISIBLE = ROOT / "deploy" / "models" / "uavfuse-yolov3-tiny-int8.onnx"


def _env(**extra: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("UAVFUSE_CAMERA_MODEL", "UAVFUSE_MODEL_DIR")}
    return {**env, "PYTHONPATH": str(ROOT), **extra}


def _thermal_model() -> Path | None:
    from services.camera.agent import default_model_path

    old = os.environ.pop("UAVFUSE_CAMERA_MODEL", None)
    try:
        return default_model_path("thermal")
    finally:
        if old is not None:
            os.environ["UAVFUSE_CAMERA_MODEL"] = old


def test_a_thermal_camera_does_not_fall_back_to_the_visible_detector(tmp_path):
    if not VISIBLE.is_file():
        pytest.skip(f"no visible detector at {VISIBLE}")
    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(VISIBLE, models / VISIBLE.name)
    shutil.copy(VISIBLE.with_name("uavfuse-yolov3-tiny.json"), models / "uavfuse-yolov3-tiny.json")
    for name in ("uavfuse-verifier.onnx", "uavfuse-verifier.json"):  # the visible card's crop verifier
        shutil.copy(VISIBLE.with_name(name), models / name)
    proc = subprocess.run(uavfuse_cmd("camera", "--site", str(SITES / "paper-thermal.toml"), "--camera", "tcam0"),
                          cwd=ROOT, env=_env(UAVFUSE_MODEL_DIR=str(models)), capture_output=True, text=True, check=False,
                          timeout=60)
    assert proc.returncode == exitcodes.MODEL_MISSING, proc.stderr[-2000:]
    assert "detector model missing" in proc.stderr
    for name in ("radar_classifier.onnx", "radar_classifier.json"):  # only the thermal camera lacks its model
        shutil.copy(VISIBLE.with_name(name), models / name)
    run = subprocess.run(uavfuse_cmd("sim", "run", str(ROOT / "deploy/scenarios/paper-poor-short-thermal.toml"),
                                     "--run-dir", str(tmp_path / "run"), "--no-progress"),
                         cwd=ROOT, env=_env(UAVFUSE_MODEL_DIR=str(models)), capture_output=True, text=True,
                         check=False, timeout=180)
    assert run.returncode == exitcodes.MODEL_MISSING, run.stderr[-2000:]  # the run says why, not just "failed"
    assert "camera-tcam0" in run.stderr and "exited 6" in run.stderr


@pytest.mark.slow
def test_poor_light_run_with_a_thermal_camera(tmp_path):
    model = _thermal_model()
    if model is None:
        pytest.skip("no thermal detector shipped yet (no model card with modality 'thermal' in the model "
                    "directory); the run would stop with the thermal agent's exit 6")
    proc = subprocess.run(uavfuse_cmd("sim", "run", str(ROOT / "deploy/scenarios/paper-poor-short-thermal.toml"),
                                      "--run-dir", str(tmp_path / "run"), "--no-progress", "--json"),
                          cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    ev = json.loads(proc.stdout)["evaluation"]["sensors"]
    assert ev["cam0"]["detection_rate"] < 0.2  # the visible camera loses the targets at night
    assert ev["tcam0"]["detection_rate"] >= 0.5 and ev["rad0"]["detection_rate"] >= 0.5
