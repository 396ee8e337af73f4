"""Zenoh key expressions: built here and nowhere else.

Layout::

    uavfuse/<site>/<rooftop>/camera/<camera_id>/detections   camera detections per frame
    uavfuse/<site>/<rooftop>/camera/<camera_id>/frames       raw frames (simulator -> agent)
    uavfuse/<site>/<rooftop>/camera/<camera_id>/snapshot     low-rate detection crops (agent -> console)
    uavfuse/<site>/<rooftop>/radar/<radar_id>/detections     radar detections per dwell
    uavfuse/<site>/<rooftop>/radar/<radar_id>/frames         raw dwells (simulator -> agent)
    uavfuse/<site>/<rooftop>/<kind>/<id>                     liveliness token of an agent
    uavfuse/<site>/<rooftop>/<kind>/<id>/status              agent status queryable
    uavfuse/<site>/fusion/tracks | alerts | history | status fusion service
    uavfuse/<site>/fusion/ack                                operators' acknowledgements (put, AlertAck)
    uavfuse/<site>/fusion/acks                               acknowledgement state (queryable, JSON)
    uavfuse/<site>/fusion/service                            fusion liveliness token
    uavfuse/<site>/notify/status | service                   notify service: status queryable, token
    uavfuse/<site>/interop/<bridge>/status | service | cue   SAPIENT / CoT bridges: status, token, look_at cues
"""

from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = [
    "ROOT", "SensorKey", "detections", "frames", "snapshot", "presence", "status", "fusion", "notify", "router",
    "interop",
    "all_detections", "all_snapshots", "all_presence", "parse_sensor_key",
]

ROOT = "uavfuse"
KINDS = ("camera", "radar")
_CHUNK = re.compile(r"^[A-Za-z0-9_-]{1,32}$")


def _check(*chunks: str) -> None:
    for c in chunks:
        if not _CHUNK.match(c):
            raise ValueError(f"invalid key chunk {c!r}: use letters, digits, '_' or '-' (max 32)")


def _kind(kind: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"sensor kind must be one of {KINDS}, got {kind!r}")
    return kind


def presence(site: str, rooftop: str, kind: str, sensor_id: str) -> str:
    _check(site, rooftop, sensor_id)
    return f"{ROOT}/{site}/{rooftop}/{_kind(kind)}/{sensor_id}"


def detections(site: str, rooftop: str, kind: str, sensor_id: str) -> str:
    return presence(site, rooftop, kind, sensor_id) + "/detections"


def frames(site: str, rooftop: str, kind: str, sensor_id: str) -> str:
    return presence(site, rooftop, kind, sensor_id) + "/frames"


def snapshot(site: str, rooftop: str, camera_id: str) -> str:
    """A camera agent's low-rate detection crops (``CameraSnapshot``)."""
    return presence(site, rooftop, "camera", camera_id) + "/snapshot"


def status(site: str, rooftop: str, kind: str, sensor_id: str) -> str:
    return presence(site, rooftop, kind, sensor_id) + "/status"


FUSION_TOPICS = ("tracks", "alerts", "history", "track_history", "status", "service", "ack", "acks")


def fusion(site: str, topic: str) -> str:
    _check(site)
    if topic not in FUSION_TOPICS:
        raise ValueError(f"fusion topic must be one of {FUSION_TOPICS}")
    return f"{ROOT}/{site}/fusion/{topic}"


def notify(site: str, topic: str) -> str:
    """The notify service's keys: ``status`` (queryable) or ``service`` (liveliness token)."""
    _check(site)
    if topic not in ("status", "service"):
        raise ValueError("notify topic must be 'status' or 'service'")
    return f"{ROOT}/{site}/notify/{topic}"


INTEROP_BRIDGES = ("sapient-out", "sapient-in", "cot")


def interop(site: str, bridge: str, topic: str) -> str:
    """A bridge's keys (services/interop): ``status`` (queryable), ``service`` (token), ``cue`` (look_at cues, JSON)."""
    _check(site)
    if bridge not in INTEROP_BRIDGES or topic not in ("status", "service", "cue"):
        raise ValueError(f"interop bridge must be one of {INTEROP_BRIDGES}, topic status, service or cue")
    return f"{ROOT}/{site}/interop/{bridge}/{topic}"


def router(site: str) -> str:
    """The site router's status queryable (refused TLS handshakes, ACL denials)."""
    _check(site)
    return f"{ROOT}/{site}/router/status"


def all_detections(site: str, kind: str | None = None) -> str:
    """Subscription expression for every rooftop's detections (of one kind or both)."""
    _check(site)
    return f"{ROOT}/{site}/*/{_kind(kind) if kind else '*'}/*/detections"


def all_snapshots(site: str) -> str:
    """Subscription expression for every camera's snapshots."""
    _check(site)
    return f"{ROOT}/{site}/*/camera/*/snapshot"


def all_presence(site: str) -> str:
    """Liveliness expression matching every agent's token."""
    _check(site)
    return f"{ROOT}/{site}/*/*/*"


@dataclass(frozen=True)
class SensorKey:
    site: str
    rooftop: str
    kind: str
    sensor_id: str
    topic: str | None  # None for a presence token


def parse_sensor_key(key: str) -> SensorKey:
    """Split an agent key (detections, frames, snapshot, status or presence); ValueError if not one."""
    parts = str(key).split("/")
    if len(parts) not in (5, 6) or parts[0] != ROOT or parts[3] not in KINDS:
        raise ValueError(f"not an agent key: {key!r}")
    _check(parts[1], parts[2], parts[4])
    topic = parts[5] if len(parts) == 6 else None
    if topic is not None and topic not in ("detections", "frames", "snapshot", "status"):
        raise ValueError(f"unknown agent topic in {key!r}")
    return SensorKey(parts[1], parts[2], parts[3], parts[4], topic)
