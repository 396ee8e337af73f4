"""``uavfuse sapient out``: the site as a SAPIENT v2.0 node towards a Decision Making Module (DMM).

Subscribes to fusion's ``TrackList`` and ``Alert`` keys and speaks to one DMM over TCP
(:class:`services.interop.sapient_link.SapientLink`: Registration -> RegistrationAck, then
reports; reconnection with backoff). Sends:

* a ``DetectionReport`` per confirmed 3D track in every TrackList (and one with
  ``state = "lost"`` when it is lost), object ULID stable for the track's life
  (:mod:`services.interop.sapient_out_msgs`);
* a ``StatusReport`` every ``--status-period`` (OK / WARNING / ERROR from fusion's status,
  :mod:`services.interop.health`; coverage: each sensor's sector);
* an ``Alert`` per zone event (``--alert-events``; severity -> alert type and priority);
  an ``AlertAck`` from the DMM is counted and, when accepted, forwarded to fusion as an
  ``AlertAck`` (``by = "SAPIENT DMM"``; in secure mode only the operator identity may put
  there, so give this bridge that identity or the router drops it);
* a ``TaskAck`` per ``Task`` (:mod:`services.interop.sapient_tasks`), the accepted look_at
  cues published on ``uavfuse/<site>/interop/sapient-out/cue``; region tasks become the
  bridge's zones while they run (:mod:`services.interop.sapient_regions`: an ``Alert`` on entry
  and exit of an area of interest; tracks in an ignore region, or outside a boundary, withheld).

Nothing here can slow fusion: fusion publishes with DROP congestion control, this process
drains Zenoh into its own loop, and the link's queue drops the oldest frames when the DMM
is slow or away (``dropped``). A bridge that falls behind (a starved CPU) reports only the
newest waiting TrackList, which holds every track (``tracklists_superseded`` counts the
skipped ones): the DMM sees the present late, never the past later and later. Lost tracks
are taken from each TrackList it reads, so a skipped one can delay a ``lost`` report. Status queryable ``uavfuse/<site>/interop/sapient-out/status``;
``--metrics-port``; stops within 2 s of SIGTERM (a ``SYSTEM_GOODBYE`` StatusReport first).
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import os
import threading
import time
from collections import Counter, OrderedDict

from common import exitcodes, keys
from common.bus import Bus, BusUnavailable, stop_event_on_signals
from common.codec import WireError, decode, encode, fast_decoder
from common.logs import RejectCounter, kv
from common.messages import SCHEMA_VERSION, ZONE_EVENTS, Alert, AlertAck, TrackList
from common.version import package_version
from services.common_args import add_service_arguments, exit_now, load_site_or_exit
from services.interop import sapient_out_msgs as build
from services.interop.framing import encode_frame
from services.interop.health import HealthPoller
from services.interop.ids import ObjectIds, new_ulid, node_uuid
from services.interop.sapient_link import SapientLink
from services.interop.sapient_pb.bsi_flex_335_v2_0.task_pb2 import Task
from services.interop.sapient_regions import RegionBook
from services.interop.sapient_tasks import decide

log = logging.getLogger("uavfuse.sapient.out")
CHUNK = 200  # reports built between hand-offs to the link: one hand-off per 200 (at 25 the link thread writing
# while the rest were built took the GIL back and forth: p99 20.85 ms for 200 tracks at 10 Hz against 18.2 ms)


def parse_endpoint(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"want HOST:PORT, got {text!r}")
    return host, int(port)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p)
    p.add_argument("--dmm", default=os.environ.get("UAVFUSE_SAPIENT_DMM"), metavar="HOST:PORT",
                   help="the DMM's SAPIENT TCP endpoint (env UAVFUSE_SAPIENT_DMM)")
    p.add_argument("--node-id", default=None, help="this node's UUID (default: derived from the site name)")
    p.add_argument("--status-period", type=float, default=5.0, metavar="S", help="StatusReport period, s (default 5)")
    p.add_argument("--alert-events", default=",".join([*ZONE_EVENTS, "escalate"]), metavar="E,E",
                   help="uavfuse alert events sent as SAPIENT Alerts (default: zone events and escalate)")
    p.add_argument("--queue", type=int, default=8192, help="frames queued for the DMM before the oldest drop")
    p.add_argument("--camera-range", type=float, default=400.0, metavar="M", help="cameras' coverage radius, m")


class SapientOut:
    """The bridge's state: object ids, alert ids, counters; turns bus messages into frames."""

    def __init__(self, site, node_id: str, alert_events: set[str]):
        self.site, self.node_id, self.alert_events = site, node_id, alert_events
        self.objects = ObjectIds()
        self.alert_ulids: OrderedDict[str, int] = OrderedDict()  # SAPIENT alert ULID -> uavfuse alert_id
        self.templates: dict = {}  # track id -> its last report (services.interop.sapient_out_msgs)
        self.live: dict = {}  # track id -> its newest confirmed FusedTrack view (for its 'lost' report)
        self.tasks: set[str] = set()
        self.counts = Counter()
        self._decode_tracks = fast_decoder(TrackList, 16 << 20)
        self.rejects = RejectCounter(log)
        self.last_active_task: str | None = None
        self.regions = RegionBook()  # region tasks: zones of the bridge while the task runs
        self._regions_lock = threading.Lock()  # tasks arrive on the link's thread, tracks on the bus's

    def on_tracks(self, payload: bytes, send) -> None:
        try:
            tl = self._decode_tracks(payload)  # msgspec view: ~4x pydantic's speed, same checks
        except WireError as e:
            self.rejects.reject(e.reason, str(e), "tracks")
            return
        now = time.time_ns()
        confirmed = [t for t in tl.tracks if t.state == "confirmed" and t.p_enu_m is not None]
        lla, err, has_err = build.locate(confirmed, self.site.site.origin)
        if self.regions.regions:
            confirmed, lla, err = self._regions(confirmed, lla, err, now, send)
        listed = {t.track_id for t in tl.tracks}
        gone = [t for t in tl.tracks if t.state == "lost" and t.track_id in self.live]
        gone += [t for tid, t in self.live.items() if tid not in listed]  # its 'lost' list was skipped or dropped
        for i in range(0, len(confirmed), CHUNK):
            msgs = build.detection_reports(confirmed[i:i + CHUNK], self.site, self.node_id, now, self.objects,
                                           templates=self.templates,
                                           geo=(lla[i:i + CHUNK], err[i:i + CHUNK], has_err))
            send([encode_frame(m) for m in msgs])
            self.counts["detection_reports"] += len(msgs)
        if gone:
            msgs = build.detection_reports(gone, self.site, self.node_id, now, self.objects, lost=True)
            send([encode_frame(m) for m in msgs])
            self.counts["lost_reports"] += len(msgs)
        if gone and self.regions.regions:
            with self._regions_lock:
                self.regions.forget(t.track_id for t in gone)
        for t in gone:
            self.objects.forget(t.track_id)
            self.templates.pop(t.track_id, None)
        for t in gone:
            self.live.pop(t.track_id, None)
        self.live.update((t.track_id, t) for t in confirmed)
        self.counts["track_lists"] += 1

    def _regions(self, confirmed, lla, err, now_ns: int, send):
        """Region tasks on this update: their Alerts sent, the tracks they withhold left out."""
        with self._regions_lock:
            events, hidden = self.regions.evaluate(confirmed, now_ns)
        if events:
            msgs = []
            for ev in events:
                t = confirmed[ev.index]
                scores = t.belief or t.class_scores
                text = f"{ev.event} {t.label} track {t.track_id} in task region {ev.region.name} (task {ev.region.task_id})"
                msgs.append(build.region_alert(self.node_id, now_ns, new_ulid(), text, lla[ev.index],
                                               max(scores.values(), default=0.0), self.objects.known(t.track_id),
                                               t.stamp_ns))
            send([encode_frame(m) for m in msgs])
            self.counts["region_alerts"] += len(msgs)
        if not hidden:
            return confirmed, lla, err
        keep = [i for i in range(len(confirmed)) if i not in hidden]
        self.counts["withheld_by_region"] += len(hidden)
        return [confirmed[i] for i in keep], [lla[i] for i in keep], [err[i] for i in keep]

    def on_alert(self, payload: bytes, send) -> None:
        try:
            a = decode(payload, Alert)
        except WireError as e:
            self.rejects.reject(e.reason, str(e), "alerts")
            return
        if a.event not in self.alert_events:
            return
        ulid = new_ulid()
        self.alert_ulids[ulid] = a.alert_id
        while len(self.alert_ulids) > 4096:
            self.alert_ulids.popitem(last=False)
        send([encode_frame(build.alert(a, self.node_id, time.time_ns(), ulid, self.objects.known(a.track_id)))])
        self.counts["alerts"] += 1

    def on_dmm(self, msg, link: SapientLink, bus) -> None:
        """A message from the DMM (worker thread): tasks, alert acks, errors."""
        kind = msg.WhichOneof("content")
        self.counts[f"dmm_{kind}"] += 1
        now = time.time_ns()
        if kind == "task":
            t = msg.task
            region_task = len(t.region) > 0 or (t.control in (Task.CONTROL_STOP, Task.CONTROL_PAUSE)
                                                and self.regions.has(t.task_id))
            with self._regions_lock:
                d = (self.regions.decide(t, self.site.site.origin) if region_task
                     else decide(t, self.site.site.origin, now, self.tasks))
            if d.accepted and d.cue is not None:
                (self.tasks.discard if d.cue["cancel"] else self.tasks.add)(msg.task.task_id)
                self.last_active_task = None if d.cue["cancel"] else msg.task.task_id
                bus.put(keys.interop(self.site.site.name, "sapient-out", "cue"), json.dumps(d.cue).encode())
            self.counts["tasks_accepted" if d.accepted else "tasks_rejected"] += 1
            log.info("task %s", kv(task=msg.task.task_id, accepted=d.accepted, reasons="; ".join(d.reasons) or "-"))
            link.send_priority([encode_frame(build.task_ack(self.node_id, now, msg.task.task_id, d.accepted,
                                                            d.reasons, msg.node_id))])
        elif kind == "alert_ack":
            ack = msg.alert_ack
            alert_id = self.alert_ulids.get(ack.alert_id)
            if alert_id is not None and ack.alert_ack_status == ack.ALERT_ACK_STATUS_ACCEPTED:
                a = AlertAck(schema_version=SCHEMA_VERSION, site=self.site.site.name, alert_id=alert_id,
                             by="SAPIENT DMM", note=("; ".join(ack.reason))[:500], request_id=f"sapient-{ack.alert_id}",
                             stamp_ns=now)
                bus.put(keys.fusion(self.site.site.name, "ack"), encode(a))
                self.counts["alert_acks_forwarded"] += 1
        elif kind == "error":
            log.warning("DMM reported an error %s", kv(errors="; ".join(msg.error.error_message)[:300]))
        elif kind not in ("registration_ack",):
            self.rejects.reject("unexpected", f"{kind} from the DMM", "dmm")


