"""Acknowledgements against a real SQLite history: results, the first ack stands, escalate -> its alert."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest

from common.codec import InvalidMessage, SchemaVersionError, decode
from common.config import load_site
from common.messages import Alert
from services.fusion.acks import AckDesk, ack_payload
from services.fusion.engine import build_engine
from services.fusion.history import AlertHistory

DEMO = Path(__file__).resolve().parents[2] / "deploy" / "sites" / "demo.toml"
BASE = dict(site="demo", track_id=3, stamp_ns=10, published_ns=20, label="quadrotor", confidence=0.8,
            class_scores={"quadrotor": 0.8}, rule="max", sensors=["west-cam1"])


@pytest.fixture()
def desk(tmp_path):
    hist = AlertHistory(tmp_path / "h.sqlite")
    hist.append(Alert(alert_id=1, event="zone_dwell", zone="stadium", zone_rule="uav-loiter", severity="critical",
                      zones=["stadium"], **BASE))
    hist.append(Alert(alert_id=2, event="escalate", zone="stadium", severity="critical", about_alert_id=1,
                      renotify=1, **BASE))
    eng = build_engine(load_site(DEMO), first_alert_id=3)
    yield AckDesk("demo", hist, eng), hist
    hist.close()


def test_an_ack_is_stored_and_answered_and_the_first_one_stands(desk):
    d, hist = desk
    assert hist.unacked_critical() == [1]
    msg, res = d.on_ack(ack_payload("demo", 2, "Jane", "on it", "req1", 5), 1000)  # the escalation: acks alert 1
    assert res["result"] == "acked" and res["alert_id"] == 1 and res["by"] == "Jane"
    assert msg.event == "ack" and msg.about_alert_id == 1 and msg.alert_id == 3 and msg.ack_note == "on it"
    assert hist.unacked_critical() == []
    again, res2 = d.on_ack(ack_payload("demo", 1, "Bob", "", "req2", 6), 2000)
    assert again is None and res2["result"] == "already_acked" and res2["by"] == "Jane"
    assert json.loads(d.answer("request_id=req2"))["result"] == "already_acked"
    assert json.loads(d.answer("alert_id=1"))["by"] == "Jane"
    assert json.loads(d.answer("unacked=1")) == {"unacked": []}


def test_unknown_alerts_other_sites_and_bad_payloads_are_refused(desk):
    d, _ = desk
    assert d.on_ack(ack_payload("demo", 99, "Jane", "", "r1", 5), 1)[1]["result"] == "unknown_alert"
    assert d.on_ack(ack_payload("other", 1, "Jane", "", "r2", 5), 1)[1]["result"] == "wrong_site"
    with pytest.raises(SchemaVersionError):  # typed: the service counts it by reason
        d.on_ack(b"\x81\xa4kind\xa9alert_ack", 1)
    with pytest.raises(InvalidMessage):
        d.on_ack(ack_payload("demo", 1, "Jane", "", "r3", 5).replace(b"Jane", b"J\x1bne"), 1)
    with pytest.raises(ValueError):
        d.answer("colour=red")
    assert json.loads(d.answer("request_id=never"))["result"] == "pending"


def test_an_old_history_file_gains_the_ack_tables(tmp_path):
    path = tmp_path / "old.sqlite"
    with sqlite3.connect(path) as con:
        con.execute("CREATE TABLE alerts (alert_id INTEGER PRIMARY KEY, track_id INTEGER NOT NULL, event TEXT NOT "
                    "NULL, label TEXT NOT NULL, stamp_ns INTEGER NOT NULL, published_ns INTEGER NOT NULL, payload "
                    "BLOB NOT NULL)")
    hist = AlertHistory(path)
    hist.append(Alert(alert_id=1, event="new", **BASE))
    assert hist.ack_of(1) is None and hist.unacked_critical() == [] and decode(hist.payload(1), Alert).alert_id == 1
    hist.close()
