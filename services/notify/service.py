"""``uavfuse notify``: the notify service (the site's alerts delivered out of the site).

Subscribes to ``uavfuse/<site>/fusion/alerts`` and hands each alert to the sinks of the site
file's ``[notify]`` section (``common/notify_config.py``): webhooks (signed HTTP POST,
:mod:`services.notify.webhook`) and one MQTT broker (:mod:`services.notify.mqtt_sink`), each
sink taking the severities and events it is configured for.

Threads: the Zenoh callback only copies the sample into a bounded inbox
(:meth:`common.bus.Bus.subscribe`); the service's loop decodes it and offers one notification
per sink (never blocking: a full sink queue goes to the dead letter); each sink's worker
delivers, retries and dead-letters on its own thread. So a receiver that hangs holds up only
its own sink's queue, never the Zenoh session, the other sinks or anyone else's alerts.

Books (all in the status, ``uavfuse/<site>/notify/status``, and on ``--metrics-port``):
``counters.received`` alerts off Zenoh = ``counters.decoded`` + ``rejected_total`` (bad
alerts, by reason, logged once per reason per interval) + ``dropped`` (inbox overflow, only
if the loop stalls for its whole capacity); per sink, ``offered`` = ``delivered`` +
``dead_lettered`` + ``queue_depth``, and after a stop every offered notification is delivered
or in the dead-letter file. ``alert_id_gaps`` counts alert ids never seen here (lost on Zenoh
or while this service was down); those missed while it runs are fetched back from fusion's
history (:mod:`services.notify.recovery`, ``gap_recovery``: requested, recovered,
unrecovered) and notified late; at start, those published while it was down (after the last
it saw: ``<dead_letter>.state``; at most ``catch_up_s`` ago) likewise (``caught_up``).

Stops within 2 s of SIGTERM/SIGINT (sinks get 0.5 s to finish, then the rest is dead-lettered).
Exit codes: 0 stopped, 2 bad site file / no ``[notify]`` / a secret or certificate that cannot be read,
3 router unreachable.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from collections import Counter, deque
from pathlib import Path

from common import exitcodes, keys
from common.bus import Bus, BusUnavailable, stop_event_on_signals
from common.codec import WireError, decode
from common.logs import RejectCounter, kv
from common.messages import Alert
from common.notify_config import NotifyConfig
from common.sd_notify import Notifier
from services.common_args import add_service_arguments, check_identity, exit_now, load_site_or_exit
from services.notify.dead_letter import DeadLetter
from services.notify.delivery import SinkWorker
from services.notify.recovery import GapRecovery, load_state, save_state
from services.notify.routing import fan_out, notification
from services.notify.signing import SecretError, load_secret
from services.ops.acl import NOTIFY_CN

__all__ = ["NotifyService", "add_arguments", "build_sinks", "run"]

log = logging.getLogger("uavfuse.notify")
INBOX_CAPACITY = 65536
STOP_BUDGET_S = 0.5  # of the 2 s after SIGTERM: what the sinks get to finish in-flight deliveries (the rest: exit under load)
STATUS_EVERY_S = 10.0
SEEN_IDS = 100_000  # alert ids remembered to drop a second copy (live and recovered)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p)
    p.add_argument("--dead-letter", default=None, metavar="PATH",
                   help="dead-letter file (default: the site's notify.dead_letter)")


def build_sinks(cfg: NotifyConfig, site: str, dead_letter: DeadLetter) -> list[SinkWorker]:
    """The configured sinks, not started. Raises :class:`SecretError` when a secret cannot be read."""
    from services.notify.webhook import WebhookWorker

    sinks: list[SinkWorker] = [WebhookWorker(w, load_secret(w.secret_file, w.secret_env), site, dead_letter)
                               for w in cfg.webhooks]
    if cfg.mqtt is not None:
        from services.notify.mqtt_sink import MqttWorker

        sinks.append(MqttWorker(cfg.mqtt, site, dead_letter))
    return sinks


class NotifyService:
    """The loop's state: decode alerts, fan them out, keep the books for the status."""

    def __init__(self, site_name: str, cfg: NotifyConfig, sinks: list[SinkWorker], dead_letter: DeadLetter):
        self.name, self.cfg, self.sinks, self.dead_letter = site_name, cfg, sinks, dead_letter
        self.rejects = RejectCounter(log)
        self.counts: Counter[str] = Counter()
        self.started = time.monotonic()
        self.last_alert_id: int | None = None
        self.last_published_ns = 0
        self.recovery = None  # a GapRecovery once the bus is open
        self._seen: set[int] = set()  # alert ids routed (live or recovered), the newest SEEN_IDS
        self._seen_order: deque[int] = deque()
        self.state_path = Path(str(dead_letter.path) + ".state")
        self._state_saved: int | None = None
        self.inbox_dropped = 0
        self._status_json = b"{}"

    def on_alert(self, payload: bytes, key: str, arrival_ns: int) -> None:
        """One sample from the alerts key: decode, check, fan out (the service's thread)."""
        self.counts["received"] += 1
        try:
            alert = decode(payload, Alert)
        except WireError as e:
            self.rejects.reject(e.reason, str(e), key)
            return
        if alert.site != self.name:
            self.rejects.reject("site_mismatch", f"alert of site {alert.site!r} on {key}", key)
            return
        self.counts["decoded"] += 1
        last = self.last_alert_id
        if last is not None and alert.alert_id > last + 1:
            self.counts["alert_id_gaps"] += alert.alert_id - last - 1
            if self.recovery is not None:
                self.recovery.request(range(last + 1, alert.alert_id), self.last_published_ns, alert.published_ns)
        self.route(alert, arrival_ns)

    def route(self, alert: Alert, arrival_ns: int) -> None:
        """Offer ``alert`` to every sink that takes it (a live alert, or one recovered from the history),
        unless it was routed before (by id)."""
        if alert.alert_id in self._seen:
            self.counts["duplicates"] += 1
            return
        if self.last_alert_id is None or alert.alert_id > self.last_alert_id:  # recovered ones count too
            self.last_alert_id, self.last_published_ns = alert.alert_id, alert.published_ns
        self._seen.add(alert.alert_id)
        self._seen_order.append(alert.alert_id)
        if len(self._seen_order) > SEEN_IDS:
            self._seen.discard(self._seen_order.popleft())
        offered, _queued = fan_out(notification(alert, self.cfg.default_severity, arrival_ns), self.sinks)
        self.counts["notifications"] += offered
        if not offered:
            self.counts["not_routed"] += 1

    def close(self, budget_s: float = STOP_BUDGET_S) -> None:
        """Stop every sink within ``budget_s`` together; what is left goes to the dead letter."""
        for s in self.sinks:
            s.request_stop()
        end = time.monotonic() + budget_s
        for s in self.sinks:
            s.close(end - time.monotonic())
        self.dead_letter.close()

    def start_recovery(self, bus) -> None:
        """Gap recovery on, and at start the catch-up from the last alert the state file names."""
        self.recovery = GapRecovery(bus, self.name)
        self.recovery.start()
        state = load_state(self.state_path)
        if state is not None and self.cfg.catch_up_s > 0:
            last_id, last_ns = state
            self.recovery.catch_up(last_id, max(last_ns, time.time_ns() - int(self.cfg.catch_up_s * 1e9)))
            log.info("catching up %s", kv(after_alert_id=last_id, state=self.state_path))

    def save_state(self) -> None:
        if self.last_alert_id is not None and self.last_alert_id != self._state_saved:
            try:
                save_state(self.state_path, self.last_alert_id, self.last_published_ns)
                self._state_saved = self.last_alert_id
            except OSError as err:
                log.warning("cannot write the state file %s", kv(path=self.state_path, error=err))

    def refresh_status(self, inbox_dropped: int) -> dict:
        self.inbox_dropped = inbox_dropped
        self.save_state()
        per = {s.name: s.snapshot() for s in self.sinks}
        st = {
            "site": self.name, "uptime_s": round(time.monotonic() - self.started, 3),
            "counters": {k: v for k, v in self.counts.items() if k != "alert_id_gaps"},
            "rejected": self.rejects.as_dict(), "rejected_total": self.rejects.total, "dropped": inbox_dropped,
            "alert_id_gaps": self.counts["alert_id_gaps"], "last_alert_id": self.last_alert_id,
            "gap_recovery": self.recovery.snapshot() if self.recovery is not None else {},
            "offered": {n: c.get("offered", 0) for n, c in per.items()},
            "delivered": {n: c.get("delivered", 0) for n, c in per.items()},
            "retried": {n: c.get("retried", 0) for n, c in per.items()},
            "dead_lettered": {n: c.get("dead_lettered", 0) for n, c in per.items()},
            "overflow": {n: c.get("overflow", 0) for n, c in per.items()},
            "dead_letter_reasons": dict(self.dead_letter.by_reason),
            "queue_depth": {s.name: s.depth() for s in self.sinks},
            "sinks": {s.name: s.kind for s in self.sinks},
            "mqtt_connected": {s.name: int(s.connected) for s in self.sinks if hasattr(s, "connected")},
            "dead_letter_file": str(self.dead_letter.path),
        }
        self._status_json = json.dumps(st).encode()
        return st

    def answer_status(self, _key: str, _params: str) -> bytes:
        status = json.loads(self._status_json)
        status["uptime_s"] = round(time.monotonic() - self.started, 3)
        return json.dumps(status).encode()


