"""The camera agent's snapshot stream (services/camera/snapshots.py) and its wire message."""

from __future__ import annotations

import logging
import threading
import time

import cv2
import msgpack
import numpy as np
import pytest

from common import keys
from common.codec import InvalidMessage, MalformedPayload, WireError, WrongKind, decode, encode
from common.logs import RejectCounter
from common.messages import CameraCrop, CameraDetection, CameraDetections, CameraSnapshot
from services.camera.snapshots import (
    MAX_CROPS,
    SnapshotStream,
    crop_jpeg,
    crop_region_px,
    detection_label,
)

W, H = 1280, 720
LOG = logging.getLogger("test.snapshots")


def jpeg(w=32, h=24) -> bytes:
    return cv2.imencode(".jpg", np.full((h, w, 3), 90, np.uint8))[1].tobytes()


def snap(**over) -> CameraSnapshot:
    crop = {"bbox_uv_px": [100.0, 100.0, 140.0, 130.0], "crop_uv_px": [90, 90, 150, 140], "track_id": 3,
                "label": "quadrotor", "score": 0.8, "jpeg": jpeg()}
    crop.update(over.pop("crop", {}))
    base = {"site": "demo", "rooftop": "west", "camera_id": "west-cam1", "stamp_ns": 1_700_000_000_000_000_000, "seq": 2,
                "image_size_px": [W, H], "crops": [CameraCrop(**crop)]}
    base.update(over)
    return CameraSnapshot(**base)


def dets(boxes, scores=None) -> CameraDetections:
    scores = scores or [0.9] * len(boxes)
    items = [CameraDetection(bbox_px=list(map(float, b)), center_uv_px=[(b[0] + b[2]) / 2, (b[1] + b[3]) / 2],
                             class_scores={"quadrotor": s, "bird": 1 - s}, score=s, track_id=i)
             for i, (b, s) in enumerate(zip(boxes, scores))]
    return CameraDetections(site="demo", rooftop="west", camera_id="west-cam1", stamp_ns=123, seq=0,
                            image_size_px=[W, H], detections=items)


# -- the wire message ---------------------------------------------------------------------------
def test_snapshot_round_trips_and_has_its_key():
    s = snap()
    assert decode(encode(s), CameraSnapshot) == s
    assert keys.snapshot("demo", "west", "west-cam1") == "uavfuse/demo/west/camera/west-cam1/snapshot"
    assert keys.parse_sensor_key(keys.snapshot("demo", "west", "west-cam1")).topic == "snapshot"


def _raw(s: CameraSnapshot) -> dict:
    return msgpack.unpackb(encode(s), raw=False)


@pytest.mark.parametrize("mutate, err", [
    (lambda d: d["crops"][0].update(jpeg=b"GIF89a-not-a-jpeg"), InvalidMessage),
    (lambda d: d["crops"][0].update(bbox_uv_px=[100.0, 100.0, 90.0, 130.0]), InvalidMessage),  # x2 < x1
    (lambda d: d["crops"][0].update(bbox_uv_px=[10.0, 10.0, 20.0, 20.0]), InvalidMessage),  # outside its crop
    (lambda d: d["crops"][0].update(crop_uv_px=[1200, 600, 1300, 700]), InvalidMessage),  # outside the image
    (lambda d: d["crops"][0].update(score=float("nan")), InvalidMessage),
    (lambda d: d["crops"][0].update(label="ufo"), InvalidMessage),
    (lambda d: d["crops"][0].update(jpeg=b"\xff\xd8\xff" + bytes(49 * 1024)), InvalidMessage),  # over 48 KiB
    (lambda d: d.update(crops=d["crops"] * (MAX_CROPS + 1)), InvalidMessage),
    (lambda d: d.update(kind="camera_detections"), WrongKind),
    (lambda d: d.update(extra=1), InvalidMessage),
])
def test_garbage_snapshots_are_refused_with_typed_errors(mutate, err):
    d = _raw(snap())
    mutate(d)
    with pytest.raises(err):
        decode(msgpack.packb(d, use_bin_type=True), CameraSnapshot)


def test_non_msgpack_is_malformed():
    with pytest.raises(MalformedPayload):
        decode(b"\xc1\xc1\xc1", CameraSnapshot)
    with pytest.raises(WireError):
        decode(encode(dets([[0, 0, 10, 10]])), CameraSnapshot)


