"""``uavfuse camera evaluate``: the camera agent's own pipeline scored on a labelled video.

The video is read unpaced (every frame, stamped on the file's clock, see
:class:`services.camera.frame_source.CaptureSource`) and each frame goes through
:meth:`services.camera.agent.CameraAgent.process`, the agent's detector -> class-agnostic NMS
-> appearance -> DeepSORT -> ``CameraDetections`` step, so what is scored is what the agent
publishes. Labels are the JSON of ``../shared/data/drone-videos/README.md``: ``boxes`` per
frame (``[i, x1, y1, x2, y2, ...]`` or null, edge-style pixels), the video's ``class``
(``drone`` means ``quadrotor``) and ``other_boxes`` (targets of other classes), all of which
are ground truth.

Figures (IoU >= 0.5 against the labels as they are; they are loose on small targets):

* ``ap50`` / ``ap50_ge16px``: class-agnostic COCO AP
  (:func:`services.detector.evaluate.average_precision`) of the detector's boxes after the
  agent's class-agnostic NMS, down to ``AP_MIN_SCORE`` (a recorder around the detector keeps
  them; the agent itself sees only the boxes above its threshold, exactly as it would alone,
  since greedy NMS keeps the same high-score boxes at any lower threshold);
* at the agent's threshold, on the published detections: ``recall``, ``recall_centre_hit``
  (the detection's centre lies inside the label box), ``classification_accuracy`` (argmax of
  ``class_scores`` vs the label's class, over matched detections whose class the model and
  the wire both have; ``matched_unscorable`` counts the others) and
  ``unmatched_per_frame`` (false boxes);
* tracking, via motmetrics on the published detections that carry a confirmed track id:
  ``mota``, ``idf1``, ``id_switches`` and ``id_switches_per_min`` (per minute of video), and
  ``idf1_centre_hit`` / ``id_switches_centre_hit`` with a track matching a label when its
  box's centre lies inside the label box (the labels are loose; both figures are reported).
  Ground-truth identities: one target per frame keeps one identity through the video; k
  targets are linked frame to frame by the Hungarian method on centre distance (gate: two
  box sizes), each class stream on its own.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.optimize import linear_sum_assignment

from common import exitcodes
from common.config import SiteConfig
from common.logs import kv, setup_logging
from common.messages import CLASSES
from services.camera.deepsort.iou_matching import iou

__all__ = ["AP_MIN_SCORE", "LabelsFormatError", "VideoLabels", "add_arguments", "evaluate_video",
           "link_identities", "load_video_labels", "run"]

log = logging.getLogger("uavfuse.camera.evaluate")
AP_MIN_SCORE = 0.01  # the detector's boxes down to this score feed the AP curve
LABEL_ALIASES = {"drone": "quadrotor"}
CAMERA_ID = "video"


class LabelsFormatError(ValueError):
    """A labels JSON that does not follow the drone-videos format (names the file and the place)."""


@dataclass(frozen=True)
class VideoLabels:
    """Per-frame ground truth of one labelled video.

    Attributes
    ----------
    name : the video's name.
    fps : frames per second of the video.
    size_wh_px : (width, height), pixels.
    boxes_px : per frame, (G, 4) x1 y1 x2 y2 edge-style pixels.
    classes : per frame, G class names (detector vocabulary: ``drone`` -> ``quadrotor``).
    ids : per frame, (G,) int ground-truth identities (see :func:`link_identities`).
    """

    name: str
    fps: float
    size_wh_px: tuple[int, int]
    boxes_px: list[np.ndarray]
    classes: list[tuple[str, ...]]
    ids: list[np.ndarray]


def _frame_boxes(entry, k: int, path: Path, where: str) -> np.ndarray:
    if entry is None:
        return np.zeros((0, 4))
    if not isinstance(entry, list) or len(entry) < 5 or (len(entry) - 1) % 4 or entry[0] != k:
        raise LabelsFormatError(f"{path} ({where}[{k}]): expected null or [{k}, x1, y1, x2, y2, ...]")
    b = np.asarray(entry[1:], float).reshape(-1, 4)
    if not np.all(np.isfinite(b)) or np.any(b[:, 2:] <= b[:, :2]):
        raise LabelsFormatError(f"{path} ({where}[{k}]): a box is empty or not finite")
    return b


def link_identities(boxes_px: list[np.ndarray], gate_sizes: float = 2.0) -> list[np.ndarray]:
    """Ground-truth identities for one class stream: per frame, (G,) int ids.

    One box per frame throughout keeps identity 0. Otherwise each frame's boxes are matched to
    the last boxes seen (Hungarian on centre distance in units of the mean box size, accepted
    below ``gate_sizes``); an unmatched box starts a new identity.
    """
    if all(len(b) <= 1 for b in boxes_px):
        return [np.zeros(len(b), int) for b in boxes_px]
    out, prev, prev_ids, next_id = [], np.zeros((0, 4)), np.zeros(0, int), 0
    for b in boxes_px:
        ids = np.full(len(b), -1, int)
        if len(b) and len(prev):
            c_now, c_prev = 0.5 * (b[:, :2] + b[:, 2:]), 0.5 * (prev[:, :2] + prev[:, 2:])
            size = 0.5 * ((b[:, 2:] - b[:, :2]).mean(1)[:, None] + (prev[:, 2:] - prev[:, :2]).mean(1)[None])
            cost = np.linalg.norm(c_now[:, None] - c_prev[None], axis=2) / np.maximum(size, 1e-9)
            for i, j in zip(*linear_sum_assignment(cost)):
                if cost[i, j] < gate_sizes:
                    ids[i] = prev_ids[j]
        for i in np.where(ids < 0)[0]:
            ids[i], next_id = next_id, next_id + 1
        out.append(ids)
        if len(b):
            prev, prev_ids = b, ids
    return out


def load_video_labels(path: str | Path) -> VideoLabels:
    """Read a drone-videos labels JSON (format in the module notes)."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as err:
        raise LabelsFormatError(f"{p} (line {err.lineno}): not JSON: {err.msg}") from None
    try:
        n, cls = int(doc["frames"]), str(doc["class"])
        streams = {cls: doc["boxes"], **dict(doc.get("other_boxes") or {})}
        fps, size = float(doc.get("fps") or 30.0), (int(doc["width"]), int(doc["height"]))
    except (KeyError, TypeError, ValueError) as err:
        raise LabelsFormatError(f"{p}: needs frames, class, boxes, width and height ({err})") from None
    boxes = [[] for _ in range(n)]
    classes: list[list[str]] = [[] for _ in range(n)]
    ids = [[] for _ in range(n)]
    for s_idx, (name, entries) in enumerate(streams.items()):
        if not isinstance(entries, list) or len(entries) != n:
            raise LabelsFormatError(f"{p}: {name!r} boxes need one entry per frame ({n})")
        where = "boxes" if s_idx == 0 else f"other_boxes.{name}"
        per_frame = [_frame_boxes(e, k, p, where) for k, e in enumerate(entries)]
        label = LABEL_ALIASES.get(name.lower(), name.lower())
        for k, (b, i) in enumerate(zip(per_frame, link_identities(per_frame))):
            boxes[k].append(b)
            classes[k] += [label] * len(b)
            ids[k].append(i + 100_000 * s_idx)  # each class stream has its own identities
    return VideoLabels(str(doc.get("video", p.stem)), fps, size, [np.vstack(b) for b in boxes],
                       [tuple(c) for c in classes], [np.concatenate(i) for i in ids])


