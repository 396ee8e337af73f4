"""SAPIENT framing and message checks, property-tested: every bad input gets its typed rejection.

Random bytes, truncated frames, a 2 GB length prefix, valid protobuf of the wrong message
type and messages missing each mandatory field; and a good frame after a refused message
still parses (a message-level refusal does not disturb the stream).
"""

from __future__ import annotations

import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.config import load_site
from common.messages import FusedTrack
from services.interop import sapient_out_msgs as build
from services.interop.errors import (
    FrameTooLarge,
    FramingError,
    InvalidIdentifier,
    InvalidValue,
    MessageError,
    MissingMandatory,
    SapientError,
    TruncatedFrame,
    WrongMessageType,
)
from services.interop.framing import MAX_FRAME_BYTES, FrameReader, encode_frame, parse_message
from services.interop.ids import ObjectIds, new_ulid, node_uuid
from services.interop.validation import _plan
from tests.conftest import SITES

SITE = load_site(SITES / "demo.toml")
NODE = node_uuid("demo")
NOW = 1_760_000_000_123_456_789
TRACK = FusedTrack(track_id=7, stamp_ns=NOW, p_enu_m=[120.0, 60.0, 70.0], cov_enu_m2=[4, 0, 0, 0, 9, 0, 0, 0, 1],
                   v_enu_mps=[3.0, -1.0, 0.0], label="quadrotor", class_scores={"quadrotor": 0.8, "bird": 0.1},
                   rule="max", sensors=["west-cam1", "west-radar"], state="confirmed")


def valid_messages():
    return [build.registration(SITE, NODE, NOW, 1.0, "test"),
            build.status_report(SITE, NODE, NOW, "WARNING", ["west-radar offline"], True, build.coverage(SITE)),
            build.detection_reports([TRACK], SITE, NODE, NOW, ObjectIds())[0],
            build.task_ack(NODE, NOW, new_ulid(), False, ["unsupported"]),
            build.error(NODE, NOW, b"\x01\x02", ["bad frame"])]


MESSAGES = valid_messages()
FRAMES = [encode_frame(m) for m in MESSAGES]


def split(data: bytes, cuts: list[int]) -> list[bytes]:
    cuts = sorted({c % (len(data) + 1) for c in cuts})
    return [data[a:b] for a, b in zip([0, *cuts], [*cuts, len(data)])]


@given(st.lists(st.integers(0, len(FRAMES) - 1), max_size=12), st.lists(st.integers(0, 10**6), max_size=20))
def test_any_chunking_gives_back_the_same_messages(order, cuts):
    stream = b"".join(FRAMES[i] for i in order)
    reader, got = FrameReader(), []
    for chunk in split(stream, cuts):
        got.extend(reader.feed(chunk))
    reader.close()  # nothing left over
    assert [parse_message(p) for p in got] == [MESSAGES[i] for i in order]


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=2048))
def test_random_bytes_get_only_typed_rejections(data):
    reader = FrameReader(max_frame_bytes=1024)
    try:
        frames = reader.feed(data)
        reader.close()
    except FramingError as e:
        assert e.fatal and e.reason in ("too_large", "truncated")
        return
    for payload in frames:
        try:
            parse_message(payload)
        except MessageError as e:  # a whole frame with a bad message: not fatal, the stream goes on
            assert not e.fatal and e.reason in ("malformed", "wrong_type", "missing_mandatory", "bad_id", "invalid")


@given(st.sampled_from(FRAMES), st.data())
def test_a_truncated_frame_is_refused_at_close_and_yields_nothing(frame, data):
    k = data.draw(st.integers(1, len(frame) - 1))
    reader = FrameReader()
    assert reader.feed(frame[:k]) == []
    with pytest.raises(TruncatedFrame):
        reader.close()


@given(st.integers(MAX_FRAME_BYTES + 1, 2**32 - 1))
def test_a_huge_length_prefix_is_refused_before_any_body_is_read(length):
    reader = FrameReader()
    t0 = time.perf_counter()
    with pytest.raises(FrameTooLarge) as exc:
        reader.feed(struct.pack("<I", length) + b"\x00" * 16)
    assert exc.value.fatal and time.perf_counter() - t0 < 0.5 and reader.pending_bytes == 0


def test_a_2_gb_prefix_in_particular():
    with pytest.raises(FrameTooLarge, match="2147483648"):
        FrameReader().feed(struct.pack("<I", 2**31))


@pytest.mark.parametrize("index", range(len(MESSAGES)))
def test_valid_protobuf_of_another_type_is_wrong_type(index):
    m = MESSAGES[index]
    inner = getattr(m, m.WhichOneof("content"))
    with pytest.raises(WrongMessageType):
        parse_message(inner.SerializeToString())


def _mandatory_paths(msg, prefix=()):
    """(path of field names, mandatory field name) for every mandatory field set in ``msg``'s tree."""
    mand, _u, _i, _o, _s, _f = _plan(msg.DESCRIPTOR)
    for _number, name in mand:
        yield prefix, name
    for fd, value in msg.ListFields():
        if fd.message_type is not None:
            for i, sub in enumerate(value if fd.is_repeated else [value]):
                yield from _mandatory_paths(sub, (*prefix, (fd.name, i if fd.is_repeated else None)))


CASES = [(i, path, name) for i, m in enumerate(MESSAGES) for path, name in _mandatory_paths(m)]


@settings(max_examples=200)
@given(st.sampled_from(CASES))
def test_each_missing_mandatory_field_is_named(case):
    i, path, name = case
    m = type(MESSAGES[i])()
    m.CopyFrom(MESSAGES[i])
    node = m
    for field, idx in path:
        node = getattr(node, field) if idx is None else getattr(node, field)[idx]
    node.ClearField(name)
    with pytest.raises(MissingMandatory, match=name):
        parse_message(m.SerializeToString())


def test_bad_identifiers_and_values_are_refused():
    m = type(MESSAGES[2])()
    m.CopyFrom(MESSAGES[2])
    m.detection_report.object_id = "not-a-ulid"
    with pytest.raises(InvalidIdentifier, match="object_id"):
        parse_message(m.SerializeToString())
    m.CopyFrom(MESSAGES[2])
    m.node_id = "01ARZ3NDEKTSV4RRFFQ69G5FAV"  # a ULID where a UUID belongs
    with pytest.raises(InvalidIdentifier, match="node_id"):
        parse_message(m.SerializeToString())
    for field, value in (("y", 95.0), ("x", float("nan")), ("x_error", -1.0)):
        m.CopyFrom(MESSAGES[2])
        setattr(m.detection_report.location, field, value)
        with pytest.raises(InvalidValue):
            parse_message(m.SerializeToString())
    m.CopyFrom(MESSAGES[2])
    m.detection_report.classification[0].confidence = 3.0
    with pytest.raises(InvalidValue, match="confidence"):
        parse_message(m.SerializeToString())


def test_a_good_frame_after_a_refused_message_still_parses():
    bad = encode_frame(type(MESSAGES[0])())  # an empty SapientMessage: whole frame, bad message
    reader = FrameReader()
    frames = reader.feed(bad + FRAMES[2] + b"\x05\x00\x00\x00junk!" + FRAMES[1])
    assert len(frames) == 4
    outcomes = []
    for p in frames:
        try:
            outcomes.append(parse_message(p).WhichOneof("content"))
        except SapientError as e:
            outcomes.append(e.reason)
    assert outcomes[1] == "detection_report" and outcomes[3] == "status_report"
    assert outcomes[0] == "wrong_type" and outcomes[2] in ("malformed", "wrong_type")
