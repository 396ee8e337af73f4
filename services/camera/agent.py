"""``uavfuse camera``: one camera agent (detector + DeepSORT + publisher) per camera.

Per frame: read the newest frame (Zenoh ``CameraFrame`` stream or ``cv2.VideoCapture``),
detect (ONNX, onnxruntime), describe each box's crop, track (DeepSORT, seconds from the
capture stamp), publish ONE ``CameraDetections`` on ``keys.detections(...)``. The agent also
declares its liveliness token, answers status queries (JSON) on ``keys.status(...)``, logs a
one-line status every few seconds, optionally writes annotated preview frames, and stops
within 2 s of SIGTERM/SIGINT with its Zenoh session closed. At ``--snapshot-hz`` (default 1;
0 = off) it also publishes JPEG crops of the detections on ``keys.snapshot(...)`` for the
console, encoded on a worker thread (:mod:`services.camera.snapshots`).

All work runs in the agent's own loop; Zenoh callbacks only enqueue (see :mod:`common.bus`).
Bad frames and detector failures are counted by reason and never stop the loop.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from collections import deque
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from common import exitcodes, keys
from common.camera_model import bbox_center_uv_px
from common.codec import encode, pack_appearance
from common.config import SiteConfig
from common.logs import RejectCounter, kv
from common.messages import CLASSES, CameraDetection, CameraDetections
from common.model_files import ENV_CAMERA_MODEL, model_dir
from common.sd_notify import Notifier
from services.ops.acl import rooftop_identity
from services.ops.agent_health import InputWatch
from services.camera.appearance import describe_crops
from services.camera.deepsort import Detection, Tracker, TrackerParams
from services.camera.frame_source import (
    CaptureSource,
    Frame,
    SourceUnavailable,
    ZenohFrameSource,
    parse_source,
    redact,
    resolve_source,
)
from services.camera.preview import PreviewWriter
from services.camera.snapshots import SnapshotStream
from services.common_args import add_service_arguments, check_identity, load_site_or_exit

__all__ = ["CameraAgent", "add_arguments", "default_model_path", "run"]

log = logging.getLogger("uavfuse.camera")


class DetectorLike(Protocol):
    """What the agent needs from a detector (``services.camera.detector.OnnxDetector``)."""

    def detect(self, bgr: np.ndarray):  # -> object with boxes_px (N,4), scores (N,), class_probs (N,C)
        ...


def merge_duplicates(boxes_px: np.ndarray, scores: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices kept by class-agnostic NMS (highest score first).

    A per-class NMS (the detector's) leaves one box per class on an object the model is unsure
    about; tracking and fusion want one detection per object, whose ``class_probs`` already spread
    over every class. ``iou_threshold >= 1`` keeps everything.
    """
    if len(boxes_px) == 0 or iou_threshold >= 1.0:
        return np.arange(len(boxes_px))
    xywh = np.column_stack([boxes_px[:, :2], boxes_px[:, 2:] - boxes_px[:, :2]]).astype(np.float32)
    shifted = (scores.astype(np.float32) + 1.0).tolist()  # > 0: NMSBoxes drops scores at its threshold
    idx = cv2.dnn.NMSBoxes(xywh.tolist(), shifted, 0.0, float(iou_threshold))
    idx = np.asarray(idx, int).ravel()
    return idx[np.argsort(-scores[idx], kind="stable")]


