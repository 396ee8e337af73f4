"""``uavfuse fusion``: the fusion service (the engine's Zenoh edge).

Subscribes to every rooftop's detections (``keys.all_detections``), follows sensor
liveliness (``keys.all_presence``), runs :class:`services.fusion.engine.FusionEngine`
on capture time, and publishes:

* ``uavfuse/<site>/fusion/tracks``  a :class:`TrackList` after each fused window (DROP);
* ``uavfuse/<site>/fusion/alerts``  each :class:`Alert` (DROP, so a frozen CLI cannot
  stall fusion), written to the SQLite history BEFORE it is published;
* ``uavfuse/<site>/fusion/history`` queryable; parameters ``since_ns``, ``until_ns``
  (on ``published_ns``), ``label``, ``limit``; the reply is ONE msgpack array whose
  items are encoded alerts (``bin``), in alert-id order;
* ``uavfuse/<site>/fusion/status``  queryable; JSON with uptime, counters by reason,
  sensors online/offline, late counts per sensor, clock skew, rates;
* ``uavfuse/<site>/fusion/service`` liveliness token.

Every bad input is rejected and counted (:class:`RejectCounter`), never fatal:
``bad_key``, the codec's reasons (``malformed``, ``invalid``, ``schema_version``,
``wrong_kind``, ``too_large``), ``key_mismatch`` (key and payload disagree on sensor or
rooftop), the engine's (``unknown_sensor``, ``rooftop_mismatch``, ``site_mismatch``,
``future_stamp``, ``late``) and ``processing`` (an input the engine could not use).
Stops within 2 s of SIGTERM/SIGINT; the session is closed by ``with``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections import Counter
from pathlib import Path

import msgpack

from common import exitcodes, keys
from common.bus import Bus, BusUnavailable, PresenceEvent, Received, stop_event_on_signals
from common.codec import WireError, decode, encode
from common.logs import RejectCounter, kv
from common.messages import CameraDetections, RadarDetections
from services.common_args import add_service_arguments, load_site_or_exit
from services.fusion.engine import FusionEngine, Rejected, build_engine
from services.fusion.history import AlertHistory, parse_history_parameters

log = logging.getLogger("uavfuse.fusion")
STATUS_EVERY_S = 5.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p)
    p.add_argument("--history-db", default=None, metavar="PATH",
                   help="SQLite alert history (default: the site's fusion.history_db)")


class FusionService:
    """The loop: drain inboxes, step the engine, store and publish; counters for status."""

    def __init__(self, site, engine: FusionEngine, history: AlertHistory):
        self.site = site
        self.name = site.site.name
        self.engine = engine
        self.history = history
        self.rejects = RejectCounter(log)
        self.started = time.monotonic()
        self.counts = Counter()
        self._status_json = b"{}"
        self._rate_mark = (time.monotonic(), 0, 0)
        self.rates = {"messages_per_s": 0.0, "detections_per_s": 0.0}

    # -- input ------------------------------------------------------------------------
    def on_detections(self, r: Received) -> None:
        self.counts["messages"] += 1
        try:
            sk = keys.parse_sensor_key(r.key)
        except ValueError as e:
            self.rejects.reject("bad_key", str(e), r.key)
            return
        if sk.topic != "detections" or sk.site != self.name:
            self.rejects.reject("bad_key", "not a detections key of this site", r.key)
            return
        model = CameraDetections if sk.kind == "camera" else RadarDetections
        try:
            msg = decode(r.payload, model)
        except WireError as e:
            self.rejects.reject(e.reason, str(e), r.key)
            return
        sensor_id = msg.camera_id if sk.kind == "camera" else msg.radar_id
        if sensor_id != sk.sensor_id or msg.rooftop != sk.rooftop:
            self.rejects.reject("key_mismatch", f"payload {msg.rooftop}/{sensor_id} on key {r.key}", r.key)
            return
        try:
            ok = (self.engine.admit_camera if sk.kind == "camera" else self.engine.admit_radar)(msg, r.arrival_ns)
        except Rejected as e:
            self.rejects.reject(e.reason, e.detail, r.key)
            return
        except Exception as e:  # noqa: BLE001 -- a message the engine cannot use must not stop the service
            self.rejects.reject("processing", f"{type(e).__name__}: {e}", r.key)
            return
        if not ok:
            self.rejects.reject("late", f"stamp {msg.stamp_ns} before the released window", r.key)
            return
        self.counts["accepted"] += 1
        self.counts["detections"] += len(msg.detections)

    def on_presence(self, ev: PresenceEvent) -> None:
        try:
            sk = keys.parse_sensor_key(ev.key)
        except ValueError:
            return
        if sk.topic is None and sk.site == self.name and sk.sensor_id in self.engine.suite.kind_of:
            self.engine.set_online(sk.sensor_id, ev.alive)
            log.info("sensor %s", kv(sensor=sk.sensor_id, online=ev.alive))

    # -- output -----------------------------------------------------------------------
    def step(self, alerts_pub, tracks_pub) -> None:
        try:
            out = self.engine.step(time.time_ns())
        except Exception:
            self.counts["engine_error"] += 1
            log.exception("engine step failed; continuing")
            return
        for a in out.alerts:
            a = a.model_copy(update={"published_ns": time.time_ns()})
            payload = self.history.append(a)  # durable before anyone can see it
            alerts_pub.put(payload)
            self.counts[f"alerts_{a.event}"] += 1
        if out.tracks is not None:
            tracks_pub.put(encode(out.tracks))
        self.counts["windows"] += out.windows

    # -- queries ----------------------------------------------------------------------
    def answer_history(self, _key: str, params: str) -> bytes:
        kwargs = parse_history_parameters(params)
        return msgpack.packb(self.history.query(**kwargs), use_bin_type=True)

    def answer_status(self, _key: str, _params: str) -> bytes:
        status = json.loads(self._status_json)
        status["uptime_s"] = round(time.monotonic() - self.started, 3)
        return json.dumps(status).encode()

    def refresh_status(self, inbox_dropped: int) -> dict:
        """Snapshot the counters (main thread); the queryable serves the latest one."""
        now = time.monotonic()
        t0, m0, d0 = self._rate_mark
        if now - t0 >= 1.0:
            self.rates = {"messages_per_s": round((self.counts["messages"] - m0) / (now - t0), 2),
                          "detections_per_s": round((self.counts["detections"] - d0) / (now - t0), 2)}
            self._rate_mark = (now, self.counts["messages"], self.counts["detections"])
        e = self.engine
        offline = sorted(e.offline(time.time_ns()))
        st = {
            "site": self.name, "uptime_s": round(now - self.started, 3),
            "counters": dict(self.counts), "rejected": self.rejects.as_dict(),
            "rejected_total": self.rejects.total, "inbox_dropped": inbox_dropped,
            "sensors_online": sorted(s for s in e.suite.kind_of if s not in offline and
                                     (e.presence.get(s) or s in e.last_arrival_ns)),
            "sensors_offline": offline, "late": dict(e.aligner.late), "clock_skew_s": {
                s: round(v, 4) for s, v in e.skew_s.items()}, "clock_skew_flagged": sorted(e.skewed()),
            "tracks": len(e.tracker.tracks), "confirmed": sum(t.state == "confirmed" for t in e.tracker.tracks),
            "next_alert_id": e.policy.next_alert_id, "rates": self.rates,
            "pending_in_windows": e.aligner.pending(),
        }
        self._status_json = json.dumps(st).encode()
        return st


def run(args: argparse.Namespace) -> int:
    site = load_site_or_exit(args)
    if site is None:
        return exitcodes.BAD_CONFIG
    db_path = args.history_db or site.fusion.history_db
    try:
        history = AlertHistory(db_path)
        first_alert, first_track = history.next_ids()
        engine = build_engine(site, Path(args.site).resolve().parent, first_alert_id=first_alert,
                              first_track_id=first_track)
    except (OSError, ValueError, KeyError) as err:  # tables missing or malformed, DB unusable
        log.error("cannot start %s", kv(error=err))
        return exitcodes.BAD_CONFIG
    svc = FusionService(site, engine, history)
    stop = stop_event_on_signals()
    name = site.site.name
    tick_s = min(0.02, site.fusion.time_window_s / 4)
    try:
        with Bus(site.bus) as bus:
            inbox = bus.subscribe(keys.all_detections(name))
            presence = bus.watch_presence(keys.all_presence(name))
            bus.serve(keys.fusion(name, "history"), svc.answer_history, name="history")
            bus.serve(keys.fusion(name, "status"), svc.answer_status, name="status")
            alerts_pub = bus.publisher(keys.fusion(name, "alerts"), fanout=True)
            tracks_pub = bus.publisher(keys.fusion(name, "tracks"), fanout=True)
            svc.refresh_status(0)
            if args.metrics_port:
                from services.metrics import start_metrics_endpoint

                start_metrics_endpoint(args.metrics_port, "fusion", lambda: json.loads(svc.answer_status("", "")))
            bus.declare_presence(keys.fusion(name, "service"))
            log.info("fusion up %s", kv(site=name, history=db_path, next_alert_id=first_alert, rule=site.fusion.rule,
                                        sensors=len(engine.suite.kind_of)))
            last_log = last_status = time.monotonic()
            while not stop.is_set():
                first = inbox.get(tick_s)
                batch = ([] if first is None else [first]) + inbox.drain(5000)
                for ev in presence.drain():
                    svc.on_presence(ev)
                for r in batch:
                    svc.on_detections(r)
                svc.step(alerts_pub, tracks_pub)
                now = time.monotonic()
                if now - last_status >= 0.5:
                    st = svc.refresh_status(inbox.dropped)
                    last_status = now
                    if now - last_log >= STATUS_EVERY_S:
                        last_log = now
                        log.info("status %s", kv(
                            msgs_s=st["rates"]["messages_per_s"], dets_s=st["rates"]["detections_per_s"],
                            tracks=st["tracks"], confirmed=st["confirmed"], alerts=st["next_alert_id"] - first_alert,
                            rejected=st["rejected_total"], late=sum(st["late"].values()),
                            online=len(st["sensors_online"]), offline=",".join(st["sensors_offline"]) or "-",
                            skewed=",".join(st["clock_skew_flagged"]) or "-"))
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    finally:
        history.close()
    log.info("fusion stopped %s", kv(alerts=svc.engine.policy.next_alert_id - first_alert))
    return exitcodes.OK
