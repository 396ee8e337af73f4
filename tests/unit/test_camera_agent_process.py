"""CameraAgent.process: detector output -> appearance -> DeepSORT -> one valid CameraDetections.

The detector is passed in through the constructor; here it is a small OpenCV contrast
detector (dark blobs on the sky) so this test does not depend on the trained model, which
the integration test runs for real.
"""

from dataclasses import dataclass

import cv2
import numpy as np
import pytest

from common.codec import appearance_vector, decode, encode
from common.config import load_site
from common.messages import CameraDetections
from common.sensors import build_cameras
from services.camera.agent import CameraAgent
from services.camera.frame_source import Frame
from services.camera.preview import PreviewWriter
from services.camera.tracking_sequences import crossing_pass
from tests.conftest import SITES


@dataclass
class _Out:
    boxes_px: np.ndarray
    scores: np.ndarray
    class_probs: np.ndarray
    class_ids: np.ndarray


class ContrastDetector:
    """Blobs that differ from the local background by more than 30 grey levels."""

    def detect(self, bgr):
        grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        diff = cv2.absdiff(grey, cv2.blur(grey, (41, 41)))
        _, mask = cv2.threshold(diff, 30, 255, cv2.THRESH_BINARY)
        mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))
        _, _, stats, _ = cv2.connectedComponentsWithStats(mask)
        boxes = [[x, y, x + w, y + h] for x, y, w, h, a in stats[1:] if a >= 6]
        k = len(boxes)
        return _Out(np.asarray(boxes, float).reshape(-1, 4), np.full(k, 0.8), np.tile([0.2, 0.7, 0.1], (k, 1)),
                    np.ones(k, int))


@pytest.fixture(scope="module")
def site():
    return load_site(SITES / "demo.toml")


def test_messages_are_valid_one_per_frame_with_stable_track_ids(site, tmp_path):
    cam = build_cameras(site)["west-cam1"]
    seq = crossing_pass(cam, np.random.default_rng(4))
    preview = PreviewWriter(tmp_path / "pv")
    agent = CameraAgent(site, "west-cam1", ContrastDetector(), preview=preview)
    ids_seen = []
    t0_ns = 1_700_000_000_000_000_000
    for k, f in enumerate(seq.frames[:40]):
        frame = Frame(f.bgr, t0_ns + int(f.stamp_s * 1e9), k)
        msg = agent.process(frame)
        back = decode(encode(msg), CameraDetections)  # the wire contract accepts it
        assert back == msg
        assert msg.seq == k and msg.stamp_ns == frame.stamp_ns and msg.image_size_px == [1280, 720]
        assert msg.site == "demo" and msg.rooftop == "west" and msg.camera_id == "west-cam1"
        for d in msg.detections:
            assert d.appearance is None and len(d.appearance_i8) == 60
            assert abs(np.linalg.norm(appearance_vector(d)) - 1) < 1e-9
            assert d.class_scores["quadrotor"] == pytest.approx(0.7)
            u, v = d.center_uv_px
            assert d.bbox_px[0] <= u <= d.bbox_px[2] and d.bbox_px[1] <= v <= d.bbox_px[3]
        ids_seen.append(sorted(d.track_id for d in msg.detections if d.track_id is not None))
        if k % 10 == 0:
            path = preview.write(f.bgr, msg)
            assert cv2.imread(str(path)).shape == (720, 1280, 3)
    # the two targets get confirmed ids within a few frames and keep them
    assert ids_seen[2] == [] or len(ids_seen[2]) <= 2
    steady = [tuple(i) for i in ids_seen[5:20] if len(i) == 2]
    assert len(steady) >= 10 and len(set(steady)) == 1
    assert preview.written == 4


def test_bad_detector_output_is_sanitised(site):
    class Wild:
        def detect(self, bgr):
            b = np.array([[-50, -20, 30, 40], [10, 10, 5, 5], [np.nan, 0, 1, 1], [1270, 700, 1400, 900]], float)
            return _Out(b, np.array([1.5, 0.5, 0.5, np.nan]), np.array([[2, -1, 0.5]] * 4, float), np.zeros(4, int))

    agent = CameraAgent(site, "west-cam1", Wild())
    msg = agent.process(Frame(np.zeros((720, 1280, 3), np.uint8), 10, 0))
    decode(encode(msg), CameraDetections)
    assert len(msg.detections) == 2  # the inverted and the NaN box are dropped, the rest clipped
    assert msg.detections[0].bbox_px == [0.0, 0.0, 30.0, 40.0] and msg.detections[0].score == 1.0
    assert msg.detections[1].bbox_px == [1270.0, 700.0, 1280.0, 720.0] and msg.detections[1].score == 0.0


def test_frame_without_detections_still_gives_one_message(site):
    class Empty:
        classes = ("bird", "quadrotor", "helicopter")  # another class order: mapped by name

        def detect(self, bgr):
            return _Out(np.zeros((0, 4)), np.zeros(0), np.zeros((0, 3)), np.zeros(0, int))

    agent = CameraAgent(site, "west-cam1", Empty())
    msgs = [agent.process(Frame(np.zeros((720, 1280, 3), np.uint8), 10 + k, k)) for k in range(3)]
    assert [m.seq for m in msgs] == [0, 1, 2] and all(m.detections == [] for m in msgs)
    assert agent._class_cols == [2, 1, 0, None]  # a 3-class model: no column for airplane


