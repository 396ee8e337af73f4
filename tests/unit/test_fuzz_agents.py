"""Fuzzing the agents' inputs: camera frames that are not images, dwells with wrong shapes.

The real input paths, driven by hypothesis: the camera agent's frame decoder
(:class:`services.camera.frame_source.ZenohFrameSource`, fed through a real
:class:`common.bus.Inbox`, the same channel its Zenoh subscriber fills) and the radar agent's
dwell handler (:meth:`services.radar.agent.RadarAgent.handle_payload`, codec + dwell check +
the whole processing chain). Every input is either used (a frame of the configured size; a
valid detections message with finite numbers) or rejected with exactly one count under a
reason; nothing raises.
"""

from __future__ import annotations

import math
import time

import cv2
import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.bus import Inbox, Received
from common.codec import decode, encode
from common.config import load_site
from common.logs import RejectCounter
from common.messages import CameraFrame, RadarDetections, RadarDwell
from services.camera.frame_source import ZenohFrameSource
from services.radar.agent import RadarAgent
from tests.conftest import SITES

FUZZ = settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])
SITE = load_site(SITES / "demo.toml")
CAM = SITE.camera("west-cam1")
RADAR = SITE.radar("west-radar")
W, H = CAM.image_size_px


class _InboxBus:
    """Just the ``subscribe`` the frame source calls, returning a real bounded Inbox."""

    def __init__(self):
        self.inbox: Inbox | None = None

    def subscribe(self, key: str, capacity: int = 65536) -> Inbox:
        self.inbox = Inbox(capacity)
        return self.inbox


