"""Property tests for the wire decoder: every message round-trips, nothing else escapes.

For every model in :mod:`common.messages`: valid messages drawn by hypothesis survive
encode → decode unchanged; and random bytes, truncated msgpack, valid msgpack with wrong
types, NaN/inf, huge numbers and arrays, and wrong schema versions raise nothing but a
:class:`common.codec.WireError` subclass. A message the decoder accepts is always a valid
model that re-encodes to the same value.
"""

from __future__ import annotations

import copy
import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.codec import (
    DEFAULT_MAX_BYTES,
    MalformedPayload,
    SchemaVersionError,
    WireError,
    decode,
    encode,
)
from common.messages import (
    CLASSES,
    READABLE_SCHEMA_VERSIONS,
    Alert,
    CameraDetection,
    CameraDetections,
    CameraFrame,
    FusedTrack,
    MicroDoppler,
    RadarDetection,
    RadarDetections,
    RadarDwell,
    TrackList,
)

TOP_MODELS = (CameraDetections, RadarDetections, CameraFrame, RadarDwell, TrackList, Alert)
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# -- valid messages ---------------------------------------------------------------------------

ident = st.from_regex(r"\A[A-Za-z0-9_-]{1,32}\Z")
stamp = st.integers(0, 2**63 - 1)
seq = st.integers(0, 2**63 - 1)
prob = st.floats(0.0, 1.0)
coord = st.floats(-1e5, 1e5)
vec3 = st.lists(coord, min_size=3, max_size=3)
scores = st.dictionaries(st.sampled_from(CLASSES), prob, max_size=len(CLASSES))
rule = st.sampled_from(["max", "min", "mean", "product", "recall", "accuracy"])
label = st.sampled_from([*CLASSES, "unknown"])
cov = st.lists(st.floats(0.0, 1e4), min_size=9, max_size=9)


@st.composite
def camera_detections(draw):
    w, h = draw(st.integers(16, 4096)), draw(st.integers(16, 4096))
    dets = []
    for _ in range(draw(st.integers(0, 4))):
        x1, x2 = sorted(draw(st.lists(st.floats(0, w), min_size=2, max_size=2)))
        y1, y2 = sorted(draw(st.lists(st.floats(0, h), min_size=2, max_size=2)))
        dets.append(CameraDetection(
            bbox_px=[x1, y1, x2, y2], center_uv_px=[(x1 + x2) / 2, (y1 + y2) / 2], class_scores=draw(scores),
            score=draw(prob), track_id=draw(st.none() | st.integers(0, 2**53 - 1)),
            **draw(st.sampled_from(["appearance", "appearance_i8"]).flatmap(lambda f: st.fixed_dictionaries({f: (
                st.none() | st.lists(st.floats(-10, 10, width=32), max_size=16) if f == "appearance"
                else st.none() | st.binary(max_size=512))})))))
    return CameraDetections(site=draw(ident), rooftop=draw(ident), camera_id=draw(ident), stamp_ns=draw(stamp),
                            seq=draw(seq), image_size_px=[w, h], detections=dets,
                            processing_ms=draw(st.floats(0, 1e6)))


@st.composite
def radar_detections(draw):
    dets = [RadarDetection(
        range_m=draw(st.floats(0, 1e6)), az_rad=draw(st.floats(-7, 7)), el_rad=draw(st.floats(-1.5708, 1.5708)),
        range_std_m=draw(st.floats(1e-6, 1e4)), az_std_rad=draw(st.floats(1e-6, 7)),
        el_std_rad=draw(st.floats(1e-6, 7)), p_enu_m=draw(vec3), cov_enu_m2=draw(cov),
        radial_velocity_mps=draw(st.floats(-1e4, 1e4)), snr_db=draw(st.floats(-100, 300)),
        class_scores=draw(scores),
        micro_doppler=MicroDoppler(flash_rate_hz=draw(st.none() | st.floats(0, 1e5)),
                                   blade_count=draw(st.none() | st.integers(1, 16)),
                                   doppler_spread_hz=draw(st.floats(0, 1e6)), periodicity=draw(prob)))
        for _ in range(draw(st.integers(0, 3)))]
    return RadarDetections(site=draw(ident), rooftop=draw(ident), radar_id=draw(ident), stamp_ns=draw(stamp),
                           seq=draw(seq), detections=dets)


