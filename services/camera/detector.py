"""Runtime detector: a YOLOv3 ONNX model run by onnxruntime (no torch), configured by its card.

:class:`OnnxDetector` reads the model card (JSON beside the ``.onnx``: same stem,
``.json``), letterboxes a BGR frame to the model input (RGB, 0-1, N x 3 x H x W, centred
padding of grey 114), runs onnxruntime, decodes the output, applies per-class NMS
(``cv2.dnn.NMSBoxesBatched``) and maps boxes back to source pixels.

Output layouts the card can name (``outputs.layout``):

* ``raw_heads`` (the shipped model; darknet / most YOLOv3 ports): one tensor per scale,
  (N, A*(5+C), H/s, W/s), per anchor (tx, ty, tw, th, objectness, class logits), no
  activation applied. Decoded as YOLOv3 does: centre ``(sigmoid(t) + cell) * stride``,
  size ``anchor * exp(t)``, scores sigmoid. ``anchors_px`` lists every anchor (A per scale,
  small to large); the stride of each output is inferred from its grid size, so output
  order does not matter.
* ``concat`` (ultralytics-style exports): one tensor (N, B, 4+1+C) of decoded boxes in
  input pixels (``box_format`` cxcywh or xyxy; ``normalized`` if 0-1), objectness and class
  probabilities with the sigmoid already applied (``activations_applied``; else logits);
  ``transposed`` for (N, 4+1+C, B); ``objectness: false`` for (N, B, 4+C) layouts.

Input size: a model exported with free height / width (``input.dynamic_hw`` in the card)
is never shrunk below its training scale ``input.source_scale`` (input pixels per source
pixel): a frame whose letterbox to the nominal ``size_hw`` would scale it further (a
1920x1080 frame into 640x384 is 1/3) runs at ``source_scale`` instead, padded up to a
multiple of 32 (1920x1080 at 0.5: 960x544) and bounded by ``MAX_INPUT_HW``, with an
onnxruntime session specialised to that size (free dimensions fixed, so it optimises as a static graph). Frames that fit the
nominal size (1280x720 at 0.5 into 640x384) take the nominal path unchanged. A card with
``input.fit: pad32`` instead runs every frame at the largest scale up to 1 that fits
``size_hw`` (never below ``source_scale``), padded to multiples of 32: with ``size_hw``
512 x 640 a 640x512 frame runs at 1 (640x512), 1280x720 at 0.5 (640x384). Models with a
fixed input (foreign exports) always use the card's ``size_hw``.

Scores: ``score = objectness * max class probability``; ``class_probs`` are the class
sigmoids normalised to sum to one. NMS is per class unless the card sets
``thresholds.nms_class_agnostic`` (one box per object whatever its class).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from services.camera.verifier import refine_boxes

__all__ = ["Detections", "OnnxDetector", "card_path_for", "decode_raw_heads", "letterbox"]


@dataclass(frozen=True)
class Detections:
    """Detections in one frame.

    Attributes
    ----------
    boxes_px : (N, 4) float, x1 y1 x2 y2 in source-image pixels.
    scores : (N,) float in [0, 1], objectness x best class probability.
    class_probs : (N, C) float, class probabilities (rows sum to 1), card class order.
    class_ids : (N,) int, argmax of ``class_probs``.
    """

    boxes_px: np.ndarray
    scores: np.ndarray
    class_probs: np.ndarray
    class_ids: np.ndarray

    def __len__(self) -> int:
        return len(self.scores)


MAX_INPUT_HW = (1088, 1920)  # largest free-size input (a 3840x2160 frame at scale 0.5); card: input.max_size_hw
MAX_SESSIONS = 4  # sessions specialised to input sizes, kept at once


def card_path_for(model_path: str | Path) -> Path:
    """The model card beside an ONNX file (``x.onnx`` -> ``x.json``; ``x-int8.onnx`` may share ``x.json``)."""
    p = Path(model_path)
    own = p.with_suffix(".json")
    if own.exists():
        return own
    if p.stem.endswith("-int8"):
        return p.with_name(p.stem[:-5] + ".json")
    return own


def letterbox(bgr: np.ndarray, size_hw: tuple[int, int], pad_value: int = 114):
    """Resize keeping aspect and pad to ``size_hw`` (centred).

    Returns
    -------
    img : (H, W, 3) uint8 BGR letterboxed image.
    scale : input pixels per source pixel.
    pad_xy : (dx, dy) left / top padding, input pixels. Source = (input - pad) / scale.
    """
    h, w = bgr.shape[:2]
    H, W = size_hw
    s = min(W / w, H / h)
    nw, nh = int(round(w * s)), int(round(h * s))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    img = cv2.resize(bgr, (nw, nh), interpolation=interp) if (nw, nh) != (w, h) else bgr
    dx, dy = (W - nw) // 2, (H - nh) // 2
    img = cv2.copyMakeBorder(img, dy, H - nh - dy, dx, W - nw - dx, cv2.BORDER_CONSTANT,
                             value=(pad_value, pad_value, pad_value))
    return img, s, (dx, dy)


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def decode_raw_heads(outputs: list[np.ndarray], anchors_px: np.ndarray, input_h_px: int, n_classes: int,
                     min_objectness: float, anchors_per_scale: int = 3, image_index: int = 0):
    """Decode YOLOv3 raw heads (one image of a batch) to boxes in input pixels.

    Parameters
    ----------
    outputs : per-scale raw tensors, each (N, A*(5+C), H/s, W/s), any order.
    anchors_px : (S*A, 2) anchor (w, h), input pixels, small to large (A per scale).
    input_h_px : network input height, pixels (the stride of a head is ``input_h_px / H``).
    n_classes : C.
    min_objectness : predictions with sigmoid(objectness) at or below this are dropped.
    image_index : which image of the batch to decode.

    Returns
    -------
    boxes : (M, 4) x1 y1 x2 y2, input pixels; objectness : (M,); class_sigmoids : (M, C).
    """
    C, A = n_classes, anchors_per_scale
    anchors_px = np.asarray(anchors_px, np.float32).reshape(-1, 2)
    grids = sorted(outputs, key=lambda o: -o.shape[2])  # finest grid (smallest stride) first
    boxes, objs, clss = [], [], []
    for s_idx, o in enumerate(grids):
        gh, gw = o.shape[2], o.shape[3]
        stride = input_h_px / gh
        p = o[image_index].reshape(A, 5 + C, gh, gw)
        obj = _sigmoid(p[:, 4])
        keep = obj > min_objectness
        if not np.any(keep):
            continue
        a_idx, gy, gx = np.nonzero(keep)
        t = p[a_idx, :, gy, gx]  # (m, 5+C)
        anc = anchors_px[s_idx * A + a_idx]
        cx = (_sigmoid(t[:, 0]) + gx) * stride
        cy = (_sigmoid(t[:, 1]) + gy) * stride
        w = np.exp(np.minimum(t[:, 2], 10.0)) * anc[:, 0]
        h = np.exp(np.minimum(t[:, 3], 10.0)) * anc[:, 1]
        boxes.append(np.column_stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]))
        objs.append(obj[keep])
        clss.append(_sigmoid(t[:, 5:5 + C]))
    if not boxes:
        return np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros((0, C), np.float32)
    return np.vstack(boxes), np.concatenate(objs), np.vstack(clss)


class OnnxDetector:
    """YOLOv3 inference with onnxruntime.

    Parameters
    ----------
    model_path : the ONNX file; its model card (JSON) must sit beside it.
    threads : onnxruntime intra-op threads.
    score_threshold, nms_iou : override the card's thresholds.
    spin : let the intra-op threads spin-wait after a run (onnxruntime's default). Off here:
        idle spinning pools take the cores from the other cameras' sessions and services on
        the host (BENCHMARKS.md, "detector on real video").
    verifier : run the crop verifier the card names (``verifier.file``, beside the model;
        :mod:`services.camera.verifier`; ``verifier.class_weight``: how much its class opinion
        counts, on boxes whose longer side is at least ``verifier.class_min_px`` input pixels (the
        sizes it was chosen on); ``verifier.refine_boxes``: move each checked box by the verifier's box head); ``False``
        gives the detector's own scores, classes and boxes.
    """

    def __init__(self, model_path: str | Path, threads: int = 2, score_threshold: float | None = None,
                 nms_iou: float | None = None, spin: bool = False, verifier: bool = True):
        self.model_path = Path(model_path)
        self.card = json.loads(card_path_for(self.model_path).read_text())
        self.classes = list(self.card["classes"])
        inp = self.card["input"]
        self.input_name = inp.get("name", "images")
        self.size_hw = (int(inp["size_hw"][0]), int(inp["size_hw"][1]))
        self.pad_value = int(inp.get("pad_value", 114))
        self.rgb = inp.get("color", "RGB").upper() == "RGB"
        self.out = self.card["outputs"]
        self.layout = self.out.get("layout", "raw_heads")
        if self.layout not in ("raw_heads", "concat"):
            raise ValueError(f"unknown output layout {self.layout!r}")
        th = self.card.get("thresholds", {})
        self.score_threshold = float(score_threshold if score_threshold is not None else th.get("score", 0.25))
        self.nms_iou = float(nms_iou if nms_iou is not None else th.get("nms_iou", 0.45))
        self.nms_class_agnostic = bool(th.get("nms_class_agnostic", False))
        self.anchors = np.asarray(self.out.get("anchors_px", []), np.float32).reshape(-1, 2)
        self.anchors_per_scale = int(self.out.get("anchors_per_scale", 3))
        self._threads = int(threads)
        self._spin = bool(spin)
        self.session = self._new_session()
        self._sessions: dict[tuple[int, int], object] = {self.size_hw: self.session}
        dims = self.session.get_inputs()[0].shape
        free_hw = len(dims) == 4 and not all(isinstance(d, int) for d in dims[2:])
        self._free_dims = [d if isinstance(d, str) else None for d in dims[2:]] if free_hw else None
        if free_hw:  # even the nominal size runs on a session specialised to it
            self.session = self._sessions[self.size_hw] = self._new_session(self.size_hw)
        scale = inp.get("source_scale") if inp.get("dynamic_hw", False) else None
        self.source_scale = float(scale) if (scale and free_hw) else None
        self.max_size_hw = tuple(int(v) for v in inp.get("max_size_hw", MAX_INPUT_HW))
        self.fit_pad32 = self.source_scale is not None and inp.get("fit") == "pad32"
        ver = self.card.get("verifier")
        self.verifier, self.verifier_class_weight, self.refine_boxes = None, 0.0, False
        self.verifier_class_min_px = 0.0
        if verifier and ver:  # named by the card: a missing file is an error, never a silent fallback
            from services.camera.verifier import CropVerifier, VerifierError

            self.verifier = CropVerifier(self.model_path.parent / ver["file"], threads=1)
            if self.verifier.classes[:-1] != self.classes:
                raise VerifierError(f"verifier classes {self.verifier.classes} do not match the detector's "
                                    f"{self.classes} + background")
            w = ver.get("class_weight", 0.0)
            if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0.0 <= w <= 100.0:  # NaN fails too
                raise VerifierError(f"verifier.class_weight {w!r} in {self.model_path.name}'s card: "
                                    "expected a number from 0 to 100")
            self.verifier_class_weight = float(w)
            m = ver.get("class_min_px", 0.0)
            if isinstance(m, bool) or not isinstance(m, (int, float)) or not 0.0 <= m <= 10000.0:
                raise VerifierError(f"verifier.class_min_px {m!r} in {self.model_path.name}'s card: "
                                    "expected a number of pixels from 0 to 10000")
            self.verifier_class_min_px = float(m)
            refine = ver.get("refine_boxes", False)
            if not isinstance(refine, bool) or (refine and not self.verifier.has_box_head):
                raise VerifierError(f"verifier.refine_boxes {refine!r} in {self.model_path.name}'s card: expected "
                                    "true or false, and true only for a verifier with a box head")
            self.refine_boxes = refine

    def _new_session(self, size_hw: tuple[int, int] | None = None):
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = self._threads
        so.inter_op_num_threads = 1
        so.add_session_config_entry("session.intra_op.allow_spinning", "1" if self._spin else "0")
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        if size_hw is not None:
            for name, value in zip(self._free_dims, size_hw):
                if name:
                    so.add_free_dimension_override_by_name(name, int(value))
        return ort.InferenceSession(str(self.model_path), so, providers=["CPUExecutionProvider"])

    # -- pieces ---------------------------------------------------------------------
    def input_size_for(self, frame_hw: tuple[int, int]) -> tuple[int, int]:
        """Network input (H, W) pixels for a source frame of ``frame_hw`` (h, w) pixels (see the module notes)."""
        if self.source_scale is None:
            return self.size_hw
        h, w = int(frame_hw[0]), int(frame_hw[1])
        H0, W0 = self.size_hw
        if self.fit_pad32:  # the largest scale <= 1 that fits size_hw, never below source_scale, sides % 32
            s = max(min(W0 / w, H0 / h, 1.0), self.source_scale)
            H, W = -(-round(h * s) // 32) * 32, -(-round(w * s) // 32) * 32
            return min(H, self.max_size_hw[0]), min(W, self.max_size_hw[1])
        if min(W0 / w, H0 / h) >= self.source_scale:
            return self.size_hw
        H = -(-round(h * self.source_scale) // 32) * 32
        W = -(-round(w * self.source_scale) // 32) * 32
        return min(H, self.max_size_hw[0]), min(W, self.max_size_hw[1])  # bounded: a huge frame shrinks to fit

    def preprocess(self, bgr: np.ndarray):
        """BGR uint8 frame -> (blob (1, 3, H, W) float32 0-1, scale, pad_xy)."""
        return self._letterboxed(bgr)[1:]

    def _letterboxed(self, bgr: np.ndarray):
        """BGR uint8 frame -> (letterboxed BGR image, blob, scale, pad_xy); the verifier crops the image."""
        img, s, pad = letterbox(bgr, self.input_size_for(bgr.shape[:2]), self.pad_value)
        return img, cv2.dnn.blobFromImage(img, 1.0 / 255.0, swapRB=self.rgb), s, pad

    def infer(self, blob: np.ndarray) -> list[np.ndarray]:
        hw = (int(blob.shape[2]), int(blob.shape[3]))
        session = self._sessions.get(hw)
        if session is None:
            if len(self._sessions) >= MAX_SESSIONS:  # a source whose frame size keeps changing
                self._sessions = {self.size_hw: self.session}
            session = self._sessions[hw] = self._new_session(hw)
        return session.run(None, {self.input_name: blob})

    def decode(self, outputs: list[np.ndarray], min_score: float,
               input_h_px: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Model outputs (batch of 1) -> (boxes x1y1x2y2 input px (M, 4), objectness (M,), class sigmoids (M, C)).

        ``input_h_px``: height of the input the outputs came from (default the card's ``size_hw``).
        """
        C = len(self.classes)
        if self.layout == "raw_heads":
            H = int(input_h_px) if input_h_px else self.size_hw[0]
            return decode_raw_heads(outputs, self.anchors, H, C, min_score, self.anchors_per_scale)
        return self._decode_concat(outputs[0], C, min_score)

    def _decode_concat(self, o, C, min_score):
        o = np.asarray(o)[0]
        if self.out.get("transposed", False):
            o = o.T
        has_obj = bool(self.out.get("objectness", True))
        applied = bool(self.out.get("activations_applied", True))
        b = o[:, :4].astype(np.float32)
        sc = o[:, 4:].astype(np.float32)
        if not applied:
            sc = _sigmoid(sc)
        obj = sc[:, 0] if has_obj else np.ones(len(o), np.float32)
        cls = sc[:, 1:1 + C] if has_obj else sc[:, :C]
        if self.out.get("normalized", False):
            b = b * np.array([self.size_hw[1], self.size_hw[0]] * 2, np.float32)
        if self.out.get("box_format", "cxcywh") == "cxcywh":
            b = np.column_stack([b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2, b[:, 0] + b[:, 2] / 2,
                                 b[:, 1] + b[:, 3] / 2])
        keep = obj * cls.max(1) > min_score
        return b[keep], obj[keep], cls[keep]

    # -- the whole thing ------------------------------------------------------------
    def detect(self, bgr: np.ndarray, score_threshold: float | None = None) -> Detections:
        """Detect targets in one BGR uint8 frame (H, W, 3); boxes in its pixels."""
        thr = self.score_threshold if score_threshold is None else float(score_threshold)
        if bgr is None or bgr.ndim != 3 or bgr.shape[2] != 3 or bgr.dtype != np.uint8:
            raise ValueError("detect expects an (H, W, 3) uint8 BGR frame")
        img, blob, s, (dx, dy) = self._letterboxed(bgr)
        boxes, obj, cls = self.decode(self.infer(blob), thr, blob.shape[2])
        C = len(self.classes)
        if len(boxes) == 0:
            return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros((0, C)), np.zeros(0, int))
        scores = obj * cls.max(1)
        ids = cls.argmax(1)
        keep = scores > thr
        boxes, scores, cls, ids = boxes[keep], scores[keep], cls[keep], ids[keep]
        if len(boxes):
            xywh = np.column_stack([boxes[:, :2], boxes[:, 2:] - boxes[:, :2]]).astype(np.float32)
            groups = np.zeros_like(ids) if self.nms_class_agnostic else ids
            idx = cv2.dnn.NMSBoxesBatched(xywh.tolist(), scores.astype(np.float32).tolist(),
                                          groups.astype(np.int32).tolist(), thr, self.nms_iou)
            idx = np.asarray(idx, int).ravel()
            idx = idx[np.argsort(-scores[idx])]
            if self.verifier is not None:  # the best max_boxes, each scaled by its crop's target probability
                idx = idx[:self.verifier.max_boxes]
                pv, terms = self.verifier.run(img, boxes[idx])
                scores[idx] *= 1.0 - pv[:, -1]
                big = ((boxes[idx, 2:] - boxes[idx, :2]).max(1) >= self.verifier_class_min_px  # input px
                       if self.verifier_class_weight > 0 else np.zeros(len(idx), bool))
                if big.any():  # the crop's class opinion joins the detector's
                    j = idx[big]
                    pc = pv[big, :-1] / np.maximum(pv[big, :-1].sum(1, keepdims=True), 1e-12)
                    fused = cls[j] / np.maximum(cls[j].sum(1, keepdims=True), 1e-9) \
                        * (pc + 1e-6) ** self.verifier_class_weight
                    cls[j] = fused / fused.sum(1, keepdims=True)
                    ids[j] = cls[j].argmax(1)
                if self.refine_boxes:  # the crop's opinion of where the label box lies
                    boxes[idx] = refine_boxes(boxes[idx], terms)
                idx = idx[scores[idx] > thr]
                idx = idx[np.argsort(-scores[idx], kind="stable")]
            boxes, scores, cls, ids = boxes[idx], scores[idx], cls[idx], ids[idx]
        h, w = bgr.shape[:2]
        boxes = (boxes - np.array([dx, dy, dx, dy], np.float32)) / s
        boxes = np.clip(boxes, 0, [w, h, w, h]).astype(np.float64)
        probs = cls / np.maximum(cls.sum(1, keepdims=True), 1e-9)
        return Detections(boxes, scores.astype(np.float64), probs.astype(np.float64), ids.astype(int))
