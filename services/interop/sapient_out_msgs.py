"""What ``uavfuse sapient out`` says: Registration, StatusReport, DetectionReport, Alert, TaskAck, Error (pure).

Builders from uavfuse's own objects (the site config, ``FusedTrack``, ``Alert``) to SAPIENT
v2.0 messages, each wrapped in a ``SapientMessage`` with its timestamp and this node's id.
No I/O and no clock except the ``now_ns`` passed in.
"""

from __future__ import annotations

import math

import numpy as np

from common.messages import Alert as UfAlert
from common.messages import FusedTrack
from services.interop import taxonomy
from services.interop.ids import ObjectIds, child_ulid, new_ulid, node_uuid
from services.interop.sapient_geo import enu_to_location_deg
from services.interop.sapient_pb.bsi_flex_335_v2_0 import (
    alert_pb2,
    associated_detection_pb2,
    error_pb2,
    location_pb2,
    range_bearing_pb2,
    sapient_message_pb2,
    status_report_pb2,
    task_ack_pb2,
    velocity_pb2,
)
from services.interop.sapient_pb.bsi_flex_335_v2_0 import registration_pb2 as reg

__all__ = [
    "ICD_VERSION",
    "alert",
    "detection_reports",
    "envelope",
    "error",
    "location_deg",
    "registration",
    "status_report",
    "task_ack",
]

ICD_VERSION = "BSI Flex 335 v2.0"
LL_DEG = location_pb2.LOCATION_COORDINATE_SYSTEM_LAT_LNG_DEG_M
WGS84_E = location_pb2.LOCATION_DATUM_WGS84_E
SR = status_report_pb2.StatusReport
Reg = reg.Registration
_SEVERITY = {"info": alert_pb2.Alert.ALERT_TYPE_INFORMATION, "warning": alert_pb2.Alert.ALERT_TYPE_WARNING,
             "critical": alert_pb2.Alert.ALERT_TYPE_CRITICAL}
_PRIORITY = {"info": alert_pb2.Alert.DISCRETE_PRIORITY_LOW, "warning": alert_pb2.Alert.DISCRETE_PRIORITY_MEDIUM,
             "critical": alert_pb2.Alert.DISCRETE_PRIORITY_HIGH}


def envelope(node_id: str, now_ns: int, destination_id: str | None = None, **content) -> sapient_message_pb2.SapientMessage:
    """A ``SapientMessage`` from ``node_id`` at ``now_ns`` carrying one content message (keyword = oneof field)."""
    m = sapient_message_pb2.SapientMessage(node_id=node_id, **content)
    m.timestamp.FromNanoseconds(now_ns)
    if destination_id:
        m.destination_id = destination_id
    return m


def location_deg(lon_deg: float, lat_deg: float, alt_m: float, err=None) -> location_pb2.Location:
    loc = location_pb2.Location(x=lon_deg, y=lat_deg, z=alt_m, coordinate_system=LL_DEG, datum=WGS84_E)
    if err is not None and not np.isnan(err).any():
        loc.x_error, loc.y_error, loc.z_error = (float(v) for v in err)
    return loc


def _duration(seconds: float) -> reg.Registration.Duration:
    return Reg.Duration(units=Reg.TIME_UNITS_SECONDS, value=seconds)


def _loc_type() -> reg.Registration.LocationType:
    return Reg.LocationType(location_units=LL_DEG, location_datum=WGS84_E)


def _class_definitions() -> list:
    tree: dict[str, list[str]] = {}
    for cls, sub in taxonomy.OUR_TREE.values():
        tree.setdefault(cls, [])
        if sub:
            tree[cls].append(sub)
    return [Reg.ClassDefinition(type=cls, units="probability (0-1)",
                                sub_class=[Reg.SubClass(type=s, level=1, units="probability (0-1)") for s in subs])
            for cls, subs in tree.items()]


