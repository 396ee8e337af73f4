"""Where a camera agent's frames come from: the simulator's Zenoh stream or OpenCV capture.

Every source hands out :class:`Frame` objects (BGR pixels + capture stamp) from
``read(timeout_s)``, which returns None when nothing new arrived in time. Sources never
raise on bad data: a corrupt frame, a dropped stream or a reconnecting camera is logged
through a :class:`common.logs.RejectCounter`, counted in ``stats`` and recovered from.

- :class:`ZenohFrameSource`: ``CameraFrame`` messages (JPEG) on the camera's ``frames`` key,
  decoded with :func:`common.codec.decode` then ``cv2.imdecode``; stamped with the message's
  capture stamp. When more than one frame waits behind the one being read, the agent has
  fallen behind: only the newest is processed and the others are counted as skipped.
- :class:`CaptureSource`: ``cv2.VideoCapture`` on a video file, an RTSP/HTTP URL or a device
  (``device:N``); stamped with the wall clock at read. Live sources are read on a thread of
  their own that keeps only the newest frame and reopens the stream with exponential backoff
  when it drops. A file is played at its own frame rate (like a live camera) and ends at
  its last frame unless ``loop``. An unpaced file (``paced=False``, for evaluation) hands
  out every frame in order as fast as it is read, none skipped, stamped on the file's own
  clock (the first read's wall time + index / fps, so the tracker sees the real time
  between frames) with ``Frame.seq`` = the frame's index in the file.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from common.codec import WireError, decode
from common.logs import RejectCounter, kv
from common.messages import CameraFrame

__all__ = ["CaptureSource", "Frame", "SourceUnavailable", "ZenohFrameSource", "parse_source"]

log = logging.getLogger("uavfuse.camera.source")
FRAME_MAX_BYTES = 17 * 2**20  # a CameraFrame may carry up to 16 MiB of JPEG


class SourceUnavailable(RuntimeError):
    """The source cannot be opened at all (missing file, bad URI); exit code INPUT_UNAVAILABLE."""


@dataclass(frozen=True)
class Frame:
    """One captured frame.

    Attributes
    ----------
    bgr : (H, W, 3) uint8 image.
    stamp_ns : capture time, ns since the Unix epoch.
    seq : the sender's sequence number (Zenoh) or the source's own frame counter.
    """

    bgr: np.ndarray
    stamp_ns: int
    seq: int


class ZenohFrameSource:
    """Frames from ``CameraFrame`` messages on one key (the simulator or a frame grabber).

    Parameters
    ----------
    bus : an open :class:`common.bus.Bus`.
    key : ``keys.frames(site, rooftop, "camera", camera_id)``.
    camera_id : frames naming another camera are rejected.
    image_size_px : (width, height) the site config declares; other sizes are rejected
        (the camera model would not match the pixels).
    rejects : the agent's rejection counter.
    """

    ended = False

    def __init__(self, bus, key: str, camera_id: str, image_size_px, rejects: RejectCounter):
        self.key = key
        self.camera_id = camera_id
        self.image_size_px = (int(image_size_px[0]), int(image_size_px[1]))
        self.rejects = rejects
        self._inbox = bus.subscribe(key, capacity=8)
        self._pending: list = []
        self.max_backlog = 1  # frames allowed to wait behind the one being read before we skip
        self._last_stamp_ns = -1
        self.stats = {"frames": 0, "skipped": 0}

    def read(self, timeout_s: float = 0.2) -> Frame | None:
        item = self._pending.pop(0) if self._pending else self._inbox.get(timeout_s)
        if item is None:
            return None
        newer = self._pending + self._inbox.drain()
        self._pending = []
        if len(newer) > self.max_backlog:  # we fell behind: process only the newest frame
            self.stats["skipped"] += len(newer)
            item = newer[-1]
        else:  # one frame of jitter is not falling behind: keep it for the next read
            self._pending = newer
        try:
            msg = decode(item.payload, CameraFrame, max_bytes=FRAME_MAX_BYTES)
        except WireError as err:
            self.rejects.reject(err.reason, str(err), source=item.key)
            return None
        if msg.camera_id != self.camera_id:
            self.rejects.reject("wrong_camera", f"frame for {msg.camera_id!r}", source=item.key)
            return None
        if msg.stamp_ns <= self._last_stamp_ns:
            self.rejects.reject("out_of_order", f"stamp {msg.stamp_ns} <= {self._last_stamp_ns}", source=item.key)
            return None
        try:  # imdecode returns None for most garbage but raises on some (an empty buffer)
            bgr = cv2.imdecode(np.frombuffer(msg.jpeg, np.uint8), cv2.IMREAD_COLOR) if msg.jpeg else None
        except cv2.error:
            bgr = None
        if bgr is None:
            self.rejects.reject("corrupt_image", f"{len(msg.jpeg)} bytes do not decode", source=item.key)
            return None
        h, w = bgr.shape[:2]
        if (w, h) != self.image_size_px:
            self.rejects.reject("wrong_size", f"{w}x{h}, config says {self.image_size_px}", source=item.key)
            return None
        self._last_stamp_ns = msg.stamp_ns
        self.stats["frames"] += 1
        return Frame(bgr, msg.stamp_ns, msg.seq)

    @property
    def inbox_dropped(self) -> int:
        return self._inbox.dropped

    def close(self) -> None:
        pass  # the subscriber lives as long as the bus session


_USERINFO = re.compile(r"(?<=://)([^/@:]*):([^/@]*)@")
SOURCE_FILE = "file:"  # --source file:PATH: the source is the first line of PATH


def redact(spec: str) -> str:
    """A source as logs and status show it: ``rtsp://user:secret@cam/x`` -> ``rtsp://user:***@cam/x``."""
    return _USERINFO.sub(r"\1:***@", str(spec))


