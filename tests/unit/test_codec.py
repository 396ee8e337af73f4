import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.codec import (InvalidMessage, MalformedPayload, PayloadTooLarge, SchemaVersionError, WireError,
                          WrongKind, appearance_vector, decode, decode_fast, encode, pack_appearance)
from common.messages import (CLASSES, SCHEMA_VERSION, V1_CLASSES, Alert, CameraDetection, CameraDetections,
                             RadarDetection, RadarDetections, RadarDwell)


def cam_msg(**over):
    det = dict(bbox_px=[100.0, 100.0, 140.0, 130.0], center_uv_px=[120.0, 115.0],
               class_scores={"helicopter": 0.1, "quadrotor": 0.8, "bird": 0.1}, score=0.8, track_id=3)
    det.update(over.pop("det", {}))
    base = dict(site="demo", rooftop="west", camera_id="west-cam1", stamp_ns=1_700_000_000_000_000_000, seq=7,
                image_size_px=[1280, 720], detections=[CameraDetection(**det)])
    base.update(over)
    return CameraDetections(**base)


def radar_msg():
    d = RadarDetection(range_m=120.0, az_rad=0.8, el_rad=0.3, range_std_m=0.5, az_std_rad=0.01, el_std_rad=0.01,
                       p_enu_m=[80.0, 70.0, 40.0], cov_enu_m2=[1, 0, 0, 0, 1, 0, 0, 0, 1], radial_velocity_mps=-3.0,
                       snr_db=21.0, class_scores={"helicopter": 0.2, "quadrotor": 0.7, "bird": 0.1})
    return RadarDetections(site="demo", rooftop="east", radar_id="east-radar", stamp_ns=5, seq=1, detections=[d])


def _raw(msg) -> dict:
    return msgpack.unpackb(encode(msg))


def test_round_trips():
    for m in (cam_msg(), radar_msg()):
        assert decode(encode(m), type(m)) == m
    s = np.arange(3 * 16 * 8, dtype=np.complex64)
    dw = RadarDwell(radar_id="r", stamp_ns=1, seq=0, carrier_hz=24e9, bandwidth_hz=1e9, chirp_duration_s=1e-5,
                    chirp_interval_s=2e-5, sample_rate_hz=4e6, rx_positions_m=[[0, 0], [0.006, 0], [0, 0.006]],
                    shape=[3, 16, 8], samples=s.tobytes())
    back = decode(encode(dw), RadarDwell)
    np.testing.assert_array_equal(np.frombuffer(back.samples, np.complex64), s)


def _mutate(msg, path, value):
    raw = _raw(msg)
    node = raw
    for p in path[:-1]:
        node = node[p]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return msgpack.packb(raw, use_bin_type=True)


@pytest.mark.parametrize("path,value,err", [
    (("schema_version",), 4, SchemaVersionError),
    (("schema_version",), 0, SchemaVersionError),
    (("schema_version",), KeyError, SchemaVersionError),
    (("schema_version",), "1", SchemaVersionError),
    (("kind",), "radar_detections", WrongKind),
    (("stamp_ns",), KeyError, InvalidMessage),
    (("stamp_ns",), "yesterday", InvalidMessage),
    (("stamp_ns",), -5, InvalidMessage),
    (("seq",), 1.5, InvalidMessage),
    (("detections", 0, "score"), math.nan, InvalidMessage),
    (("detections", 0, "score"), math.inf, InvalidMessage),
    (("detections", 0, "score"), 1.2, InvalidMessage),
    (("detections", 0, "class_scores", "quadrotor"), -0.1, InvalidMessage),
    (("detections", 0, "class_scores", "plane"), 0.5, InvalidMessage),
    (("detections", 0, "center_uv_px"), [2000.0, 10.0], InvalidMessage),
    (("detections", 0, "bbox_px"), [10.0, 10.0, 5.0, 20.0], InvalidMessage),
    (("detections", 0, "surprise"), 1, InvalidMessage),
    (("image_size_px",), [1280], InvalidMessage),
    (("site",), "de mo", InvalidMessage),
])
def test_bad_camera_messages_are_rejected_with_typed_errors(path, value, err):
    with pytest.raises(err):
        decode(_mutate(cam_msg(), path, value), CameraDetections)


@pytest.mark.parametrize("path,value", [(("detections", 0, "range_m"), -1.0),
                                        (("detections", 0, "p_enu_m"), [1.0, 2.0]),
                                        (("detections", 0, "p_enu_m"), [1e9, 0.0, 0.0]),
                                        (("detections", 0, "cov_enu_m2"), [-1, 0, 0, 0, 1, 0, 0, 0, 1]),
                                        (("detections", 0, "snr_db"), math.nan)])
def test_bad_radar_messages_are_rejected(path, value):
    with pytest.raises(InvalidMessage):
        decode(_mutate(radar_msg(), path, value), RadarDetections)


def test_dwell_shape_must_match_samples():
    raw = dict(schema_version=1, kind="radar_dwell", radar_id="r", stamp_ns=1, seq=0, carrier_hz=24e9,
               bandwidth_hz=1e9, chirp_duration_s=1e-5, chirp_interval_s=2e-5, sample_rate_hz=4e6,
               rx_positions_m=[[0.0, 0.0]], shape=[1, 16, 8], samples=b"\0" * 100)
    with pytest.raises(InvalidMessage, match="samples"):
        decode(msgpack.packb(raw), RadarDwell)


