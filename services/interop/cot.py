"""Cursor-on-Target (CoT 2.0) events from fused tracks and alerts: what a TAK client draws (pure; no I/O).

One ``<event>`` per track update: ``uid`` ``uavfuse-<site>-track-<id>`` (the same for the
track's life, so TAK moves one marker), ``type`` by class (:data:`COT_TYPES`, the MIL-STD-2525
air branch with unknown affiliation: uavfuse does not know friend from foe), ``how="m-f"``
(machine, fused), ``time``/``start`` = now, ``stale`` = now + ``stale_s`` (a marker whose bridge
stops goes grey by itself; a lost track is sent once more with ``stale`` = now, which removes
it). ``<point>``: WGS84 ``lat``/``lon`` (degrees), ``hae`` (metres above the ellipsoid, as the
site origin's ``alt_m``), ``ce`` = sqrt(var_e + var_n) and ``le`` = 1-sigma vertical error from
the track covariance (metres; 9999999 when unknown, CoT's "no value"). ``<detail>``: ``<track
course speed>`` (degrees clockwise from true north, m/s), ``<contact callsign>``, and
``<remarks>`` carrying the class and its confidence first ("quadrotor 0.87; uavfuse track 7;
sensors ..."), then zones.

Alerts: one event per alert, ``uid`` ``uavfuse-<site>-alert-<alert_id>``, ``type``
``b-m-p-s-m`` (a spot marker: TAK has no common alert type for a third-party detection),
stale after ``alert_stale_s``, remarks "ALERT <severity> <event> <label> <confidence> zone
<zone>", at the alert's WGS84 position.
"""

from __future__ import annotations

import math
import time
from xml.sax.saxutils import escape, quoteattr

from common.messages import Alert, FusedTrack

__all__ = ["ALERT_TYPE", "COT_TYPES", "NO_VALUE", "alert_event", "cot_time", "track_event"]

COT_TYPES = {
    "quadrotor": "a-u-A-M-H-Q",   # air, unknown affiliation / military / rotary wing / drone (UAV)
    "helicopter": "a-u-A-C-H",    # air / civilian / rotary wing
    "airplane": "a-u-A-C-F",      # air / civilian / fixed wing
    "bird": "a-n-A",              # air, neutral: not a vehicle
    "unknown": "a-u-A",           # air, unknown
}
ALERT_TYPE = "b-m-p-s-m"
NO_VALUE = 9999999.0


def cot_time(ns: int) -> str:
    """ISO 8601 UTC with milliseconds and ``Z``, as CoT writes times."""
    s, rem = divmod(ns, 1_000_000_000)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(s)) + f".{rem // 1_000_000:03d}Z"


def _point(lat: float, lon: float, hae: float, ce: float, le: float) -> str:
    return f'<point lat="{lat:.8f}" lon="{lon:.8f}" hae="{hae:.2f}" ce="{ce:.2f}" le="{le:.2f}"/>'


def track_event(t: FusedTrack, site: str, lat: float, lon: float, hae: float, now_ns: int, stale_s: float,
                lost: bool = False) -> str:
    """One track as a CoT event (XML text). ``lat``/``lon``/``hae`` are the track's WGS84 position."""
    if t.cov_enu_m2 is not None:
        c = t.cov_enu_m2
        ce, le = math.sqrt(max(c[0], 0) + max(c[4], 0)), math.sqrt(max(c[8], 0))
    else:
        ce = le = NO_VALUE
    scores = t.belief or t.class_scores
    conf = scores.get(t.label, 0.0) if t.label != "unknown" else max(scores.values(), default=0.0)
    course = speed = 0.0
    if t.v_enu_mps is not None:
        ve, vn, _ = t.v_enu_mps
        speed = math.hypot(ve, vn)
        course = math.degrees(math.atan2(ve, vn)) % 360.0
    stale_ns = now_ns if lost else now_ns + int(stale_s * 1e9)
    remarks = f"{t.label} {conf:.2f}; uavfuse track {t.track_id}; sensors {','.join(t.sensors)}"
    if t.zones:
        remarks += f"; zones {','.join(t.zones)}"
    if lost:
        remarks += "; lost"
    return (f'<event version="2.0" uid="uavfuse-{site}-track-{t.track_id}" type="{COT_TYPES.get(t.label, "a-u-A")}" '
            f'how="m-f" time="{cot_time(now_ns)}" start="{cot_time(now_ns)}" stale="{cot_time(stale_ns)}">'
            f"{_point(lat, lon, hae, ce, le)}<detail>"
            f'<track course="{course:.1f}" speed="{speed:.2f}"/>'
            f"<contact callsign={quoteattr(f'{t.label} {t.track_id}')}/>"
            f"<remarks>{escape(remarks)}</remarks></detail></event>")


def alert_event(a: Alert, now_ns: int, stale_s: float) -> str | None:
    """One alert as a CoT event, or None for an alert without a WGS84 position (bearing-only track)."""
    if a.lat_deg is None or a.lon_deg is None:
        return None
    ce = le = NO_VALUE
    if a.cov_enu_m2 is not None:
        c = a.cov_enu_m2
        ce, le = math.sqrt(max(c[0], 0) + max(c[4], 0)), math.sqrt(max(c[8], 0))
    sev = a.severity or "warning"
    remarks = f"ALERT {sev} {a.event} {a.label} {a.confidence:.2f}"
    if a.zone:
        remarks += f" zone {a.zone}"
    remarks += f"; uavfuse alert {a.alert_id}, track {a.track_id}"
    return (f'<event version="2.0" uid="uavfuse-{a.site}-alert-{a.alert_id}" type="{ALERT_TYPE}" how="m-f" '
            f'time="{cot_time(now_ns)}" start="{cot_time(now_ns)}" stale="{cot_time(now_ns + int(stale_s * 1e9))}">'
            f"{_point(a.lat_deg, a.lon_deg, a.alt_m if a.alt_m is not None else 0.0, ce, le)}<detail>"
            f"<contact callsign={quoteattr(f'{sev} {a.event} {a.track_id}')}/>"
            f"<remarks>{escape(remarks)}</remarks></detail></event>")
