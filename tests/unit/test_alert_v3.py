"""Alert schema version 3: old alerts are decoded, mixed ones refused, the ack message checked."""

from __future__ import annotations

import msgpack
import pytest

from common.codec import InvalidMessage, SchemaVersionError, decode, encode
from common.messages import ALERT_EVENTS, Alert, AlertAck

BASE = dict(site="demo", alert_id=7, track_id=3, event="new", stamp_ns=10, published_ns=20, label="quadrotor",
            confidence=0.8, class_scores={"quadrotor": 0.8}, rule="max", sensors=["cam"])


def _raw(**over) -> dict:
    raw = msgpack.unpackb(encode(Alert(**BASE)), raw=False)
    raw.update(over)
    return raw


def test_a_v3_alert_round_trips_with_where_zone_and_severity():
    a = Alert(**{**BASE, "event": "zone_dwell"}, lat_deg=51.5, lon_deg=-0.12, alt_m=60.0, ref_name="gate",
              ref_range_m=120.0, ref_bearing_deg=45.0, zones=["stadium"], zone="stadium", zone_rule="uav-low",
              severity="critical", p_inside=0.97, possible=False)
    back = decode(encode(a), Alert)
    assert back == a and back.schema_version == 3


@pytest.mark.parametrize("version", [1, 2])
def test_a_v1_or_v2_alert_is_decoded_with_no_zone_fields(version):
    raw = _raw(schema_version=version)
    for k in [k for k in raw if k in Alert.model_fields and k not in BASE and k not in ("schema_version", "kind")]:
        if k in ("lat_deg", "lon_deg", "alt_m", "ref_name", "ref_range_m", "ref_bearing_deg", "zones", "zone",
                 "zone_rule", "severity", "p_inside", "possible", "eta_s", "allowed", "about_alert_id", "ack_by",
                 "ack_note", "renotify"):
            del raw[k]
    back = decode(msgpack.packb(raw, use_bin_type=True), Alert)
    assert back.schema_version == version and back.severity is None and back.zones == []


@pytest.mark.parametrize("over", [{"severity": "critical"}, {"zones": ["stadium"]}, {"event": "zone_enter"}])
def test_a_v2_alert_carrying_a_v3_field_or_event_is_refused_with_the_reason(over):
    with pytest.raises(InvalidMessage, match="version-2 alert cannot carry version-3"):
        decode(msgpack.packb(_raw(schema_version=2, **over), use_bin_type=True), Alert)


def test_a_future_version_is_refused():
    with pytest.raises(SchemaVersionError, match="schema_version 4 not supported"):
        decode(msgpack.packb(_raw(schema_version=4), use_bin_type=True), Alert)


def test_the_ack_message_refuses_control_characters_and_long_notes():
    ok = AlertAck(site="demo", alert_id=7, by="Jane Doe", note="seen on camera\nlanded", request_id="r1", stamp_ns=1)
    assert decode(encode(ok), AlertAck) == ok
    for bad in ({"by": "x\x1b[2J"}, {"by": ""}, {"note": "n" * 501}, {"request_id": "a b"}):
        raw = msgpack.unpackb(encode(ok), raw=False)
        raw.update(bad)
        with pytest.raises(InvalidMessage):
            decode(msgpack.packb(raw, use_bin_type=True), AlertAck)
    assert ALERT_EVENTS[:3] == ("new", "update", "lost")