class _RecordingDetector:
    """The agent's detector, run down to ``AP_MIN_SCORE``; the agent gets only what it would get alone."""

    def __init__(self, detector):
        self.detector = detector
        self.classes = list(detector.classes)
        self.last = None

    def detect(self, bgr: np.ndarray):
        full = self.detector.detect(bgr, score_threshold=min(AP_MIN_SCORE, self.detector.score_threshold))
        self.last = full
        keep = full.scores > self.detector.score_threshold  # OnnxDetector keeps scores > threshold
        return replace(full, boxes_px=full.boxes_px[keep], scores=full.scores[keep],
                       class_probs=full.class_probs[keep], class_ids=full.class_ids[keep])


def _video_site(size_wh_px: tuple[int, int], fps: float) -> SiteConfig:
    """A one-camera site for the agent (the pipeline reads only the image size and ids from it)."""
    return SiteConfig.model_validate({
        "site": {"name": "evaluate", "origin": {"lat_deg": 0.0, "lon_deg": 0.0, "alt_m": 0.0}},
        "rooftops": [{"id": CAMERA_ID, "enu_m": [0.0, 0.0, 0.0]}],
        "cameras": [{"id": CAMERA_ID, "rooftop": CAMERA_ID, "image_size_px": list(size_wh_px), "hfov_deg": 60.0,
                     "vfov_deg": 60.0 * size_wh_px[1] / size_wh_px[0],
                     "fps": min(max(fps, 1.0), 240.0)}]})