def resolve_source(spec: str) -> str:
    """``file:PATH`` -> the source written on PATH's first line; anything else as given.

    A stream URL with a password then never appears on the command line (``ps``) or in the
    unit's environment: ``UAVFUSE_CAMERA_SOURCE=file:/etc/uavfuse/camera-<id>.source``
    (mode 0600, owned by the service user). Raises :class:`SourceUnavailable` when the file
    cannot be read or is empty.
    """
    if not spec.startswith(SOURCE_FILE):
        return spec
    path = spec[len(SOURCE_FILE):]
    try:
        lines = [ln.strip() for ln in Path(path).read_text().splitlines() if ln.strip()]
    except OSError as err:
        raise SourceUnavailable(f"cannot read source file {path}: {err.strerror or err}") from None
    if not lines:
        raise SourceUnavailable(f"source file {path} is empty")
    return lines[0]


def parse_source(spec: str) -> tuple[str, object]:
    """``"zenoh"`` | ``"device:N"`` | ``rtsp://``/``http(s)://`` URL | file path -> (kind, target)."""
    if spec == "zenoh":
        return "zenoh", None
    if spec.startswith("device:"):
        try:
            return "device", int(spec.split(":", 1)[1])
        except ValueError:
            raise SourceUnavailable(f"bad device spec {spec!r}: use device:N") from None
    if "://" in spec:
        return "url", spec
    return "file", spec


