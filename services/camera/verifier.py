"""Second look at each detector box: a small ONNX CNN scores its crop as background or one of the classes.

Crops are taken in the detector's letterboxed input pixels (the frame as the network saw
it, so a 1280x720 frame at scale 0.5 and a 640x512 frame at scale 1 give the same crop of
the same target): a square of side ``max(context * longer box side, min_side_px)``
centred on the box, resampled to ``size_px`` x ``size_px``, RGB 0-1, N x 3 x S x S (input
``crops``), with the box's shape as a second input ``shape`` (N x 2: ``log(h_px / 32)``,
``log(w_px / h_px)``). Output ``logits`` (N x K+1): the card's classes, then
``background``. The detector multiplies each box's score by ``1 - p(background)``; with
the detector card's ``verifier.class_weight`` w > 0 its class probabilities become
``p_det * p_crop^w`` renormalised (``p_crop``: the crop's class probabilities without
background) where the box's longer side is at least ``verifier.class_min_px`` input pixels,
else they stay the detector's. A verifier trained with a box head has a second
output ``box`` (N x 4: the label box's centre offset over the box's width and height, log
width and height ratios; card ``box_head``); with the detector card's ``verifier.refine_boxes``
each checked box becomes :func:`refine_boxes` of it.

The card (JSON beside the ONNX file, same stem) holds ``classes``, ``crop`` (``size_px``,
``context``, ``min_side_px``), ``max_boxes`` (boxes checked per frame, best score first;
the rest keep no score) and the training provenance.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

__all__ = ["CropVerifier", "VerifierError", "box_targets", "crop_boxes", "refine_boxes", "shape_features"]

MAX_LOG_RATIO = 1.0  # a refined side is within e^-1 .. e^1 of the detector's


class VerifierError(ValueError):
    """The verifier named by a detector card is missing or malformed."""


def crop_boxes(img: np.ndarray, boxes_px: np.ndarray, size_px: int = 64, context: float = 2.0,
               min_side_px: float = 32.0) -> np.ndarray:
    """(N, S, S, 3) uint8 crops of ``img`` (H, W, 3) around ``boxes_px`` (N, 4 x1 y1 x2 y2, ``img`` pixels)."""
    out = np.empty((len(boxes_px), size_px, size_px, 3), np.uint8)
    for i, (x1, y1, x2, y2) in enumerate(np.asarray(boxes_px, np.float64)):
        side = max(context * max(x2 - x1, y2 - y1), min_side_px)
        k = size_px / side
        m = np.array([[k, 0.0, size_px / 2 - 0.5 * (x1 + x2) * k],
                      [0.0, k, size_px / 2 - 0.5 * (y1 + y2) * k]], np.float32)
        out[i] = cv2.warpAffine(img, m, (size_px, size_px), borderMode=cv2.BORDER_REPLICATE,
                                flags=cv2.INTER_AREA if side > size_px else cv2.INTER_LINEAR)
    return out


def shape_features(boxes_px: np.ndarray) -> np.ndarray:
    """(N, 2) float32: log(box height / 32 px), log(width / height), boxes in input pixels."""
    b = np.asarray(boxes_px, np.float64).reshape(-1, 4)
    w = np.maximum(b[:, 2] - b[:, 0], 1.0)
    h = np.maximum(b[:, 3] - b[:, 1], 1.0)
    return np.column_stack([np.log(h / 32.0), np.log(w / h)]).astype(np.float32)


def box_targets(boxes_px: np.ndarray, label_px: np.ndarray) -> np.ndarray:
    """(N, 4) float32 box-head terms that move ``boxes_px`` onto ``label_px`` (both (N, 4) x1 y1 x2 y2 px):
    centre offset over width and height, log width and height ratios; :func:`refine_boxes` inverts it."""
    w = np.maximum(boxes_px[:, 2] - boxes_px[:, 0], 1.0)
    h = np.maximum(boxes_px[:, 3] - boxes_px[:, 1], 1.0)
    gw = np.maximum(label_px[:, 2] - label_px[:, 0], 1.0)
    gh = np.maximum(label_px[:, 3] - label_px[:, 1], 1.0)
    return np.column_stack([(0.5 * (label_px[:, 0] + label_px[:, 2]) - 0.5 * (boxes_px[:, 0] + boxes_px[:, 2])) / w,
                            (0.5 * (label_px[:, 1] + label_px[:, 3]) - 0.5 * (boxes_px[:, 1] + boxes_px[:, 3])) / h,
                            np.log(gw / w), np.log(gh / h)]).astype(np.float32)


def refine_boxes(boxes_px: np.ndarray, terms: np.ndarray) -> np.ndarray:
    """(N, 4) boxes (x1 y1 x2 y2 px) moved by the box head's ``terms`` (N, 4: dcx / w, dcy / h, log w ratio,
    log h ratio; the ratios clipped to +-``MAX_LOG_RATIO``)."""
    b = np.asarray(boxes_px, np.float64).reshape(-1, 4)
    t = np.asarray(terms, np.float64).reshape(-1, 4)
    w = np.maximum(b[:, 2] - b[:, 0], 1.0)
    h = np.maximum(b[:, 3] - b[:, 1], 1.0)
    cx = 0.5 * (b[:, 0] + b[:, 2]) + t[:, 0] * w
    cy = 0.5 * (b[:, 1] + b[:, 3]) + t[:, 1] * h
    r = np.clip(t[:, 2:], -MAX_LOG_RATIO, MAX_LOG_RATIO)
    hw, hh = 0.5 * w * np.exp(r[:, 0]), 0.5 * h * np.exp(r[:, 1])
    return np.column_stack([cx - hw, cy - hh, cx + hw, cy + hh])


def to_blob(crops_bgr: np.ndarray) -> np.ndarray:
    """(N, S, S, 3) uint8 BGR -> (N, 3, S, S) float32 RGB 0-1."""
    return np.ascontiguousarray(crops_bgr[..., ::-1].transpose(0, 3, 1, 2), dtype=np.float32) / 255.0


class CropVerifier:
    """Target-versus-background probability of detector boxes, run by onnxruntime."""

    def __init__(self, model_path: str | Path, threads: int = 1):
        import onnxruntime as ort

        self.model_path = Path(model_path)
        card_path = self.model_path.with_suffix(".json")
        if not self.model_path.is_file() or not card_path.is_file():
            raise VerifierError(f"verifier model or card missing: {self.model_path} / {card_path}")
        try:
            self.card = json.loads(card_path.read_text())
            crop = self.card["crop"]
            self.size_px, self.context = int(crop["size_px"]), float(crop["context"])
            self.min_side_px = float(crop["min_side_px"])
            self.classes = list(self.card["classes"])
            self.max_boxes = int(self.card.get("max_boxes", 32))
            self.has_box_head = "box_head" in self.card
        except (KeyError, TypeError, ValueError) as e:
            raise VerifierError(f"bad verifier card {card_path}: {e}") from e
        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads)
        so.inter_op_num_threads = 1
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        self.session = ort.InferenceSession(str(self.model_path), so, providers=["CPUExecutionProvider"])
        outs = [o.name for o in self.session.get_outputs()]
        if self.has_box_head and "box" not in outs:
            raise VerifierError(f"verifier card {card_path.name} names a box head, the model has outputs {outs}")
        self._logits_at = outs.index("logits") if "logits" in outs else 0
        self._box_at = outs.index("box") if self.has_box_head else None

    def run(self, img: np.ndarray, boxes_px: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """((N, K+1) class-then-background probabilities, (N, 4) box terms or None without a box head) of
        boxes in input pixels of the letterboxed ``img``."""
        if len(boxes_px) == 0:
            return np.zeros((0, len(self.classes))), (np.zeros((0, 4)) if self.has_box_head else None)
        crops = crop_boxes(img, boxes_px, self.size_px, self.context, self.min_side_px)
        out = self.session.run(None, {"crops": to_blob(crops), "shape": shape_features(boxes_px)})
        logits = out[self._logits_at]
        z = np.exp(logits - logits.max(1, keepdims=True))
        terms = out[self._box_at].astype(np.float64) if self._box_at is not None else None
        return (z / z.sum(1, keepdims=True)).astype(np.float64), terms

    def probs(self, img: np.ndarray, boxes_px: np.ndarray) -> np.ndarray:
        """(N, K+1) class-then-background probabilities of boxes (input pixels of the letterboxed ``img``)."""
        return self.run(img, boxes_px)[0]

    def background_prob(self, img: np.ndarray, boxes_px: np.ndarray) -> np.ndarray:
        """(N,) probability that each box is background (see :meth:`probs`)."""
        return self.probs(img, boxes_px)[:, -1]
