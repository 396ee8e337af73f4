"""``uavfuse city picture``: the city-wide track list and alert stream, from every shard.

Connects to the core router; follows the shards' tokens; takes each shard's owned tracks
(``.../tracks``), alerts (``.../alerts``) and state (``.../state``: its cells and load), and
serves the site's fusion keys, so the alerts CLI, the console and the bridges work on a
city unchanged (``--site`` the city's site file):

* ``uavfuse/<city>/fusion/tracks``: the merged TrackList (:func:`services.city.merge.merge_tracks`:
  union, covariance intersection where two shards report one object), under city ids
  (:class:`services.city.city_ids.CityIds`: an object keeps the id shown first), at most 10 per s;
* ``uavfuse/<city>/fusion/alerts``: every shard alert once (by alert id), under the city id of
  its track, ``published_ns`` set here (capture -> city alert latency), stored in the SQLite history BEFORE it is published;
* ``uavfuse/<city>/fusion/history`` and ``.../status`` queryables; ``.../service`` token.
  The status says which shard serves each cell (``cells``), the cells nobody serves
  (``unserved``), each shard's load, the merge counts and the alert latency histogram.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections import Counter

import msgpack

from common import exitcodes, keys
from common.bus import Bus, BusUnavailable, stop_event_on_signals
from common.city_config import City
from common.codec import WireError, decode, encode
from common.logs import RejectCounter, kv, setup_logging
from common.messages import Alert, TrackList
from services.city import city_keys
from services.city.cells import CellMap
from services.city.city_ids import CityIds
from services.city.merge import MergeStats, merge_tracks
from services.city.startup import city_or_none, shard_events
from services.fusion.history import AlertHistory, parse_history_parameters
from services.ops.metrics import LatencyHistogram

log = logging.getLogger("uavfuse.city.picture")
LATENCY_BUCKETS_MS = (25, 50, 100, 150, 200, 250, 500, 1000, 2500)
TRACKS_EVERY_S = 0.1
FRESH_S = 1.0


class PictureCore:
    """Merge state of the city picture (pure; the caller moves the bytes)."""

    def __init__(self, city: City, history: AlertHistory):
        self.city, self.history = city, history
        self.cells = CellMap(city.config.cells)
        self.gate, self.floor_m = city.config.city.handover_gate_chi2, city.config.city.handover_floor_m
        self.live: set[str] = set()
        self.tracks: dict[str, tuple[int, list]] = {}
        self.claims: dict[str, tuple[int, set[str], dict]] = {}   # shard -> (received_ns, cells, load)
        self.seen_alerts: set[int] = set()
        self.rejects = RejectCounter(log)
        self.counts = Counter()
        self.latency = LatencyHistogram(LATENCY_BUCKETS_MS)
        self.merge = MergeStats()
        self.ids = CityIds()

    def set_live(self, shard: str, alive: bool) -> None:
        (self.live.add if alive else self.live.discard)(shard)
        if not alive:
            self.tracks.pop(shard, None)
            self.claims.pop(shard, None)

    def on_tracks(self, shard: str, payload: bytes, now_ns: int) -> None:
        try:
            tl = decode(payload, TrackList)
        except WireError as e:
            self.rejects.reject(e.reason, str(e), f"tracks/{shard}")
            return
        if shard in self.live:
            self.tracks[shard] = (now_ns, list(tl.tracks))

    def on_state(self, shard: str, payload: bytes, now_ns: int) -> None:
        try:
            d = msgpack.unpackb(payload, raw=False)
            cells, load = set(d["cells"]), dict(d.get("load", {}))
        except (ValueError, KeyError, TypeError, msgpack.UnpackException) as e:
            self.rejects.reject("bad_state", f"{type(e).__name__}: {e}", f"state/{shard}")
            return
        if shard in self.live:
            self.claims[shard] = (now_ns, cells, load)

    def on_alert(self, payload: bytes, now_ns: int) -> bytes | None:
        """A shard's alert: stored once and returned (re-stamped) to publish; None if seen or bad."""
        try:
            a = decode(payload, Alert)
        except WireError as e:
            self.rejects.reject(e.reason, str(e), "alerts")
            return None
        if a.alert_id in self.seen_alerts:
            self.counts["alerts_duplicate"] += 1
            return None
        self.seen_alerts.add(a.alert_id)
        a = a.model_copy(update={"published_ns": now_ns, "track_id": self.ids.city_id(a.track_id)})
        self.latency.book((now_ns - a.stamp_ns) / 1e6)
        self.counts[f"alerts_{a.event}"] += 1
        return self.history.append(a)

    def owners(self) -> dict[str, str | None]:
        """{cell: the live shard claiming it} (a cell two shards claim, for a moment: the first by id)."""
        out: dict[str, str | None] = {c: None for c in self.cells.ids}
        for s in sorted(self.claims):
            for c in self.claims[s][1]:
                if out.get(c, "") is None:
                    out[c] = s
        return out

    def merged(self, now_ns: int) -> TrackList:
        fresh = {s: trs for s, (t, trs) in self.tracks.items() if s in self.live and now_ns - t <= FRESH_S * 1e9}
        owners = self.owners()
        members: dict[int, set[int]] = {}
        tracks, st = merge_tracks(fresh, lambda p: owners.get(self.cells.cell_of(p[:2])), self.gate, self.floor_m,
                                  members)
        tracks = self.ids.apply(tracks, members, now_ns)
        self.merge.same_id_fused += st.same_id_fused
        self.merge.border_merges += st.border_merges
        self.counts["confirmed_now"] = sum(t.state == "confirmed" for t in tracks)
        return TrackList(site=self.city.name, stamp_ns=now_ns, tracks=tracks)

    def status(self) -> dict:
        owners = self.owners()
        return {"site": self.city.name, "live_shards": sorted(self.live), "cells": owners,
                "unserved": sorted(c for c, s in owners.items() if s is None),
                "load": {s: v[2] for s, v in sorted(self.claims.items())}, "counts": dict(self.counts),
                "merge": {**vars(self.merge), "relinked_ids": self.ids.relinked}, "rejected": self.rejects.as_dict(),
                "alert_latency_ms": self.latency.as_status(), "alerts": len(self.seen_alerts)}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--city", required=True, help="city TOML (deploy/sites/city-*.toml)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="router endpoint (default: the city's core router)")
    p.add_argument("--history-db", default=None, metavar="PATH", help="SQLite alert history (default: the site's)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def _shard_of(key: str) -> str | None:
    try:
        return city_keys.parse_shard_key(key)[0]
    except ValueError:
        return None


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    city = city_or_none(args.city, log)
    if city is None:
        return exitcodes.BAD_CONFIG
    name = city.name
    history = AlertHistory(args.history_db or city.site.fusion.history_db)
    core = PictureCore(city, history)
    settings = city.site.bus.model_copy(update={"connect": args.connect or [city.config.city.core_router],
                                                "mode": "client"})
    stop = stop_event_on_signals()
    status_json = [b"{}"]
    try:
        with Bus(settings) as bus:
            presence = bus.watch_presence(city_keys.all_shards(name))
            tracks_in = bus.subscribe(city_keys.all_shards(name, "tracks"), capacity=4096)
            alerts_in = bus.subscribe(city_keys.all_shards(name, "alerts"), capacity=16384)
            states_in = bus.subscribe(city_keys.all_shards(name, "state"), capacity=4096)
            pub_tracks = bus.publisher(keys.fusion(name, "tracks"), fanout=True)
            pub_alerts = bus.publisher(keys.fusion(name, "alerts"), fanout=True)
            bus.serve(keys.fusion(name, "history"), lambda _k, p: msgpack.packb(
                history.query(**parse_history_parameters(p)), use_bin_type=True), name="history")
            bus.serve(keys.fusion(name, "status"), lambda _k, _p: status_json[0], name="status")
            bus.declare_presence(keys.fusion(name, "service"))
            log.info("city picture up %s", kv(city=name, connect=",".join(settings.connect)))
            last_tracks = last_status = 0.0
            while not stop.is_set():
                for sid, alive in shard_events(presence.drain()):
                    core.set_live(sid, alive)
                    log.info("shard %s", kv(shard=sid, alive=alive))
                for r in states_in.drain():
                    if (s := _shard_of(r.key)) is not None:
                        core.on_state(s, r.payload, r.arrival_ns)
                for r in tracks_in.drain():
                    if (s := _shard_of(r.key)) is not None:
                        core.on_tracks(s, r.payload, r.arrival_ns)
                for r in alerts_in.drain():
                    out = core.on_alert(r.payload, time.time_ns())
                    if out is not None:
                        pub_alerts.put(out)
                now = time.monotonic()
                if now - last_tracks >= TRACKS_EVERY_S:
                    pub_tracks.put(encode(core.merged(time.time_ns())))
                    last_tracks = now
                if now - last_status >= 0.2:
                    status_json[0] = json.dumps(core.status()).encode()
                    last_status = now
                stop.wait(0.01)
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    finally:
        history.close()
    log.info("city picture stopped %s", kv(alerts=len(core.seen_alerts)))
    return exitcodes.OK