class CaptureSource:
    """``cv2.VideoCapture`` source (file, URL or device) with reconnect and backoff.

    Parameters
    ----------
    spec : a file path, ``rtsp://...`` / ``http://...`` URL, or ``device:N``.
    rejects : the agent's rejection counter.
    fallback_fps : pace for a file whose container does not state a frame rate.
    loop : restart a file at its end instead of ending.
    paced : play a file at its frame rate (dropping frames when the reader falls behind);
        False hands out every frame at once, stamped on the file's clock (see the module notes).
        Live sources are always read as they come.
    backoff_s : (first, max) reconnect delay, seconds; doubles per failed attempt.
    """

    def __init__(self, spec: str, rejects: RejectCounter, fallback_fps: float = 10.0, loop: bool = False,
                 backoff_s: tuple[float, float] = (0.2, 5.0), paced: bool = True):
        self.kind, self.target = parse_source(spec)
        if self.kind == "zenoh":
            raise ValueError("use ZenohFrameSource for the zenoh source")
        if self.kind == "file" and not Path(str(self.target)).is_file():
            raise SourceUnavailable(f"video file {self.target} does not exist")
        self.spec = redact(spec)  # for logs and status; the password (if any) stays in self.target
        self.rejects = rejects
        self.loop = loop
        self.paced = bool(paced)
        self._media_index = 0  # unpaced file: index of the next frame on the file's clock
        self._media_t0_ns: int | None = None
        self.backoff_s = backoff_s
        self.ended = False
        self.stats = {"frames": 0, "skipped": 0, "reconnects": 0}
        self._seq = 0
        self._stop = threading.Event()
        self._cap = self._open()
        if self._cap is None:  # at start, for every kind: a wrong device or URL is exit 4, not retried forever
            what = "video file" if self.kind == "file" else "camera device" if self.kind == "device" else "stream"
            raise SourceUnavailable(f"OpenCV cannot open {what} {redact(self.target)}")
        fps = self._cap.get(cv2.CAP_PROP_FPS) if self._cap is not None else 0.0
        self.period_s = 1.0 / (fps if fps and 0 < fps <= 240 else fallback_fps)
        self._next_due: float | None = None  # the file's clock starts at the first read
        self._newest: Frame | None = None
        self._cond = threading.Condition()
        self._thread = None
        if self.kind != "file":
            self._thread = threading.Thread(target=self._reader, name="camera-capture", daemon=True)
            self._thread.start()

    # -- opening ---------------------------------------------------------------------
    def _open(self):
        cap = cv2.VideoCapture(self.target)
        if not cap.isOpened():
            cap.release()
            return None
        return cap

    def _reconnect(self) -> None:
        """Reopen the stream until it works or we are stopped, doubling the delay each time."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        delay = self.backoff_s[0]
        while not self._stop.is_set():
            self.stats["reconnects"] += 1
            self._cap = self._open()
            if self._cap is not None:
                log.info("capture reopened %s", kv(source=self.spec, attempts=self.stats["reconnects"]))
                return
            self.rejects.reject("source_down", f"cannot open {self.spec}; retry in {delay:.1f} s", source=self.spec)
            self._stop.wait(delay)
            delay = min(2 * delay, self.backoff_s[1])

    # -- live sources: a reader thread keeps the newest frame ----------------------
    def _reader(self) -> None:
        if self._cap is None:
            self._reconnect()
        while not self._stop.is_set():
            ok, bgr = self._cap.read() if self._cap is not None else (False, None)
            if not ok or bgr is None or bgr.ndim != 3:
                self.rejects.reject("read_failed", f"stream {self.spec} dropped", source=self.spec)
                self._reconnect()
                continue
            frame = self._make(bgr)
            with self._cond:
                if self._newest is not None:
                    self.stats["skipped"] += 1
                self._newest = frame
                self._cond.notify()

    def _make(self, bgr: np.ndarray) -> Frame:
        f = Frame(bgr, time.time_ns(), self._seq)
        self._seq += 1
        return f

    # -- the consumer's side ---------------------------------------------------------
    def read(self, timeout_s: float = 0.2) -> Frame | None:
        if self.kind == "file":
            return self._read_file(timeout_s)
        with self._cond:
            if self._newest is None:
                self._cond.wait(timeout_s)
            frame, self._newest = self._newest, None
        if frame is not None:
            self.stats["frames"] += 1
        return frame

    def _read_file(self, timeout_s: float) -> Frame | None:
        if self.ended:
            self._stop.wait(timeout_s)
            return None
        if not self.paced:
            return self._read_next_frame()
        if self._next_due is None:
            self._next_due = time.monotonic()
        wait = self._next_due - time.monotonic()
        if wait > timeout_s:
            self._stop.wait(timeout_s)
            return None
        if wait > 0:
            self._stop.wait(wait)
        now = time.monotonic()
        behind = now - self._next_due
        if behind > self.period_s:  # we fell behind the file's clock: drop frames like a camera would
            n = int(behind / self.period_s)
            for _ in range(n):
                self._cap.grab()
            self.stats["skipped"] += n
            self._next_due += n * self.period_s
        self._next_due += self.period_s
        return self._read_next_frame()

    def _read_next_frame(self) -> Frame | None:
        ok, bgr = self._cap.read()
        if not ok or bgr is None:
            total = self._cap.get(cv2.CAP_PROP_FRAME_COUNT)
            pos = self._cap.get(cv2.CAP_PROP_POS_FRAMES)
            if total > 0 and pos < total - 1:  # a corrupt frame in the middle: skip it
                self.rejects.reject("corrupt_frame", f"frame {int(pos)} of {self.spec}", source=self.spec)
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, pos + 1)
                self._media_index += 1
                return None
            if self.loop:
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                return None
            log.info("video file ended %s", kv(source=self.spec, frames=self.stats["frames"]))
            self.ended = True
            return None
        self.stats["frames"] += 1
        if self.paced:
            return self._make(bgr)
        if self._media_t0_ns is None:
            self._media_t0_ns = time.time_ns()
        k, self._media_index = self._media_index, self._media_index + 1
        return Frame(bgr, self._media_t0_ns + round(k * self.period_s * 1e9), k)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=0.5)
            if self._thread.is_alive():  # stuck in a blocking read; releasing under it is unsafe
                return
        if self._cap is not None:
            self._cap.release()
