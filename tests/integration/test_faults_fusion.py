"""Faults around the fusion service, every party a real process (issue 8).

A real router (``uavfuse router``), the real fusion service (``uavfuse fusion``), and one
stand-in agent process per sensor: this file run as a script (``… agent ENDPOINT SENSOR
T0_NS SKEW_S``) publishing the detections that sensor's agent would publish for one
quadrotor, made through the shared sensor models (:mod:`services.evaluation.synthetic`),
at the sensor's configured rate, with the sensor's liveliness token. (The real camera and
radar agents need frames/dwells and trained models; the fusion service cannot tell the
difference, and a stand-in lets the test SIGKILL/SIGSTOP an "agent" at a known moment.)

Figures are printed (``pytest -s``) and copied into RELIABILITY.md from the last run.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

if __name__ == "__main__":  # run as an agent process: make the repository importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.config import BusSettings
from tests.conftest import ROOT, SITES, free_port, start_router, stop_process, uavfuse_cmd

pytestmark = pytest.mark.slow
SITE = "demo"
SELF = [sys.executable, str(Path(__file__).resolve())]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
TARGET_P0 = [100.0, 70.0, 60.0]
TARGET_V = [1.0, 0.5, 0.0]


# -- the stand-in agent (child process) --------------------------------------------------------

def _agent(endpoint: str, sensor_id: str, t0_ns: int, skew_s: float) -> int:
    from common.bus import stop_event_on_signals
    from common.codec import encode
    from common.config import load_site
    from services.evaluation.synthetic import DetectionSynth, SyntheticTarget

    site = load_site(SITES / "demo.toml")
    synth = DetectionSynth(site, np.random.default_rng(zlib.crc32(sensor_id.encode())))
    target = SyntheticTarget(1, "quadrotor", np.array(TARGET_P0), np.array(TARGET_V), t0_ns)
    kind = synth.suite.kind_of[sensor_id]
    roof = synth.suite.rooftop_of[sensor_id]
    rate_hz = site.camera(sensor_id).fps if kind == "camera" else site.radar(sensor_id).dwell_rate_hz
    period_ns = int(1e9 / rate_hz)
    stop = stop_event_on_signals()
    with Bus(BusSettings(connect=[endpoint], lease_ms=3000, connect_timeout_ms=-1)) as bus:
        key = keys.detections(SITE, roof, kind, sensor_id)
        bus.publisher(key)
        bus.declare_presence(keys.presence(SITE, roof, kind, sensor_id))
        print("ready", flush=True)
        t_next = (time.time_ns() // period_ns + 1) * period_ns
        while not stop.is_set():
            delay_s = (t_next - time.time_ns()) / 1e9
            if delay_s > 0 and stop.wait(delay_s):
                break
            t_true = t_next  # capture time; the stamp is what this sensor's (possibly wrong) clock says
            msg = (synth.camera if kind == "camera" else synth.radar)(sensor_id, t_true, [target])
            bus.put(key, encode(msg.model_copy(update={"stamp_ns": t_true + int(skew_s * 1e9)})))
            t_next += period_ns
    return 0


# -- helpers ---------------------------------------------------------------------------------------

class Deployment:
    """Router + fusion + stand-in agents on loopback; everything torn down in ``close``."""

    def __init__(self, tmp: Path, site_path: Path = SITES / "demo.toml"):
        self.tmp = tmp
        self.site_path = site_path
        self.port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.router = start_router(self.port)
        self.db = tmp / "history.sqlite"
        self.fusion: subprocess.Popen | None = None
        self.agents: dict[str, subprocess.Popen] = {}
        self.t0_ns = time.time_ns()
        self.logs: list[Path] = []

    def start_fusion(self) -> None:
        log = self.tmp / f"fusion-{len(self.logs)}.log"
        self.logs.append(log)
        self.fusion = subprocess.Popen(
            uavfuse_cmd("fusion", "--site", str(self.site_path), "--connect", self.endpoint, "--history-db",
                        str(self.db)), cwd=ROOT, env=ENV, stdout=log.open("w"), stderr=subprocess.STDOUT)

    def start_agent(self, sensor_id: str, skew_s: float = 0.0) -> subprocess.Popen:
        proc = subprocess.Popen([*SELF, "agent", self.endpoint, sensor_id, str(self.t0_ns), str(skew_s)], cwd=ROOT,
                                env=ENV, stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready", f"agent {sensor_id} did not start"
        self.agents[sensor_id] = proc
        return proc

    def close(self) -> None:
        for p in [*self.agents.values(), self.fusion]:
            if p is not None:
                if p.poll() is None:
                    os.kill(p.pid, signal.SIGCONT)
                stop_process(p)
        stop_process(self.router)
        for log in self.logs:
            print(f"--- {log.name} (tail)\n" + log.read_text()[-2500:])


@pytest.fixture()
def deployment(tmp_path):
    d = Deployment(tmp_path)
    try:
        yield d
    finally:
        d.close()


def status(bus: Bus, timeout_s: float = 2.0) -> dict | None:
    replies = bus.query(keys.fusion(SITE, "status"), timeout_s=timeout_s)
    return json.loads(replies[0].payload) if replies else None


def wait_for(pred, timeout_s: float, step_s: float = 0.05):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(step_s)
    return None


def alerts_until(inbox, pred, timeout_s: float) -> tuple[list, object]:
    """Decode alerts from ``inbox`` until one satisfies ``pred``; returns (all seen, the match)."""
    from common.codec import decode
    from common.messages import Alert

    seen, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = inbox.get(0.05)
        if r is None:
            continue
        a = decode(r.payload, Alert)
        seen.append((a, r.arrival_ns))
        if pred(a):
            return seen, a
    return seen, None


def history(bus: Bus) -> list:
    import msgpack

    from common.codec import decode
    from common.messages import Alert

    replies = bus.query(keys.fusion(SITE, "history"), timeout_s=3.0)
    assert replies, "no history reply"
    return [decode(x, Alert) for x in msgpack.unpackb(replies[0].payload, raw=False)]


SENSORS = ("west-cam1", "east-cam1", "west-radar")


# -- the tests ---------------------------------------------------------------------------------------

def test_agent_killed_hung_and_restarted(deployment):
    d = deployment
    d.start_fusion()
    with Bus(BusSettings(connect=[d.endpoint])) as bus:
        inbox = bus.subscribe(keys.fusion(SITE, "alerts"))
        assert wait_for(lambda: bus.alive(keys.fusion(SITE, "service"), 0.5), 30), "fusion did not come up"
        for s in SENSORS:
            d.start_agent(s)
        _, new = alerts_until(inbox, lambda a: a.event == "new", 15)
        assert new is not None and new.label == "quadrotor"
        _, full = alerts_until(inbox, lambda a: set(SENSORS) <= set(a.sensors) and not a.degraded, 10)
        assert full is not None, "no alert fused from all three sensors"

        # SIGKILL the radar agent mid-stream: offline within 2 s, alerts say degraded, output goes on
        t_kill = time.monotonic()
        d.agents["west-radar"].kill()
        st = wait_for(lambda: (s := status(bus)) and "west-radar" in s["sensors_offline"] and s, 5, 0.05)
        offline_s = time.monotonic() - t_kill
        assert st, "killed agent never marked offline"
        _, deg = alerts_until(inbox, lambda a: "west-radar" in a.degraded, 5)
        assert deg is not None, "alerts after the kill do not carry degraded"
        assert deg.p_enu_m is not None and {"west-cam1", "east-cam1"} <= set(deg.sensors)
        assert "west-radar" not in deg.sensors
        print(f"\nSIGKILL agent -> offline in fusion status after {offline_s:.2f} s; degraded alert "
              f"{deg.alert_id} from {deg.sensors}")
        assert offline_s < 2.0

        # restart it (systemd-style): used again, nothing else restarted
        t_restart = time.monotonic()
        d.start_agent("west-radar")
        _, back = alerts_until(inbox, lambda a: "west-radar" in a.sensors and not a.degraded, 10)
        assert back is not None, "the restarted agent is not used again"
        print(f"restarted agent used again after {time.monotonic() - t_restart:.2f} s (alert {back.alert_id})")

        # SIGSTOP a camera agent: detected within the lease (3 s) + the status refresh (0.5 s)
        t_stop = time.monotonic()
        os.kill(d.agents["east-cam1"].pid, signal.SIGSTOP)
        st = wait_for(lambda: (s := status(bus)) and "east-cam1" in s["sensors_offline"] and s, 8, 0.05)
        hung_s = time.monotonic() - t_stop
        assert st, "hung agent never marked offline"
        _, deg2 = alerts_until(inbox, lambda a: "east-cam1" in a.degraded, 5)
        print(f"SIGSTOP agent -> offline after {hung_s:.2f} s; degraded alert: {deg2 is not None}")
        assert hung_s < 3.0 + 0.6
        assert deg2 is not None and deg2.p_enu_m is not None  # the radar + west camera still place it
        os.kill(d.agents["east-cam1"].pid, signal.SIGCONT)
        st = wait_for(lambda: (s := status(bus)) and "east-cam1" not in s["sensors_offline"] and s, 8)
        assert st, "a resumed agent is not taken back"
        assert d.fusion.poll() is None


def test_fusion_killed_and_restarted_keeps_ids_and_history(deployment):
    d = deployment
    d.start_fusion()
    with Bus(BusSettings(connect=[d.endpoint])) as bus:
        inbox = bus.subscribe(keys.fusion(SITE, "alerts"))
        assert wait_for(lambda: bus.alive(keys.fusion(SITE, "service"), 0.5), 30)
        for s in SENSORS:
            d.start_agent(s)
        seen, _ = alerts_until(inbox, lambda a: a.event == "update", 15)
        seen += alerts_until(inbox, lambda a: False, 1.5)[0]
        live_before = [a for a, _ in seen]
        assert live_before, "no alerts before the kill"
        d.fusion.kill()  # no clean shutdown
        d.fusion.wait()
        t_restart = time.monotonic()
        d.start_fusion()
        assert wait_for(lambda: bus.alive(keys.fusion(SITE, "service"), 0.5), 30)
        after, new = alerts_until(inbox, lambda a: a.event == "new", 15)
        assert new is not None, "tracks did not resume after the restart"
        resume_s = time.monotonic() - t_restart
        stored = history(bus)
        ids = [a.alert_id for a in stored]
        before_ids = [a.alert_id for a in live_before]
        print(f"\nfusion SIGKILL: {len(live_before)} alerts before, history holds {len(stored)}, "
              f"first id after restart {min(a.alert_id for a, _ in after)} (max before {max(before_ids)}), "
              f"new track alert {resume_s:.1f} s after restart")
        assert ids == sorted(set(ids)), "history ids not unique and ordered"
        by_id = {a.alert_id: a for a in stored}
        assert all(by_id.get(a.alert_id) == a for a in live_before), "an alert seen live is missing from history"
        assert min(a.alert_id for a, _ in after) > max(before_ids), "alert ids went backwards"
        assert ids == list(range(ids[0], ids[0] + len(ids))), "a gap in the stored alert ids"


def test_router_restart_no_alert_lost_with_history_recovery(deployment):
    """Router SIGKILLed for 3 s: everyone reconnects on their own; alerts published during the
    outage (the track is lost meanwhile) are missed live and recovered from the history."""
    d = deployment
    d.start_fusion()
    with Bus(BusSettings(connect=[d.endpoint])) as bus:
        inbox = bus.subscribe(keys.fusion(SITE, "alerts"))
        assert wait_for(lambda: bus.alive(keys.fusion(SITE, "service"), 0.5), 30)
        for s in SENSORS:
            d.start_agent(s)
        live, _ = alerts_until(inbox, lambda a: a.event == "update", 15)
        d.router.kill()
        d.router.wait()
        time.sleep(3.0)  # longer than fusion.lose_after_s: the track is dropped with nobody listening
        d.router = start_router(d.port)
        back_ns = time.time_ns()
        token = wait_for(lambda: bus.alive(keys.fusion(SITE, "service"), 0.5), 10, 0.05)
        token_s = (time.time_ns() - back_ns) / 1e9
        after, fresh = alerts_until(inbox, lambda a: a.published_ns > back_ns, 10)
        alert_s = (time.time_ns() - back_ns) / 1e9
        live += after
        seen_ids = {a.alert_id for a, _ in live}
        # recovery: ask the history for everything after the last alert seen before the gap
        stored = history(bus)
        ids = [a.alert_id for a in stored]
        missed = sorted(set(ids) - seen_ids)
        print(f"\nrouter restart: fusion token back {token_s:.2f} s, first new alert {alert_s:.2f} s after the router; "
              f"{len(seen_ids)} alerts live, {len(missed)} missed live {[(a.alert_id, a.event) for a in stored if a.alert_id in missed]}"
              f", all {len(ids)} in the history")
        assert token and token_s < 5.0, "fusion did not reconnect within 5 s"
        assert fresh is not None and alert_s < 5.0 + 1.0, "no fresh alert within 5 s (+1 s alert period)"
        assert ids == list(range(ids[0], ids[0] + len(ids))), "a gap in the stored alert ids"
        assert seen_ids <= set(ids), "an alert seen live is not in the history"
        assert missed, "the outage should have cost the live subscriber an alert (the lost-track alert)"
        assert any(a.event == "lost" for a in stored if a.alert_id in missed)


def _skew_run(d: Deployment, skews: dict[str, float]) -> tuple[dict, list]:
    d.start_fusion()
    with Bus(BusSettings(connect=[d.endpoint])) as bus:
        inbox = bus.subscribe(keys.fusion(SITE, "alerts"))
        assert wait_for(lambda: bus.alive(keys.fusion(SITE, "service"), 0.5), 30)
        for s in ("west-cam1", "east-cam1", *skews):
            d.start_agent(s, skew_s=skews.get(s, 0.0))
        seen, _ = alerts_until(inbox, lambda a: False, 6.0)
        st = status(bus)
    print(f"\nclock skew {skews}: flagged {st['clock_skew_flagged']}, skew_s {st['clock_skew_s']}, "
          f"late {st['late']}; alert sensors {sorted({s for a, _ in seen for s in a.sensors})}")
    assert set(skews) <= set(st["clock_skew_flagged"])
    assert not {"west-cam1", "east-cam1"} & set(st["clock_skew_flagged"])
    assert seen, "the healthy cameras alone must still raise the target"
    return st, [a for a, _ in seen]


def test_clock_behind_is_flagged_and_not_fused(deployment):
    st, alerts = _skew_run(deployment, {"west-radar": -1.5})  # its clock runs 1.5 s behind
    assert st["late"].get("west-radar", 0) > 0  # its messages are counted as late …
    assert all("west-radar" not in a.sensors for a in alerts), "a sensor with a wrong clock was fused"


def test_clock_ahead_is_flagged_and_not_fused(deployment):
    st, alerts = _skew_run(deployment, {"east-radar": +1.2})  # 1.2 s ahead: inside max_future_s (2 s)
    assert st["rejected"].get("clock_ahead", 0) > 0  # refused and counted …
    assert all("east-radar" not in a.sensors for a in alerts), "a sensor with a wrong clock was fused"


def _flood_site(tmp: Path) -> Path:
    """demo.toml with alerts updated at 10 Hz, so latency has enough samples to compare."""
    p = tmp / "demo-10hz.toml"
    p.write_text((SITES / "demo.toml").read_text() + "\n[fusion.alerts]\nupdate_rate_hz = 10.0\n")
    return p


def _garbage(i: int, t_ns: int) -> tuple[str, bytes]:
    """A rotating mix of every kind of bad input, on real detection keys."""
    import msgpack

    from common.codec import encode
    from common.messages import CameraDetections

    cam = keys.detections(SITE, "west", "camera", "west-cam1")

    def valid(**kw) -> bytes:  # a well-formed message that must still be refused
        base = {"site": SITE, "rooftop": "west", "camera_id": "west-cam1", "stamp_ns": t_ns, "seq": i,
                "image_size_px": [1280, 720], "detections": []}
        return encode(CameraDetections(**{**base, **kw}))

    kinds = [
        (keys.detections(SITE, "west", "camera", "ghost-cam"), valid(camera_id="ghost-cam")),  # not in the site
        (cam, valid(camera_id="west-cam2")),  # key and payload disagree
        (cam, valid(stamp_ns=t_ns + 60 * 10**9)),  # a minute in the future
        (cam, os.urandom(64)),
        (cam, msgpack.packb({"schema_version": 9, "kind": "camera_detections"})),
        (cam, msgpack.packb({"schema_version": 1, "kind": "radar_detections"})),
        (cam, msgpack.packb({"schema_version": 1, "kind": "camera_detections", "site": SITE, "stamp_ns": "x"})),
        (keys.detections(SITE, "west", "camera", "ghost-cam"), os.urandom(16)),
        (cam, b"\x91" * 50),
    ]
    return kinds[i % len(kinds)]


def _garbage_rejected(st1: dict, st0: dict) -> int:
    """Rejections between two status snapshots, less ``late`` (real messages on a loaded box)."""
    return sum(n - st0["rejected"].get(r, 0) for r, n in st1["rejected"].items() if r != "late")


def _alert_latency_ms(samples) -> list[float]:
    return [(arrival - a.stamp_ns) / 1e6 for a, arrival in samples if a.event == "update"]


def _paired_delay_ms(base, flood) -> list[float]:
    """Flood minus baseline latency, per phase of the capture grid.

    The stand-in agents stamp on a fixed grid (5 Hz cameras, 4 Hz radar: the pattern repeats
    every second), and how long a window waits for its sensors depends on that phase, so
    alerts are compared with alerts of the same phase (50 ms buckets), medians per bucket.
    """
    def buckets(samples):
        out: dict[int, list[float]] = {}
        for a, arrival in samples:
            if a.event == "update":
                out.setdefault(int((a.stamp_ns % 10**9) // 50_000_000), []).append((arrival - a.stamp_ns) / 1e6)
        return out

    b, f = buckets(base), buckets(flood)
    return [float(np.median(f[k]) - np.median(b[k])) for k in sorted(set(b) & set(f))]


def test_garbage_flood_does_not_delay_alerts_and_is_counted(tmp_path):
    d = Deployment(tmp_path, _flood_site(tmp_path))
    try:
        d.start_fusion()
        with Bus(BusSettings(connect=[d.endpoint])) as bus:
            inbox = bus.subscribe(keys.fusion(SITE, "alerts"))
            assert wait_for(lambda: bus.alive(keys.fusion(SITE, "service"), 0.5), 30)
            for s in SENSORS:
                d.start_agent(s)
            alerts_until(inbox, lambda a: a.event == "update", 15)
            base = alerts_until(inbox, lambda a: False, 6.0)[0]
            st0 = status(bus)
            # the demo site's normal rate: 4 cameras x 5 fps + 2 radars x 4 Hz = 28 msg/s; flood at 10x
            rate_hz, sent = 280.0, 0
            flood_seen = []
            t_end = time.monotonic() + 6.0
            next_t = time.monotonic()
            while time.monotonic() < t_end:
                key, payload = _garbage(sent, time.time_ns())
                bus.put(key, payload)
                sent += 1
                next_t += 1.0 / rate_hz
                while True:
                    r = inbox.get_nowait()
                    if r is None:
                        break
                    from common.codec import decode
                    from common.messages import Alert
                    flood_seen.append((decode(r.payload, Alert), r.arrival_ns))
                time.sleep(max(0.0, next_t - time.monotonic()))
            flood_seen += alerts_until(inbox, lambda a: False, 1.0)[0]
            st1 = wait_for(lambda: (s := status(bus)) and _garbage_rejected(s, st0) >= sent and s, 5, 0.2) or status(bus)
        lb, lf = np.array(_alert_latency_ms(base)), np.array(_alert_latency_ms(flood_seen))
        paired = np.array(_paired_delay_ms(base, flood_seen))
        rejected = _garbage_rejected(st1, st0)
        log_text = "".join(p.read_text() for p in d.logs)
        reject_lines = log_text.count(" rejected ")
        print(f"\nflood: {sent} garbage at {rate_hz:.0f}/s, rejected {rejected} ({st1['rejected']}), inbox dropped "
              f"{st1['inbox_dropped']}, reject log lines {reject_lines}; alert latency ms baseline p50/p90/max "
              f"{np.median(lb):.1f}/{np.percentile(lb, 90):.1f}/{lb.max():.1f} (n={lb.size}), flood "
              f"{np.median(lf):.1f}/{np.percentile(lf, 90):.1f}/{lf.max():.1f} (n={lf.size}); delay by the flood "
              f"at the same capture phase: median {np.median(paired):.1f} ms, max {paired.max():.1f} ms "
              f"over {paired.size} phases")
        assert rejected == sent, "not every rejection was counted"
        assert st1["inbox_dropped"] == 0
        assert lb.size >= 20 and lf.size >= 20
        assert paired.size >= 5
        assert np.median(paired) <= 50.0, "the flood delayed real alerts"
        assert reject_lines <= 9 * 3, "rejections are logged per message, not rate-limited per reason"
    finally:
        d.close()


if __name__ == "__main__":
    if sys.argv[1] == "agent":
        sys.exit(_agent(sys.argv[2], sys.argv[3], int(sys.argv[4]), float(sys.argv[5])))
    sys.exit(2)
