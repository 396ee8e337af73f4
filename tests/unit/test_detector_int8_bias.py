"""Class-logit bias correction of the int8 detector's float heads (services/detector/int8_bias.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from services.detector.int8_bias import class_logit_shift, correct_class_bias

MODELS = Path(__file__).resolve().parents[2] / "deploy" / "models"
FP32 = MODELS / "uavfuse-yolov3-tiny.onnx"
INT8 = MODELS / "uavfuse-yolov3-tiny-int8.onnx"
PER = 9  # tx ty tw th obj + 4 class logits


def _blobs(n=2, hw=(128, 160)):
    rng = np.random.default_rng(0)
    return [rng.random((1, 3, *hw), dtype=np.float32) for _ in range(n)]


def _biases(path):
    g = onnx.load(str(path)).graph
    inits = {t.name: numpy_helper.to_array(t) for t in g.initializer}
    outs = {o.name for o in g.output}
    return {n.output[0]: inits[n.input[2]] for n in g.node if n.op_type == "Conv" and n.output[0] in outs}


def test_correction_removes_the_mean_class_logit_shift_and_nothing_else(tmp_path):
    q = tmp_path / "m-int8.onnx"
    shutil.copy(INT8, q)
    blobs = _blobs()
    before = class_logit_shift(FP32, q, blobs, 4, obj_prob=0.0)  # every position counts
    assert max(float(np.abs(v).max()) for v in before.values()) > 0.05  # int8 does shift the class logits
    for v in before.values():
        assert not v.reshape(-1, PER)[:, :5].any()  # box and objectness channels are never touched
    b0 = _biases(q)
    applied = correct_class_bias(FP32, q, blobs, 4, obj_prob=0.0)
    b1 = _biases(q)
    for o, d in applied.items():
        np.testing.assert_allclose(b0[o] - b1[o], d, atol=1e-6)
    after = class_logit_shift(FP32, q, blobs, 4, obj_prob=0.0)
    assert max(float(np.abs(v).max()) for v in after.values()) < 1e-3  # a constant per channel: removed exactly
    # no target where fp32's objectness is >= 1 - never: no shift
    assert all(not v.any() for v in class_logit_shift(FP32, INT8, blobs[:1], 4, obj_prob=1.0).values())


def test_correction_refuses_a_head_without_a_float_bias(tmp_path):
    """A quantised head conv reads its bias from a DequantizeLinear, not from a float initialiser."""
    m = onnx.load(str(INT8))
    g = m.graph
    head = next(n for n in g.node if n.op_type == "Conv" and n.output[0] == "head_s16")
    bias = next(t for t in g.initializer if t.name == head.input[2])
    q8 = numpy_helper.from_array(np.zeros(numpy_helper.to_array(bias).shape, np.int32), bias.name + "_q")
    sc = numpy_helper.from_array(np.array(1.0, np.float32), bias.name + "_s")
    g.initializer.extend([q8, sc])
    g.node.insert(0, onnx.helper.make_node("DequantizeLinear", [q8.name, sc.name], [bias.name + "_dq"]))
    head.input[2] = bias.name + "_dq"
    q = tmp_path / "m-int8.onnx"
    onnx.save(m, str(q))
    with pytest.raises(ValueError, match="float"):
        correct_class_bias(FP32, q, _blobs(1, (64, 64)), 4)
