"""SAPIENT region tasks in sapient out: regions as the bridge's zones (parse, events, withheld tracks)."""

from __future__ import annotations

import time

import numpy as np

from common.codec import encode
from common.config import load_site
from common.geodesy import enu2geodetic
from common.messages import FusedTrack, TrackList
from services.interop.framing import FrameReader, parse_message
from services.interop.ids import new_ulid
from services.interop.sapient_out import SapientOut
from services.interop.sapient_pb.bsi_flex_335_v2_0 import (
    location_pb2,
    range_bearing_pb2,
    registration_pb2,
    task_pb2,
)
from services.interop.sapient_regions import RegionBook
from tests.conftest import SITES

SITE = load_site(SITES / "demo.toml")
O = SITE.site.origin
T = task_pb2.Task


def square(e_m: float, n_m: float, half_m: float):
    """A LocationList square around ENU (e, n), degrees."""
    locs = []
    for de, dn in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        lat, lon, _ = enu2geodetic([e_m + de * half_m, n_m + dn * half_m, 0.0], O.lat_deg, O.lon_deg, O.alt_m)
        locs.append(location_pb2.Location(x=float(lon), y=float(lat), coordinate_system=location_pb2.
                                          LOCATION_COORDINATE_SYSTEM_LAT_LNG_DEG_M,
                                          datum=location_pb2.LOCATION_DATUM_WGS84_E))
    return range_bearing_pb2.LocationOrRangeBearing(location_list=location_pb2.LocationList(locations=locs))


def region_task(kind=T.REGION_TYPE_AREA_OF_INTEREST, area=None, filters=(), task_id=None, end_ns=None):
    r = T.Region(type=kind, region_id=new_ulid(), region_name="stadium", region_area=area or square(100, 70, 20),
                 class_filter=list(filters))
    t = T(task_id=task_id or new_ulid(), control=T.CONTROL_START, region=[r])
    if end_ns is not None:
        t.task_end_time.FromNanoseconds(end_ns)
    return t


def track(tid: int, p, label="quadrotor", sigma_m=1.0):
    return FusedTrack(track_id=tid, stamp_ns=time.time_ns(), p_enu_m=[float(v) for v in p],
                      cov_enu_m2=list(np.diag([sigma_m**2] * 3).ravel()), v_enu_mps=[0.0, 0.0, 0.0], label=label,
                      class_scores={label: 0.9}, rule="max", sensors=["west-cam1"], state="confirmed")


def test_an_area_of_interest_alerts_on_entry_and_exit_with_hysteresis():
    book = RegionBook()
    d = book.decide(region_task(), O)
    assert d.accepted and len(book.regions) == 1
    path = [(60, 70), (95, 70), (119.5, 70), (121.0, 70), (150, 70)]  # out, in, in (near edge), just out, out
    seen = []
    for x, y in path:
        ev, hidden = book.evaluate([track(1, (x, y, 50.0))], 0)
        seen.append([e.event for e in ev])
        assert hidden == set()
    # in at 95; 121 m is 1 sigma outside: p ~ 0.16 < P_EXIT, so the exit comes there, not at 119.5 (p ~ 0.7)
    assert seen == [[], ["zone_enter"], [], ["zone_exit"], []]


def test_class_filters_limit_an_area_to_the_classes_named():
    f = T.ClassFilter(type="UAV", parameter=T.Parameter(name="confidence", operator=registration_pb2.OPERATOR_GREATER_THAN,
                                                        value=0.5))
    book = RegionBook()
    assert book.decide(region_task(filters=[f]), O).accepted
    ev, _ = book.evaluate([track(1, (100, 70, 50), "bird"), track(2, (100, 72, 50), "quadrotor")], 0)
    assert [(e.track_id, e.event) for e in ev] == [(2, "zone_enter")]
    bad = T.ClassFilter(type="Vehicle", parameter=T.Parameter(name="confidence", operator=registration_pb2.OPERATOR_ALL))
    d = RegionBook().decide(region_task(filters=[bad]), O)
    assert not d.accepted and "maps onto none of our classes" in d.reasons[0]


def test_ignore_and_boundary_regions_withhold_tracks():
    book = RegionBook()
    assert book.decide(region_task(T.REGION_TYPE_IGNORE, square(0, 0, 30)), O).accepted
    tracks = [track(1, (0, 0, 40)), track(2, (100, 70, 40)), track(3, (400, 400, 40))]
    assert book.evaluate(tracks, 0)[1] == {0}
    assert book.decide(region_task(T.REGION_TYPE_BOUNDARY, square(100, 100, 150)), O).accepted
    assert book.evaluate(tracks, 0)[1] == {0, 2}  # in the ignore region; outside the boundary


def test_regions_end_with_stop_or_their_end_time_and_bad_regions_are_refused():
    book = RegionBook()
    t = region_task(end_ns=1_000)
    assert book.decide(t, O).accepted and book.has(t.task_id)
    book.evaluate([track(1, (100, 70, 50))], 999)
    assert book.has(t.task_id)
    book.evaluate([track(1, (100, 70, 50))], 1_000)
    assert not book.has(t.task_id)
    t2 = region_task()
    assert book.decide(t2, O).accepted
    stop = T(task_id=t2.task_id, control=T.CONTROL_STOP)
    assert book.decide(stop, O).accepted and not book.regions
    assert not book.decide(stop, O).accepted  # no such task any more
    cone = range_bearing_pb2.LocationOrRangeBearing(range_bearing=range_bearing_pb2.RangeBearingCone(azimuth=1.0))
    for bad, why in ((region_task(area=cone), "location_list"),
                     (region_task(T.REGION_TYPE_MOBILE_NODE_GO_AREA), "not supported"),
                     (region_task(area=range_bearing_pb2.LocationOrRangeBearing(
                         location_list=location_pb2.LocationList(locations=square(0, 0, 5).location_list.locations[:2]))),
                      "at least 3")):
        d = book.decide(bad, O)
        assert not d.accepted and why in d.reasons[0], d.reasons


def test_sapient_out_sends_region_alerts_and_withholds_ignored_tracks():
    bridge = SapientOut(SITE, "3b0f1e9a-5c2d-4e8f-9a1b-7c6d5e4f3a21", set())
    for t in (region_task(), region_task(T.REGION_TYPE_IGNORE, square(0, 0, 30))):
        with bridge._regions_lock:
            assert bridge.regions.decide(t, O).accepted
    sent = []
    tl = TrackList(site="demo", stamp_ns=time.time_ns(), tracks=[track(1, (100, 70, 50)), track(2, (0, 0, 40)),
                                                                 track(3, (300, 300, 40))])
    bridge.on_tracks(encode(tl), sent.append)
    reader = FrameReader()
    msgs = [parse_message(p) for batch in sent for f in batch for p in reader.feed(f)]
    kinds = [m.WhichOneof("content") for m in msgs]
    assert kinds.count("alert") == 1 and "task region stadium" in msgs[kinds.index("alert")].alert.description
    reported = {int(next(i.value for i in m.detection_report.track_info if i.type == "track_id"))
                for m in msgs if m.WhichOneof("content") == "detection_report"}
    assert reported == {1, 3} and bridge.counts["withheld_by_region"] == 1