class CameraAgent:
    """Detector + tracker + message building for one camera; I/O is passed to :meth:`run`.

    Parameters
    ----------
    site : the site configuration.
    camera_id : a camera of that site.
    detector : anything with ``detect(bgr) -> (boxes_px, scores, class_probs, ...)`` attributes.
    tracker : DeepSORT tracker (a fresh default one if None).
    publish_appearance : include each detection's appearance vector in the message.
    preview : optional writer of annotated frames.
    agnostic_nms_iou : class-agnostic NMS before tracking (see :func:`merge_duplicates`).
    snapshot_hz : rate of the console's detection crops (:mod:`services.camera.snapshots`; 0: none).
    """

    def __init__(self, site: SiteConfig, camera_id: str, detector: DetectorLike, tracker: Tracker | None = None,
                 publish_appearance: bool = True, preview: PreviewWriter | None = None,
                 agnostic_nms_iou: float = 0.45, metrics_port: int | None = None, snapshot_hz: float = 1.0):
        cam = site.camera(camera_id)
        self.metrics_port = metrics_port
        self.site_name = site.site.name
        self.rooftop = cam.rooftop
        self.camera_id = camera_id
        self.image_size_px = (int(cam.image_size_px[0]), int(cam.image_size_px[1]))
        self.detector = detector
        det_classes = list(getattr(detector, "classes", CLASSES))
        # column of the detector's class_probs for each of CLASSES (None: the model lacks it, and
        # its detections carry no score for that class: a 3-class model's say nothing about airplanes)
        self._class_cols = [det_classes.index(c) if c in det_classes else None for c in CLASSES]
        self._n_det_classes = len(det_classes)
        self.tracker = tracker or Tracker(TrackerParams())
        self.publish_appearance = publish_appearance
        self.preview = preview
        self.agnostic_nms_iou = float(agnostic_nms_iou)
        self.rejects = RejectCounter(log)
        self.key_detections = keys.detections(self.site_name, self.rooftop, "camera", camera_id)
        self.key_frames = keys.frames(self.site_name, self.rooftop, "camera", camera_id)
        self.key_presence = keys.presence(self.site_name, self.rooftop, "camera", camera_id)
        self.key_status = keys.status(self.site_name, self.rooftop, "camera", camera_id)
        self.key_snapshot = keys.snapshot(self.site_name, self.rooftop, camera_id)
        self.snapshot_hz, self.snapshots = float(snapshot_hz), None  # crops for the console; 0: none
        self._seq = 0
        self._started = time.monotonic()
        self._published_at: deque[float] = deque(maxlen=512)
        self._latency_ms: deque[float] = deque(maxlen=256)
        self._processing_ms: deque[float] = deque(maxlen=256)
        self.counters = {"frames": 0, "published": 0, "detections": 0, "preview_written": 0}
        self.last_error: str | None = None
        self.source = None
        self.model: dict | None = None  # {"path", "classes"} of the loaded detector, for status and doctor
        self.input = InputWatch(1.0 / cam.fps)  # frames flowing (status "input", doctor)

    # -- one frame (no I/O) ---------------------------------------------------------
    def process(self, frame: Frame) -> CameraDetections:
        """Detect, describe, track and build the message for one frame."""
        t0 = time.perf_counter()
        h, w = frame.bgr.shape[:2]
        out = self.detector.detect(frame.bgr)
        boxes = np.asarray(out.boxes_px, float).reshape(-1, 4)
        scores = np.clip(np.nan_to_num(np.asarray(out.scores, float).ravel()), 0.0, 1.0)
        probs = np.asarray(out.class_probs, float)
        probs = probs.reshape(len(boxes), probs.shape[-1] if probs.ndim == 2 else
                              (probs.size // len(boxes) if len(boxes) else self._n_det_classes))
        probs = np.clip(np.nan_to_num(probs), 0.0, 1.0)
        finite = np.all(np.isfinite(boxes), axis=1)
        boxes, scores, probs = boxes[finite], scores[finite], probs[finite]
        boxes = np.clip(boxes, 0.0, [w, h, w, h])
        keep = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        boxes, scores, probs = boxes[keep], scores[keep], probs[keep]
        keep = merge_duplicates(boxes, scores, self.agnostic_nms_iou)[:256]
        boxes, scores, probs = boxes[keep], scores[keep], probs[keep]
        feats = describe_crops(frame.bgr, boxes)
        dets = [Detection(b, s, p, f) for b, s, p, f in zip(boxes, scores, probs, feats)]
        ids = self.tracker.step(dets, frame.stamp_ns * 1e-9)
        items = []
        for d, tid in zip(dets, ids):
            b = d.tlbr_px
            items.append(CameraDetection(
                bbox_px=[float(v) for v in b],
                center_uv_px=[float(v) for v in np.clip(bbox_center_uv_px(b), 0.0, (w, h))],  # wire: in [0, w]
                class_scores={c: float(d.class_probs[j]) for c, j in zip(CLASSES, self._class_cols)
                              if j is not None and j < len(d.class_probs)},
                score=float(d.score), track_id=tid,
                appearance_i8=pack_appearance(d.feature) if self.publish_appearance else None))
        msg = CameraDetections(site=self.site_name, rooftop=self.rooftop, camera_id=self.camera_id,
                               stamp_ns=int(frame.stamp_ns), seq=self._seq, image_size_px=[int(w), int(h)],
                               detections=items, processing_ms=1e3 * (time.perf_counter() - t0))
        self._seq += 1
        return msg

    # -- status ---------------------------------------------------------------------
    def fps(self, window_s: float = 5.0) -> float:
        now = time.monotonic()
        # tuple() copies in one C call: safe while the loop thread appends (status runs on a bus thread)
        recent = [t for t in tuple(self._published_at) if now - t <= window_s]
        if len(recent) < 2:
            return 0.0
        return (len(recent) - 1) / max(recent[-1] - recent[0], 1e-9)

    def status(self) -> dict:
        def med(d):
            v = tuple(d)
            return float(np.median(v)) if v else None
        src = self.source
        return {
            "kind": "camera_status", "camera_id": self.camera_id, "rooftop": self.rooftop,
            "uptime_s": round(time.monotonic() - self._started, 3), "fps": round(self.fps(), 3),
            "latency_ms_p50": med(self._latency_ms), "processing_ms_p50": med(self._processing_ms),
            "counters": dict(self.counters), "source": dict(getattr(src, "stats", {}) or {}),
            "inbox_dropped": int(getattr(src, "inbox_dropped", 0)),
            "tracks_confirmed": sum(t.is_confirmed() for t in self.tracker.tracks),
            "rejects": self.rejects.as_dict(), "last_error": self.last_error, "model": self.model,
            "input": self.input.status(),
            "snapshots": None if self.snapshots is None else self.snapshots.status(),
        }

    def _log_status(self) -> None:
        s = self.status()
        log.info("status %s", kv(fps=s["fps"], latency_ms=s["latency_ms_p50"] or 0.0,
                                 proc_ms=s["processing_ms_p50"] or 0.0, frames=self.counters["frames"],
                                 detections=self.counters["detections"], tracks=s["tracks_confirmed"],
                                 skipped=s["source"].get("skipped", 0), rejected=self.rejects.total))

    # -- the loop -------------------------------------------------------------------
    def run(self, bus, source, stop, status_every_s: float = 5.0) -> int:
        """Serve until ``stop`` is set (or a file source ends); returns an exit code."""
        self.source = source
        bus.declare_presence(self.key_presence)
        bus.serve(self.key_status, lambda _k, _p: json.dumps(self.status()).encode(), name="camera-status")
        if self.metrics_port:
            from services.ops.metrics import start_metrics_endpoint

            start_metrics_endpoint(self.metrics_port, f"camera-{self.camera_id}", self.status)
        publisher = bus.publisher(self.key_detections)
        if self.snapshot_hz > 0:  # a worker thread encodes; the loop only copies crop regions (SnapshotStream)
            self.snapshots = SnapshotStream(bus.publisher(self.key_snapshot, fanout=True).put, self.snapshot_hz,
                                            self.rejects)
        log.info("camera agent up %s", kv(camera=self.camera_id, detections=self.key_detections,
                                          presence=self.key_presence))
        next_status = time.monotonic() + status_every_s
        systemd = Notifier()  # Type=notify / WatchdogSec in the unit; nothing outside systemd
        systemd.ready(f"camera agent up camera={self.camera_id}")
        while not stop.is_set():
            systemd.ping()  # a hung loop (a stuck detector) stops pinging: systemd restarts the agent
            if time.monotonic() >= next_status:
                self._log_status()
                next_status += status_every_s
            frame = source.read(0.1)  # short: SIGTERM is noticed within 0.1 s
            if frame is None:
                if self.input.newly_stalled():
                    log.warning("source stalled %s", kv(source=getattr(source, "spec", "zenoh"),
                                                        no_frames_s=self.input.stall_after_s,
                                                        stalls=self.input.stalls))
                if source.ended:
                    log.info("source ended %s", kv(source=getattr(source, "spec", "?")))
                    break
                continue
            self.counters["frames"] += 1
            self.input.took_input()
            try:
                msg = self.process(frame)
            except Exception as err:  # noqa: BLE001 - a detector/tracker failure on one frame must not stop the agent
                self.last_error = f"{type(err).__name__}: {err}"
                self.rejects.reject("processing_error", self.last_error, source=self.camera_id)
                continue
            try:
                publisher.put(encode(msg))
            except Exception as err:  # noqa: BLE001 - zenoh errors on a closing session: count, go on
                self.last_error = f"publish: {type(err).__name__}: {err}"
                self.rejects.reject("publish_failed", self.last_error, source=self.key_detections)
                continue
            now_ns = time.time_ns()
            self._published_at.append(time.monotonic())
            self._latency_ms.append(max(now_ns - frame.stamp_ns, 0) / 1e6)
            self._processing_ms.append(msg.processing_ms)
            self.counters["published"] += 1
            self.counters["detections"] += len(msg.detections)
            if self.preview is not None:
                try:
                    self.preview.write(frame.bgr, msg)
                    self.counters["preview_written"] += 1
                except Exception as err:  # noqa: BLE001 - a full disk must not stop detection
                    self.rejects.reject("preview_failed", str(err), source=str(self.preview.dir))
            if self.snapshots is not None:
                self.snapshots.offer(frame.bgr, msg)
        if self.snapshots is not None:
            self.snapshots.close()
        self._log_status()
        return exitcodes.OK


# -- command line ----------------------------------------------------------------------
def _is_detector(onnx_path: Path, modality: str = "visible") -> bool:
    """True when the model card beside ``onnx_path`` describes a YOLO detector (not, say, the radar
    model) for cameras of ``modality`` (a card without ``modality`` is for visible cameras)."""
    from services.camera.detector import card_path_for

    try:
        card = json.loads(card_path_for(onnx_path).read_text())
    except (OSError, ValueError):
        return False
    return (isinstance(card, dict) and str(card.get("format", "")).startswith("uavfuse-yolov3-card")
            and card.get("modality", "visible") == modality)


def default_model_path(modality: str = "visible") -> Path | None:
    """``$UAVFUSE_CAMERA_MODEL``, else the detector for ``modality`` cameras in the model
    directory (int8 first; see :mod:`common.model_files`)."""
    env = os.environ.get(ENV_CAMERA_MODEL)
    if env:
        return Path(env)
    models = sorted((p for p in model_dir().glob("*.onnx") if _is_detector(p, modality)),
                    key=lambda p: (0 if "int8" in p.name else 1, p.name))
    return models[0] if models else None


def score_threshold_for(cam, cli_score: float | None) -> float | None:
    """The detector score threshold: ``--score``, else the camera's ``detector_score``, else
    None (the model card's)."""
    return cli_score if cli_score is not None else cam.detector_score


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p)
    p.add_argument("--camera", required=True, help="camera id from the site file")
    p.add_argument("--source", default="zenoh",
                   help="zenoh (the simulator's frame stream), a video FILE, rtsp://... URL, device:N, or "
                        "file:PATH (the source on PATH's first line: keeps a stream password out of ps)")
    p.add_argument("--model", default=None,
                   help="detector ONNX file (default: $UAVFUSE_CAMERA_MODEL, else the detector in the model "
                        "directory: $UAVFUSE_MODEL_DIR, deploy/models or <prefix>/share/uavfuse/models)")
    p.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    p.add_argument("--score", type=float, default=None, metavar="S",
                   help="detector score threshold (default: the camera's detector_score, else the model card's)")
    p.add_argument("--preview", default=None, metavar="DIR", help="write annotated frames to DIR")
    p.add_argument("--loop", action="store_true", help="restart a video file at its end")
    p.add_argument("--unpaced", action="store_true",
                   help="read a video file as fast as it decodes, every frame, stamped on the file's clock "
                        "(evaluation; see 'uavfuse camera evaluate')")
    p.add_argument("--no-appearance", action="store_true", help="leave appearance vectors out of the messages")
    p.add_argument("--agnostic-nms", type=float, default=0.45, metavar="IOU",
                   help="class-agnostic NMS IoU before tracking (one detection per object; 1 disables)")
    p.add_argument("--snapshot-hz", type=float, default=1.0, metavar="HZ",
                   help="rate of the detection crops published for the console (0: none)")
    p.add_argument("--status-every", type=float, default=5.0, help="seconds between status log lines")


def run(args: argparse.Namespace) -> int:
    site = load_site_or_exit(args)
    if site is None:
        return exitcodes.BAD_CONFIG
    try:
        cam = site.camera(args.camera)
    except KeyError as err:
        log.error("bad camera %s", kv(error=err.args[0] if err.args else err))
        return exitcodes.BAD_CONFIG
    if not check_identity(site, rooftop_identity(cam.rooftop)):
        return exitcodes.BAD_CONFIG
    try:
        source_spec = resolve_source(args.source)  # file:PATH keeps a stream password out of ps and the journal
    except SourceUnavailable as err:
        log.error("source unavailable %s", kv(source=redact(args.source), error=err))
        return exitcodes.INPUT_UNAVAILABLE
    if args.unpaced and parse_source(source_spec)[0] != "file":
        log.error("--unpaced needs a video file source %s", kv(source=redact(args.source)))
        return exitcodes.BAD_CONFIG
    model = Path(args.model) if args.model else default_model_path(cam.modality)
    if model is None or not model.is_file():
        how = "--model" if args.model else (f"${ENV_CAMERA_MODEL}" if os.environ.get(ENV_CAMERA_MODEL)
                                             else "model directory")
        log.error("detector model missing %s", kv(model=model or f"{model_dir()}/*.onnx", chosen_by=how,
                                                  hint="set UAVFUSE_MODEL_DIR or --model"))
        return exitcodes.MODEL_MISSING
    from common.bus import Bus, BusUnavailable, stop_event_on_signals
    from services.camera.detector import OnnxDetector

    stop = stop_event_on_signals()
    try:
        detector = OnnxDetector(str(model), threads=args.threads, score_threshold=score_threshold_for(cam, args.score))
    except Exception as err:  # noqa: BLE001 - any load failure (bad file, bad card): no restart helps
        log.error("cannot load detector %s", kv(model=model, error=err))
        return exitcodes.MODEL_MISSING
    preview = PreviewWriter(args.preview) if args.preview else None
    agent = CameraAgent(site, args.camera, detector, publish_appearance=not args.no_appearance, preview=preview,
                        agnostic_nms_iou=args.agnostic_nms, metrics_port=args.metrics_port,
                        snapshot_hz=max(args.snapshot_hz, 0.0))
    agent.model = {"path": str(model.resolve()), "classes": list(getattr(detector, "classes", CLASSES)),
                   "score_threshold": float(detector.score_threshold)}
    try:
        bus = Bus(site.bus).open()
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    source = None
    try:
        if source_spec == "zenoh":
            source = ZenohFrameSource(bus, agent.key_frames, args.camera, cam.image_size_px, agent.rejects)
        else:
            source = CaptureSource(source_spec, agent.rejects, fallback_fps=cam.fps, loop=args.loop,
                                   paced=not args.unpaced)
        log.info("camera starting %s", kv(camera=args.camera, source=redact(source_spec), model=model.name))
        return agent.run(bus, source, stop, status_every_s=args.status_every)
    except SourceUnavailable as err:
        log.error("source unavailable %s", kv(source=redact(source_spec), error=err))
        return exitcodes.INPUT_UNAVAILABLE
    finally:
        t_stop = time.monotonic()
        if source is not None:
            source.close()
        bus.close()
        log.info("camera agent stopped %s", kv(close_s=round(time.monotonic() - t_stop, 3)))
