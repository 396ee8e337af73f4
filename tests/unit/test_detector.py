"""Detector: model shapes, loss, a smoke train with resume, ONNX export agreement, runtime decoding."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
import torch
from onnx import TensorProto, helper

from common.messages import CLASSES
from services.camera.detector import OnnxDetector, letterbox
from services.detector.loss import yolo_loss
from services.detector.model import STRIDES, build_model

torch.set_num_threads(1)

ANCHORS = torch.tensor([[3, 2], [5, 4], [9, 3], [9, 6], [16, 5], [20, 9], [28, 16], [56, 24], [110, 42]],
                       dtype=torch.float32)


def test_tiny_heads_have_yolov3_layout():
    m = build_model(3, "tiny").eval()
    with torch.no_grad():
        ys = m(torch.zeros(2, 3, 96, 160))
    assert [tuple(y.shape) for y in ys] == [(2, 24, 96 // s, 160 // s) for s in STRIDES]


def test_darknet53_builds_and_runs():
    m = build_model(3, "darknet53").eval()
    n_conv = sum(isinstance(x, torch.nn.Conv2d) for x in m.backbone.modules())
    assert n_conv == 52
    with torch.no_grad():
        ys = m(torch.zeros(1, 3, 64, 64))
    assert [tuple(y.shape) for y in ys] == [(1, 24, 8, 8), (1, 24, 4, 4), (1, 24, 2, 2)]


def test_loss_fits_one_box_and_ignore_regions_cost_nothing():
    torch.manual_seed(0)
    m = build_model(3, "tiny")
    x = torch.rand(2, 3, 64, 64)
    t = torch.tensor([[0, 1, 20.0, 24.0, 36.0, 30.0], [1, 2, 5.0, 5.0, 40.0, 22.0]])
    opt = torch.optim.Adam(m.parameters(), 3e-3)
    first = None
    for _ in range(40):
        loss, _ = yolo_loss(m(x), t, ANCHORS)
        first = first if first is not None else float(loss.detach())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss) < 0.5 * first
    # an ignore box over a confident prediction removes its objectness penalty
    m.eval()
    with torch.no_grad():
        p = m(x)
        base, _ = yolo_loss(p, t[:0], ANCHORS)
        ign, _ = yolo_loss(p, t[:0], ANCHORS, ignore=t[:, [0, 2, 3, 4, 5]])
    assert float(ign) < float(base)


def test_letterbox_maps_back_to_source():
    img = np.zeros((720, 1280, 3), np.uint8)
    out, s, (dx, dy) = letterbox(img, (384, 640))
    assert out.shape == (384, 640, 3) and s == 0.5 and (dx, dy) == (0, 12)
    assert out[0, 0, 0] == 114 and out[200, 300, 0] == 0


def _concat_model(tmp_path, rows: np.ndarray, size_hw=(64, 96)):
    """A real ONNX graph whose single output is a constant (1, B, 5+C) 'concat' tensor."""
    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, *size_hw])
    out = helper.make_tensor_value_info("output", TensorProto.FLOAT, [1, *rows.shape])
    const = helper.make_node("Constant", [], ["c"], value=helper.make_tensor("v", TensorProto.FLOAT, [1, *rows.shape],
                                                                             rows.ravel().tolist()))
    red = helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0)
    zero = helper.make_node("Mul", ["m", "zc"], ["z"])
    zc = helper.make_tensor("zc", TensorProto.FLOAT, [], [0.0])
    add = helper.make_node("Add", ["c", "z"], ["output"])
    g = helper.make_graph([const, red, zero, add], "g", [inp], [out], initializer=[zc])
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    path = tmp_path / "ext.onnx"
    onnx.save(model, path)
    card = {"classes": list(CLASSES), "input": {"name": "images", "size_hw": list(size_hw)},
            "outputs": {"layout": "concat", "box_format": "cxcywh"}, "thresholds": {"score": 0.3, "nms_iou": 0.5}}
    path.with_suffix(".json").write_text(json.dumps(card))
    return path


def test_concat_layout_decodes_nms_and_unletterboxes(tmp_path):
    rows = np.array([[48, 32, 20, 10, 0.9, 0.1, 0.8, 0.1],   # quadrotor
                     [49, 32, 20, 10, 0.8, 0.1, 0.7, 0.1],   # duplicate: suppressed by NMS
                     [20, 20, 8, 8, 0.9, 0.1, 0.1, 0.7],     # bird
                     [70, 50, 8, 8, 0.2, 0.9, 0.1, 0.1]],    # below the score threshold
                    np.float32)
    det = OnnxDetector(_concat_model(tmp_path, rows), threads=1)
    out = det.detect(np.zeros((128, 192, 3), np.uint8))  # letterbox scale 0.5, no padding
    assert len(out) == 2
    assert list(out.class_ids) == [1, 2]
    np.testing.assert_allclose(out.boxes_px[0], [76, 54, 116, 74], atol=1e-4)
    np.testing.assert_allclose(out.class_probs.sum(1), 1.0)
    assert out.scores[0] == pytest.approx(0.9 * 0.8, rel=1e-5)
    with pytest.raises(ValueError):
        det.detect(np.zeros((10, 10), np.uint8))


def test_raw_heads_decode_places_box_at_the_anchor(tmp_path):
    det = OnnxDetector(_concat_model(tmp_path, np.zeros((1, 8), np.float32)), threads=1)
    det.layout, det.anchors = "raw_heads", ANCHORS.numpy()
    C, H, W = len(det.classes), 64, 96
    heads = [np.full((1, 3 * (5 + C), H // s, W // s), -10.0, np.float32) for s in STRIDES]
    # scale 1 (stride 16), anchor 2 ([20, 9]), cell (x=3, y=2): centre (3.5, 2.5) * 16
    p = heads[1][0].reshape(3, 5 + C, H // 16, W // 16)
    p[2, 0:2, 2, 3] = 0.0
    p[2, 2:4, 2, 3] = np.log(2.0)
    p[2, 4, 2, 3] = 10.0
    p[2, 5 + 1, 2, 3] = 10.0
    boxes, _, cls = det.decode([heads[2], heads[0], heads[1]], 0.5)  # any output order
    assert len(boxes) == 1 and cls[0].argmax() == 1
    np.testing.assert_allclose(boxes[0], [56 - 20, 40 - 9, 56 + 20, 40 + 9], atol=1e-4)


def test_sessions_do_not_spin_wait_unless_asked():
    """Idle spin-waiting pools take the cores from the host's other sessions (BENCHMARKS.md)."""
    from pathlib import Path

    model = Path(__file__).resolve().parents[2] / "deploy" / "models" / "uavfuse-yolov3-tiny-int8.onnx"
    entry = "session.intra_op.allow_spinning"
    quiet = OnnxDetector(model)
    frame = np.zeros((512, 640, 3), np.uint8)
    quiet.detect(frame)  # also the size-specialised sessions
    assert {s.get_session_options().get_session_config_entry(entry) for s in quiet._sessions.values()} == {"0"}
    assert OnnxDetector(model, spin=True).session.get_session_options().get_session_config_entry(entry) == "1"
