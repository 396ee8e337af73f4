"""Start-up shared by the city commands: the city file or why not, and the shards' tokens.

Pure helpers over :func:`common.city_config.load_city` and :mod:`services.city.city_keys`.
"""

from __future__ import annotations

import sys

from common.city_config import City, ConfigError, load_city
from services.city import city_keys

__all__ = ["city_or_none", "shard_events"]


def city_or_none(path: str, log=None) -> City | None:
    """The city file at ``path``, or None after saying why: one log line for a service
    (``log`` given), every problem on stderr for a tool. The caller exits with ``BAD_CONFIG``."""
    try:
        return load_city(path)
    except ConfigError as err:
        if log is not None:
            log.error("bad config %s", str(err).replace("\n", " |"))
        else:
            print(err, file=sys.stderr)
        return None


def shard_events(events) -> list[tuple[str, bool]]:
    """(shard id, alive) of the shard tokens among liveliness ``events`` (PresenceEvent); others skipped."""
    out = []
    for ev in events:
        try:
            sid, topic = city_keys.parse_shard_key(ev.key)
        except ValueError:
            continue
        if topic is None:
            out.append((sid, ev.alive))
    return out