def test_size_limit_and_malformed_bytes():
    with pytest.raises(PayloadTooLarge):
        decode(b"\x80" * 2_000_000, Alert)
    for bad in (b"", b"\xc1", b"\x93\x01\x02", msgpack.packb([1, 2]), msgpack.packb({1: 2}), b"\xdd\xff\xff\xff\xff"):
        with pytest.raises(WireError):
            decode(bad, CameraDetections)
    with pytest.raises(MalformedPayload):
        decode(msgpack.packb("a string"), CameraDetections)


@given(st.binary(max_size=512))
@settings(max_examples=300, deadline=None)
def test_random_bytes_only_raise_wire_errors(data):
    for model in (CameraDetections, RadarDetections, Alert):
        try:
            decode(data, model)
        except WireError:
            pass


@given(st.floats(0, 1), st.floats(0, 1280), st.floats(0, 720), st.integers(0, 2**62))
@settings(max_examples=100, deadline=None)
def test_round_trip_property(score, u, v, stamp):
    m = cam_msg(stamp_ns=stamp, det=dict(score=score, center_uv_px=[u, v], bbox_px=[u / 2, v / 2, u, v]))
    assert decode(encode(m), CameraDetections) == m


def test_appearance_i8_round_trips_a_unit_vector_within_quantisation():
    rng = np.random.default_rng(3)
    for _ in range(20):
        v = rng.normal(size=60)
        v /= np.linalg.norm(v)
        msg = cam_msg(det={"appearance_i8": pack_appearance(v)})
        back = decode(encode(msg), CameraDetections)
        assert len(back.detections[0].appearance_i8) == 60
        w = appearance_vector(back.detections[0])
        # each component is off by at most 1/254: 1 - cos <= |error|^2 / 2 <= 60 / 254^2 / 2
        assert abs(np.linalg.norm(w) - 1) < 1e-12 and 1 - float(v @ w) <= 60 / 254**2 / 2
    assert pack_appearance([2.0, -2.0, 0.5]) == bytes([127, 129, 64])  # clipped to +-127; -127 is 0x81
    assert appearance_vector(cam_msg().detections[0]) is None
    floats = cam_msg(det={"appearance": [3.0, 4.0]}).detections[0]
    assert appearance_vector(floats) == pytest.approx([0.6, 0.8])


def test_appearance_in_both_forms_or_too_long_is_refused():
    raw = _raw(cam_msg(det={"appearance_i8": b"\x01" * 8}))
    raw["detections"][0]["appearance"] = [0.5] * 8
    for payload in (msgpack.packb(raw, use_bin_type=True),
                    encode(cam_msg(det={"appearance_i8": b"\x01" * 8})).replace(b"\xc4\x08" + b"\x01" * 8,
                                                                               b"\xc5\x02\x01" + b"\x01" * 513)):
        with pytest.raises(InvalidMessage):
            decode(payload, CameraDetections)
        with pytest.raises(InvalidMessage):
            decode_fast(payload, CameraDetections)


# -- schema versions: v2 adds airplane; v1 messages are still read -----------------------------

def test_the_class_list_appends_airplane_and_this_build_writes_version_3():
    assert CLASSES == ("helicopter", "quadrotor", "bird", "airplane") and V1_CLASSES == CLASSES[:3]
    assert SCHEMA_VERSION == 3 and _raw(cam_msg())["schema_version"] == 3


def test_v2_messages_carry_airplane_in_scores_and_labels():
    m = cam_msg(det={"class_scores": {"helicopter": 0.05, "quadrotor": 0.05, "bird": 0.1, "airplane": 0.8}})
    back = decode(encode(m), CameraDetections)
    assert back.detections[0].class_scores["airplane"] == 0.8
    assert decode_fast(encode(m), CameraDetections).detections[0].class_scores["airplane"] == 0.8
    raw = _raw(radar_msg())
    assert "airplane" not in raw["detections"][0]["class_scores"]  # a sensor that cannot score it leaves it out


@pytest.mark.parametrize("make,model", [(cam_msg, CameraDetections), (radar_msg, RadarDetections)])
def test_a_v1_message_without_airplane_is_still_accepted(make, model):
    raw = _raw(make())
    raw["schema_version"] = 1
    payload = msgpack.packb(raw, use_bin_type=True)
    slow, fast = decode(payload, model), decode_fast(payload, model)
    assert slow.schema_version == 1 and fast.schema_version == 1
    assert set(slow.detections[0].class_scores) == set(V1_CLASSES)
    assert dict(fast.detections[0].class_scores) == slow.detections[0].class_scores


def test_an_unknown_class_or_future_version_is_still_refused_by_both_decoders():
    for path, value, err in ((("detections", 0, "class_scores", "jet"), 0.5, InvalidMessage),
                             (("schema_version",), 4, SchemaVersionError)):
        payload = _mutate(cam_msg(), path, value)
        for dec in (decode, decode_fast):
            with pytest.raises(err):
                dec(payload, CameraDetections)