@st.composite
def camera_frames(draw):
    return CameraFrame(camera_id=draw(ident), stamp_ns=draw(stamp), seq=draw(seq),
                       jpeg=draw(st.binary(max_size=256)))


@st.composite
def radar_dwells(draw):
    rx = draw(st.integers(1, 4))
    shape = [rx, draw(st.integers(1, 8)), draw(st.integers(1, 8))]
    duration = draw(st.floats(1e-7, 9e-3))
    samples = np.asarray(draw(st.lists(st.floats(-1e3, 1e3, width=32), min_size=2 * int(np.prod(shape)),
                                       max_size=2 * int(np.prod(shape)))), np.float32)
    return RadarDwell(radar_id=draw(ident), stamp_ns=draw(stamp), seq=draw(seq),
                      carrier_hz=draw(st.floats(1.1e8, 2.9e11)), bandwidth_hz=draw(st.floats(1.1e6, 9e9)),
                      chirp_duration_s=duration, chirp_interval_s=duration * draw(st.floats(1.0, 10.0)),
                      sample_rate_hz=draw(st.floats(1.1e3, 9e9)),
                      rx_positions_m=[draw(st.lists(st.floats(-1, 1), min_size=2, max_size=2)) for _ in range(rx)],
                      shape=shape, samples=samples.view(np.complex64).tobytes())


def _track(draw) -> FusedTrack:
    return FusedTrack(track_id=draw(st.integers(0, 2**53 - 1)), stamp_ns=draw(stamp), p_enu_m=draw(st.none() | vec3),
                      cov_enu_m2=draw(st.none() | cov), v_enu_mps=draw(st.none() | vec3), label=draw(label),
                      class_scores=draw(scores), rule=draw(rule), sensors=draw(st.lists(ident, max_size=4)),
                      state=draw(st.sampled_from(["tentative", "confirmed", "lost"])))


@st.composite
def track_lists(draw):
    return TrackList(site=draw(ident), stamp_ns=draw(stamp), tracks=[_track(draw) for _ in range(draw(st.integers(0, 3)))])


@st.composite
def alerts(draw):
    return Alert(site=draw(ident), alert_id=draw(st.integers(0, 2**53 - 1)), track_id=draw(st.integers(0, 2**53 - 1)),
                 event=draw(st.sampled_from(["new", "update", "lost"])), stamp_ns=draw(stamp),
                 published_ns=draw(stamp), p_enu_m=draw(st.none() | vec3), cov_enu_m2=draw(st.none() | cov),
                 ray_origin_enu_m=draw(st.none() | vec3), ray_dir_enu=draw(st.none() | vec3), label=draw(label),
                 confidence=draw(prob), class_scores=draw(scores),
                 sensor_scores=draw(st.dictionaries(ident, scores, max_size=3)), rule=draw(rule),
                 sensors=draw(st.lists(ident, max_size=4)), degraded=draw(st.lists(ident, max_size=4)),
                 belief=draw(scores),
                 image_pairs=draw(st.dictionaries(ident, st.lists(st.floats(-1e4, 1e4), min_size=4, max_size=4),
                                                  max_size=3)))


VALID = {CameraDetections: camera_detections(), RadarDetections: radar_detections(), CameraFrame: camera_frames(),
         RadarDwell: radar_dwells(), TrackList: track_lists(), Alert: alerts()}
any_message = st.one_of(*VALID.values())


def test_every_top_level_message_has_a_strategy():
    assert set(VALID) == set(TOP_MODELS)


@given(any_message)
@FUZZ
def test_encode_decode_round_trips(msg):
    back = decode(encode(msg), type(msg), max_bytes=64 * 2**20)
    assert back == msg
    assert encode(back) == encode(msg)


# -- hostile input ------------------------------------------------------------------------------

def _decode_or_wire_error(data: bytes, model) -> None:
    """Decoding either raises a WireError or yields a valid, re-encodable message."""
    try:
        msg = decode(data, model, max_bytes=DEFAULT_MAX_BYTES)
    except WireError as err:
        assert err.reason in {"too_large", "malformed", "schema_version", "wrong_kind", "invalid"}
        return
    assert isinstance(msg, model)
    assert decode(encode(msg), model, max_bytes=64 * 2**20) == msg


