"""Low-rate annotated snapshots: JPEG crops of one frame's detections, for the operator console.

At most ``rate_hz`` times a second (default 1 Hz; 0 = off) the camera agent hands the frame
it just published detections for to :meth:`SnapshotStream.offer`. On the frame loop that
only copies the crop regions (the box plus a margin, clipped to the frame; at most
``MAX_CROPS`` detections, highest score first); a worker thread downsizes each crop so its
longest side is at most ``max_side_px``, encodes it as JPEG (``cv2.imencode``) and puts one
:class:`common.messages.CameraSnapshot` on ``keys.snapshot(...)``. When the worker is still
busy with the previous snapshot the new one is skipped and counted, so a slow encoder never
holds up detection. Boxes and crop regions are edge coordinates in full-frame pixels
(``bbox_uv_px``, ``crop_uv_px``); each crop carries the camera-local DeepSORT track id, the
detection's label (its best class) and score, and the frame's capture ``stamp_ns``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque

import cv2
import numpy as np

from common.codec import encode
from common.messages import CameraCrop, CameraDetections, CameraSnapshot

__all__ = ["MAX_CROPS", "SnapshotStream", "crop_jpeg", "crop_region_px", "detection_label"]

log = logging.getLogger("uavfuse.camera.snapshots")
MAX_CROPS = 16  # CameraSnapshot's limit
MAX_SIDE_PX = 160
MARGIN_FRAC = 0.25  # of the box's longer side, each way
MIN_MARGIN_PX = 4
JPEG_QUALITY = 80


class SnapshotError(RuntimeError):
    reason = "snapshot_encode"


def crop_region_px(bbox_px, image_size_px, margin_frac: float = MARGIN_FRAC,
                   min_margin_px: int = MIN_MARGIN_PX) -> list[int]:
    """The frame region shown for a box: ``[x1, y1, x2, y2]`` integer edge pixels, box + margin, clipped.

    Never empty: a box on the frame's edge still gets at least one pixel column and row.
    """
    w, h = int(image_size_px[0]), int(image_size_px[1])
    x1, y1, x2, y2 = (float(v) for v in bbox_px)
    m = max(margin_frac * max(x2 - x1, y2 - y1), float(min_margin_px))
    c1 = min(max(int(np.floor(x1 - m)), 0), w - 1)
    r1 = min(max(int(np.floor(y1 - m)), 0), h - 1)
    c2 = max(min(int(np.ceil(x2 + m)), w), c1 + 1)
    r2 = max(min(int(np.ceil(y2 + m)), h), r1 + 1)
    return [c1, r1, c2, r2]


def crop_jpeg(crop_bgr: np.ndarray, max_side_px: int = MAX_SIDE_PX, quality: int = JPEG_QUALITY) -> bytes:
    """A BGR crop -> JPEG bytes, downsized (area interpolation) so its longest side is <= ``max_side_px``."""
    h, w = crop_bgr.shape[:2]
    scale = min(1.0, max_side_px / max(h, w))
    if scale < 1.0:
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        crop_bgr = cv2.resize(crop_bgr, size, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", crop_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise SnapshotError(f"cv2.imencode failed on a {w}x{h} crop")
    return buf.tobytes()


def detection_label(class_scores: dict) -> str:
    """A detection's best class, or ``unknown`` when it scores none."""
    return max(class_scores, key=class_scores.get) if class_scores else "unknown"


class SnapshotStream:
    """Takes a frame's crops at most ``rate_hz`` (on the loop), encodes and publishes them on its own thread.

    ``put(payload)`` publishes (a Zenoh publisher's ``put``); ``rejects`` is the agent's
    :class:`common.logs.RejectCounter` (encode and publish failures are counted there).
    """

    def __init__(self, put, rate_hz: float, rejects, max_side_px: int = MAX_SIDE_PX):
        self.put, self.rejects, self.max_side_px = put, rejects, int(max_side_px)
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else None
        self._next = 0.0
        self._seq = 0
        self._slot: tuple | None = None  # the one snapshot waiting for the worker
        self._cv = threading.Condition()
        self._closed = False
        self.offer_ms: deque[float] = deque(maxlen=64)   # frame-loop time per offered snapshot
        self.encode_ms: deque[float] = deque(maxlen=64)  # worker time per snapshot (encode + put)
        self.counters = {"published": 0, "skipped_busy": 0, "crops": 0}
        self._thread = None
        if self.period_s is not None:
            self._thread = threading.Thread(target=self._work, name="camera-snapshots", daemon=True)
            self._thread.start()

    def offer(self, bgr: np.ndarray, msg: CameraDetections) -> bool:
        """On the frame loop: queue this frame's crops if one is due; True when queued."""
        now = time.monotonic()
        if self.period_s is None or now < self._next or not msg.detections:
            return False
        t0 = time.perf_counter()
        self._next = now + self.period_s
        order = sorted(range(len(msg.detections)), key=lambda i: -msg.detections[i].score)[:MAX_CROPS]
        parts = []
        for i in order:
            d = msg.detections[i]
            c1, r1, c2, r2 = region = crop_region_px(d.bbox_px, msg.image_size_px)
            parts.append((d, region, bgr[r1:r2, c1:c2].copy()))  # the copy: the frame buffer may be reused
        with self._cv:
            busy = self._slot is not None
            if busy:
                self.counters["skipped_busy"] += 1
            else:
                self._slot = (msg, parts)
                self._cv.notify()
        self.offer_ms.append(1e3 * (time.perf_counter() - t0))
        return not busy

    def _work(self) -> None:
        while True:
            with self._cv:
                while self._slot is None and not self._closed:
                    self._cv.wait()
                if self._closed:
                    return
                msg, parts = self._slot
            t0 = time.perf_counter()
            try:
                self._publish(msg, parts)
            except Exception as err:  # noqa: BLE001 - one bad crop or a closing session must not end the stream
                self.rejects.reject(getattr(err, "reason", "snapshot_failed"), f"{type(err).__name__}: {err}",
                                    source=msg.camera_id)
            finally:
                with self._cv:
                    self._slot = None
            self.encode_ms.append(1e3 * (time.perf_counter() - t0))

    def _publish(self, msg: CameraDetections, parts: list) -> None:
        crops = [CameraCrop(bbox_uv_px=list(d.bbox_px), crop_uv_px=region, track_id=d.track_id,
                            label=detection_label(d.class_scores), score=d.score,
                            jpeg=crop_jpeg(img, self.max_side_px))
                 for d, region, img in parts]
        snap = CameraSnapshot(site=msg.site, rooftop=msg.rooftop, camera_id=msg.camera_id, stamp_ns=msg.stamp_ns,
                              seq=self._seq, image_size_px=list(msg.image_size_px), crops=crops)
        self.put(encode(snap))
        self._seq += 1
        self.counters["published"] += 1
        self.counters["crops"] += len(crops)

    def status(self) -> dict:
        def med(d):
            v = tuple(d)
            return round(float(np.median(v)), 3) if v else None
        return {"rate_hz": 0.0 if self.period_s is None else round(1.0 / self.period_s, 3), **self.counters,
                "offer_ms_p50": med(self.offer_ms), "encode_ms_p50": med(self.encode_ms)}

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(1.0)
