"""SAPIENT region Tasks in ``uavfuse sapient out``: each region a zone of the bridge for the task's lifetime (pure).

A ``Task`` with ``region`` entries (``CONTROL_START``) turns each region into a prism over its
``region_area`` polygon (a ``LocationList`` of latitude/longitude, degrees or radians; all
heights), evaluated on every fused ``TrackList`` the bridge forwards, with the track's
covariance (:func:`services.fusion.zones.inside_probability`, the geometry fusion's zones use):

* ``REGION_TYPE_AREA_OF_INTEREST``: an ``Alert`` when a confirmed track enters
  (probability inside >= ``P_ENTER``) and when it leaves (< ``P_EXIT``); a ``class_filter``
  limits it to the classes named (mapped onto ours by :mod:`services.interop.taxonomy`;
  a ``confidence`` parameter with ``OPERATOR_GREATER_THAN`` sets a minimum confidence);
* ``REGION_TYPE_IGNORE``: tracks inside are not reported to the DMM;
* ``REGION_TYPE_BOUNDARY``: while one is active, only tracks inside a boundary are reported.

The regions are the bridge's: fusion, the alerts CLI and the console do not see them (the
site's own zones come from the site file). ``CONTROL_STOP`` / ``CONTROL_PAUSE`` or the task's
``task_end_time`` ends them. Mobile-node region types and range/bearing areas are refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.geodesy import geodetic2enu
from services.fusion.zones import ZoneGeometry, inside_probability
from services.interop import taxonomy
from services.interop.sapient_pb.bsi_flex_335_v2_0 import registration_pb2, task_pb2
from services.interop.sapient_tasks import TaskDecision, lat_lon_deg

__all__ = ["P_ENTER", "P_EXIT", "Region", "RegionBook", "RegionEvent", "parse_regions"]

T = task_pb2.Task
P_ENTER, P_EXIT = 0.5, 0.3  # hysteresis on the probability inside, as fusion's zones
_KINDS = {T.REGION_TYPE_AREA_OF_INTEREST: "interest", T.REGION_TYPE_IGNORE: "ignore",
          T.REGION_TYPE_BOUNDARY: "boundary"}
_HIGH_M = 1e6  # a region has no floor or ceiling


@dataclass(frozen=True)
class Region:
    task_id: str
    region_id: str
    name: str
    kind: str                       # interest | ignore | boundary
    polygon_enu_m: np.ndarray       # (N, 2) east, north metres
    classes: frozenset[str] | None  # None: every class
    min_confidence: float
    end_ns: int | None


@dataclass(frozen=True)
class RegionEvent:
    region: Region
    track_id: int
    event: str                      # zone_enter | zone_exit
    index: int                      # the track's row in the evaluated list


def _polygon(area, origin) -> np.ndarray | str:
    if area.WhichOneof("fov_oneof") != "location_list":
        return "region_area must be a location_list (range/bearing areas are not supported)"
    locs = area.location_list.locations
    if len(locs) < 3:
        return "region_area needs at least 3 locations"
    pts = []
    for loc in locs:
        ll = lat_lon_deg(loc)
        if ll is None:
            return "region_area locations must be latitude/longitude (UTM is not supported)"
        lat, lon = ll
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return f"region_area location out of range: lat {lat}, lon {lon}"
        e, n, _ = geodetic2enu(lat, lon, origin.alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m)
        pts.append((float(e), float(n)))
    poly = np.array(pts, float)
    x, y = poly[:, 0], poly[:, 1]
    if abs(float((x * np.roll(y, -1) - np.roll(x, -1) * y).sum())) < 1.0:
        return "region_area encloses no area"
    return poly


def _filters(region) -> tuple[frozenset[str] | None, float] | str:
    classes, min_conf = set(), 0.0
    for f in region.class_filter:
        ours = taxonomy.our_class([f.type, *(s.type for s in f.sub_class_filter)])
        if ours is None:
            return f"class_filter type {f.type!r} maps onto none of our classes"
        classes.add(ours)
        p = f.parameter
        if p.name.lower() == "confidence" and p.operator == registration_pb2.OPERATOR_GREATER_THAN:
            min_conf = max(min_conf, float(p.value))
    return (frozenset(classes) or None), min_conf


def parse_regions(task, origin) -> list[Region] | str:
    """A start Task's regions, or the reason it is refused."""
    end_ns = task.task_end_time.ToNanoseconds() if task.HasField("task_end_time") else None
    out = []
    for r in task.region:
        kind = _KINDS.get(r.type)
        if kind is None:
            return f"region {r.region_id or '?'}: type {T.RegionType.Name(r.type)} is not supported (no mobile nodes)"
        poly = _polygon(r.region_area, origin)
        if isinstance(poly, str):
            return f"region {r.region_id or '?'}: {poly}"
        filt = _filters(r)
        if isinstance(filt, str):
            return f"region {r.region_id or '?'}: {filt}"
        out.append(Region(task.task_id, r.region_id, r.region_name or r.region_id, kind, poly, filt[0], filt[1],
                          end_ns))
    return out