@given(st.binary(max_size=2048), st.sampled_from(TOP_MODELS))
@FUZZ
def test_random_bytes_raise_only_wire_errors(data, model):
    _decode_or_wire_error(data, model)


@given(any_message, st.data())
@FUZZ
def test_truncated_msgpack_is_malformed(msg, data):
    raw = encode(msg)
    cut = data.draw(st.integers(0, len(raw) - 1))
    with pytest.raises(MalformedPayload):
        decode(raw[:cut], type(msg), max_bytes=64 * 2**20)


EVIL = st.one_of(
    st.just(math.nan), st.just(math.inf), st.just(-math.inf), st.just(-0.0),
    st.integers(-(2**63), 2**64 - 1), st.floats(), st.booleans(), st.none(), st.text(max_size=40),
    st.binary(max_size=40), st.just([]), st.just({}), st.just({"x": {"y": [1, 2, {"z": None}]}}),
    st.lists(st.floats(), min_size=0, max_size=20), st.just([0.0] * 100_000), st.just(list(range(600))),
    st.just("A" * 10_000), st.just(msgpack.ExtType(5, b"\x00\x01")),
)


def _paths(node, prefix=()):
    """Every (path, value) in a decoded msgpack tree, maps and lists included."""
    yield prefix, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node[:4]):
            yield from _paths(v, prefix + (i,))


def _set(root, path, value):
    if not path:
        return value
    node = root
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value
    return root


@given(any_message, st.data())
@FUZZ
def test_wrong_types_nan_inf_and_huge_values_raise_only_wire_errors(msg, data):
    raw = msgpack.unpackb(encode(msg), raw=False)
    paths = [p for p, _ in _paths(raw)]
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        try:
            raw = _set(raw, path, copy.deepcopy(data.draw(EVIL)))  # st.just() shares its object
        except (KeyError, IndexError, TypeError):  # an earlier mutation removed that branch
            pass
        paths = [p for p, _ in _paths(raw)]
    _decode_or_wire_error(msgpack.packb(raw, use_bin_type=True), type(msg))


@given(any_message, st.data())
@FUZZ
def test_unknown_fields_are_rejected_and_missing_ones_never_crash(msg, data):
    raw = msgpack.unpackb(encode(msg), raw=False)
    maps = [p for p, v in _paths(raw) if isinstance(v, dict)]
    node = raw
    for p in data.draw(st.sampled_from(maps)):
        node = node[p]
    if data.draw(st.booleans()) or not node:
        node["not a field " + data.draw(st.text(max_size=8))] = 1  # never a valid name or sensor id
        with pytest.raises(WireError):
            decode(msgpack.packb(raw, use_bin_type=True), type(msg), max_bytes=64 * 2**20)
    else:
        del node[data.draw(st.sampled_from(sorted(node)))]
        _decode_or_wire_error(msgpack.packb(raw, use_bin_type=True), type(msg))


@given(st.one_of(st.integers(-(2**63), 2**63 - 1).filter(lambda v: v not in READABLE_SCHEMA_VERSIONS), st.floats(), st.text(max_size=8),
                 st.booleans(), st.none(), st.binary(max_size=8), st.lists(st.integers(-(2**63), 2**64 - 1), max_size=3)),
       any_message)
@FUZZ
def test_wrong_schema_versions_are_rejected(version, msg):
    raw = msgpack.unpackb(encode(msg), raw=False)
    raw["schema_version"] = version
    with pytest.raises(SchemaVersionError):
        decode(msgpack.packb(raw, use_bin_type=True), type(msg), max_bytes=64 * 2**20)


def test_deeply_nested_and_oversized_payloads():
    for data in (b"\x91" * 100_000, b"\x81\xa1a" * 50_000, msgpack.packb({"schema_version": 1, "x": [[[]]] * 10**5})):
        _decode_or_wire_error(data, Alert)
    # declared lengths far beyond the bytes present
    for data in (b"\xdd\xff\xff\xff\xff", b"\xdf\xff\xff\xff\xff", b"\xc6\xff\xff\xff\xff\x00"):
        with pytest.raises(MalformedPayload):
            decode(data, RadarDwell)
