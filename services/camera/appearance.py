"""Cheap appearance descriptor of a detection's image crop, for DeepSORT's cosine matching.

Why this and not a re-identification CNN or the detector's own backbone features: the
detector (an ONNX YOLOv3-tiny) outputs boxes only, and a second network per crop would cost
more than the whole tracker budget on a 2-core CPU. Small UAVs are a few to a few tens of
pixels tall, so what tells two of them apart is mostly colour and coarse shape. The crop is
resized to 16 x 16 (cost independent of box size) and described by

- a joint hue-saturation histogram (8 x 3 bins) plus a value histogram (4 bins), each pixel
  weighted by how much it differs from the crop border's median colour (the local sky; the
  crop is widened by 25 % per side so it has a border of sky), because a small target fills
  little of its own box;
- a 2 x 2-cell histogram of gradient orientations (8 bins, magnitude-weighted) of the grey
  crop: the coarse shape (rotor arms, fuselage, wings);

each block L2-normalised, weighted, concatenated and L2-normalised again: a 60-vector,
about 60 microseconds per detection with OpenCV and numpy. Pure function of the pixels, no I/O.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["DESCRIPTOR_DIM", "describe_crops"]

_SIZE = 16
_H_BINS, _S_BINS, _V_BINS, _ORI_BINS = 8, 3, 4, 8
DESCRIPTOR_DIM = _H_BINS * _S_BINS + _V_BINS + 4 * _ORI_BINS
_COLOUR_WEIGHT, _VALUE_WEIGHT, _SHAPE_WEIGHT = 1.0, 0.5, 0.8
_MASK = np.zeros((_SIZE, _SIZE), np.uint8)
cv2.ellipse(_MASK, (_SIZE // 2, _SIZE // 2), (_SIZE // 2, _SIZE // 2), 0, 0, 360, 255, -1)
_MASK_F = (_MASK > 0).astype(np.float32)
_FG_THRESHOLD, _FG_RAMP = 12.0, 24.0  # grey levels: sensor noise sits below the threshold
_PAD = 0.25  # the crop is widened by this fraction of the box per side, to include local sky


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else v


def _foreground_weight(patch_bgr: np.ndarray) -> np.ndarray:
    """Per-pixel weight in [0, 1]: how far a pixel's colour is from the patch border's median
    (the local sky). Small targets fill little of their box; this keeps the sky out."""
    p = patch_bgr.astype(np.int16)
    border = np.concatenate([p[0], p[-1], p[1:-1, 0], p[1:-1, -1]])
    bg = np.median(border, axis=0)
    diff = np.abs(p - bg).max(axis=2).astype(np.float32)
    wf = np.clip((diff - _FG_THRESHOLD) / _FG_RAMP, 0.0, 1.0)
    if wf.sum() < 3.0:  # nothing stands out (flat or low-light crop): describe the whole ellipse
        wf = _MASK_F
    return wf


def _describe_patch(patch_bgr: np.ndarray) -> np.ndarray:
    hsv = cv2.cvtColor(patch_bgr, cv2.COLOR_BGR2HSV)
    wf = _foreground_weight(patch_bgr).ravel()
    hb = (hsv[..., 0].astype(np.int32) * _H_BINS) // 180
    sb = (hsv[..., 1].astype(np.int32) * _S_BINS) // 256
    vb = (hsv[..., 2].astype(np.int32) * _V_BINS) // 256
    hs = np.bincount((np.minimum(hb, _H_BINS - 1) * _S_BINS + sb).ravel(), weights=wf, minlength=_H_BINS * _S_BINS)
    val = np.bincount(vb.ravel(), weights=wf, minlength=_V_BINS)
    grey = cv2.cvtColor(patch_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    mag, ang = cv2.cartToPolar(gx, gy)
    ori = np.minimum((ang * (_ORI_BINS / (2 * np.pi))).astype(np.int32), _ORI_BINS - 1)
    mag = mag * _MASK_F
    half = _SIZE // 2
    cells = []
    for r in (slice(0, half), slice(half, _SIZE)):
        for c in (slice(0, half), slice(half, _SIZE)):
            cells.append(np.bincount(ori[r, c].ravel(), weights=mag[r, c].ravel(), minlength=_ORI_BINS))
    shape = np.concatenate(cells)
    out = np.concatenate([_COLOUR_WEIGHT * _unit(hs), _VALUE_WEIGHT * _unit(val), _SHAPE_WEIGHT * _unit(shape)])
    return _unit(out).astype(np.float32)


def describe_crops(bgr: np.ndarray, boxes_px) -> np.ndarray:
    """Appearance vectors of boxes in one image.

    Parameters
    ----------
    bgr : (H, W, 3) uint8 image, BGR.
    boxes_px : (N, 4) x1, y1, x2, y2 in that image's pixels.

    Returns
    -------
    (N, DESCRIPTOR_DIM) float32, each row L2-normalised (an all-zero row for a box that lies
    outside the image or is under one pixel).
    """
    boxes = np.asarray(boxes_px, float).reshape(-1, 4)
    out = np.zeros((len(boxes), DESCRIPTOR_DIM), np.float32)
    h, w = bgr.shape[:2]
    for i, (x1, y1, x2, y2) in enumerate(boxes):
        if not np.all(np.isfinite((x1, y1, x2, y2))) or x2 - x1 < 1 or y2 - y1 < 1:
            continue
        px, py = _PAD * (x2 - x1), _PAD * (y2 - y1)
        xa, ya = int(max(np.floor(x1 - px), 0)), int(max(np.floor(y1 - py), 0))
        xb, yb = int(min(np.ceil(x2 + px), w)), int(min(np.ceil(y2 + py), h))
        if xb - xa < 1 or yb - ya < 1:
            continue
        patch = cv2.resize(bgr[ya:yb, xa:xb], (_SIZE, _SIZE), interpolation=cv2.INTER_AREA)
        out[i] = _describe_patch(patch)
    return out
