"""``uavfuse city feed``: every rooftop sensor of a city, at detection level, on Zenoh.

One process stands in for all the city's camera and radar agents (see
:mod:`simulators.city_sensors` for what is synthetic): each rooftop's sensors publish on
that rooftop's district router (one Zenoh session per district), at the sensor's own rate
(``fps``, ``dwell_rate_hz``; random phase), stamped with the wall clock at capture, with
the agents' liveliness tokens. Targets are a pure function of ``--seed`` and ``--t0-ns``
(the scenario clock's zero), so the evaluator recomputes the truth; this process never
writes it. ``--summary`` writes what was published (JSON) at the end.
"""

from __future__ import annotations

import argparse
import json
import logging
import time

import numpy as np

from common import exitcodes, keys
from common.bus import Bus, BusUnavailable, stop_event_on_signals
from common.codec import encode
from common.logs import kv, setup_logging
from services.city.startup import city_or_none
from simulators.city_sensors import CityTargets, DetectionSensors, SensorNoise

log = logging.getLogger("uavfuse.city.feed")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--city", required=True)
    p.add_argument("--targets", type=int, default=50)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--targets-file", default=None, help="JSON {p0_enu_m: [[x,y,z]...], v_enu_mps: [...], labels: [...]} "
                   "instead of --targets random ones")
    p.add_argument("--t0-ns", type=int, default=None, help="scenario time zero, ns since the epoch (default: now)")
    p.add_argument("--duration", type=float, default=30.0, help="seconds to publish")
    p.add_argument("--summary", default=None, help="write the published counts here (JSON)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])


def city_targets(city, n: int, seed: int, targets_file: str | None = None) -> CityTargets:
    """The scenario's targets (the same for the feed and the evaluator)."""
    g = city.config.cells
    lo = np.asarray(g.origin_enu_m, float) + 20.0
    hi = lo - 40.0 + g.size_m * np.array([g.cols, g.rows])
    if targets_file:
        with open(targets_file) as f:
            d = json.load(f)
        return CityTargets.fixed(d["p0_enu_m"], d["v_enu_mps"], d["labels"], lo, hi)
    return CityTargets(np.random.default_rng(seed), n, lo, hi)


def run(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    city = city_or_none(args.city, log)
    if city is None:
        return exitcodes.BAD_CONFIG
    site, name = city.site, city.name
    targets = city_targets(city, args.targets, args.seed, args.targets_file)
    sensors = DetectionSensors(site, np.random.default_rng(args.seed + 1),
                               SensorNoise(camera_max_range_m=city.config.city.camera_range_m))
    t0_ns = args.t0_ns or time.time_ns()
    rng = np.random.default_rng(args.seed + 2)
    plan = [(c.id, c.rooftop, "camera", 1.0 / c.fps) for c in site.cameras] + \
           [(r.id, r.rooftop, "radar", 1.0 / r.dwell_rate_hz) for r in site.radars]
    stop = stop_event_on_signals()
    buses: dict[str, Bus] = {}
    counts = {"messages": 0, "detections": 0, "late_ticks": 0}
    try:
        for d in city.config.districts:
            buses[d.id] = Bus(site.bus.model_copy(update={"connect": [d.router], "mode": "client"})).open()
        pubs, due = {}, {}
        start = time.monotonic()
        for sid, roof, kind, period in plan:
            bus = buses[city.district_of_rooftop[roof]]
            pubs[sid] = bus.publisher(keys.detections(name, roof, kind, sid))
            bus.declare_presence(keys.presence(name, roof, kind, sid))
            due[sid] = start + float(rng.uniform(0, period))
        seq = dict.fromkeys(pubs, 0)
        log.info("feed up %s", kv(city=name, sensors=len(plan), targets=len(targets.labels), districts=len(buses)))
        end = start + args.duration
        while not stop.is_set() and time.monotonic() < end:
            now = time.monotonic()
            stamp_ns = time.time_ns()
            t_s = (stamp_ns - t0_ns) * 1e-9
            P, V = targets.positions(t_s), targets.velocities(t_s)
            for sid, roof, kind, period in plan:
                if due[sid] > now:
                    continue
                if now - due[sid] > period:
                    counts["late_ticks"] += 1
                    due[sid] = now
                due[sid] += period
                msg = (sensors.camera(sid, stamp_ns, seq[sid], P, targets.labels) if kind == "camera"
                       else sensors.radar(sid, stamp_ns, seq[sid], P, V, targets.labels))
                seq[sid] += 1
                pubs[sid].put(encode(msg))
                counts["messages"] += 1
                counts["detections"] += len(msg.detections)
            time.sleep(max(0.0, min(due.values()) - time.monotonic()))
        counts["seconds"] = round(time.monotonic() - start, 3)
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    finally:
        for b in buses.values():
            b.close()
    log.info("feed stopped %s", kv(**counts))
    if args.summary:
        with open(args.summary, "w") as f:
            json.dump(counts, f)
    return exitcodes.OK