# -- the cropper ---------------------------------------------------------------------------------
def test_crop_region_adds_a_margin_and_stays_inside_the_frame():
    assert crop_region_px([100, 100, 140, 120], (W, H)) == [90, 90, 150, 130]  # 25 % of 40 px = 10 px
    assert crop_region_px([0, 0, 8, 8], (W, H)) == [0, 0, 12, 12]  # min margin 4 px, clipped at 0
    assert crop_region_px([1270, 710, 1280, 720], (W, H)) == [1266, 706, 1280, 720]
    assert crop_region_px([1279.5, 0, 1280, 1], (W, H))[2] == W


def test_crop_jpeg_bounds_the_longest_side_and_keeps_the_aspect():
    big = np.random.default_rng(1).integers(0, 255, (300, 600, 3), np.uint8)
    img = cv2.imdecode(np.frombuffer(crop_jpeg(big, 160), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[:2] == (80, 160)
    small = np.zeros((20, 30, 3), np.uint8)
    assert cv2.imdecode(np.frombuffer(crop_jpeg(small, 160), np.uint8), cv2.IMREAD_COLOR).shape[:2] == (20, 30)


def test_detection_label_is_the_best_class():
    assert detection_label({"quadrotor": 0.7, "bird": 0.2}) == "quadrotor"
    assert detection_label({}) == "unknown"


# -- the stream (worker thread) -----------------------------------------------------------------
class Sink:
    def __init__(self):
        self.got, self.event = [], threading.Event()

    def put(self, payload):
        self.got.append(decode(payload, CameraSnapshot))
        self.event.set()


def test_stream_publishes_at_most_its_rate_with_boxes_in_frame_pixels():
    frame = np.zeros((H, W, 3), np.uint8)
    frame[200:260, 400:480] = (0, 0, 255)  # a red target where the box says
    sink, rejects = Sink(), RejectCounter(LOG)
    s = SnapshotStream(sink.put, 1.0, rejects)
    try:
        msg = dets([[400, 200, 480, 260], [10, 10, 30, 30]], [0.6, 0.9])
        assert s.offer(frame, msg)
        assert sink.event.wait(5)
        assert not s.offer(frame, msg)  # within the second: not due
        (out,) = sink.got
        assert out.stamp_ns == 123 and [c.score for c in out.crops] == [0.9, 0.6]  # highest score first
        c = out.crops[1]
        assert c.bbox_uv_px == [400.0, 200.0, 480.0, 260.0] and c.track_id == 0 and c.label == "quadrotor"
        x1, y1, x2, y2 = c.crop_uv_px
        img = cv2.imdecode(np.frombuffer(c.jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert max(img.shape[:2]) <= 160
        sx, sy = img.shape[1] / (x2 - x1), img.shape[0] / (y2 - y1)  # the box mapped into the crop is red
        cx, cy = int((440 - x1) * sx), int((230 - y1) * sy)
        assert img[cy, cx, 2] > 200 and img[cy, cx, 1] < 60
        assert s.status()["published"] == 1 and s.status()["offer_ms_p50"] is not None
    finally:
        s.close()
    assert rejects.total == 0


def test_stream_off_at_zero_and_skips_while_busy():
    frame = np.zeros((H, W, 3), np.uint8)
    off = SnapshotStream(lambda p: None, 0.0, RejectCounter(LOG))
    assert not off.offer(frame, dets([[0, 0, 10, 10]])) and off._thread is None
    gate = threading.Event()
    s = SnapshotStream(lambda p: gate.wait(5), 1000.0, RejectCounter(LOG))
    try:
        assert s.offer(frame, dets([[0, 0, 10, 10]]))
        time.sleep(0.05)
        s._next = 0.0
        assert not s.offer(frame, dets([[0, 0, 10, 10]]))  # the worker is still putting the first
        assert s.counters["skipped_busy"] == 1
    finally:
        gate.set()
        s.close()


def test_a_failing_put_is_counted_and_the_stream_goes_on():
    calls = []

    def put(p):
        calls.append(p)
        if len(calls) == 1:
            raise RuntimeError("session closing")

    rejects = RejectCounter(LOG)
    s = SnapshotStream(put, 1000.0, rejects)
    frame = np.zeros((H, W, 3), np.uint8)
    try:
        for _ in range(2):
            s._next = 0.0
            while not s.offer(frame, dets([[0, 0, 10, 10]])):
                time.sleep(0.01)
            deadline = time.monotonic() + 5
            while s._slot is not None and time.monotonic() < deadline:
                time.sleep(0.01)
        assert len(calls) == 2 and rejects.as_dict() == {"snapshot_failed": 1}
    finally:
        s.close()
