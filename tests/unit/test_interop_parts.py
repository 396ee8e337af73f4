"""The interop bridges' pure parts: taxonomy both ways, CoT events, task decisions, a node session, health."""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from collections import Counter

import numpy as np
import pytest

from common.config import load_site
from common.logs import RejectCounter
from common.messages import FusedTrack
from services.interop import taxonomy
from services.interop.cot import COT_TYPES, cot_time, track_event
from services.interop.framing import FrameReader, parse_message
from services.interop.health import site_health
from services.interop.ids import new_ulid, node_uuid
from services.interop.sapient_pb.bsi_flex_335_v2_0 import (
    detection_report_pb2,
    location_pb2,
    range_bearing_pb2,
    task_pb2,
)
from services.interop.sapient_session import NodeSession
from services.interop.sapient_tasks import decide
from tests.conftest import SITES
from tests.integration.sapient_node import env, frame, registration, report

SITE = load_site(SITES / "demo.toml")
D = detection_report_pb2.DetectionReport


@pytest.mark.parametrize("path, ours", [
    (["UAV", "Multirotor"], "quadrotor"), (["UAV", "Fixed Wing"], "quadrotor"), (["Drone"], "quadrotor"),
    (["Quadcopter"], "quadrotor"), (["Manned Aircraft", "Rotary Wing"], "helicopter"), (["Helicopter"], "helicopter"),
    (["Manned Aircraft", "Fixed Wing"], "airplane"), (["Aircraft"], "airplane"), (["Bird"], "bird"),
    (["Animal", "Bird"], "bird"), (["Human"], None), (["Vehicle", "Car"], None), (["Unknown"], None)])
def test_their_classes_map_onto_ours(path, ours):
    assert taxonomy.our_class(path) == ours


def test_our_classes_round_trip_through_the_declared_taxonomy():
    for label in ("quadrotor", "helicopter", "airplane", "bird"):
        cls, sub = taxonomy.sapient_class_of(label)
        assert taxonomy.our_class([cls] + ([sub] if sub else [])) == label


def test_scores_keep_the_higher_of_two_entries_and_unscored_classes_stay_absent():
    cs = [D.DetectionReportClassification(type="UAV", confidence=0.4),
          D.DetectionReportClassification(type="Drone", confidence=0.7),
          D.DetectionReportClassification(type="Human", confidence=0.9),
          D.DetectionReportClassification(type="Bird")]
    assert taxonomy.our_scores(cs) == pytest.approx({"quadrotor": 0.7, "bird": 0.5})


def test_a_cot_track_event_is_well_formed_and_says_class_and_confidence():
    t = FusedTrack.model_construct(track_id=4, stamp_ns=0, p_enu_m=[1, 2, 3], cov_enu_m2=[4, 0, 0, 0, 5, 0, 0, 0, 9],
                   v_enu_mps=[0.0, 2.0, 0.0], label="quadrotor", class_scores={"quadrotor": 0.9},
                   belief={"quadrotor": 0.87, "bird": 0.13}, rule="max", sensors=["a<b"], state="confirmed",
                   zones=["stadium"])  # model_construct: a sensor name with '<' (escaped, not trusted)
    now = 1_760_000_000_123_000_000
    ev = ET.fromstring(track_event(t, "demo", 51.5, -0.12, 70.0, now, 5.0))
    assert ev.get("uid") == "uavfuse-demo-track-4" and ev.get("type") == COT_TYPES["quadrotor"]
    assert ev.get("time") == cot_time(now) == "2025-10-09T08:53:20.123Z" and ev.get("stale") == "2025-10-09T08:53:25.123Z"
    pt = ev.find("point")
    assert float(pt.get("ce")) == pytest.approx(3.0) and float(pt.get("le")) == pytest.approx(3.0)
    assert ev.find("detail/remarks").text.startswith("quadrotor 0.87;") and "a<b" in ev.find("detail/remarks").text
    assert float(ev.find("detail/track").get("course")) == pytest.approx(0.0)
    lost = ET.fromstring(track_event(t, "demo", 51.5, -0.12, 70.0, now, 5.0, lost=True))
    assert lost.get("stale") == lost.get("time")


def _look_at(**kw):
    return task_pb2.Task(task_id=new_ulid(), control=task_pb2.Task.CONTROL_START, **kw)


