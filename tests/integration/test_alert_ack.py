"""Zone alerts and acknowledgement end to end: a real router, the fusion service and the CLI as processes.

A synthetic quadrotor loiters in the demo site's stadium: fusion raises zone_enter (warning)
and zone_dwell (critical, uav-loiter) with WGS84 and reference range/bearing; ``uavfuse
alerts ack`` acknowledges the critical one (stored, an ``ack`` alert published), a second
ack says it was acknowledged before, an unknown id exits 5; ``uavfuse alerts --zone
--severity`` shows only the critical zone alerts; the history file holds who and when.
"""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import time

import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.codec import decode
from common.config import BusSettings, load_site
from common.messages import Alert
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from tests.conftest import ROOT, SITES, stop_process, uavfuse_cmd
from tests.integration.test_fusion_service import SITE, play, start_fusion, wait_alive

pytestmark = pytest.mark.slow


def _cli(*args: str, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run(uavfuse_cmd(*args), cwd=ROOT, capture_output=True, text=True, timeout=timeout_s,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


def test_a_critical_zone_alert_is_acknowledged_by_the_cli(router, tmp_path):
    site = load_site(SITES / "demo.toml")
    db = tmp_path / "history.sqlite"
    proc = start_fusion(router, db)
    synth = DetectionSynth(site, np.random.default_rng(3), camera_score=0.9, radar_score=0.8)
    try:
        with Bus(BusSettings(connect=[router])) as bus:
            inbox = bus.subscribe(keys.fusion(SITE, "alerts"))
            wait_alive(bus, keys.fusion(SITE, "service"))
            target = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.array([0.5, 0.2, 0.0]),
                                     time.time_ns())
            play(bus, synth, target, 7.5)
            time.sleep(0.8)
            got = [decode(r.payload, Alert) for r in inbox.drain()]
            events = [(a.event, a.zone, a.severity) for a in got]
            assert ("zone_enter", "stadium", "warning") in events, events
            dwell = [a for a in got if a.event == "zone_dwell"]
            assert len(dwell) == 1 and dwell[0].severity == "critical" and dwell[0].zone_rule == "uav-loiter"
            d = dwell[0]
            assert d.schema_version == 3 and d.zones == ["stadium"] and d.ref_name == "stadium"
            assert abs(d.lat_deg - 51.5081) < 0.001 and abs(d.lon_deg + 0.1264) < 0.002 and d.ref_range_m < 20
            ep = ["--site", str(SITES / "demo.toml"), "--connect", router]
            r = _cli("alerts", "ack", str(d.alert_id), "--by", "Jane Doe", "--note", "seen, police informed", *ep)
            assert r.returncode == 0, r.stdout + r.stderr
            assert f"alert {d.alert_id} acknowledged by Jane Doe" in r.stdout
            time.sleep(0.5)
            acks = [a for a in (decode(x.payload, Alert) for x in inbox.drain()) if a.event == "ack"]
            assert len(acks) == 1 and acks[0].about_alert_id == d.alert_id and acks[0].ack_by == "Jane Doe"
            assert acks[0].ack_note == "seen, police informed" and acks[0].severity == "info"
            again = _cli("alerts", "ack", str(d.alert_id), "--by", "Someone Else", "--json", *ep)
            res = json.loads(again.stdout)
            assert again.returncode == 0 and res["result"] == "already_acked" and res["by"] == "Jane Doe"
            missing = _cli("alerts", "ack", "999999", "--by", "Jane Doe", *ep)
            assert missing.returncode == 5 and "no such alert" in missing.stderr
            shown = _cli("alerts", "--zone", "stadium", "--severity", "critical", "--since", "5m", "--duration", "2",
                         "--json", *ep)
            rows = [json.loads(x) for x in shown.stdout.splitlines() if x.strip()]
            assert rows and {r["severity"] for r in rows} == {"critical"}
            assert d.alert_id in {r["alert_id"] for r in rows}
        assert stop_process(proc) == 0
        with sqlite3.connect(db) as con:
            by, note, ack_ns = con.execute("SELECT by_name, note, ack_ns FROM acks WHERE alert_id = ?",
                                           (d.alert_id,)).fetchone()
        assert by == "Jane Doe" and note == "seen, police informed" and abs(ack_ns - time.time_ns()) < 120e9
    finally:
        stop_process(proc)
