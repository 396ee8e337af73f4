"""Frame sources: Zenoh CameraFrame decoding and rejection, OpenCV capture of files and streams."""

import logging
import time

import cv2
import numpy as np
import pytest

from common.bus import Inbox, Received
from common.codec import encode
from common.logs import RejectCounter
from common.messages import CameraFrame
from services.camera.frame_source import (
    CaptureSource,
    SourceUnavailable,
    ZenohFrameSource,
    parse_source,
)

LOG = logging.getLogger("test.camera.source")


class _InboxBus:
    """The transport seam: ``subscribe`` hands back a real Inbox the test feeds."""

    def __init__(self):
        self.inbox = Inbox(8)

    def subscribe(self, key, capacity=8):
        return self.inbox


def _jpeg(w=64, h=48, value=120):
    ok, buf = cv2.imencode(".jpg", np.full((h, w, 3), value, np.uint8))
    assert ok
    return buf.tobytes()


def _frame(seq, stamp_ns, camera_id="cam0", jpeg=None):
    return encode(CameraFrame(camera_id=camera_id, stamp_ns=stamp_ns, seq=seq, jpeg=jpeg or _jpeg()))


def test_zenoh_source_decodes_stamps_and_rejects_bad_frames_by_reason():
    bus = _InboxBus()
    rej = RejectCounter(LOG)
    src = ZenohFrameSource(bus, "k", "cam0", (64, 48), rej)
    push = bus.inbox._push
    push(Received("k", _frame(0, 1_000), 0))
    f = src.read(0.1)
    assert f is not None and f.stamp_ns == 1_000 and f.seq == 0 and f.bgr.shape == (48, 64, 3)
    cases = [
        (b"\x00garbage", "malformed"),
        (_frame(1, 2_000, camera_id="other"), "wrong_camera"),
        (_frame(2, 500), "out_of_order"),
        (_frame(3, 3_000, jpeg=b"\xff\xd8 not a jpeg"), "corrupt_image"),
        (_frame(4, 4_000, jpeg=_jpeg(32, 32)), "wrong_size"),
    ]
    for payload, reason in cases:
        push(Received("k", payload, 0))
        assert src.read(0.1) is None
        assert rej.counts[reason] == 1, (reason, rej.as_dict())
    push(Received("k", _frame(5, 5_000), 0))
    assert src.read(0.1).seq == 5
    assert src.read(0.05) is None  # nothing waiting


def test_zenoh_source_processes_only_the_newest_frame():
    bus = _InboxBus()
    src = ZenohFrameSource(bus, "k", "cam0", (64, 48), RejectCounter(LOG))
    for k in range(5):
        bus.inbox._push(Received("k", _frame(k, 1_000 + k), 0))
    f = src.read(0.1)
    assert f.seq == 4 and src.stats["skipped"] == 4
    # one frame of jitter (a single frame waiting behind) is not falling behind: both are read
    for k in (5, 6):
        bus.inbox._push(Received("k", _frame(k, 1_000 + k), 0))
    assert [src.read(0.1).seq, src.read(0.1).seq] == [5, 6] and src.stats["skipped"] == 4


def test_parse_source():
    assert parse_source("zenoh") == ("zenoh", None)
    assert parse_source("device:2") == ("device", 2)
    assert parse_source("rtsp://cam/x")[0] == "url"
    assert parse_source("clip.mp4") == ("file", "clip.mp4")
    with pytest.raises(SourceUnavailable):
        parse_source("device:x")


@pytest.fixture()
def video(tmp_path):
    path = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (96, 64))
    for i in range(8):
        w.write(np.full((64, 96, 3), 20 * i, np.uint8))
    w.release()
    return path


def test_video_file_plays_at_its_rate_stamped_at_read_then_ends(video):
    src = CaptureSource(str(video), RejectCounter(LOG))
    frames, t0 = [], time.time_ns()
    deadline = time.monotonic() + 5
    while not src.ended and time.monotonic() < deadline:
        f = src.read(0.2)
        if f is not None:
            frames.append(f)
    src.close()
    assert len(frames) + src.stats["skipped"] == 8 and len(frames) >= 4
    stamps = np.array([f.stamp_ns for f in frames])
    assert stamps[0] >= t0 and np.all(np.diff(stamps) > 0)
    # paced at 25 fps like a live camera: the clip spans about 8 / 25 s of wall time
    assert (stamps[-1] - stamps[0]) / 1e9 >= 0.6 * (len(frames) - 1) / 25