def test_look_at_is_accepted_with_a_cue_and_other_tasks_are_refused_with_a_reason():
    o = SITE.site.origin
    loc = location_pb2.Location(x=o.lon_deg, y=o.lat_deg + 0.001, z=o.alt_m + 50,
                                coordinate_system=location_pb2.LOCATION_COORDINATE_SYSTEM_LAT_LNG_DEG_M,
                                datum=location_pb2.LOCATION_DATUM_WGS84_E)
    t = _look_at(command=task_pb2.Task.Command(look_at=range_bearing_pb2.LocationOrRangeBearing(
        location_list=location_pb2.LocationList(locations=[loc]))))
    d = decide(t, o, 0, set())
    assert d.accepted and abs(d.cue["p_enu_m"][1] - 111.26) < 0.5 and abs(d.cue["p_enu_m"][2] - 50) < 0.1
    rb = range_bearing_pb2.RangeBearingCone(azimuth=90.0, elevation=0.0, range=100.0,
                                            coordinate_system=range_bearing_pb2.RANGE_BEARING_COORDINATE_SYSTEM_DEGREES_M,
                                            datum=range_bearing_pb2.RANGE_BEARING_DATUM_TRUE)
    d = decide(_look_at(command=task_pb2.Task.Command(look_at=range_bearing_pb2.LocationOrRangeBearing(
        range_bearing=rb))), o, 0, set())
    assert d.accepted and d.cue["p_enu_m"][0] == pytest.approx(100.0, abs=1e-6)
    d = decide(_look_at(command=task_pb2.Task.Command(mode_change="night")), o, 0, set())
    assert not d.accepted and "mode_change" in d.reasons[0]
    d = decide(_look_at(region=[task_pb2.Task.Region(region_name="r")]), o, 0, set())
    assert not d.accepted and "region" in d.reasons[0]
    stop = task_pb2.Task(task_id=t.task_id, control=task_pb2.Task.CONTROL_STOP)
    assert decide(stop, o, 0, {t.task_id}).cue["cancel"] and not decide(stop, o, 0, set()).accepted


NODE = "3b0f1e9a-5c2d-4e8f-9a1b-7c6d5e4f3a21"


def _session(held=None):
    return NodeSession(SITE, node_uuid("demo", "sapient-in"), {NODE: "east-radar"}, held if held is not None else set(),
                       RejectCounter(logging.getLogger("t")), Counter())


def _replies(out):
    r = FrameReader()
    return [parse_message(p) for f in out for p in r.feed(f)]


def test_a_node_session_registers_batches_one_message_per_scan_and_answers_errors():
    s = _session()
    o = SITE.site.origin
    out, msgs = s.on_frame(frame(report(NODE, o.lat_deg, o.lon_deg, 60.0, new_ulid(), 2.0, 10**18, 1e5, 1e5))[4:], 0)
    assert _replies(out)[0].error.error_message[0].startswith("unexpected") and not msgs  # report before registering
    out, _ = s.on_frame(frame(registration(NODE))[4:], 0)
    assert _replies(out)[0].registration_ack.acceptance and s.radar_id == "east-radar"
    oid = new_ulid()
    for stamp in (1, 1, 1, 2, 2):  # two scans: three objects, then two
        s.on_frame(frame(report(NODE, o.lat_deg + 0.001, o.lon_deg, 60.0, oid, 2.0, 10**18 + stamp, 7e4, 1.1e5))[4:], 0)
    first = s.flush(complete_only=True)
    assert [len(m.detections) for m in first] == [3]  # the second scan may still grow
    rest = s.flush()
    assert [len(m.detections) for m in rest] == [2] and rest[0].stamp_ns == 10**18 + 2 and rest[0].seq == 2
    d = first[0].detections[0]
    assert d.class_scores == {"quadrotor": pytest.approx(0.8)} and abs(d.p_enu_m[1] - 111.26) < 0.5
    from services.interop.sapient_geo import metres_per_deg

    m_n = metres_per_deg(o.lat_deg, o.lon_deg, o.alt_m)[1]  # the report stated 2 m / 1.1e5 degrees
    assert np.sqrt(d.cov_enu_m2[4]) == pytest.approx(2.0 / 1.1e5 * m_n, rel=1e-9)
    other = _session(held={"east-radar"})
    out, _ = other.on_frame(frame(registration(NODE))[4:], 0)
    ack = _replies(out)[0].registration_ack
    assert not ack.acceptance and "already served" in ack.ack_response_reason[0]
    out, _ = s.on_frame(frame(env(NODE, task=task_pb2.Task(task_id=new_ulid(), control=1)))[4:], 0)
    assert "does not take task" in _replies(out)[0].error.error_message[0]


def test_site_health_from_fusion_status():
    ids = ["a", "b"]
    assert site_health(None, ids)[0] == "ERROR"
    assert site_health({"sensors_online": ["a", "b"]}, ids) == ("OK", [])
    state, faults = site_health({"sensors_online": ["a"], "sensors_offline": ["b"]}, ids)
    assert state == "WARNING" and faults == ["b offline"]
    assert site_health({"sensors_online": [], "sensors_stale": ["a"]}, ids)[0] == "ERROR"


def test_the_checked_in_classes_are_protocs_output_from_the_vendored_protos():
    pytest.importorskip("grpc_tools")  # the protos extra
    from services.interop import gen_protos

    assert gen_protos.main(["--check"]) == 0
