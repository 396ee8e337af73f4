"""SAPIENT Tasks received by ``uavfuse sapient out``: what is accepted, and the cue it hands the site (pure).

Accepted: a ``look_at`` command (a ``LocationList`` point, or a ``RangeBearingCone`` from
the node's location, the site origin) with ``CONTROL_START``: the cue (site ENU metres and
WGS84) is published as JSON on ``uavfuse/<site>/interop/sapient-out/cue`` for whatever
points sensors (nothing in uavfuse does yet: the cameras and radars are fixed); a
``CONTROL_STOP`` / ``CONTROL_PAUSE`` of a known task cancels its cue. Region tasks are
:mod:`services.interop.sapient_regions`'s. Refused, with the reason in the TaskAck: every other
command (this node takes ``look_at`` only, as its Registration says), a look_at whose point is
not a location.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from common.geodesy import aer2enu, geodetic2enu
from services.interop.sapient_pb.bsi_flex_335_v2_0 import location_pb2, range_bearing_pb2, task_pb2

__all__ = ["TaskDecision", "decide", "lat_lon_deg"]

T = task_pb2.Task
RB = range_bearing_pb2
_DEG = (RB.RANGE_BEARING_COORDINATE_SYSTEM_DEGREES_M, RB.RANGE_BEARING_COORDINATE_SYSTEM_DEGREES_KM)
_KM = (RB.RANGE_BEARING_COORDINATE_SYSTEM_DEGREES_KM, RB.RANGE_BEARING_COORDINATE_SYSTEM_RADIANS_KM)


@dataclass(frozen=True)
class TaskDecision:
    accepted: bool
    reasons: list[str]
    cue: dict | None  # JSON-able cue for the site, or None


def lat_lon_deg(loc) -> tuple[float, float] | None:
    """A ``Location``'s (latitude, longitude) in degrees, or None when it is not latitude/longitude (UTM)."""
    if loc.coordinate_system == location_pb2.LOCATION_COORDINATE_SYSTEM_LAT_LNG_RAD_M:
        return math.degrees(loc.y), math.degrees(loc.x)
    if loc.coordinate_system == location_pb2.LOCATION_COORDINATE_SYSTEM_LAT_LNG_DEG_M:
        return loc.y, loc.x
    return None


def _point(look, origin) -> tuple[list[float], float, float, float] | str:
    """(p_enu_m, lat_deg, lon_deg, alt_m) of a look_at target, or the reason it has none."""
    which = look.WhichOneof("fov_oneof")
    if which == "location_list":
        locs = look.location_list.locations
        if not locs:
            return "look_at location_list is empty"
        loc = locs[0]
        ll = lat_lon_deg(loc)
        if ll is None:
            return "look_at location must be latitude/longitude (UTM is not supported)"
        lat, lon = ll
        alt = loc.z if loc.HasField("z") else origin.alt_m
        p = geodetic2enu(lat, lon, alt, origin.lat_deg, origin.lon_deg, origin.alt_m)
        return [float(v) for v in p], lat, lon, alt
    if which == "range_bearing":
        rb = look.range_bearing
        if rb.datum not in (RB.RANGE_BEARING_DATUM_TRUE, RB.RANGE_BEARING_DATUM_UNSPECIFIED):
            return "look_at range_bearing must be from true north"
        to_rad = math.radians if rb.coordinate_system in _DEG else float
        scale = 1000.0 if rb.coordinate_system in _KM else 1.0
        p = aer2enu(to_rad(rb.azimuth), to_rad(rb.elevation), rb.range * scale)
        from common.geodesy import enu2geodetic

        lat, lon, alt = (float(v) for v in enu2geodetic(p, origin.lat_deg, origin.lon_deg, origin.alt_m))
        return [float(v) for v in p], lat, lon, alt
    return "look_at has no location"


def decide(task: task_pb2.Task, origin, now_ns: int, known_tasks: set[str]) -> TaskDecision:
    """Accept or refuse one Task; the cue to publish when accepted."""
    if task.control in (T.CONTROL_STOP, T.CONTROL_PAUSE):
        if task.task_id in known_tasks:
            return TaskDecision(True, [], {"task_id": task.task_id, "kind": "look_at", "cancel": True,
                                           "stamp_ns": now_ns})
        return TaskDecision(False, [f"no running task {task.task_id}"], None)
    if task.region:
        return TaskDecision(False, ["region tasks are decided by services.interop.sapient_regions"], None)
    if not task.HasField("command"):
        return TaskDecision(False, ["a task needs a command (this node takes look_at)"], None)
    which = task.command.WhichOneof("command")
    if which != "look_at":
        return TaskDecision(False, [f"command {which} not supported (this node takes look_at only)"], None)
    pt = _point(task.command.look_at, origin)
    if isinstance(pt, str):
        return TaskDecision(False, [pt], None)
    p, lat, lon, alt = pt
    end_ns = task.task_end_time.ToNanoseconds() if task.HasField("task_end_time") else None
    return TaskDecision(True, [], {"task_id": task.task_id, "kind": "look_at", "cancel": False, "p_enu_m": p,
                                   "lat_deg": lat, "lon_deg": lon, "alt_m": alt, "stamp_ns": now_ns,
                                   "end_ns": end_ns, "name": task.task_name or None})