def _geometry(regions: list[Region]) -> ZoneGeometry:
    polys = [r.polygon_enu_m for r in regions]
    counts = np.array([len(p) for p in polys], int)
    z = len(polys)
    return ZoneGeometry(
        names=tuple(r.region_id for r in regions), a_m=np.concatenate(polys),
        b_m=np.concatenate([np.roll(p, -1, axis=0) for p in polys]),
        edge_start=np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.intp),
        edge_zone=np.repeat(np.arange(z), counts), floor_z_m=np.full(z, -_HIGH_M), ceiling_z_m=np.full(z, _HIGH_M),
        approach_m=np.zeros(z), camera_range_m=np.zeros(z), centroid_enu_m=np.array([p.mean(axis=0) for p in polys]),
        polygons_enu_m=tuple(polys))


@dataclass
class RegionBook:
    """The running region tasks and which track is inside which region."""

    regions: list[Region] = field(default_factory=list)
    inside: set[tuple[str, int]] = field(default_factory=set)  # (region key, track id)
    _geo: ZoneGeometry | None = None

    def has(self, task_id: str) -> bool:
        return any(r.task_id == task_id for r in self.regions)

    def _set(self, regions: list[Region]) -> None:
        self.regions = regions
        keys = {_key(r) for r in regions}
        self.inside = {k for k in self.inside if k[0] in keys}
        self._geo = _geometry(regions) if regions else None

    def decide(self, task, origin) -> TaskDecision:
        """Start, stop or pause a region task (the caller sends the TaskAck)."""
        if task.control in (T.CONTROL_STOP, T.CONTROL_PAUSE):
            if not self.has(task.task_id):
                return TaskDecision(False, [f"no running task {task.task_id}"], None)
            self._set([r for r in self.regions if r.task_id != task.task_id])
            return TaskDecision(True, [], None)
        if task.control != T.CONTROL_START:
            return TaskDecision(False, ["a region task needs control START, STOP or PAUSE"], None)
        if task.HasField("command"):
            return TaskDecision(False, ["a task carries either regions or a command, not both"], None)
        regions = parse_regions(task, origin)
        if isinstance(regions, str):
            return TaskDecision(False, [regions], None)
        self._set([r for r in self.regions if r.task_id != task.task_id] + regions)
        return TaskDecision(True, [], None)

    def evaluate(self, tracks, now_ns: int) -> tuple[list[RegionEvent], set[int]]:
        """Events and the rows to withhold for ``tracks`` (confirmed, located ``FusedTrack`` views)."""
        expired = [r for r in self.regions if r.end_ns is not None and r.end_ns <= now_ns]
        if expired:
            self._set([r for r in self.regions if r not in expired])
        if self._geo is None or not tracks:
            return [], set()
        p = np.array([t.p_enu_m for t in tracks], float)
        cov = np.array([t.cov_enu_m2 if t.cov_enu_m2 is not None else np.eye(3).ravel() for t in tracks],
                       float).reshape(-1, 3, 3)
        prob, _ = inside_probability(self._geo, p, cov)              # (T, R)
        events, hidden = [], set()
        boundary = [j for j, r in enumerate(self.regions) if r.kind == "boundary"]
        for i, t in enumerate(tracks):
            if boundary and not any(prob[i, j] >= P_ENTER for j in boundary):
                hidden.add(i)
            for j, r in enumerate(self.regions):
                if r.kind == "ignore":
                    if prob[i, j] >= P_ENTER:
                        hidden.add(i)
                    continue
                if r.kind != "interest":
                    continue
                k = (_key(r), t.track_id)
                was = k in self.inside
                if not was and prob[i, j] >= P_ENTER and _wanted(r, t):
                    self.inside.add(k)
                    events.append(RegionEvent(r, t.track_id, "zone_enter", i))
                elif was and prob[i, j] < P_EXIT:
                    self.inside.discard(k)
                    events.append(RegionEvent(r, t.track_id, "zone_exit", i))
        return events, hidden

    def forget(self, track_ids) -> None:
        gone = set(track_ids)
        self.inside = {k for k in self.inside if k[1] not in gone}


def _key(r: Region) -> str:
    return f"{r.task_id}/{r.region_id}"


def _wanted(r: Region, t) -> bool:
    scores = t.belief or t.class_scores
    if r.classes is not None and t.label not in r.classes:
        return False
    return max(scores.values(), default=0.0) >= r.min_confidence
