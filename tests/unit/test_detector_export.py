"""Smoke train (a few steps) with resume, ONNX export: torch and onnxruntime agree; the shipped model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from common.camera_model import K_from_fov, PinholeCamera
from services.camera.detector import OnnxDetector
from services.detector.evaluate import average_precision
from services.detector.export import OPSET, export_onnx, quantise_int8, sensitive_nodes
from services.detector.train import TrainConfig, load_checkpoint, train
from simulators.camera_render import render_frame
from simulators.environment import Environment
from simulators.targets import TargetState, draw_params

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "deploy" / "models" / "uavfuse-yolov3-tiny.onnx"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("det")
    cfg = TrainConfig(out_dir=str(out), train_frames=6, eval_frames=2, batch=4, crop_px=64, epochs=1,
                      crops_per_frame=2, warmup_steps=1, log_every=1, ckpt_every=1, threads=1)
    ckpt = train(cfg, resume=False)
    return cfg, ckpt


def test_smoke_train_writes_checkpoint_and_resumes(smoke):
    cfg, ckpt = smoke
    ck = torch.load(ckpt, weights_only=False)
    assert ck["step"] == 3 and len(ck["anchors"]) == 9 and ck["history"]
    cfg2 = TrainConfig(**{**cfg.__dict__, "epochs": 2})
    ck2 = torch.load(train(cfg2, resume=True), weights_only=False)
    assert ck2["step"] == 6  # continued from step 3, not restarted
    assert not torch.equal(ck2["model"]["out8.1.weight"], ck["model"]["out8.1.weight"])


def test_torch_and_onnxruntime_agree(smoke, tmp_path):
    _, ckpt = smoke
    onnx_path = tmp_path / "m.onnx"
    card_path = export_onnx(ckpt, onnx_path)
    card = json.loads(card_path.read_text())
    model, _ = load_checkpoint(ckpt)
    H, W = card["input"]["size_hw"]
    x = np.random.default_rng(0).random((1, 3, H, W), dtype=np.float32)
    with torch.no_grad():
        ref = [t.numpy() for t in model(torch.from_numpy(x))]
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    got = sess.run(card["outputs"]["names"], {card["input"]["name"]: x})
    for a, b in zip(ref, got):
        assert a.shape == b.shape
        np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-3)
    assert onnx.load(str(onnx_path)).opset_import[0].version >= 17 and OPSET >= 17
    # the runtime detector reads the card and returns well-formed detections in source pixels
    det = OnnxDetector(onnx_path, threads=1, score_threshold=0.0)
    out = det.detect(np.full((720, 1280, 3), 128, np.uint8))
    assert out.boxes_px.shape[1] == 4 and out.class_probs.shape[1] == len(card["classes"]) == 4
    assert np.all(out.boxes_px[:, [0, 2]] <= 1280) and np.all(out.boxes_px[:, [1, 3]] <= 720)


def test_checkpoint_carries_the_weight_average_and_export_uses_it(smoke):
    _, ckpt = smoke
    ck = torch.load(ckpt, weights_only=False)
    assert ck["ema"] is not None and ck["ema_updates"] == ck["step"]
    model, _ = load_checkpoint(ckpt)
    for k, v in model.state_dict().items():
        torch.testing.assert_close(v, ck["ema"][k])


def test_free_input_size_keeps_the_training_scale_on_large_frames(smoke, tmp_path):
    _, ckpt = smoke
    card = json.loads(export_onnx(ckpt, tmp_path / "dyn.onnx").read_text())
    assert card["input"]["dynamic_hw"] and card["input"]["source_scale"] == 0.5
    det = OnnxDetector(tmp_path / "dyn.onnx", threads=1, score_threshold=0.0)
    assert card["input"]["fit"] == "pad32" and card["input"]["size_hw"] == [512, 640]
    assert det.input_size_for((720, 1280)) == (384, 640)  # 1280x720 at 0.5, as before
    assert det.input_size_for((512, 640)) == (512, 640)  # a 640x512 real camera at its own scale
    assert det.input_size_for((480, 640)) == (480, 640)  # never enlarged past 1
    assert det.input_size_for((600, 800)) == (480, 640)  # the largest scale that fits (0.8)
    assert det.input_size_for((1080, 1920)) == (544, 960)  # not 1/3: the training scale 0.5
    assert det.input_size_for((4320, 7680)) == det.max_size_hw  # bounded
    big = np.random.default_rng(0).integers(0, 255, (1080, 1920, 3), np.uint8)
    blob, s, pad = det.preprocess(big)
    assert blob.shape == (1, 3, 544, 960) and s == 0.5 and pad == (0, 2)
    # torch and onnxruntime agree at the free size too
    model, _ = load_checkpoint(ckpt)
    with torch.no_grad():
        ref = [t.numpy() for t in model(torch.from_numpy(blob))]
    for a, b in zip(ref, det.infer(blob)):
        np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-3)
    out = det.detect(big)
    assert np.all(out.boxes_px[:, [0, 2]] <= 1920) and np.all(out.boxes_px[:, [1, 3]] <= 1080)
    # a fixed-size export (as a foreign model would be) always letterboxes into its card's size
    export_onnx(ckpt, tmp_path / "fixed.onnx", dynamic_hw=False)
    fixed = OnnxDetector(tmp_path / "fixed.onnx", threads=1)
    assert fixed.source_scale is None and fixed.input_size_for((1080, 1920)) == (512, 640)
    assert fixed.preprocess(big)[0].shape == (1, 3, 512, 640)


def test_int8_keeps_the_sensitive_convs_in_float(smoke, tmp_path):
    cfg, ckpt = smoke
    export_onnx(ckpt, tmp_path / "m.onnx")
    names = sensitive_nodes(tmp_path / "m.onnx")
    assert len(names) == 4 and any("stem.0" in n for n in names)
    data = Path(cfg.out_dir) / "data" / f"train_seed{cfg.train_seed}_n{cfg.train_frames}"
    q = quantise_int8(tmp_path / "m.onnx", n_frames=2, data_dir=data, calibrate_method="percentile",
                      exclude_nodes=names)
    g = onnx.load(str(q)).graph
    dq_out = {n.output[0] for n in g.node if n.op_type == "DequantizeLinear"}
    convs = {n.name: n for n in g.node if n.op_type == "Conv"}
    for name, node in convs.items():
        assert (node.input[1] in dq_out) == (name not in names), name  # int8 weights except the excluded
    with pytest.raises(ValueError):
        quantise_int8(tmp_path / "m.onnx", n_frames=2, data_dir=data, calibrate_method="magic")


def test_average_precision_counts_hits_misses_and_false_alarms():
    f = {"gt_boxes": np.array([[0, 0, 10, 20], [50, 50, 60, 70.0]]), "gt_cls": np.array([0, 0]),
         "gt_detectable": np.array([True, False]),
         "det_boxes": np.array([[0, 0, 10, 20], [100, 100, 110, 120.0]]), "det_scores": np.array([0.9, 0.8]),
         "det_cls": np.array([0, 0])}
    assert average_precision([f], 0, 0.5) == pytest.approx(0.5, abs=0.01)  # one of two found, FP ranked after
    assert average_precision([f], 0, 0.5, detectable_only=True) == pytest.approx(1.0)
    assert average_precision([f], 1, 0.5) is None


@pytest.mark.skipif(not SHIPPED.exists(), reason="no shipped model yet")
def test_shipped_model_card_and_a_clear_day_target():
    card = json.loads(SHIPPED.with_suffix(".json").read_text())
    m = onnx.load(str(SHIPPED))
    assert m.opset_import[0].version >= 17
    assert m.graph.input[0].name == card["input"]["name"] == "images"
    assert [o.name for o in m.graph.output] == card["outputs"]["names"]
    assert SHIPPED.stat().st_size < 20e6
    for key in ("classes", "anchors_px", "training", "metrics"):
        assert key in card or key in card["outputs"]
    # a 1280x720 day frame with a quadrotor ~40 px wide is detected at the right place
    K = K_from_fov(1280, 720, np.radians(60), 2 * np.arctan(np.tan(np.radians(30)) * 720 / 1280))
    cam = PinholeCamera.from_pose(K, [0, 0, 20.0], 0.3, np.radians(10), 0.0, (1280, 720))
    params = draw_params("quadrotor", np.random.default_rng(3))
    o, d = cam.pixel_to_ray(np.array([[700.0, 330.0]]))
    st = TargetState(0, params, 0.0, o + d[0] * cam.focal_px * params.size_m / 40.0, np.zeros(3), 0.7)
    bgr, labels = render_frame(cam, [st], Environment.preset("day"), 0.0, np.random.default_rng(1), background=9)
    out = OnnxDetector(SHIPPED, threads=1).detect(bgr)
    assert len(out) >= 1
    b, g = out.boxes_px[0], np.asarray(labels[0].bbox_px)
    inter = np.prod(np.clip(np.minimum(b[2:], g[2:]) - np.maximum(b[:2], g[:2]), 0, None))
    iou = inter / (np.prod(b[2:] - b[:2]) + np.prod(g[2:] - g[:2]) - inter)
    assert iou > 0.5
