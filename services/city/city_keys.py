"""Key expressions of the city layer (built here and nowhere else; the site's own keys are
:mod:`common.keys`)::

    uavfuse/<city>/city/shard/<shard>              a shard's liveliness token
    uavfuse/<city>/city/shard/<shard>/state        its track states (handover; msgpack map)
    uavfuse/<city>/city/shard/<shard>/tracks       its owned tracks (TrackList)
    uavfuse/<city>/city/shard/<shard>/alerts       its owned tracks' alerts (Alert)
    uavfuse/<city>/city/shard/<shard>/status       its status queryable (JSON)

The city picture serves the site's fusion keys (``uavfuse/<city>/fusion/...``) so the
alerts CLI, the console and the bridges take it for the fusion service.
"""

from __future__ import annotations

from common import keys

__all__ = ["all_shards", "parse_shard_key", "shard", "shard_topic"]

TOPICS = ("state", "tracks", "alerts", "status")


def shard(city: str, shard_id: str) -> str:
    keys._check(city, shard_id)
    return f"{keys.ROOT}/{city}/city/shard/{shard_id}"


def shard_topic(city: str, shard_id: str, topic: str) -> str:
    if topic not in TOPICS:
        raise ValueError(f"shard topic must be one of {TOPICS}")
    return f"{shard(city, shard_id)}/{topic}"


def all_shards(city: str, topic: str | None = None) -> str:
    """Expression for every shard's token (``topic`` None) or every shard's ``topic``."""
    keys._check(city)
    base = f"{keys.ROOT}/{city}/city/shard/*"
    if topic is None:
        return base
    if topic not in TOPICS:
        raise ValueError(f"shard topic must be one of {TOPICS}")
    return f"{base}/{topic}"


def parse_shard_key(key: str) -> tuple[str, str | None]:
    """(shard id, topic or None) of a shard key; ValueError if not one."""
    parts = str(key).split("/")
    if len(parts) not in (5, 6) or parts[0] != keys.ROOT or parts[2:4] != ["city", "shard"]:
        raise ValueError(f"not a shard key: {key!r}")
    keys._check(parts[4])
    topic = parts[5] if len(parts) == 6 else None
    if topic is not None and topic not in TOPICS:
        raise ValueError(f"unknown shard topic in {key!r}")
    return parts[4], topic
