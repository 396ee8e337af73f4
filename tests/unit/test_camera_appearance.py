"""Appearance descriptor: normalised, stable for one target, distinct across targets."""

import cv2
import numpy as np

from services.camera.appearance import DESCRIPTOR_DIM, describe_crops
from services.camera.deepsort import TrackerParams


def _scene(colour, shape, size_px, offset=(0, 0), seed=0):
    rng = np.random.default_rng(seed)
    img = np.full((240, 320, 3), (220, 190, 150), np.uint8)
    cx, cy = 160 + offset[0], 120 + offset[1]
    if shape == "quad":
        cv2.line(img, (cx - size_px, cy - size_px // 2), (cx + size_px, cy + size_px // 2), colour, 2)
        cv2.line(img, (cx - size_px, cy + size_px // 2), (cx + size_px, cy - size_px // 2), colour, 2)
    else:
        cv2.ellipse(img, (cx, cy), (size_px, size_px // 3), 0, 0, 360, colour, -1)
    noise = rng.normal(0, 4, img.shape)
    img = np.clip(img + noise, 0, 255).astype(np.uint8)
    box = [cx - size_px, cy - 0.6 * size_px, cx + size_px, cy + 0.6 * size_px]
    return img, box


def test_shape_and_norm():
    img, box = _scene((30, 30, 200), "quad", 12)
    d = describe_crops(img, [box, [0, 0, 0.5, 0.5], [400, 400, 420, 420], [np.nan, 0, 4, 4]])
    assert d.shape == (4, DESCRIPTOR_DIM) and d.dtype == np.float32
    assert abs(np.linalg.norm(d[0]) - 1) < 1e-5
    assert not np.any(d[1:])  # sub-pixel, outside, non-finite boxes: zero rows
    assert describe_crops(img, np.zeros((0, 4))).shape == (0, DESCRIPTOR_DIM)


def test_same_target_close_across_scale_noise_and_jitter_different_targets_far():
    ref_img, ref_box = _scene((30, 30, 200), "quad", 14)
    ref = describe_crops(ref_img, [ref_box])[0]
    gate = TrackerParams().max_cosine_distance
    for size, off, seed in ((12, (30, -20), 1), (17, (-40, 10), 2), (14, (5, 5), 3)):  # +-20 % scale
        img, box = _scene((30, 30, 200), "quad", size, off, seed)
        box = np.asarray(box) + np.random.default_rng(seed).normal(0, 1.0, 4)
        assert 1 - ref @ describe_crops(img, [box])[0] < gate
    for colour, shape in (((160, 60, 20), "quad"), ((30, 30, 200), "heli"), ((20, 20, 20), "heli")):
        img, box = _scene(colour, shape, 14, seed=5)
        assert 1 - ref @ describe_crops(img, [box])[0] > 2 * gate
