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
* ``uavfuse/<site>/fusion/track_history`` queryable: the stored track lists (one per
  ``fusion.track_history_period_s``, kept ``track_history_keep_h``; :mod:`services.fusion.track_history`);
  parameters ``since_ns``, ``until_ns``, ``step_ns`` (the first list of each step), ``limit``;
  ONE msgpack array of encoded :class:`TrackList` s (``bin``), in time order (empty where none
  are kept), thinned to at most 32 MiB;
* ``uavfuse/<site>/fusion/status``  queryable; JSON with uptime, counters by reason,
  sensors online/offline/stale (``sensors_stale``: token up, nothing sent for
  ``fusion.stale_after_periods`` of the sensor's period; not in ``sensors_online``), late / ``over_rate`` / ``seq_gaps`` counts per sensor, clock
  skew, rates, each sensor's learned arrival delay (``arrival_delay_p99_s``) and the windows
  closed without waiting for it (``closed_early``);
* ``uavfuse/<site>/fusion/service`` liveliness token;
* ``uavfuse/<site>/fusion/ack`` subscribed: operators' ``AlertAck`` puts
  (:class:`services.fusion.acks.AckDesk`: stored in the history, an ``ack`` alert published;
  refused ones counted ``ack_<result>``), and ``uavfuse/<site>/fusion/acks`` queryable (JSON:
  a request's result, an alert's acknowledgement, ``unacked=1`` for the open critical ones).

Every bad input is rejected and counted (:class:`RejectCounter`), never fatal:
``bad_key``, the codec's reasons (``malformed``, ``invalid``, ``schema_version``,
``wrong_kind``, ``too_large``), ``key_mismatch`` (key and payload disagree on sensor or
rooftop), the engine's (``unknown_sensor``, ``rooftop_mismatch``, ``site_mismatch``,
``future_stamp``, ``late``, ``clock_ahead``, ``duplicate``: the same sensor, ``seq`` and
``stamp_ns`` again; per sensor in the status's ``duplicates``) and ``processing`` (an input the engine could not use).
Stops within 2 s of SIGTERM/SIGINT; the session is closed by ``with``. Garbage collection
is paced (:class:`services.fusion.gc_policy.GcPacer`): start-up objects frozen, full
collections only between steps; its books are the status's ``gc``.

