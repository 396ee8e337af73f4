"""``uavfuse city shard``: one fusion shard of a city (the Zenoh edge of :class:`ShardCore`).

Connects to its district's router (``[[districts]].router`` of its ``[[shards]]`` entry,
or ``--connect``), declares the liveliness token ``uavfuse/<city>/city/shard/<id>``, follows
every shard's token (the live set: cell ownership), and subscribes only to the detections
of the sensors that see its owned cells plus the margin, one lossless FIFO per sensor key,
re-declared whenever ownership changes. Publishes its owned tracks (``.../tracks``, a
TrackList), their alerts (``.../alerts``) and its track states (``.../state``, at
``state_rate_hz``) for the peers and the city picture; serves ``.../status`` (JSON).
Stops within 2 s of SIGTERM/SIGINT.
"""

from __future__ import annotations

import argparse
import json
import logging
import time

import zenoh

from common import exitcodes
from common.bus import Bus, BusUnavailable, stop_event_on_signals
from common.city_config import ConfigError, load_city
from common.codec import encode
from common.logs import kv, setup_logging
from services.city import city_keys
from services.city.shard_core import ShardCore
from services.city.startup import shard_events

log = logging.getLogger("uavfuse.city.shard")
TICK_S = 0.02
FIFO_CAPACITY = 2048
STATUS_EVERY_S = 0.5


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--city", required=True, help="city TOML (deploy/sites/city-*.toml)")
    p.add_argument("--shard", required=True, help="this shard's id ([[shards]] of the city file)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="router endpoint (default: the shard's district router)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


class SensorSubscriptions:
    """One lossless Zenoh FIFO per sensor detections key, re-declared as the wanted set changes."""

    def __init__(self, session: zenoh.Session):
        self._session = session
        self._subs: dict[str, object] = {}

    def update(self, wanted: dict[str, str]) -> tuple[int, int]:
        """Declare the missing keys, undeclare the unwanted ones; returns (added, removed)."""
        want = set(wanted.values())
        gone = [k for k in self._subs if k not in want]
        for k in gone:
            self._subs.pop(k).undeclare()
        added = 0
        for k in sorted(want - set(self._subs)):
            self._subs[k] = self._session.declare_subscriber(k, zenoh.handlers.FifoChannel(FIFO_CAPACITY))
            added += 1
        return added, len(gone)

    def drain(self, limit: int = 4096) -> list[tuple[str, bytes, int]]:
        out = []
        now = time.time_ns
        for sub in self._subs.values():
            while len(out) < limit:
                s = sub.try_recv()
                if s is None:
                    break
                out.append((str(s.key_expr), s.payload.to_bytes(), now()))
        return out

    def close(self) -> None:
        for sub in self._subs.values():
            try:
                sub.undeclare()
            except Exception as e:  # noqa: BLE001 -- the session may be gone already
                log.debug("undeclare at close %s", kv(error=e))
        self._subs.clear()

    def __len__(self) -> int:
        return len(self._subs)


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    try:
        city = load_city(args.city)
        shard_cfg = city.shard(args.shard)
    except ConfigError as err:
        log.error("bad config %s", str(err).replace("\n", " |"))
        return exitcodes.BAD_CONFIG
    except KeyError as err:
        log.error("bad shard %s", kv(error=err))
        return exitcodes.BAD_CONFIG
    core = ShardCore(city, args.shard)
    name = city.name
    connect = args.connect or [city.district(shard_cfg.district).router]
    settings = city.site.bus.model_copy(update={"connect": connect, "mode": "client"})
    stop = stop_event_on_signals()
    status_json = [b"{}"]
    period_s = 1.0 / city.config.city.state_rate_hz
    try:
        with Bus(settings) as bus:
            subs = SensorSubscriptions(bus.session)
            try:
                presence = bus.watch_presence(city_keys.all_shards(name))
                states = bus.subscribe(city_keys.all_shards(name, "state"), capacity=1024)
                bus.serve(city_keys.shard_topic(name, args.shard, "status"), lambda _k, _p: status_json[0], name="status")
                pub_tracks = bus.publisher(city_keys.shard_topic(name, args.shard, "tracks"), fanout=True)
                pub_alerts = bus.publisher(city_keys.shard_topic(name, args.shard, "alerts"))
                pub_state = bus.publisher(city_keys.shard_topic(name, args.shard, "state"), fanout=True)
                bus.declare_presence(city_keys.shard(name, args.shard))
                subs.update(core.wanted_keys())
                log.info("shard up %s", kv(city=name, shard=args.shard, connect=",".join(connect),
                                           cells=",".join(sorted(core.owned)), sensors=len(subs)))
                live: set[str] = {args.shard}
                last_state = last_status = 0.0
                while not stop.is_set():
                    changed = False
                    for sid, alive in shard_events(presence.drain()):
                        (live.add if alive else live.discard)(sid)
                        changed = True
                    if changed and live | {args.shard} != core.live:
                        gained, lost = core.set_live(set(live), time.time_ns())
                        added, removed = subs.update(core.wanted_keys())
                        log.info("ownership %s", kv(shard=args.shard, live=",".join(sorted(core.live)),
                                                    gained=",".join(sorted(gained)) or "-",
                                                    lost=",".join(sorted(lost)) or "-", sensors=len(subs),
                                                    added=added, removed=removed))
                        last_state = 0.0  # tell the peers and the picture at once
                    now_ns = time.time_ns()
                    for r in states.drain():
                        core.on_state(r.payload, r.arrival_ns)
                    batch = subs.drain()
                    if batch:
                        core.svc.ingest(batch)
                    alerts, tracks = core.step(time.time_ns())
                    for a in alerts:
                        pub_alerts.put(encode(a))
                    if tracks is not None:
                        pub_tracks.put(encode(tracks))
                    now = time.monotonic()
                    if now - last_state >= period_s:
                        pub_state.put(core.state_message(now_ns))
                        last_state = now
                    if now - last_status >= STATUS_EVERY_S:
                        status_json[0] = json.dumps(core.status(len(subs))).encode()
                        last_status = now
                    if not batch:
                        stop.wait(TICK_S)
            finally:
                subs.close()
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    log.info("shard stopped %s", kv(shard=args.shard, renamed=core.handover.renamed, imported=core.handover.imported))
    return exitcodes.OK