def run(args: argparse.Namespace) -> int:
    site = load_site_or_exit(args)
    if site is None:
        return exitcodes.BAD_CONFIG
    try:
        host, port = parse_endpoint(args.dmm or "")
        if args.status_period <= 0:
            raise ValueError("--status-period must be > 0")
    except ValueError as e:
        log.error("bad arguments %s", kv(error=e))
        return exitcodes.BAD_CONFIG
    name = site.site.name
    node_id = args.node_id or node_uuid(name)
    bridge = SapientOut(site, node_id, set(args.alert_events.split(",")))
    cover = build.coverage(site, args.camera_range)
    stop = stop_event_on_signals()
    version = package_version()
    try:
        with Bus(site.bus) as bus:
            # a callback inbox, not a polled stream: the loop wakes the moment a TrackList lands (10 Hz: the
            # per-sample callback costs nothing; the 2 ms poll of a stream would be added latency)
            tracks = bus.subscribe(keys.fusion(name, "tracks"), capacity=64)
            alerts = bus.subscribe(keys.fusion(name, "alerts"), capacity=4096)
            health = HealthPoller(bus, site, args.status_period, stop).start()
            link = SapientLink(host, port, lambda: build.registration(site, node_id, time.time_ns(),
                                                                      args.status_period, version),
                               lambda m: bridge.on_dmm(m, link, bus),
                               lambda packet, problems: build.error(node_id, time.time_ns(), packet, problems),
                               capacity=args.queue)

            def status(_k="", _p="") -> bytes:
                return json.dumps(status_dict(bridge, link, health)).encode()

            bus.serve(keys.interop(name, "sapient-out", "status"), status, name="status")
            if args.metrics_port:
                from services.ops.metrics import start_metrics_endpoint

                start_metrics_endpoint(args.metrics_port, "sapient_out", lambda: json.loads(status()))
            link.start()
            bus.declare_presence(keys.interop(name, "sapient-out", "service"))
            gc.freeze()  # what start-up made is never collected: collections stay short (the latency tail)
            log.info("sapient out up %s", kv(site=name, dmm=f"{host}:{port}", node_id=node_id))
            next_status, last_state = time.monotonic(), None
            while not stop.is_set():
                first = tracks.get(0.05)
                waiting = [] if first is None else [first, *tracks.drain(64)]
                if len(waiting) > 1:  # behind: each TrackList holds every track, so the newest supersedes the rest
                    bridge.counts["tracklists_superseded"] += len(waiting) - 1
                    waiting = waiting[-1:]
                try:
                    for r in waiting:
                        bridge.on_tracks(r.payload, link.send)
                    for r in alerts.drain(256):
                        bridge.on_alert(r.payload, link.send)
                except Exception as e:  # noqa: BLE001 -- bad data must not stop the bridge
                    bridge.rejects.reject("processing", f"{type(e).__name__}: {e}", "bus")
                if time.monotonic() >= next_status:
                    state, faults = health.snapshot()
                    if link.registered.is_set():
                        link.send_priority([encode_frame(build.status_report(
                            site, node_id, time.time_ns(), state, faults, (state, faults) != last_state, cover,
                            bridge.last_active_task))])
                        bridge.counts["status_reports"] += 1
                        last_state = (state, faults)
                    next_status += args.status_period
            link.stop(encode_frame(build.status_report(site, node_id, time.time_ns(), "GOODBYE", [], True, cover)), 1.0)
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    log.info("sapient out stopped %s", kv(**{k: v for k, v in bridge.counts.items() if k in (
        "detection_reports", "alerts", "status_reports")}))
    exit_now(exitcodes.OK)  # the interpreter's exit after Zenoh can take seconds
    return exitcodes.OK


def status_dict(bridge: SapientOut, link: SapientLink, health: HealthPoller) -> dict:
    state, faults = health.snapshot()
    return {"service": "sapient-out", "registered": link.registered.is_set(), "dmm_node_id": link.dmm_node_id,
            "node_id": bridge.node_id, "system": state, "faults": faults, "queued": link.queued,
            "counters": {**bridge.counts, **link.counts}, "rejected": {**bridge.rejects.as_dict(),
                                                                     **link.rejects.as_dict()},
            "objects": len(bridge.objects), "dropped": link.counts.get("dropped", 0)}
