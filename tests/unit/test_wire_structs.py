"""The fast decoder (:func:`common.codec.decode_fast`) agrees with the pydantic one on everything.

:mod:`common.wire_structs` derives msgspec Structs from the pydantic models; these tests hold
the two decoders to one contract: the same fields, defaults and constraints, the same verdict
on valid and hostile payloads (boundary values, wrong types, NaN/inf, unknown and missing
fields), the same values when both accept, and the same typed error when they refuse.
"""

from __future__ import annotations

import copy
import math

import msgpack
import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import BaseModel, ConfigDict, field_validator

from common.codec import WireError, decode, decode_fast, encode
from common.messages import CameraDetection, CameraDetections, RadarDetection, RadarDetections
from common.wire_structs import constraints_of, fast_validators, struct_for
from tests.unit.test_codec import cam_msg, radar_msg
from tests.unit.test_fuzz_codec import EVIL, FUZZ, TOP_MODELS, VALID, _paths, _set

BIG = 64 * 2**20



def _builtins(v):
    """A decoded view as plain Python values (bytes stay bytes), like ``model_dump``."""
    if isinstance(v, msgspec.Struct):
        return {k: _builtins(x) for k, x in msgspec.structs.asdict(v).items()}
    if isinstance(v, list):
        return [_builtins(x) for x in v]
    if isinstance(v, dict):
        return {k: _builtins(x) for k, x in v.items()}
    return v


def _both(data: bytes, model):
    out = []
    for fn in (decode, decode_fast):
        try:
            m = fn(data, model, max_bytes=BIG)
        except WireError as err:
            out.append(("err", err.reason, str(err)))
            continue
        out.append(("ok", m.model_dump(mode="python") if isinstance(m, BaseModel) else _builtins(m)))
    return out


def _fast_alone_accepts(data: bytes, model) -> bool:
    """The msgspec path by itself, without :func:`decode_fast`'s hand-over to :func:`decode`."""
    dec = msgspec.msgpack.Decoder(struct_for(model, top_level=True), strict=True)
    check = fast_validators(model)
    try:
        msg = dec.decode(data)
        if check is not None:
            check(msg)
    except (msgspec.ValidationError, msgspec.DecodeError, ValueError):
        return False
    return True


def _agree(data: bytes, model) -> None:
    slow, fast = _both(data, model)
    assert slow == fast
    assert _fast_alone_accepts(data, model) == (slow[0] == "ok")  # no hand-over hides a disagreement


def test_fields_defaults_and_constraints_match_the_models():
    for model in TOP_MODELS:
        for top in (False, True):
            s = struct_for(model, top_level=top)
            assert s.__struct_fields__ == tuple(model.model_fields)
            info = {f.name: f for f in msgspec.inspect.type_info(s).fields}
            for name, f in model.model_fields.items():
                required = f.is_required() or (top and name in ("schema_version", "kind"))
                assert info[name].required == required, (model, name)
                c = constraints_of(f.metadata)
                meta = info[name].type
                for k in ("min_length", "max_length"):
                    if k in c:
                        assert getattr(meta, k) == c[k], (model, name, k)
                for k in ("ge", "gt", "le", "lt"):
                    if k in c and isinstance(meta, (msgspec.inspect.FloatType, msgspec.inspect.IntType)):
                        got = getattr(meta, k)
                        want = c[k]
                        if isinstance(meta, msgspec.inspect.IntType) and k in ("lt", "gt"):  # one step inside
                            got = getattr(meta, "le" if k == "lt" else "ge")
                            want = c[k] - 1 if k == "lt" else c[k] + 1
                        assert got == want, (model, name, k)


def test_the_models_own_validators_are_the_ones_run():
    check = fast_validators(CameraDetections)
    assert check is not None and fast_validators(RadarDetections) is not None
    view = decode_fast(encode(cam_msg()), CameraDetections)
    bad = msgspec.structs.replace(view, image_size_px=[100, 100])  # centre at 120 px lies outside
    with pytest.raises(ValueError, match="outside"):
        check(bad)


@pytest.mark.parametrize("model", TOP_MODELS)
@given(data=st.data())
@FUZZ
def test_valid_messages_decode_to_the_same_values(model, data):
    msg = data.draw(VALID[model])
    raw = encode(msg)
    fast = decode_fast(raw, model, max_bytes=BIG)
    assert not isinstance(fast, BaseModel)  # the fast path took it
    assert _builtins(fast) == msg.model_dump(mode="python")


