"""One fusion shard's logic: the site's fusion engine restricted to owned cells, plus handover.

:class:`ShardCore` wraps the single-site service's public pieces unchanged
(:func:`services.fusion.engine.build_engine` and :class:`services.fusion.service.FusionService`'s
``ingest``: routing, decoding, rejection counters) and adds the city layer:

* ownership: the cells this shard owns over the live shards
  (:func:`services.city.ownership.owned_cells`), and the sensors to subscribe to: those
  that see the owned cells grown by ``margin_m`` (:meth:`services.city.cells.CellMap.sensors_seeing`);
* ids: track and alert ids start at ``ordinal * 10**12 + (boot second mod 10**5) * 10**7``
  (unique across shards and restarts; < 2**53 for 64 shards);
* after each step: reconcile with the peers' states, then keep for the city only what lies
  in the owned cells: the owned tracks (a :class:`TrackList`) and their alerts (a ``lost``
  alert only if the track was owned in the step before: a track that left for another
  shard's cells goes on there);
* take-over: cells gained from a shard that is gone import that shard's last published tracks.

Pure (no Zenoh): the caller (:mod:`services.city.shard`) moves the bytes.
"""

from __future__ import annotations

import logging
import time
from collections import Counter

import msgpack
import numpy as np

from common import keys
from common.city_config import City
from common.logs import kv
from services.city.cells import CellMap
from services.city.handover import Handover, PeerBook, PeerState
from services.city.ownership import home_shards, owned_cells
from services.fusion.engine import build_engine
from services.fusion.history import AlertHistory
from services.fusion.service import FusionService
from services.fusion.track import CONFIRMED
from services.fusion.tracker import TrackerParams

__all__ = ["CITY_TRACKER_PARAMS", "ShardCore", "id_base"]

log = logging.getLogger("uavfuse.city.shard")
ID_SPACE = 10**12
# The tracker's quality rule (drop a ranged track most sensors that "should see" it did not
# detect) is off in the city: the fusion sensor model bounds a camera by its field of view
# only, while a city camera detects a small UAV to ``camera_range_m``, so every camera beyond
# that range would count as a miss (on the synthetic city, 15 s, 20 targets, one engine:
# 205 new track ids with the rule, 40 without). The single-site peer in the city benchmark
# runs with the same parameters.
CITY_TRACKER_PARAMS = TrackerParams(min_quality=0.0)


def id_base(ordinal: int, now_s: float) -> int:
    """First track/alert id of a shard incarnation (see the module docstring)."""
    return ordinal * ID_SPACE + (int(now_s) % 100_000) * 10**7 + 1