def run(args: argparse.Namespace) -> int:
    site = load_site_or_exit(args)
    if site is None or not check_identity(site, NOTIFY_CN):  # its own identity: reads alerts, serves notify/**
        return exitcodes.BAD_CONFIG
    name, cfg = site.site.name, site.notify
    if cfg is None or not cfg.sinks():
        log.error("nothing to notify %s", kv(site=name, fix="add a [notify] section with [[notify.webhooks]] "
                                                            "or [notify.mqtt] to the site file (deploy/README.md)"))
        return exitcodes.BAD_CONFIG
    try:
        dead_letter = DeadLetter(args.dead_letter or cfg.dead_letter)
    except OSError as err:
        log.error("cannot open the dead-letter file %s", kv(path=args.dead_letter or cfg.dead_letter, error=err))
        return exitcodes.BAD_CONFIG
    try:
        sinks = build_sinks(cfg, name, dead_letter)
    except (SecretError, OSError) as err:  # OSError (ssl.SSLError too): a CA or client certificate it cannot load
        log.error("bad secret or certificate %s", kv(error=err))
        dead_letter.close()
        return exitcodes.BAD_CONFIG
    svc = NotifyService(name, cfg, sinks, dead_letter)
    stop = stop_event_on_signals()
    bus = Bus(site.bus)
    try:
        bus.open()
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        dead_letter.close()
        return exitcodes.BUS_UNAVAILABLE
    try:
        for s in sinks:
            s.start()
        inbox = bus.subscribe(keys.fusion(name, "alerts"), INBOX_CAPACITY)
        svc.start_recovery(bus)
        bus.serve(keys.notify(name, "status"), svc.answer_status, name="status")
        svc.refresh_status(0)
        if args.metrics_port:
            from services.ops.metrics import start_metrics_endpoint

            start_metrics_endpoint(args.metrics_port, "notify", lambda: json.loads(svc.answer_status("", "")))
        bus.declare_presence(keys.notify(name, "service"))
        log.info("notify up %s", kv(site=name, sinks=",".join(f"{s.name}:{s.kind}" for s in sinks),
                                    dead_letter=dead_letter.path, default_severity=cfg.default_severity))
        systemd = Notifier()
        systemd.ready(f"notify up site={name}")
        last_status = last_log = time.monotonic()
        while not stop.is_set():
            systemd.ping()
            item = inbox.get(0.05)
            if item is not None:
                for r in (item, *inbox.drain(1024)):
                    svc.on_alert(r.payload, r.key, r.arrival_ns)
            for alert in svc.recovery.take():
                svc.route(alert, time.time_ns())
            now = time.monotonic()
            if now - last_status >= 0.5:
                st = svc.refresh_status(inbox.dropped)
                last_status = now
                if now - last_log >= STATUS_EVERY_S:
                    last_log = now
                    log.info("status %s", kv(received=st["counters"].get("received", 0),
                                             delivered=sum(st["delivered"].values()),
                                             dead_lettered=sum(st["dead_lettered"].values()),
                                             queued=sum(st["queue_depth"].values()), rejected=st["rejected_total"]))
    finally:
        t_stop = time.monotonic()
        log.info("stopping %s", kv(queued=sum(s.depth() for s in sinks)))
        if svc.recovery is not None:
            svc.recovery.stop()
        svc.close()
        t_sinks = time.monotonic()
        bus.close()
        log.info("stopped parts %s", kv(sinks_s=round(t_sinks - t_stop, 3), bus_s=round(time.monotonic() - t_sinks, 3)))
    st = svc.refresh_status(svc.inbox_dropped)  # also writes the state file
    log.info("notify stopped %s", kv(delivered=sum(st["delivered"].values()),
                                     dead_lettered=sum(st["dead_lettered"].values()), dropped=st["dropped"]))
    exit_now(exitcodes.OK)
    return exitcodes.OK