def registration(site, node_id: str, now_ns: int, status_interval_s: float, version: str) -> sapient_message_pb2.SapientMessage:
    """The site as one SAPIENT node: fusion of cameras and radars, our taxonomy, look_at and region tasks."""
    nodes = [Reg.NodeDefinition(node_type=Reg.NODE_TYPE_FUSION_NODE, node_sub_type=["uavfuse", "counter-UAS"])]
    if site.cameras:
        nodes.append(Reg.NodeDefinition(node_type=Reg.NODE_TYPE_CAMERA, node_sub_type=[c.id for c in site.cameras]))
    if site.radars:
        nodes.append(Reg.NodeDefinition(node_type=Reg.NODE_TYPE_RADAR, node_sub_type=[r.id for r in site.radars]))
    caps = [Reg.Capability(category="Fusion", type="Cameras", value=str(len(site.cameras)), units="count"),
            Reg.Capability(category="Fusion", type="Radars", value=str(len(site.radars)), units="count"),
            Reg.Capability(category="Fusion", type="Decision rule", value=site.fusion.rule)]
    detection = Reg.DetectionDefinition(
        location_type=_loc_type(),
        detection_class_definition=[Reg.DetectionClassDefinition(
            confidence_definition=Reg.CONFIDENCE_DEFINITION_MULTI_CLASS, class_definition=_class_definitions())],
        velocity_type=Reg.VelocityType(enu_velocity_units=velocity_pb2.ENUVelocityUnits(
            east_north_rate_units=velocity_pb2.SPEED_UNITS_MS, up_rate_units=velocity_pb2.SPEED_UNITS_MS), location_datum=WGS84_E),
        detection_report=[Reg.DetectionReport(category=Reg.DETECTION_REPORT_CATEGORY_TRACK, type="sensors",
                                              units="comma-separated uavfuse sensor ids")],
        geometric_error=Reg.GeometricError(type="Standard Deviation", units="degrees (x, y), metres (z)",
                                           variation_type="per report, from the track covariance"))
    task = Reg.TaskDefinition(
        concurrent_tasks=8,
        region_definition=Reg.RegionDefinition(region_type=[Reg.REGION_TYPE_AREA_OF_INTEREST, Reg.REGION_TYPE_IGNORE,
                                                            Reg.REGION_TYPE_BOUNDARY],
                                               region_area=[_loc_type()]),
        command=[Reg.Command(units="LocationOrRangeBearing", completion_time=_duration(1.0),
                             type=Reg.COMMAND_TYPE_LOOK_AT)])
    mode = Reg.ModeDefinition(mode_name="default", mode_type=Reg.MODE_TYPE_DEFAULT, settle_time=_duration(0.0),
                              maximum_latency=_duration(site.fusion.time_window_s + site.fusion.late_allowance_s),
                              scan_type=Reg.SCAN_TYPE_FIXED, tracking_type=Reg.TRACKING_TYPE_TRACK,
                              detection_definition=[detection], task=task)
    body = Reg(node_definition=nodes, icd_version=ICD_VERSION, name=f"uavfuse site {site.site.name}",
               short_name=site.site.name[:16], capabilities=caps,
               status_definition=Reg.StatusDefinition(status_interval=_duration(status_interval_s),
                                                      location_definition=_loc_type(),
                                                      coverage_definition=_loc_type(),
                                                      field_of_view_definition=_loc_type()),
               mode_definition=[mode],
               config_data=[Reg.ConfigurationData(manufacturer="uavfuse", model="uavfuse fusion node",
                                                  software_version=version)])
    return envelope(node_id, now_ns, registration=body)


def _fan(apex_enu_m, yaw_rad: float, half_width_rad: float, range_m: float, origin, n: int = 8) -> list:
    """A horizontal sector (apex + arc) as WGS84 locations."""
    a = np.linspace(yaw_rad - half_width_rad, yaw_rad + half_width_rad, n)
    pts = np.vstack([apex_enu_m, np.c_[apex_enu_m[0] + range_m * np.sin(a), apex_enu_m[1] + range_m * np.cos(a),
                                        np.full(n, apex_enu_m[2])]])
    lla, _ = enu_to_location_deg(pts, None, origin)
    return [location_deg(*row) for row in lla]


def coverage(site, camera_range_m: float = 400.0) -> list:
    """Each sensor's horizontal coverage as a ``LocationOrRangeBearing`` polygon (radar: its range window)."""
    from common.sensors import rooftop_enu_m

    out, o = [], site.site.origin
    for c in site.cameras:
        hfov = math.radians(c.hfov_deg) if c.hfov_deg else 2 * math.atan(c.image_size_px[0] / (2 * c.K[0][0]))
        apex = rooftop_enu_m(site, c.rooftop) + np.asarray(c.offset_m)
        out.append(location_pb2.LocationList(locations=_fan(apex, c.yaw_rad, hfov / 2, camera_range_m, o)))
    for r in site.all_radars:  # FMCW and plot-level radars
        apex = rooftop_enu_m(site, r.rooftop) + np.asarray(r.offset_m)
        out.append(location_pb2.LocationList(locations=_fan(apex, r.yaw_rad, math.radians(r.coverage_az_deg) / 2,
                                                            r.max_range_m, o)))
    return [range_bearing_pb2.LocationOrRangeBearing(location_list=ll) for ll in out]