def _iou_matrix(a_px: np.ndarray, b_px: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) IoU of x1 y1 x2 y2 boxes."""
    if len(a_px) == 0 or len(b_px) == 0:
        return np.zeros((len(a_px), len(b_px)))
    return np.vstack([iou(box, b_px) for box in a_px])


def _centre_distance(gt_px: np.ndarray, det_px: np.ndarray) -> np.ndarray:
    """(len(gt), len(det)) centre distance over the label box's diagonal where the detection's
    centre lies inside the label box, NaN (no match) elsewhere."""
    c = 0.5 * (det_px[:, :2] + det_px[:, 2:])
    g = 0.5 * (gt_px[:, :2] + gt_px[:, 2:])
    diag = np.hypot(gt_px[:, 2] - gt_px[:, 0], gt_px[:, 3] - gt_px[:, 1]).clip(1e-6)
    d = np.linalg.norm(c[None, :, :] - g[:, None, :], axis=2) / diag[:, None]
    inside = ((c[None, :, 0] >= gt_px[:, None, 0]) & (c[None, :, 0] <= gt_px[:, None, 2])
              & (c[None, :, 1] >= gt_px[:, None, 1]) & (c[None, :, 1] <= gt_px[:, None, 3]))
    return np.where(inside, d, np.nan)


def _greedy_match(gt_px: np.ndarray, det_px: np.ndarray, det_scores: np.ndarray, min_iou: float = 0.5):
    """Detections (highest score first) to the free ground truth of highest IoU >= ``min_iou``: {det: gt}."""
    m = _iou_matrix(det_px, gt_px)
    taken, out = set(), {}
    for d in np.argsort(-det_scores, kind="stable"):
        free = [g for g in range(len(gt_px)) if g not in taken]
        if free:
            g = max(free, key=lambda j: m[d, j])
            if m[d, g] >= min_iou:
                taken.add(g)
                out[int(d)] = g
    return out


def _motmetrics():
    try:
        import motmetrics
    except ImportError:
        raise RuntimeError("motmetrics is not installed: pip install motmetrics (it is in the dev extra: "
                           "pip install -e '.[dev]')") from None
    return motmetrics


def evaluate_video(video_path: str | Path, labels: VideoLabels, detector, max_frames: int | None = None,
                   agnostic_nms_iou: float = 0.45, tracker=None) -> dict:
    """Run the camera agent's pipeline unpaced over a labelled video and score it (module notes).

    Parameters
    ----------
    video_path : the video file.
    labels : its labels (:func:`load_video_labels`).
    detector : an ``OnnxDetector`` (or anything with ``classes``, ``score_threshold`` and
        ``detect(bgr, score_threshold=...)``).
    max_frames : stop after this many frames (None: the whole video).
    agnostic_nms_iou : the agent's class-agnostic NMS IoU.
    tracker : the agent's DeepSORT tracker (None: the agent's default).

    Returns
    -------
    dict of figures (JSON-serialisable); raises RuntimeError when motmetrics is missing.
    """
    from common.logs import RejectCounter
    from services.camera.agent import CameraAgent, merge_duplicates
    from services.camera.frame_source import CaptureSource
    from services.detector.evaluate import average_precision

    mm = _motmetrics()
    recorder = _RecordingDetector(detector)
    agent = CameraAgent(_video_site(labels.size_wh_px, labels.fps), CAMERA_ID, recorder, tracker=tracker,
                        agnostic_nms_iou=agnostic_nms_iou)
    scored = set(CLASSES) & set(detector.classes)  # a class the wire or the model lacks cannot be called right
    source = CaptureSource(str(video_path), RejectCounter(log), fallback_fps=labels.fps, paced=False)
    acc, acc_centre = mm.MOTAccumulator(auto_id=True), mm.MOTAccumulator(auto_id=True)
    ap_frames, n_gt, hits, centre_hits, unmatched, right, judged, unscorable, proc_ms = [], 0, 0, 0, 0, 0, 0, 0, []
    t0 = time.perf_counter()
    try:
        while not source.ended and (max_frames is None or len(ap_frames) < max_frames):
            frame = source.read(0.1)
            if frame is None:
                continue
            if frame.seq >= len(labels.boxes_px):
                raise LabelsFormatError(f"the video has more frames than its labels ({len(labels.boxes_px)})")
            msg = agent.process(frame)
            proc_ms.append(msg.processing_ms)
            gt, gt_cls, gt_ids = labels.boxes_px[frame.seq], labels.classes[frame.seq], labels.ids[frame.seq]
            full = recorder.last
            keep = merge_duplicates(full.boxes_px, full.scores, agnostic_nms_iou)
            ap_frames.append({"gt_boxes": gt, "gt_cls": np.zeros(len(gt), int), "gt_detectable": np.ones(len(gt), bool),
                              "det_boxes": full.boxes_px[keep], "det_scores": full.scores[keep],
                              "det_cls": np.zeros(len(keep), int)})
            det = np.asarray([d.bbox_px for d in msg.detections], float).reshape(-1, 4)
            scores = np.asarray([d.score for d in msg.detections], float)
            match = _greedy_match(gt, det, scores)
            n_gt += len(gt)
            hits += len(match)
            unmatched += len(det) - len(match)
            centre = 0.5 * (det[:, :2] + det[:, 2:])
            centre_hits += sum(bool(np.any((centre[:, 0] >= g[0]) & (centre[:, 0] <= g[2]) & (centre[:, 1] >= g[1])
                                           & (centre[:, 1] <= g[3]))) for g in gt)
            for d, g in match.items():
                if gt_cls[g] not in scored:
                    unscorable += 1
                    continue
                cs = msg.detections[d].class_scores
                judged += 1
                right += int(max(cs, key=cs.get) == gt_cls[g])
            tracked = [(d.track_id, d.bbox_px) for d in msg.detections if d.track_id is not None]
            track_boxes = np.asarray([b for _, b in tracked], float).reshape(-1, 4)
            gt_list, track_ids = [int(i) for i in gt_ids], [int(t) for t, _ in tracked]
            dist = 1.0 - _iou_matrix(gt, track_boxes)
            dist[dist > 0.5] = np.nan
            acc.update(gt_list, track_ids, dist)
            acc_centre.update(gt_list, track_ids, _centre_distance(gt, track_boxes))
    finally:
        source.close()
    wall_s = time.perf_counter() - t0
    n = len(ap_frames)
    if n == 0:
        raise LabelsFormatError(f"no frame of {video_path} could be read")
    names = ["mota", "idf1", "idtp", "idfp", "idfn", "num_switches", "num_false_positives", "num_misses",
             "num_unique_objects"]
    mot = mm.metrics.create().compute(acc, metrics=names, name="camera").iloc[0]
    mot_c = mm.metrics.create().compute(acc_centre, metrics=["idf1", "num_switches"], name="centre").iloc[0]
    minutes = n / labels.fps / 60.0

    def r4(v):
        return None if v is None or not np.isfinite(v) else round(float(v), 4)

    return {
        "video": labels.name, "frames": n, "fps": labels.fps, "gt_boxes": n_gt,
        "model": Path(getattr(detector, "model_path", "?")).name, "model_classes": list(detector.classes),
        "classes_scored": sorted(scored), "score_threshold": float(detector.score_threshold),
        "ap50": r4(average_precision(ap_frames, 0, 0.5)),
        "ap50_ge16px": r4(average_precision(ap_frames, 0, 0.5, size=(16, 1e9))),
        "recall": r4(hits / n_gt) if n_gt else None, "recall_centre_hit": r4(centre_hits / n_gt) if n_gt else None,
        "classification_accuracy": r4(right / judged) if judged else None, "matched": hits,
        "matched_unscorable": unscorable, "unmatched_per_frame": r4(unmatched / n),
        "mota": r4(mot["mota"]), "idf1": r4(mot["idf1"]), "id_switches": int(mot["num_switches"]),
        "idf1_centre_hit": r4(mot_c["idf1"]), "id_switches_centre_hit": int(mot_c["num_switches"]),
        "idtp": int(mot["idtp"]), "idfp": int(mot["idfp"]), "idfn": int(mot["idfn"]),
        "id_switches_per_min": r4(mot["num_switches"] / minutes), "track_false_positives": int(mot["num_false_positives"]),
        "track_misses": int(mot["num_misses"]), "gt_identities": int(mot["num_unique_objects"]),
        "processing_ms_median": r4(float(np.median(proc_ms))), "frames_per_s": r4(n / wall_s),
    }


# -- command line ----------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--source", required=True, metavar="VIDEO", help="labelled video file")
    p.add_argument("--labels", default=None, metavar="JSON",
                   help="its labels (drone-videos JSON; default: VIDEO with a .json suffix)")
    p.add_argument("--model", default=None, help="detector ONNX file (default: the agent's, deploy/models)")
    p.add_argument("--json", default=None, metavar="OUT", help="write the figures as JSON here ('-': stdout)")
    p.add_argument("--frames", type=int, default=None, metavar="N", help="score only the first N frames")
    p.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    p.add_argument("--agnostic-nms", type=float, default=0.45, metavar="IOU", help="as the agent's --agnostic-nms")
    p.add_argument("--modality", choices=["visible", "thermal"], default="visible",
                   help="without --model: the shipped detector for this kind of camera")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def run(args: argparse.Namespace) -> int:
    from services.camera.agent import default_model_path
    from services.camera.frame_source import SourceUnavailable

    setup_logging(args.log_level)
    video = Path(args.source)
    labels_path = Path(args.labels) if args.labels else video.with_suffix(".json")
    model = Path(args.model) if args.model else default_model_path(args.modality)
    for what, p in (("video", video), ("labels", labels_path), ("model", model)):
        if p is None or not p.is_file():
            log.error("%s missing %s", what, kv(path=p))
            return exitcodes.INPUT_UNAVAILABLE
    try:
        _motmetrics()
        labels = load_video_labels(labels_path)
    except RuntimeError as err:
        log.error("%s", err)
        return exitcodes.FAILURE
    except LabelsFormatError as err:
        log.error("bad labels %s", kv(error=err))
        return exitcodes.BAD_CONFIG
    from services.camera.detector import OnnxDetector

    try:
        detector = OnnxDetector(str(model), threads=args.threads)
    except Exception as err:  # noqa: BLE001 - any load failure (bad file, bad card) is INPUT_UNAVAILABLE
        log.error("cannot load detector %s", kv(model=model, error=err))
        return exitcodes.INPUT_UNAVAILABLE
    try:
        figures = evaluate_video(video, labels, detector, args.frames, args.agnostic_nms)
    except SourceUnavailable as err:
        log.error("video unavailable %s", kv(video=video, error=err))
        return exitcodes.INPUT_UNAVAILABLE
    except LabelsFormatError as err:
        log.error("labels do not fit the video %s", kv(error=err))
        return exitcodes.BAD_CONFIG
    log.info("evaluated %s", kv(**{k: v for k, v in figures.items() if not isinstance(v, list)}))
    text = json.dumps(figures, indent=1)
    if args.json == "-":
        print(text)
    elif args.json:
        Path(args.json).write_text(text + "\n")
    if args.json != "-":
        for k in ("ap50", "ap50_ge16px", "recall", "recall_centre_hit", "classification_accuracy",
                  "unmatched_per_frame", "mota", "idf1", "id_switches_per_min", "frames_per_s"):
            print(f"{k:24s} {figures[k]}", file=sys.stdout)
    return exitcodes.OK