def _jpeg(w: int, h: int, seed: int = 0, gray: bool = False) -> bytes:
    img = np.random.default_rng(seed).integers(0, 255, (h, w) if gray else (h, w, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


GOOD_JPEG = _jpeg(W, H)


def _frame(jpeg: bytes = GOOD_JPEG, **kw) -> bytes:
    base = {"camera_id": CAM.id, "stamp_ns": time.time_ns(), "seq": 1, "jpeg": jpeg}
    return encode(CameraFrame(**{**base, **kw}))


bad_frames = st.one_of(
    st.binary(max_size=256),                                                         # not msgpack
    st.binary(min_size=1, max_size=4096).map(lambda b: _frame(jpeg=b)),              # not an image (b"": below)
    st.integers(10, len(GOOD_JPEG) - 10).map(lambda n: _frame(jpeg=GOOD_JPEG[:n])),   # truncated JPEG
    st.sampled_from([(W // 2, H // 2), (W, H + 8), (16, 16), (H, W)]).map(lambda s: _frame(jpeg=_jpeg(*s))),
    st.just(_frame(camera_id="east-cam1")),                                          # another camera's frame
    st.just(msgpack.packb({"schema_version": 1, "kind": "camera_frame", "camera_id": CAM.id, "stamp_ns": -1,
                           "seq": 0, "jpeg": b""})),
    st.just(msgpack.packb({"schema_version": 2, "kind": "camera_frame"})),
    st.just(b"\xff\xd8\xff" + b"\x00" * 1000),                                       # a bare JPEG header
)


@given(bad_frames)
@FUZZ
def test_frames_that_are_not_usable_images_are_rejected_and_counted(payload):
    bus, rejects = _InboxBus(), RejectCounter(__import__("logging").getLogger("fuzz"), interval_s=3600)
    src = ZenohFrameSource(bus, "k", CAM.id, CAM.image_size_px, rejects)
    bus.inbox._push(Received("k", payload, time.time_ns()))
    frame = src.read(0.1)
    if frame is None:
        assert rejects.total == 1, rejects.as_dict()
    else:  # an input the decoder accepted must be a frame of the configured size
        assert frame.bgr.shape == (H, W, 3) and rejects.total == 0


def test_a_frame_with_an_empty_jpeg_is_rejected_not_raised():
    bus, rejects = _InboxBus(), RejectCounter(__import__("logging").getLogger("fuzz"))
    src = ZenohFrameSource(bus, "k", CAM.id, CAM.image_size_px, rejects)
    bus.inbox._push(Received("k", _frame(jpeg=b""), time.time_ns()))
    assert src.read(0.1) is None and rejects.total == 1


def test_a_good_frame_after_garbage_is_used():
    bus, rejects = _InboxBus(), RejectCounter(__import__("logging").getLogger("fuzz"))
    src = ZenohFrameSource(bus, "k", CAM.id, CAM.image_size_px, rejects)
    for payload in (b"junk", _frame(jpeg=b"not a jpeg"), _frame(jpeg=_jpeg(32, 32))):
        bus.inbox._push(Received("k", payload, time.time_ns()))
        assert src.read(0.1) is None
    bus.inbox._push(Received("k", _frame(seq=9), time.time_ns()))
    frame = src.read(0.1)
    assert frame is not None and frame.bgr.shape == (H, W, 3)
    assert rejects.total == 3 and set(rejects.as_dict()) == {"malformed", "corrupt_image", "wrong_size"}


# -- radar dwells ----------------------------------------------------------------------------

def _dwell(shape=(3, 512, 32), seed: int = 1, samples: np.ndarray | None = None, **kw) -> RadarDwell:
    wf = RADAR.waveform
    if samples is None:
        rng = np.random.default_rng(seed)
        samples = (rng.normal(size=shape) + 1j * rng.normal(size=shape)).astype(np.complex64) * 1e-3
    base = {"radar_id": RADAR.id, "stamp_ns": time.time_ns(), "seq": 1, "carrier_hz": wf.carrier_hz,
            "bandwidth_hz": wf.bandwidth_hz, "chirp_duration_s": wf.chirp_duration_s,
            "chirp_interval_s": wf.chirp_interval_s, "sample_rate_hz": wf.sample_rate_hz,
            "rx_positions_m": [list(p) for p in wf.rx_positions_m][: shape[0]], "shape": list(shape),
            "samples": np.ascontiguousarray(samples, np.complex64).tobytes(),
            "boresight_az_rad": RADAR.yaw_rad, "boresight_el_rad": RADAR.pitch_rad}
    return RadarDwell(**{**base, **kw})


@pytest.fixture(scope="module")
def radar_agent():
    return RadarAgent(SITE.site.name, RADAR, classifier=None)


def _check_output(out: bytes) -> None:
    msg = decode(out, RadarDetections)
    for d in msg.detections:
        assert all(math.isfinite(x) for x in (d.range_m, d.az_rad, d.el_rad, d.snr_db, *d.p_enu_m))


def test_a_valid_small_dwell_is_processed(radar_agent):
    before = radar_agent.rejects.total
    out = radar_agent.handle_payload(encode(_dwell()), "test")
    assert out is not None and radar_agent.rejects.total == before
    _check_output(out)


@st.composite
def hostile_dwells(draw):
    kind = draw(st.sampled_from(["nan", "inf", "huge", "zeros", "short", "few_chirps", "one_rx", "aliasing",
                                 "slow_sampling", "duplicate_rx", "wrong_radar", "byte_flip", "wrong_dtype_len"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**31)))
    if kind in ("nan", "inf", "huge"):
        x = (rng.normal(size=(3, 512, 32)) + 1j * rng.normal(size=(3, 512, 32))).astype(np.complex64)
        idx = rng.integers(0, x.size, draw(st.integers(1, 50)))
        x.ravel()[idx] = {"nan": np.nan, "inf": np.inf, "huge": 3e38}[kind]
        return encode(_dwell(samples=x))
    if kind == "zeros":
        return encode(_dwell(samples=np.zeros((3, 512, 32), np.complex64)))
    if kind == "short":
        return encode(_dwell(shape=(3, 512, draw(st.integers(1, 7)))))
    if kind == "few_chirps":
        return encode(_dwell(shape=(3, draw(st.integers(1, 63)), 32)))
    if kind == "one_rx":
        return encode(_dwell(shape=(1, 512, 32)))
    if kind == "aliasing":  # chirps too far apart to resolve blade-tip Doppler
        return encode(_dwell(chirp_interval_s=draw(st.floats(1e-3, 9e-2))))
    if kind == "slow_sampling":  # the samples would not fit in the ramp
        return encode(_dwell(sample_rate_hz=draw(st.floats(1.1e3, 5e5))))
    if kind == "duplicate_rx":
        return encode(_dwell(rx_positions_m=[[0.0, 0.0]] * 3))
    if kind == "wrong_radar":
        return encode(_dwell(radar_id="east-radar"))
    raw = bytearray(encode(_dwell()))
    if kind == "byte_flip":
        for i in rng.integers(0, len(raw), draw(st.integers(1, 20))):
            raw[i] ^= 0xFF
        return bytes(raw)
    obj = msgpack.unpackb(bytes(raw), raw=False)
    obj["samples"] = obj["samples"][: draw(st.integers(0, len(obj["samples"]) - 1))]
    return msgpack.packb(obj, use_bin_type=True)


@given(hostile_dwells())
@FUZZ
def test_hostile_dwells_never_crash_the_agent_and_are_counted(radar_agent, payload):
    before = radar_agent.rejects.total
    out = radar_agent.handle_payload(payload, "fuzz")
    if out is None:
        assert radar_agent.rejects.total == before + 1
    else:
        assert radar_agent.rejects.total == before
        _check_output(out)


@given(st.binary(max_size=1024))
@FUZZ
def test_random_bytes_as_a_dwell_are_rejected(radar_agent, payload):
    before = radar_agent.rejects.total
    assert radar_agent.handle_payload(payload, "fuzz") is None
    assert radar_agent.rejects.total == before + 1