Input path: detections arrive in a lossless Zenoh FIFO (:meth:`Bus.subscribe_stream`; no
Python callback per sample) drained in bulk by the service thread, decoded by
:func:`common.codec.decode_fast` and booked by the engine (which converts only the
messages it fuses, per window). The books, all in the status: ``counters.messages``
(received) = ``rejected_total`` (by reason, ``late`` included) + ``counters.accepted``
(booked); booked = ``fused_messages`` + ``over_rate_total`` + ``pending_in_windows``
(``engine_rejected.processing``: fused messages the engine could not convert).
"""

from __future__ import annotations

import argparse
import json
import logging
import sqlite3
import time
from collections import Counter
from pathlib import Path

import msgpack

from common import exitcodes, keys
from common.bus import Bus, BusUnavailable, PresenceEvent, stop_event_on_signals
from common.codec import WireError, encode, fast_decoder
from common.logs import RejectCounter, kv
from common.messages import CameraDetections, RadarDetections
from common.sd_notify import Notifier
from services.common_args import add_service_arguments, check_identity, load_site_or_exit
from services.fusion.acks import AckDesk
from services.fusion.engine import FusionEngine, Rejected, build_engine
from services.fusion.gc_policy import GcPacer
from services.fusion.history import AlertHistory, parse_history_parameters
from services.fusion.track_history import TrackHistory, parse_track_history_parameters
from services.ops.acl import FUSION_CN
from services.ops.metrics import LatencyHistogram

log = logging.getLogger("uavfuse.fusion")
STATUS_EVERY_S = 5.0
INGEST_CAPACITY = 4096   # samples the receive FIFO holds before Zenoh waits for the service (~0.1 s at full ingest)
INGEST_BATCH = 4096      # samples handled between engine steps at most
KEY_CACHE = 4096         # parsed keys remembered (a flood of distinct bad keys only clears it)
LATENCY_BUCKETS_MS = (25, 50, 100, 150, 250, 500, 1000, 2500)  # capture -> alert published (status, Prometheus)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p)
    p.add_argument("--history-db", default=None, metavar="PATH",
                   help="SQLite alert history (default: the site's fusion.history_db)")


class FusionService:
    """The loop: drain inboxes, step the engine, store and publish; counters for status."""

    def __init__(self, site, engine: FusionEngine, history: AlertHistory, track_history: TrackHistory | None = None):
        self.site = site
        self.track_history = track_history
        self.name = site.site.name
        self.engine = engine
        self.history = history
        self.rejects = RejectCounter(log)
        self.started = time.monotonic()
        self.counts = Counter()
        self._status_json = b"{}"
        self._rate_mark = (time.monotonic(), 0, 0, 0, 0)
        self.rates = {"messages_per_s": 0.0, "detections_per_s": 0.0, "accepted_per_s": 0.0, "fused_per_s": 0.0}
        self._keys: dict[str, tuple] = {}
        self._stale: set[str] = set()
        self.latency = LatencyHistogram(LATENCY_BUCKETS_MS)
        self.acks = AckDesk(self.name, history, engine)
        self.gc = GcPacer()  # settled by run() once everything is loaded

    # -- input ------------------------------------------------------------------------
    def _route(self, key: str) -> tuple:
        """``(kind, sensor_id, rooftop, decode, admit)`` for a detections key, or ``(None, why)``."""
        try:
            sk = keys.parse_sensor_key(key)
        except ValueError as e:
            route: tuple = (None, str(e))
        else:
            if sk.topic != "detections" or sk.site != self.name:
                route = (None, "not a detections key of this site")
            elif sk.kind == "camera":
                route = ("camera", sk.sensor_id, sk.rooftop, fast_decoder(CameraDetections), self.engine.admit_camera)
            else:
                route = ("radar", sk.sensor_id, sk.rooftop, fast_decoder(RadarDetections), self.engine.admit_radar)
        if len(self._keys) >= KEY_CACHE:
            self._keys.clear()
        self._keys[key] = route
        return route

    def on_detections(self, key: str, payload: bytes, arrival_ns: int) -> None:
        """One received sample: route by key, decode, check against the key, book in the engine."""
        self.ingest([(key, payload, arrival_ns)])

    def ingest(self, batch: list[tuple[str, bytes, int]]) -> None:
        """Samples from :meth:`SampleStream.drain`, in order: for each, route by key, decode,
        check against the key, book in the engine (one loop: the service's hot path)."""
        routes, route_of, reject = self._keys, self._route, self.rejects.reject
        accepted = detections = 0
        for key, payload, arrival_ns in batch:
            route = routes.get(key) or route_of(key)
            kind = route[0]
            if kind is None:
                reject("bad_key", route[1], key)
                continue
            _, sensor_key, rooftop, decode_view, admit = route
            try:
                msg = decode_view(payload)
            except WireError as e:
                reject(e.reason, str(e), key)
                continue
            sensor_id = msg.camera_id if kind == "camera" else msg.radar_id
            if sensor_id != sensor_key or msg.rooftop != rooftop:
                reject("key_mismatch", f"payload {msg.rooftop}/{sensor_id} on key {key}", key)
                continue
            try:
                ok = admit(msg, arrival_ns)
            except Rejected as e:
                reject(e.reason, e.detail, key)
                continue
            except Exception as e:  # noqa: BLE001 -- a message the engine cannot use must not stop the service
                reject("processing", f"{type(e).__name__}: {e}", key)
                continue
            if not ok:
                reject("late", f"stamp {msg.stamp_ns} before the released window", key)
                continue
            accepted += 1
            detections += len(msg.detections)
        c = self.counts
        c["messages"] += len(batch)
        c["accepted"] += accepted
        c["detections"] += detections

    def on_presence(self, ev: PresenceEvent) -> None:
        try:
            sk = keys.parse_sensor_key(ev.key)
        except ValueError:
            return
        if sk.topic is None and sk.site == self.name and sk.sensor_id in self.engine.suite.kind_of:
            self.engine.set_online(sk.sensor_id, ev.alive, time.time_ns())
            log.info("sensor %s", kv(sensor=sk.sensor_id, online=ev.alive))

    def on_acks(self, payloads: list[bytes], alerts_pub) -> None:
        """Operators' acknowledgements: store, publish the ``ack`` alert; bad ones counted, never fatal."""
        for payload in payloads:
            try:
                msg, result = self.acks.on_ack(payload, time.time_ns())
            except WireError as e:
                self.rejects.reject(e.reason, str(e), "ack")
                continue
            except Exception as e:  # noqa: BLE001 -- an ack the service cannot use must not stop it
                self.rejects.reject("processing", f"{type(e).__name__}: {e}", "ack")
                continue
            self.counts[f"ack_{result['result']}"] += 1
            if msg is not None:
                alerts_pub.put(self.history.append(msg))
                self.counts["alerts_ack"] += 1
                log.info("alert acknowledged %s", kv(alert=result["alert_id"], by=result.get("by"),
                                                      ack_alert=msg.alert_id))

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
            self.book_latency((a.published_ns - a.stamp_ns) / 1e6)
        if out.tracks is not None:
            payload = encode(out.tracks)
            tracks_pub.put(payload)
            if self.track_history is not None:
                try:
                    self.counts["track_lists_stored"] += self.track_history.offer(out.tracks.stamp_ns,
                                                                                   len(out.tracks.tracks), payload)
                except sqlite3.Error as e:  # a full disk or a locked file costs the replay, not the service
                    self.rejects.reject("track_history", f"{type(e).__name__}: {e}", "track_history")
        self.counts["windows"] += out.windows

    def book_latency(self, ms: float) -> None:
        """One alert's capture -> publish latency into the histogram."""
        self.latency.book(ms)

    def latency_histogram(self) -> dict:
        """``alert_latency_ms`` of the status: cumulative counts per upper bound (ms), sum, count."""
        return self.latency.as_status()

    # -- queries ----------------------------------------------------------------------
    def answer_history(self, _key: str, params: str) -> bytes:
        kwargs = parse_history_parameters(params)
        return msgpack.packb(self.history.query(**kwargs), use_bin_type=True)

    def answer_track_history(self, _key: str, params: str) -> bytes:
        kwargs = parse_track_history_parameters(params)
        if self.track_history is None:  # fusion.track_history_period_s = 0: none kept, an empty answer
            return msgpack.packb([], use_bin_type=True)
        return msgpack.packb([p for _, p in self.track_history.query(**kwargs)], use_bin_type=True)

    def answer_status(self, _key: str, _params: str) -> bytes:
        status = json.loads(self._status_json)
        status["uptime_s"] = round(time.monotonic() - self.started, 3)
        return json.dumps(status).encode()

    def refresh_status(self, inbox_dropped: int) -> dict:
        """Snapshot the counters (main thread); the queryable serves the latest one."""
        now = time.monotonic()
        e = self.engine
        fused = sum(e.aligner.released.values())
        t0, m0, d0, a0, f0 = self._rate_mark
        c = self.counts
        if now - t0 >= 1.0:
            dt = now - t0
            self.rates = {"messages_per_s": round((c["messages"] - m0) / dt, 2),
                          "detections_per_s": round((c["detections"] - d0) / dt, 2),
                          "accepted_per_s": round((c["accepted"] - a0) / dt, 2),
                          "fused_per_s": round((fused - f0) / dt, 2)}
            self._rate_mark = (now, c["messages"], c["detections"], c["accepted"], fused)
        now_ns = time.time_ns()
        offline = sorted(e.offline(now_ns))
        stale = e.stale(now_ns)
        for s in sorted(stale ^ self._stale):  # one line per change, not per refresh
            if s in stale:
                log.warning("sensor stale %s", kv(sensor=s, silent_s=round((now_ns - max(
                    e.last_arrival_ns.get(s, 0), e.online_since_ns.get(s, 0))) * 1e-9, 2),
                    stale_after_s=round(e.stale_after_ns[s] * 1e-9, 2), token="up"))
            else:
                log.info("sensor fresh %s", kv(sensor=s))
        self._stale = stale
        st = {
            "site": self.name, "uptime_s": round(now - self.started, 3),
            "counters": dict(self.counts), "rejected": self.rejects.as_dict(),
            "rejected_total": self.rejects.total, "inbox_dropped": inbox_dropped,
            "sensors_online": sorted(s for s in e.suite.kind_of if s not in offline and s not in stale and
                                     (e.presence.get(s) or s in e.last_arrival_ns)),
            "sensors_offline": offline, "sensors_stale": sorted(stale),
            "stale_after_s": {s: round(v * 1e-9, 3) for s, v in e.stale_after_ns.items()}, "late": dict(e.aligner.late), "clock_skew_s": {
                s: round(v, 4) for s, v in e.skew_s.items()}, "clock_skew_flagged": sorted(e.skewed()),
            "tracks": len(e.tracker.tracks), "confirmed": sum(t.state == "confirmed" for t in e.tracker.tracks),
            "next_alert_id": e.policy.next_alert_id, "rates": self.rates,
            "pending_in_windows": e.aligner.pending(), "fused_messages": fused,
            "over_rate": dict(e.aligner.over_rate), "over_rate_total": sum(e.aligner.over_rate.values()),
            "max_per_window": e.aligner.max_per_window, "seq_gaps": dict(e.seq_gaps),
            "arrival_delay_p99_s": {s: round(v * 1e-9, 4) for s, v in e.aligner.delays.quantiles_ns().items()},
            "closed_early": dict(e.aligner.closed_early),
            "duplicates": dict(e.replays.duplicates), "alert_latency_ms": self.latency_histogram(),
            "engine_rejected": dict(e.rejected), "gc": self.gc.as_status(),
        }
        self._status_json = json.dumps(st).encode()
        return st


def run(args: argparse.Namespace) -> int:
    site = load_site_or_exit(args)
    if site is None or not check_identity(site, FUSION_CN):
        return exitcodes.BAD_CONFIG
    db_path = args.history_db or site.fusion.history_db
    try:
        history = AlertHistory(db_path)
        first_alert, first_track = history.next_ids()
        f = site.fusion
        track_history = (TrackHistory(db_path, f.track_history_period_s, f.track_history_keep_h * 3600.0)
                         if f.track_history_period_s > 0 else None)
        engine = build_engine(site, Path(args.site).resolve().parent, first_alert_id=first_alert,
                              first_track_id=first_track)
    except (OSError, ValueError, KeyError, sqlite3.Error) as err:  # tables missing or malformed, DB unusable
        log.error("cannot start %s", kv(error=err))
        return exitcodes.BAD_CONFIG
    svc = FusionService(site, engine, history, track_history)
    stop = stop_event_on_signals()
    name = site.site.name
    tick_s = min(0.02, site.fusion.time_window_s / 4)
    try:
        with Bus(site.bus) as bus:
            stream = bus.subscribe_stream(keys.all_detections(name), INGEST_CAPACITY)  # lossless: nothing dropped
            presence = bus.watch_presence(keys.all_presence(name))
            bus.serve(keys.fusion(name, "history"), svc.answer_history, name="history")
            bus.serve(keys.fusion(name, "track_history"), svc.answer_track_history, name="track_history")
            svc.refresh_status(0)  # the first snapshot before the queryable answers (it served "{}" until then)
            bus.serve(keys.fusion(name, "status"), svc.answer_status, name="status")
            bus.serve(keys.fusion(name, "acks"), lambda _k, params: svc.acks.answer(params), name="acks")
            ack_inbox = bus.subscribe(keys.fusion(name, "ack"), capacity=1024)
            alerts_pub = bus.publisher(keys.fusion(name, "alerts"), fanout=True)
            tracks_pub = bus.publisher(keys.fusion(name, "tracks"), fanout=True)
            if args.metrics_port:
                from services.ops.metrics import start_metrics_endpoint

                start_metrics_endpoint(args.metrics_port, "fusion", lambda: json.loads(svc.answer_status("", "")))
            bus.declare_presence(keys.fusion(name, "service"))
            log.info("fusion up %s", kv(site=name, history=db_path, next_alert_id=first_alert, rule=site.fusion.rule,
                                        sensors=len(engine.suite.kind_of)))
            svc.gc.settle()  # start-up objects out of the collector: no 50 ms full collection inside a step
            systemd = Notifier()  # Type=notify / WatchdogSec in the unit; nothing outside systemd
            systemd.ready(f"fusion up site={name}")
            last_log = last_status = time.monotonic()
            while not stop.is_set():
                systemd.ping()  # a hung loop stops pinging: systemd restarts the service
                batch = stream.drain_wait(tick_s, INGEST_BATCH)
                for ev in presence.drain():
                    svc.on_presence(ev)
                svc.ingest(batch)
                if len(ack_inbox):
                    svc.on_acks([r.payload for r in ack_inbox.drain()], alerts_pub)
                svc.step(alerts_pub, tracks_pub)
                svc.gc.idle()  # a due full collection runs here, between steps
                now = time.monotonic()
                if now - last_status >= 0.5:
                    st = svc.refresh_status(0)  # the FIFO pushes back, it never drops
                    last_status = now
                    if now - last_log >= STATUS_EVERY_S:
                        last_log = now
                        log.info("status %s", kv(
                            msgs_s=st["rates"]["messages_per_s"], dets_s=st["rates"]["detections_per_s"],
                            tracks=st["tracks"], confirmed=st["confirmed"], alerts=st["next_alert_id"] - first_alert,
                            rejected=st["rejected_total"], late=sum(st["late"].values()),
                            online=len(st["sensors_online"]), offline=",".join(st["sensors_offline"]) or "-",
                            stale=",".join(st["sensors_stale"]) or "-",
                            skewed=",".join(st["clock_skew_flagged"]) or "-"))
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    finally:
        history.close()
        if track_history is not None:
            track_history.close()
    log.info("fusion stopped %s", kv(alerts=svc.engine.policy.next_alert_id - first_alert))
    return exitcodes.OK
