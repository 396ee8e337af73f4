"""Which sink gets which alert, and where on MQTT (version-3 alerts: severity, zones, zone events)."""

from __future__ import annotations

import json

from common.messages import Alert
from common.notify_config import MqttSink, WebhookSink
from services.notify.dead_letter import DeadLetter
from services.notify.mqtt_sink import MqttWorker, alert_topics
from services.notify.routing import fan_out, notification
from services.notify.webhook import WebhookWorker


def _alert(i: int, event: str, severity: str | None, **kw) -> Alert:
    v3 = {"severity": severity, "schema_version": 3} if severity else {"schema_version": 2}
    return Alert(site="demo", alert_id=i, track_id=kw.pop("track_id", 5), event=event, stamp_ns=1, published_ns=2,
                 label="quadrotor", confidence=0.9, class_scores={"quadrotor": 0.9}, rule="max", sensors=["cam"],
                 **v3, **kw)


def test_a_version_2_alert_gets_the_default_severity_and_the_document_is_the_alert():
    n = notification(_alert(1, "new", None), "critical", 0)
    assert n.severity == "critical" and n.doc["severity"] == "critical"
    doc = json.loads(n.body)
    assert doc["alert_id"] == 1 and doc["event"] == "new" and doc["schema_version"] == 2
    assert notification(_alert(2, "new", "info"), "critical", 0).severity == "info"


def test_mqtt_topics_name_the_severity_and_each_zone():
    n = notification(_alert(1, "new", "warning", zones=["stadium", "park"]), "info", 0)
    assert alert_topics("uavfuse", "demo", n) == ["uavfuse/demo/alerts/warning/stadium", "uavfuse/demo/alerts/warning/park"]
    n = notification(_alert(2, "zone_enter", "critical", zones=["stadium", "park"], zone="stadium"), "info", 0)
    assert alert_topics("uavfuse", "demo", n) == ["uavfuse/demo/alerts/critical/stadium"]
    n = notification(_alert(3, "lost", "info"), "info", 0)
    assert alert_topics("p", "demo", n) == ["p/demo/alerts/info/none"]


def test_sinks_get_their_severities_and_a_tracks_state_follows_it_to_its_end(tmp_path):
    dl = DeadLetter(tmp_path / "dl.jsonl")
    hook = WebhookWorker(WebhookSink(name="crit", url="http://h/x", secret_env="K", severities=["critical"]), b"k",
                         "demo", dl)
    mq = MqttWorker(MqttSink(host="127.0.0.1", severities=["critical"]), "demo", dl)
    seen: dict[str, list] = {"crit": [], "mqtt": []}
    for s in (hook, mq):
        s.offer = lambda n, name=s.name: seen[name].append((n.alert_id, n.to_topics, n.to_state)) or True
    stream = [_alert(1, "new", "info"), _alert(2, "zone_enter", "critical", zone="z", zones=["z"]),
              _alert(3, "update", "info"), _alert(4, "zone_exit", "info", zone="z"), _alert(5, "lost", "info"),
              _alert(6, "new", "info", track_id=9), _alert(7, "lost", "info", track_id=9),
              _alert(8, "escalate", "critical", zone="z", about_alert_id=2)]
    for a in stream:
        fan_out(notification(a, "warning", 0), [hook, mq])
    dl.close()
    assert [i for i, *_ in seen["crit"]] == [2, 8]
    # MQTT: alert topics for the critical ones; track 5's state from its first critical event to its lost;
    # track 9 (never critical) no state at all
    assert seen["mqtt"] == [(2, True, True), (3, False, True), (4, False, True), (5, False, True), (8, True, False)]