class _OneBox:
    """One box in the middle of the frame with the given class probabilities."""

    def __init__(self, probs, classes=None):
        self.probs = np.asarray(probs, float)
        if classes is not None:
            self.classes = classes

    def detect(self, bgr):
        return _Out(np.array([[600.0, 340.0, 640.0, 370.0]]), np.array([0.9]), self.probs[None], np.zeros(1, int))


@pytest.mark.parametrize("classes,probs,want", [
    # the 4-class card: airplane's column passes through
    (["helicopter", "quadrotor", "bird", "airplane"], [0.1, 0.1, 0.1, 0.7],
     {"helicopter": 0.1, "quadrotor": 0.1, "bird": 0.1, "airplane": 0.7}),
    # another order, mapped by name
    (["airplane", "bird", "quadrotor", "helicopter"], [0.6, 0.2, 0.1, 0.1],
     {"helicopter": 0.1, "quadrotor": 0.1, "bird": 0.2, "airplane": 0.6}),
    # a 3-class card: its detections say nothing about airplanes (no key, not 0)
    (["helicopter", "quadrotor", "bird"], [0.2, 0.7, 0.1], {"helicopter": 0.2, "quadrotor": 0.7, "bird": 0.1}),
    # no card classes and three columns: the first three wire classes
    (None, [0.2, 0.7, 0.1], {"helicopter": 0.2, "quadrotor": 0.7, "bird": 0.1}),
])
def test_detector_classes_map_to_the_wire_classes(site, classes, probs, want):
    agent = CameraAgent(site, "west-cam1", _OneBox(probs, classes))
    msg = agent.process(Frame(np.zeros((720, 1280, 3), np.uint8), 10, 0))
    (d,) = decode(encode(msg), CameraDetections).detections
    assert d.class_scores == pytest.approx(want) and set(d.class_scores) == set(want)


def test_unknown_camera_is_a_key_error(site):
    with pytest.raises(KeyError):
        CameraAgent(site, "no-such-cam", ContrastDetector())


def test_default_model_is_the_shipped_detector_int8_first(tmp_path, monkeypatch):
    import json

    import services.camera.agent as agent_mod

    monkeypatch.delenv("UAVFUSE_CAMERA_MODEL", raising=False)
    monkeypatch.setenv("UAVFUSE_MODEL_DIR", str(tmp_path))
    assert agent_mod.default_model_path() is None
    (tmp_path / "radar_classifier.onnx").write_bytes(b"x")
    (tmp_path / "radar_classifier.json").write_text(json.dumps({"classes": ["helicopter"], "features": []}))
    assert agent_mod.default_model_path() is None  # another kind of model is never picked
    (tmp_path / "yolo.onnx").write_bytes(b"x")
    (tmp_path / "yolo.json").write_text(json.dumps({"format": "uavfuse-yolov3-card/1"}))
    assert agent_mod.default_model_path() == tmp_path / "yolo.onnx"
    (tmp_path / "yolo-int8.onnx").write_bytes(b"x")  # shares yolo.json
    assert agent_mod.default_model_path() == tmp_path / "yolo-int8.onnx"
    assert agent_mod.default_model_path("thermal") is None  # a card without modality is for visible cameras
    (tmp_path / "ir.onnx").write_bytes(b"x")
    (tmp_path / "ir.json").write_text(json.dumps({"format": "uavfuse-yolov3-card/1", "modality": "thermal"}))
    assert agent_mod.default_model_path("thermal") == tmp_path / "ir.onnx"
    assert agent_mod.default_model_path() == tmp_path / "yolo-int8.onnx"
    monkeypatch.setenv("UAVFUSE_CAMERA_MODEL", "/somewhere/else.onnx")
    assert str(agent_mod.default_model_path()) == "/somewhere/else.onnx"


def test_class_agnostic_merge_keeps_one_detection_per_object(site):
    from services.camera.agent import merge_duplicates

    boxes = np.array([[521, 315, 539, 320], [521, 316, 539, 321], [700, 300, 720, 312], [0, 0, 5, 5]], float)
    scores = np.array([0.45, 0.50, 0.8, 0.3])
    assert merge_duplicates(boxes, scores, 0.45).tolist() == [2, 1, 3]
    assert sorted(merge_duplicates(boxes, scores, 1.0).tolist()) == [0, 1, 2, 3]

    class Dup:
        def detect(self, bgr):  # the same object reported once per class by a per-class NMS
            b = np.array([[100, 100, 130, 120], [101, 100, 131, 121]], float)
            return _Out(b, np.array([0.5, 0.6]), np.array([[0.5, 0.4, 0.1], [0.45, 0.5, 0.05]]), np.array([0, 1]))

    msg = CameraAgent(site, "west-cam1", Dup()).process(Frame(np.zeros((720, 1280, 3), np.uint8), 1, 0))
    assert len(msg.detections) == 1 and msg.detections[0].score == pytest.approx(0.6)
    assert msg.detections[0].class_scores["quadrotor"] == pytest.approx(0.5)


def test_score_threshold_comes_from_the_cli_then_the_camera_then_the_card(site):
    from pydantic import ValidationError

    from common.config import CameraConfig
    from services.camera.agent import score_threshold_for

    cam = site.camera("west-cam1")
    assert cam.detector_score == 0.25  # the demo site's open-sky operating point
    assert score_threshold_for(cam, 0.4) == 0.4
    assert score_threshold_for(cam, None) == 0.25
    assert score_threshold_for(cam.model_copy(update={"detector_score": None}), None) is None  # the card's
    for bad in (0.0, 1.0, -0.1):
        with pytest.raises(ValidationError):
            CameraConfig.model_validate({**cam.model_dump(), "detector_score": bad})