def status_report(site, node_id: str, now_ns: int, system: str, faults: list[str], changed: bool,
                  cover: list, active_task_id: str | None = None) -> sapient_message_pb2.SapientMessage:
    """Heartbeat: OK / WARNING / ERROR from the sensors' health (``faults``: one line each)."""
    o = site.site.origin
    body = SR(report_id=new_ulid(now_ns // 1_000_000), system=getattr(SR, f"SYSTEM_{system}"),
              info=SR.INFO_NEW if changed else SR.INFO_UNCHANGED, mode="default",
              node_location=location_deg(o.lon_deg, o.lat_deg, o.alt_m), coverage=cover,
              status=[SR.Status(status_level=SR.STATUS_LEVEL_WARNING_STATUS if system == "WARNING"
                                else SR.STATUS_LEVEL_ERROR_STATUS,
                                status_type=SR.STATUS_TYPE_INTERNAL_FAULT if system == "ERROR"
                                else SR.STATUS_TYPE_NOT_DETECTING, status_value=f) for f in faults[:32]])
    if active_task_id:
        body.active_task_id = active_task_id
    return envelope(node_id, now_ns, status_report=body)


def locate(tracks: list[FusedTrack], origin) -> tuple[list, list, bool]:
    """WGS84 (lon, lat, alt) and 1-sigma errors of 3D tracks, in one pymap3d call (it costs ~0.5 ms a call)."""
    located = [t for t in tracks if t.p_enu_m is not None]
    if not located:
        return [], [], False
    covs = None if any(t.cov_enu_m2 is None for t in located) else [t.cov_enu_m2 for t in located]
    lla, err = enu_to_location_deg([t.p_enu_m for t in located], covs, origin)
    return lla.tolist(), err.tolist(), not np.isnan(err).any()


def detection_reports(tracks: list[FusedTrack], site, node_id: str, now_ns: int, objects: ObjectIds,
                      lost: bool = False, templates: dict | None = None,
                      geo: tuple | None = None) -> list[sapient_message_pb2.SapientMessage]:
    """One ``DetectionReport`` per located (3D) track; bearing-only tracks have no location and are left out.

    The bridge's hot path. ``templates`` (track id -> the track's previous report, kept by the
    caller) lets an update copy everything that did not change (object id, classes and their
    order, sensors, associated detections) in one C call and set only what did: time, report
    ULID, position and errors, velocity, confidences. ``geo``: :func:`locate` of the same tracks,
    when the caller has it.
    """
    located = [t for t in tracks if t.p_enu_m is not None]
    if not located:
        return []
    lla, err, has_err = geo if geo is not None else locate(located, site.site.origin)
    now_ms, secs, nanos = now_ns // 1_000_000, now_ns // 1_000_000_000, now_ns % 1_000_000_000
    templates = {} if templates is None else templates
    out = []
    for t, p, e in zip(located, lla, err):
        scores = t.belief or t.class_scores
        order = tuple(sorted(scores, key=lambda c: (c != t.label, -scores[c])))
        key = (order, tuple(t.sensors), "lost" if lost else t.state, has_err, t.v_enu_mps is not None)
        m = sapient_message_pb2.SapientMessage()
        entry = templates.get(t.track_id)
        if entry is not None and entry[0] == key:
            m.CopyFrom(entry[1])
        else:
            _fill_static(m, t, site.site.name, node_id, objects, order, key[2])
            templates[t.track_id] = (key, m)  # m itself: the copies below never write into it
            m = sapient_message_pb2.SapientMessage()
            m.CopyFrom(templates[t.track_id][1])
        m.timestamp.seconds, m.timestamp.nanos = secs, nanos
        dr = m.detection_report
        dr.report_id = new_ulid(now_ms)
        loc = dr.location
        loc.x, loc.y, loc.z = p
        if has_err:
            loc.x_error, loc.y_error, loc.z_error = e
        dr.detection_confidence = max(scores.values(), default=0.0)
        for k, c in zip(dr.classification, order):
            k.confidence = scores[c]
            for sc in k.sub_class:
                sc.confidence = scores[c]
        if t.v_enu_mps is not None:
            v = dr.enu_velocity
            v.east_rate, v.north_rate, v.up_rate = t.v_enu_mps
        s_secs, s_nanos = t.stamp_ns // 1_000_000_000, t.stamp_ns % 1_000_000_000
        for ad in dr.associated_detection:
            ad.timestamp.seconds, ad.timestamp.nanos = s_secs, s_nanos
        out.append(m)
    return out


def _fill_static(m, t, site_name: str, node_id: str, objects: ObjectIds, order: tuple, state: str) -> None:
    """The parts of a track's report that stay while its classes, sensors and state do."""
    m.node_id = node_id
    dr = m.detection_report
    oid = objects.get(t.track_id, t.stamp_ns)
    dr.object_id, dr.state = oid, state
    dr.location.coordinate_system, dr.location.datum = LL_DEG, WGS84_E
    for c in order:
        cls, sub = taxonomy.sapient_class_of(c)
        k = dr.classification.add()
        k.type = cls
        if sub:
            sc = k.sub_class.add()
            sc.type, sc.level = sub, 1
    ti = dr.track_info.add()
    ti.type, ti.value = "sensors", ",".join(t.sensors)
    ti = dr.track_info.add()
    ti.type, ti.value = "track_id", str(t.track_id)
    for sensor in t.sensors:
        ad = dr.associated_detection.add()
        ad.node_id = node_uuid(site_name, sensor)
        ad.object_id = child_ulid(oid, sensor)
        ad.association_type = associated_detection_pb2.ASSOCIATION_RELATION_CHILD


def alert(a: UfAlert, node_id: str, now_ns: int, alert_ulid: str, object_id: str | None) -> sapient_message_pb2.SapientMessage:
    """A uavfuse alert as a SAPIENT Alert: severity -> type and priority, WGS84 location, zone and rule in text."""
    sev = a.severity or "warning"
    where = f" in zone {a.zone}" if a.zone else (f" in {','.join(a.zones)}" if a.zones else "")
    body = alert_pb2.Alert(
        alert_id=alert_ulid, alert_type=_SEVERITY[sev], status=alert_pb2.Alert.ALERT_STATUS_ACTIVE,
        description=f"{a.event} {a.label} track {a.track_id}{where}"[:200], priority=_PRIORITY[sev],
        confidence=float(a.confidence),
        additional_information=(f"uavfuse alert_id={a.alert_id} event={a.event} severity={sev} "
                                f"zone={a.zone or '-'} rule={a.zone_rule or '-'} sensors={','.join(a.sensors)}"))
    if a.lat_deg is not None and a.lon_deg is not None:
        body.location.CopyFrom(location_deg(a.lon_deg, a.lat_deg, a.alt_m if a.alt_m is not None else 0.0))
    if object_id:
        ad = body.associated_detection.add(node_id=node_id, object_id=object_id,
                                           association_type=associated_detection_pb2.ASSOCIATION_RELATION_PARENT)
        ad.timestamp.FromNanoseconds(a.stamp_ns)
    return envelope(node_id, now_ns, alert=body)


def region_alert(node_id: str, now_ns: int, alert_ulid: str, text: str, lla, confidence: float,
                 object_id: str | None, stamp_ns: int) -> sapient_message_pb2.SapientMessage:
    """A region task's entry or exit (:mod:`services.interop.sapient_regions`) as a SAPIENT warning Alert."""
    body = alert_pb2.Alert(alert_id=alert_ulid, alert_type=_SEVERITY["warning"], status=alert_pb2.Alert.ALERT_STATUS_ACTIVE,
                           description=text[:200], priority=_PRIORITY["warning"], confidence=float(confidence))
    body.location.CopyFrom(location_deg(*lla))
    if object_id:
        ad = body.associated_detection.add(node_id=node_id, object_id=object_id,
                                           association_type=associated_detection_pb2.ASSOCIATION_RELATION_PARENT)
        ad.timestamp.FromNanoseconds(stamp_ns)
    return envelope(node_id, now_ns, alert=body)


def task_ack(node_id: str, now_ns: int, task_id: str, accepted: bool, reasons: list[str],
             destination_id: str | None = None) -> sapient_message_pb2.SapientMessage:
    st = task_ack_pb2.TaskAck.TASK_STATUS_ACCEPTED if accepted else task_ack_pb2.TaskAck.TASK_STATUS_REJECTED
    return envelope(node_id, now_ns, destination_id, task_ack=task_ack_pb2.TaskAck(task_id=task_id, task_status=st,
                                                                                   reason=reasons))


def error(node_id: str, now_ns: int, packet: bytes, problems: list[str],
          destination_id: str | None = None) -> sapient_message_pb2.SapientMessage:
    """A SAPIENT Error about ``packet`` (the refused frame's bytes, first 64 KiB)."""
    return envelope(node_id, now_ns, destination_id,
                    error=error_pb2.Error(packet=packet[:65536] or b"\x00", error_message=problems or ["invalid"]))