def test_unpaced_file_hands_out_every_frame_at_once_on_the_files_clock(tmp_path):
    path = tmp_path / "slow.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5, (96, 64))
    for i in range(40):  # 8 s of video at 5 fps
        w.write(np.full((64, 96, 3), 5 * i, np.uint8))
    w.release()
    src = CaptureSource(str(path), RejectCounter(LOG), paced=False)
    frames, t = [], time.monotonic()
    while not src.ended and time.monotonic() - t < 5:
        f = src.read(0.2)
        if f is not None:
            frames.append(f)
    elapsed_s = time.monotonic() - t
    src.close()
    assert elapsed_s < 2.0 and src.stats["skipped"] == 0  # far faster than the file's 8 s, nothing dropped
    assert [f.seq for f in frames] == list(range(40))
    assert np.allclose([f.bgr.mean() for f in frames], 5 * np.arange(40), atol=2.0)  # in file order
    assert np.all(np.diff([f.stamp_ns for f in frames]) == 200_000_000)  # 1 / 5 fps apart, the file's clock


def test_missing_or_unreadable_file_is_source_unavailable(tmp_path):
    with pytest.raises(SourceUnavailable):
        CaptureSource(str(tmp_path / "nope.mp4"), RejectCounter(LOG))
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"not a video" * 100)
    with pytest.raises(SourceUnavailable):
        CaptureSource(str(bad), RejectCounter(LOG))


@pytest.mark.parametrize("spec", ["rtsp://127.0.0.1:1/none", "device:7"])
def test_a_live_source_that_cannot_be_opened_at_start_is_source_unavailable(spec):
    """Not retried forever: the agent exits 4. Reconnects with backoff are for a source that
    opened and then dropped (``test_live_stream_that_drops_is_reopened_with_backoff``)."""
    rej = RejectCounter(LOG)
    t = time.monotonic()
    with pytest.raises(SourceUnavailable, match="cannot open"):
        CaptureSource(spec, rej, backoff_s=(0.05, 0.2))
    assert time.monotonic() - t < 5.0


class _MjpegServer:
    """A real HTTP MJPEG camera (multipart/x-mixed-replace) that can drop and refuse streams."""

    def __init__(self):
        import threading
        from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

        _, buf = cv2.imencode(".jpg", np.full((60, 80, 3), 90, np.uint8))
        jpg = buf.tobytes()
        self.drop = threading.Event()
        self.refuse = threading.Event()
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_GET(self):
                if outer.refuse.is_set():
                    self.send_error(503)
                    return
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                try:
                    while not outer.drop.is_set():
                        self.wfile.write(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n"
                                         % len(jpg) + jpg + b"\r\n")
                        time.sleep(0.03)
                except (BrokenPipeError, ConnectionResetError):
                    pass

        self.srv = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.srv.daemon_threads = True
        threading.Thread(target=self.srv.serve_forever, daemon=True).start()
        self.url = f"http://127.0.0.1:{self.srv.server_address[1]}/cam.mjpg"

    def close(self):
        self.srv.shutdown()
        self.srv.server_close()


def _frames_within(src, seconds):
    n, deadline = 0, time.monotonic() + seconds
    while time.monotonic() < deadline:
        if src.read(0.1) is not None:
            n += 1
    return n


def test_live_stream_that_drops_is_reopened_with_backoff():
    cam = _MjpegServer()
    rej = RejectCounter(LOG)
    src = CaptureSource(cam.url, rej, backoff_s=(0.05, 0.2))
    try:
        assert _frames_within(src, 0.6) >= 3
        cam.refuse.set()   # the camera goes away: the open stream ends, reconnects are refused
        cam.drop.set()
        time.sleep(0.6)
        assert rej.counts["read_failed"] >= 1 and src.stats["reconnects"] >= 1
        assert src.stats["reconnects"] <= 12, src.stats  # 0.05, 0.1, 0.2, 0.2, ...: not a busy loop
        _frames_within(src, 0.1)
        cam.drop.clear()   # and comes back
        cam.refuse.clear()
        assert _frames_within(src, 2.0) >= 3, (src.stats, rej.as_dict())
    finally:
        src.close()
        cam.close()


def test_stream_passwords_stay_out_of_logs_and_the_command_line(tmp_path):
    from services.camera.frame_source import redact, resolve_source

    assert redact("rtsp://admin:hunter2@10.0.0.7:554/main") == "rtsp://admin:***@10.0.0.7:554/main"
    assert redact("rtsp://10.0.0.7/main") == "rtsp://10.0.0.7/main" and redact("device:0") == "device:0"
    secret = tmp_path / "cam.source"
    secret.write_text("\n  rtsp://admin:hunter2@10.0.0.7:554/main \n")
    assert resolve_source(f"file:{secret}") == "rtsp://admin:hunter2@10.0.0.7:554/main"
    assert resolve_source("zenoh") == "zenoh"
    with pytest.raises(SourceUnavailable, match="cannot read source file"):
        resolve_source(f"file:{tmp_path / 'missing'}")
    (tmp_path / "empty").write_text("\n")
    with pytest.raises(SourceUnavailable, match="empty"):
        resolve_source(f"file:{tmp_path / 'empty'}")
    with pytest.raises(SourceUnavailable) as ei:
        CaptureSource("rtsp://admin:hunter2@127.0.0.1:1/none", RejectCounter(LOG))
    assert "hunter2" not in str(ei.value) and "admin:***@" in str(ei.value)