class ShardCore:
    """Engine + ownership + handover for shard ``shard_id`` of ``city``."""

    def __init__(self, city: City, shard_id: str, now_s: float | None = None):
        self.city, self.shard_id = city, shard_id
        self.name = city.name
        cfg = city.config.city
        self.margin_m, self.max_age_s, self.camera_range_m = cfg.margin_m, cfg.peer_state_max_age_s, cfg.camera_range_m
        base = id_base(city.ordinal[shard_id], time.time() if now_s is None else now_s)
        self.engine = build_engine(city.site, city.site_path.parent, first_alert_id=base, first_track_id=base,
                                   params=CITY_TRACKER_PARAMS)
        self.svc = FusionService(city.site, self.engine, AlertHistory(":memory:"))
        self.cells = CellMap(city.config.cells)
        self.home = home_shards(city)
        self.handover = Handover(self.engine.tracker, cfg.handover_gate_chi2, self.engine.tracker.params.q_m2ps3,
                                 cfg.handover_floor_m)
        self.peers = PeerBook()
        self.live: set[str] = {shard_id}
        self.owned: set[str] = owned_cells(shard_id, self.cells.ids, self.live, self.home)
        self.owned_ids: set[int] = set()
        self.counts = Counter()
        self.taken_over_ns: dict[str, int] = {}   # cell -> when we gained it from a gone shard

    # -- membership -------------------------------------------------------------------
    def set_live(self, live: set[str], now_ns: int) -> tuple[set[str], set[str]]:
        """New live shard set; returns (cells gained, cells lost). Gone peers' tracks in the
        gained cells are taken over from their last state."""
        gone = set(self.peers.peers) - set(live)
        self.live = set(live) | {self.shard_id}
        new = owned_cells(self.shard_id, self.cells.ids, self.live, self.home)
        gained, lost = new - self.owned, self.owned - new
        self.owned = new
        orphans = []
        for s in gone:
            st = self.peers.peers.pop(s)
            owned_ids = set(st.owned)
            orphans += [t for t in st.tracks if t["id"] in owned_ids and self.cells.cell_of(t["x"][:2]) in gained]
        if orphans:
            try:
                ids = self.handover.take_over(orphans)
            except (KeyError, ValueError, TypeError) as e:
                self.svc.rejects.reject("bad_state", f"{type(e).__name__}: {e}", "take_over")
                ids = []
            self.counts["taken_over_tracks"] += len(ids)
            log.info("take over %s", kv(shard=self.shard_id, cells=len(gained), tracks=len(ids), gone=",".join(gone)))
        for c in gained:
            self.taken_over_ns[c] = now_ns
        return gained, lost

    def wanted_keys(self) -> dict[str, str]:
        """{sensor id: its detections key} for the sensors that see the owned cells + margin."""
        suite = self.engine.suite
        ids = sorted(suite.kind_of)
        reach = {c: (cam.position_enu_m, self.camera_range_m) for c, cam in suite.cameras.items()}
        sensors = self.cells.sensors_seeing(self.engine.tracker.bank, ids, self.owned, self.margin_m, reach)
        return {s: keys.detections(self.name, suite.rooftop_of[s], suite.kind_of[s], s) for s in sorted(sensors)}

    # -- peers ------------------------------------------------------------------------
    def on_state(self, payload: bytes, now_ns: int) -> None:
        """A peer's state message (msgpack map); a bad one is rejected and counted."""
        try:
            d = msgpack.unpackb(payload, raw=False)
            st = PeerState(str(d["shard"]), int(d["stamp_ns"]), set(d["cells"]), list(d["tracks"]), now_ns,
                           [int(i) for i in d["owned"]])
        except (ValueError, KeyError, TypeError, msgpack.UnpackException) as e:
            self.svc.rejects.reject("bad_state", f"{type(e).__name__}: {e}", "state")
            return
        if st.shard != self.shard_id and st.shard in self.live:
            self.peers.update(st)

    def state_message(self, now_ns: int) -> bytes:
        """All our confirmed ranged tracks (see :mod:`services.city.handover`), for the peers."""
        trs = [t for t in self.engine.tracker.tracks if t.state == CONFIRMED and t.ranged]
        return msgpack.packb({"shard": self.shard_id, "stamp_ns": now_ns, "cells": sorted(self.owned),
                              "tracks": [t.export_state() for t in trs],
                              "owned": sorted(self.owned_ids),
                              "load": {"detections_per_s": self.svc.rates["detections_per_s"],
                                       "tracks": len(self.engine.tracker.tracks), "owned_tracks": len(self.owned_ids)}},
                             use_bin_type=True)

    # -- the step ---------------------------------------------------------------------
    def step(self, now_ns: int):
        """Step the engine; returns (alerts to publish, owned TrackList or None)."""
        try:
            out = self.engine.step(now_ns)
        except Exception:
            self.counts["engine_error"] += 1
            log.exception("engine step failed; continuing")
            return [], None
        if out.windows:
            try:
                renames = self.handover.reconcile([t for _, t in self.peers.fresh(now_ns, self.max_age_s)],
                                                  self.peers.owned_ids(now_ns, self.max_age_s), self.owned_ids)
            except (KeyError, ValueError, TypeError) as e:
                self.svc.rejects.reject("bad_state", f"{type(e).__name__}: {e}", "reconcile")
                renames = []
            self.counts["renamed"] += len(renames)
        trs = [t for t in self.engine.tracker.tracks if t.ranged]
        cells = self.cells.cells_of(np.array([t.x[:2] for t in trs])) if trs else []
        owned_now = {t.track_id for t, c in zip(trs, cells) if c in self.owned}
        was = self.owned_ids
        alerts = [a for a in out.alerts
                  if a.track_id in owned_now or (a.event == "lost" and a.track_id in was)]
        self.counts["alerts_suppressed"] += len(out.alerts) - len(alerts)
        self.owned_ids = owned_now
        self.counts["windows"] += out.windows
        tracks = None
        if out.tracks is not None:
            tracks = out.tracks.model_copy(update={"tracks": [t for t in out.tracks.tracks if t.track_id in owned_now]})
        return alerts, tracks

    def status(self, subscribed: int) -> dict:
        st = self.svc.refresh_status(0)
        e = self.engine
        return {"shard": self.shard_id, "live": sorted(self.live), "cells": sorted(self.owned),
                "subscribed_sensors": subscribed, "tracks": len(e.tracker.tracks), "owned_tracks": len(self.owned_ids),
                "counts": dict(self.counts), "renamed": self.handover.renamed, "imported": self.handover.imported,
                "rates": st["rates"], "detections": st["counters"].get("detections", 0),
                "rejected": st["rejected"], "fused_messages": st["fused_messages"]}
