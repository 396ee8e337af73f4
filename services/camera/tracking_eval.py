"""Score a tracker on a :class:`tracking_sequences.Sequence` with motmetrics (MOTA, IDF1, ...).

A tracker's output per frame is a list of ``(track_id, (x1, y1, x2, y2))`` hypotheses.
Hypotheses are matched to the ground truth by IoU >= 0.5 (the MOTChallenge rule).
``motmetrics`` is an evaluation dependency (``bench``/``dev`` extras), imported lazily.
"""

from __future__ import annotations

import time

import numpy as np

from services.camera.appearance import describe_crops
from services.camera.deepsort import Detection, Tracker, TrackerParams
from services.camera.deepsort.iou_matching import iou
from services.camera.tracking_sequences import Sequence

__all__ = ["METRICS", "Hypotheses", "detections_for", "run_deepsort", "score"]

Hypotheses = list[list[tuple[int, np.ndarray]]]
METRICS = ["mota", "idf1", "num_switches", "num_false_positives", "num_misses", "mostly_tracked", "num_objects"]


def detections_for(frame, with_appearance: bool = True) -> list[Detection]:
    """The detector-side view of a frame: boxes, scores, class probabilities, appearance."""
    feats = describe_crops(frame.bgr, frame.det_tlbr_px) if with_appearance else [None] * len(frame.det_tlbr_px)
    return [Detection(b, s, p, f) for b, s, p, f in zip(frame.det_tlbr_px, frame.det_scores,
                                                         frame.det_class_probs, feats)]


def run_deepsort(seq: Sequence, params: TrackerParams | None = None,
                 detections: list[list[Detection]] | None = None) -> tuple[Hypotheses, float]:
    """Run this project's DeepSORT over a sequence.

    Parameters
    ----------
    detections : per-frame detections (from :func:`detections_for`) to reuse; computed if None.

    Returns
    -------
    hypotheses per frame, and the median tracker time per frame in milliseconds
    (association and filtering only; the appearance descriptors are computed outside the
    timed region so the figure compares with a peer tracker fed the same vectors).
    """
    params = params or TrackerParams()
    tracker = Tracker(params)
    hyps: Hypotheses = []
    times = []
    for k, frame in enumerate(seq.frames):
        dets = detections_for(frame, params.use_appearance) if detections is None else detections[k]
        t0 = time.perf_counter()
        ids = tracker.step(dets, frame.stamp_s)
        times.append(time.perf_counter() - t0)
        hyps.append([(tid, d.tlbr_px) for tid, d in zip(ids, dets) if tid is not None])
    return hyps, 1e3 * float(np.median(times))


def _iou_distance(gt_tlbr: np.ndarray, hyp_tlbr: np.ndarray, max_distance: float = 0.5) -> np.ndarray:
    """``1 - IoU`` (gt x hyp), NaN where above ``max_distance`` (motmetrics' "no match").

    Computed here because motmetrics 1.4's ``iou_matrix`` uses a numpy API removed in 2.0.
    """
    d = np.full((len(gt_tlbr), len(hyp_tlbr)), np.nan)
    for i, g in enumerate(gt_tlbr):
        if len(hyp_tlbr):
            d[i] = 1.0 - iou(g, hyp_tlbr)
    d[d > max_distance] = np.nan
    return d


def score(seq: Sequence, hyps: Hypotheses, name: str = "tracker") -> dict[str, float]:
    """MOTA, IDF1, ID switches, false positives, misses, mostly tracked, GT objects."""
    import motmetrics as mm

    acc = mm.MOTAccumulator(auto_id=True)
    for frame, hyp in zip(seq.frames, hyps):
        h_ids = [int(t) for t, _ in hyp]
        h_boxes = np.asarray([b for _, b in hyp], float).reshape(-1, 4)
        dist = _iou_distance(frame.gt_tlbr_px, h_boxes)
        acc.update(frame.gt_ids.tolist(), h_ids, dist)
    mh = mm.metrics.create()
    summary = mh.compute(acc, metrics=METRICS, name=name)
    return {k: float(summary[k].iloc[0]) for k in METRICS}
