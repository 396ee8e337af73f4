"""In-process replay of a city's detection stream through the single-site engine or the shards.

No Zenoh: the same encoded messages go through :meth:`FusionService.ingest` (the site
service's hot path) of either one full-site service or each shard's (only the messages of
the sensors the shard subscribes to), on a simulated clock; the shards exchange their state
messages every ``1 / state_rate_hz`` as they would over the bus, and their owned track
lists are merged as the city picture merges them. CPU time is measured per service
(``time.process_time`` around its own work), so per-shard costs add up to what N processes
on N cores would each spend.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from common import keys
from common.codec import encode
from common.messages import TrackList
from services.city.cells import CellMap
from services.city.city_ids import CityIds
from services.city.merge import merge_tracks
from services.city.ownership import assignment, home_shards
from services.city.shard_core import CITY_TRACKER_PARAMS, ShardCore
from services.fusion.engine import build_engine
from services.fusion.history import AlertHistory
from services.fusion.service import FusionService
from simulators.city_sensors import DetectionSensors, SensorNoise

T0_NS = 1_800_000_000 * 10**9
TRANSPORT_NS = 5_000_000     # arrival = capture + 5 ms
STEP_S = 0.05


def make_stream(city, targets, duration_s: float, seed: int) -> list[tuple[float, str, bytes, int]]:
    """(t_s, key, payload, detections) of every sensor message, in capture order."""
    site = city.site
    sensors = DetectionSensors(site, np.random.default_rng(seed), SensorNoise(camera_max_range_m=city.config.city.camera_range_m))
    plan = [(c.id, c.rooftop, "camera", 1.0 / c.fps) for c in site.cameras] + \
           [(r.id, r.rooftop, "radar", 1.0 / r.dwell_rate_hz) for r in site.radars]
    phase = np.random.default_rng(seed + 1).uniform(0, 1, len(plan))
    items = []
    for k, (sid, roof, kind, period) in enumerate(plan):
        t, seq = phase[k] * period, 0
        while t < duration_s:
            items.append((t, sid, roof, kind, seq))
            t, seq = t + period, seq + 1
    items.sort()
    out = []
    for t, sid, roof, kind, seq in items:
        P, V = targets.positions(t), targets.velocities(t)
        stamp = T0_NS + int(t * 1e9)
        m = sensors.camera(sid, stamp, seq, P, targets.labels) if kind == "camera" else \
            sensors.radar(sid, stamp, seq, P, V, targets.labels)
        out.append((t, keys.detections(site.site.name, roof, kind, sid), encode(m), len(m.detections)))
    return out


@dataclass
class ReplayResult:
    lists: list = field(default_factory=list)        # (t_s, TrackList) of the (merged) picture
    alerts: list = field(default_factory=list)
    cpu_s: dict = field(default_factory=dict)         # service -> CPU seconds
    detections: dict = field(default_factory=dict)    # service -> detections ingested
    renamed: int = 0


def _arrivals(stream, i: int, until_s: float) -> tuple[list, int]:
    """The stream's samples from index ``i`` captured by ``until_s``, as (key, payload, arrival_ns); next index."""
    batch = []
    while i < len(stream) and stream[i][0] <= until_s:
        t, key, payload, _ = stream[i]
        batch.append((key, payload, T0_NS + int(t * 1e9) + TRANSPORT_NS))
        i += 1
    return batch, i


def _ingest_step(svc: FusionService, engine, msgs, now_ns):
    if msgs:
        svc.ingest(msgs)
    return engine.step(now_ns)


def replay_single(city, stream, duration_s: float) -> ReplayResult:
    """The single-site service over every sensor (the peer)."""
    eng = build_engine(city.site, city.site_path.parent, params=CITY_TRACKER_PARAMS)
    svc = FusionService(city.site, eng, AlertHistory(":memory:"))
    res, i, cpu = ReplayResult(), 0, 0.0
    for step_t in np.arange(0.0, duration_s, STEP_S):
        batch, i = _arrivals(stream, i, step_t)
        c0 = time.process_time()
        out = _ingest_step(svc, eng, batch, T0_NS + int(step_t * 1e9))
        cpu += time.process_time() - c0
        res.alerts += out.alerts
        if out.tracks is not None:
            res.lists.append((step_t, out.tracks))
    res.cpu_s["single"], res.detections["single"] = cpu, svc.counts["detections"]
    return res


def replay_shards(city, stream, duration_s: float, shard_ids: list[str]) -> ReplayResult:
    """The shards, each fed its subscribed sensors, exchanging states; the merged picture."""
    cores = {s: ShardCore(city, s, now_s=0) for s in shard_ids}
    for c in cores.values():
        c.set_live(set(shard_ids), T0_NS)
    wanted = {s: set(c.wanted_keys().values()) for s, c in cores.items()}
    cm = CellMap(city.config.cells)
    owners = assignment(city.config.cells.ids(), shard_ids, home_shards(city))
    res, i = ReplayResult(), 0
    cpu = dict.fromkeys(shard_ids, 0.0)
    owned_lists: dict[str, list] = {s: [] for s in shard_ids}
    period_s, next_state = 1.0 / city.config.city.state_rate_hz, 0.0
    ids, members = CityIds(), {}
    for step_t in np.arange(0.0, duration_s, STEP_S):
        batch, i = _arrivals(stream, i, step_t)
        now_ns = T0_NS + int(step_t * 1e9)
        fresh = False
        for s, core in cores.items():
            c0 = time.process_time()
            mine = [b for b in batch if b[0] in wanted[s]]
            if mine:
                core.svc.ingest(mine)
            alerts, tracks = core.step(now_ns)
            cpu[s] += time.process_time() - c0
            res.alerts += alerts
            if tracks is not None:
                owned_lists[s] = list(tracks.tracks)
                fresh = True
        if step_t >= next_state:
            next_state = step_t + period_s
            for s, core in cores.items():
                c0 = time.process_time()
                msg = core.state_message(now_ns)
                cpu[s] += time.process_time() - c0
                for o, other in cores.items():
                    if o != s:
                        c0 = time.process_time()
                        other.on_state(msg, now_ns)
                        cpu[o] += time.process_time() - c0
        if fresh:
            merged, _ = merge_tracks(owned_lists, lambda p: owners.get(cm.cell_of(p[:2])),
                                     city.config.city.handover_gate_chi2, city.config.city.handover_floor_m, members)
            merged = ids.apply(merged, members, now_ns)
            res.lists.append((step_t, TrackList(site=city.name, stamp_ns=now_ns, tracks=merged)))
    res.cpu_s = cpu
    res.detections = {s: c.svc.counts["detections"] for s, c in cores.items()}
    res.renamed = sum(c.handover.renamed for c in cores.values())
    return res
