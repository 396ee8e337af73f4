"""``uavfuse camera evaluate`` on a real labelled video with the shipped ONNX model (the agent's own pipeline).

Reads ``../shared/data/drone-videos/visible/`` (not part of the repository; skipped when absent)
and scores the first 60 frames of one medium-range drone video.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from services.camera.agent import merge_duplicates
from services.camera.detector import OnnxDetector
from services.camera.evaluate import AP_MIN_SCORE
from services.cli import main
from tests.conftest import ROOT

pytest.importorskip("motmetrics")

VIDEOS = ROOT.parent / "shared" / "data" / "drone-videos" / "visible"
VIDEO = VIDEOS / "V_DRONE_002.mp4"
MODEL = ROOT / "deploy" / "models" / "uavfuse-yolov3-tiny-int8.onnx"
FRAMES = 60

pytestmark = pytest.mark.skipif(not VIDEO.is_file(),
                                reason=f"labelled real videos not found at {VIDEOS} (../shared is absent)")


def test_evaluate_scores_the_shipped_model_on_a_real_video(tmp_path):
    out = tmp_path / "figures.json"
    code = main(["camera", "evaluate", "--source", str(VIDEO), "--labels", str(VIDEO.with_suffix(".json")),
                 "--model", str(MODEL), "--json", str(out), "--frames", str(FRAMES), "--threads", "1"])
    assert code == 0
    r = json.loads(out.read_text())
    card = json.loads((ROOT / "deploy" / "models" / "uavfuse-yolov3-tiny.json").read_text())
    assert r["frames"] == FRAMES and r["gt_boxes"] == FRAMES  # one labelled drone in each of these frames
    assert r["model_classes"] == card["classes"] and "quadrotor" in r["classes_scored"]
    assert r["score_threshold"] == card["thresholds"]["score"]
    # this close-ish drone on open sky is found: the figures a broken pipeline or label reader would lose
    assert r["ap50"] > 0.5 and r["recall"] > 0.5 and r["classification_accuracy"] > 0.5
    for k in ("ap50", "ap50_ge16px", "recall", "recall_centre_hit", "classification_accuracy", "idf1"):
        assert 0.0 <= r[k] <= 1.0, k
    assert r["mota"] <= 1.0 and r["unmatched_per_frame"] >= 0.0 and r["id_switches_per_min"] >= 0.0
    assert r["gt_identities"] == 1 and r["frames_per_s"] > 1.0


def test_the_recorded_low_score_boxes_above_the_threshold_are_what_the_agent_alone_gets():
    det = OnnxDetector(MODEL, threads=1)
    cap = cv2.VideoCapture(str(VIDEO))
    checked = 0
    for _ in range(5):
        ok, bgr = cap.read()
        assert ok
        alone = det.detect(bgr)
        a = merge_duplicates(alone.boxes_px, alone.scores, 0.45)
        low = det.detect(bgr, score_threshold=AP_MIN_SCORE)
        keep = low.scores > det.score_threshold
        b = merge_duplicates(low.boxes_px[keep], low.scores[keep], 0.45)
        np.testing.assert_allclose(low.boxes_px[keep][b], alone.boxes_px[a], atol=1e-4)
        checked += len(a)
    cap.release()
    assert checked > 0