BOUNDARY = st.one_of(
    st.sampled_from([0, -0.0, 1, 1.0, -1, 2**53, 2**53 - 1, 2**63 - 1, 2**64 - 1, -(2**63), 1e6, 1e6 + 1e-9, -1e6,
                     1.5708, 1.57081, 7, 7.0000001, 16384, 16385, 1e308, 1.7976931348623157e308, 5e-324, 256, 512]),
    EVIL,
    st.sampled_from(["west", "west\n", "", "a" * 32, "a" * 33, "we st", "camera_detections", "radar_detections"]),
    st.lists(st.floats(-2e6, 2e6), min_size=0, max_size=10),
)


@pytest.mark.parametrize("model", TOP_MODELS)
@given(data=st.data())
@FUZZ
def test_hostile_payloads_get_the_same_verdict_value_and_error(model, data):
    msg = data.draw(VALID[model])
    raw = msgpack.unpackb(encode(msg), raw=False)
    for _ in range(data.draw(st.integers(1, 3))):
        paths = [p for p, _ in _paths(raw)]
        path = data.draw(st.sampled_from(paths))
        if path and data.draw(st.integers(0, 5)) == 0 and isinstance(path[-1], str):
            parent = raw
            for p in path[:-1]:
                parent = parent[p]
            del parent[path[-1]]  # a missing field
            continue
        try:
            raw = _set(raw, path, copy.deepcopy(data.draw(BOUNDARY)))
        except (KeyError, IndexError, TypeError):
            pass
    _agree(msgpack.packb(raw, use_bin_type=True), model)


@pytest.mark.parametrize("path,value", [
    (("camera_id",), "west-cam1\n"),  # pydantic's regex: '$' is the end of the text
    (("detections", 0, "appearance"), [0.1, math.nan]),
    (("detections", 0, "appearance"), [math.inf]),
    (("detections", 0, "appearance"), [-math.inf]),
    (("detections", 0, "center_uv_px"), [-math.inf, 1.0]),
    (("detections", 0, "bbox_px"), [1e400, 0.0, 1.0, 1.0]),
    (("detections", 0, "track_id"), 2**53),
    (("detections", 0, "track_id"), True),
    (("detections", 0, "score"), 1),
    (("seq",), 2**63),
    (("seq",), 2.0),
    (("schema_version",), True),
    (("processing_ms",), "3"),
])
def test_edge_values_are_judged_alike(path, value):
    raw = msgpack.unpackb(encode(cam_msg(det={"appearance": [0.5, 0.5]})), raw=False)
    _agree(msgpack.packb(_set(raw, path, value), use_bin_type=True), CameraDetections)


def test_missing_version_and_kind_are_refused_like_decode():
    for model, msg in ((CameraDetections, cam_msg()), (RadarDetections, radar_msg())):
        for field in ("schema_version", "kind"):
            raw = msgpack.unpackb(encode(msg), raw=False)
            del raw[field]
            slow, fast = _both(msgpack.packb(raw, use_bin_type=True), model)
            assert slow == fast and fast[0] == "err"


def test_radar_field_validators_run():
    raw = msgpack.unpackb(encode(radar_msg()), raw=False)
    raw["detections"][0]["p_enu_m"] = [2e6, 0.0, 0.0]
    slow, fast = _both(msgpack.packb(raw, use_bin_type=True), RadarDetections)
    assert slow == fast and fast[:2] == ("err", "invalid")
    raw["detections"][0]["p_enu_m"] = [1.0, 0.0, 0.0]
    raw["detections"][0]["cov_enu_m2"][4] = -1.0
    slow, fast = _both(msgpack.packb(raw, use_bin_type=True), RadarDetections)
    assert slow == fast and fast[:2] == ("err", "invalid")


def test_what_cannot_be_derived_fails_loudly():
    class Before(BaseModel):
        model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
        x: float

        @field_validator("x", mode="before")
        @classmethod
        def _x(cls, v):
            return v

    class Loose(BaseModel):
        x: float

    with pytest.raises(NotImplementedError):
        fast_validators(Before)
    with pytest.raises(NotImplementedError):
        struct_for(Loose)


def test_fast_views_read_like_the_models():
    msg = cam_msg()
    view = decode_fast(encode(msg), CameraDetections)
    assert view.camera_id == msg.camera_id and view.detections[0].center_uv_px == msg.detections[0].center_uv_px
    assert view.detections[0].class_scores == msg.detections[0].class_scores
    with pytest.raises(AttributeError):
        view.camera_id = "x"  # frozen, like the model
    r = decode_fast(encode(radar_msg()), RadarDetections)
    assert r.detections[0].micro_doppler.periodicity == RadarDetection.model_fields["micro_doppler"].default.periodicity
    assert isinstance(CameraDetection.model_fields["bbox_px"].metadata, list)
