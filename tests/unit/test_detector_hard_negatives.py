"""Detector training aids: hard-negative mining and the weight average (EMA)."""

from __future__ import annotations

import numpy as np
import torch

from services.detector.hard_negatives import mine_hard_negatives
from services.detector.model import build_model
from services.detector.train import ModelEMA

torch.set_num_threads(1)

ANCHORS = np.array([[3, 2], [5, 4], [9, 3], [9, 6], [16, 5], [20, 9], [28, 16], [56, 24], [110, 42]], np.float32)


def _model_with_objectness(bias: float):
    m = build_model(3, "tiny").eval()
    with torch.no_grad():
        for head in (m.out8, m.out16, m.out32):
            conv = head[-1]
            conv.weight.zero_()
            b = conv.bias.view(3, -1)
            b.zero_()
            b[:, 4] = bias  # objectness
            b[:, 5] = bias  # first class
    return m


def test_mining_returns_confident_background_only():
    frames = np.random.default_rng(0).integers(0, 255, (3, 90, 150, 3), np.uint8)
    label = np.array([[0, 40.0, 30.0, 80.0, 60.0, 1.0]], np.float32)  # [class, x1, y1, x2, y2, detectable]
    boxes = [label, np.zeros((0, 6), np.float32), label]
    m = _model_with_objectness(6.0)  # every anchor fires
    hn = mine_hard_negatives(m, frames, boxes, np.array([0, 1, 2]), ANCHORS, 3, per_frame=4)
    assert hn.shape[1] == 5 and len(hn) > 0
    assert set(hn[:, 0].astype(int)) <= {0, 1, 2}
    assert np.bincount(hn[:, 0].astype(int)).max() <= 4
    assert np.all(hn[:, 4] > 0.1)
    # no negative sits on the labelled box in frames 0 and 2 (IoU of its box with the label <= 0.1)
    on_label = hn[np.isin(hn[:, 0], [0, 2])]
    inside = (on_label[:, 1] > 45) & (on_label[:, 1] < 75) & (on_label[:, 2] > 35) & (on_label[:, 2] < 55) & \
             (on_label[:, 3] > 15) & (on_label[:, 3] < 60)
    assert not np.any(inside)
    # a model that fires nowhere yields no negatives
    quiet = mine_hard_negatives(_model_with_objectness(-20.0), frames, boxes, np.array([0, 1]), ANCHORS, 3)
    assert quiet.shape == (0, 5)


def test_ema_averages_weights_and_copies_counters():
    torch.manual_seed(0)
    m = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    ema = ModelEMA(m, decay=0.9, ramp_steps=1)
    before = {k: v.clone() for k, v in ema.module.state_dict().items()}
    with torch.no_grad():
        m[0].weight.add_(1.0)
    m.train()
    m(torch.randn(4, 3))  # moves BN statistics and its batch counter
    ema.update(m)
    d = 0.9 * (1 - np.exp(-1.0))
    got = ema.module.state_dict()
    torch.testing.assert_close(got["0.weight"], d * before["0.weight"] + (1 - d) * m[0].weight.detach())
    torch.testing.assert_close(got["1.running_mean"], d * before["1.running_mean"] + (1 - d) * m[1].running_mean)
    assert int(got["1.num_batches_tracked"]) == int(m[1].num_batches_tracked) == 1
    assert not any(p.requires_grad for p in ema.module.parameters())
