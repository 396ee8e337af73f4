"""Mutual TLS and access control with a real router process (issue 8, security).

Certificates come from ``uavfuse certs init`` (openssl), the ACL from ``uavfuse deploy acl``,
the router from ``uavfuse router --site … --acl …``; every identity is a separate Zenoh
session over real TLS. A denied put returns normally and is dropped at the router, so every
denial is checked at the receiving side, after a permitted control message on the same
subscriber has arrived (so the denied one had every chance to arrive too).
"""

from __future__ import annotations

import json
import re
import subprocess
import time
from pathlib import Path

import pytest

from common import keys
from common.bus import Bus, BusUnavailable, with_tls_identity
from common.config import load_site
from tests.conftest import ROOT, free_port, stop_process, uavfuse_cmd, wait_port

SITE = "demo"
GRACE_S = 0.5  # after the control message arrived, how long a denied one gets to show up


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(uavfuse_cmd(*args), cwd=ROOT, capture_output=True, text=True, timeout=60, check=False,
                          env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})


def without_bus_tables(base_toml: str) -> str:
    """``base_toml`` without its ``[bus]`` and ``[bus.*]`` tables (to paste another bus section)."""
    out, skip = [], False
    for line in base_toml.splitlines():
        if re.match(r"^\[\[?[A-Za-z]", line):
            skip = line.startswith("[bus")
        if not skip:
            out.append(line)
    return "\n".join(out)


def secure_site_text(base_toml: str, endpoint: str, ca: Path, key: Path, crt: Path) -> str:
    """``base_toml`` with its [bus] tables replaced by a secure (mutual TLS) bus section."""
    return without_bus_tables(base_toml) + f"""

[bus]
mode = "client"
connect = ["{endpoint}"]
connect_timeout_ms = 2000
lease_ms = 3000
secure = true

[bus.tls]
root_ca_certificate = "{ca}"
private_key = "{key}"
certificate = "{crt}"
"""


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    d = tmp_path_factory.mktemp("secure")
    certs = d / "certs"
    res = _run("certs", "init", "--site", str(ROOT / "deploy/sites/demo.toml"), "--out", str(certs))
    assert res.returncode == 0, res.stderr
    # a rogue CA issuing a certificate with a legitimate name
    rogue = d / "rogue"
    assert _run("certs", "init", "--site", str(ROOT / "deploy/sites/demo.toml"), "--out", str(rogue)).returncode == 0
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    site_path = d / "site.toml"
    site_path.write_text(secure_site_text((ROOT / "deploy/sites/demo.toml").read_text(), endpoint,
                                          certs / "ca.crt", certs / "router.key", certs / "router.crt"))
    acl_path = d / "acl.json"
    res = _run("deploy", "acl", "--site", str(site_path), "--out", str(acl_path))
    assert res.returncode == 0, res.stderr
    router = subprocess.Popen(uavfuse_cmd("router", "--site", str(site_path), "--acl", str(acl_path)), cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    try:
        wait_port(port)
        site = load_site(site_path)
        yield {"site": site, "certs": certs, "rogue": rogue, "port": port, "dir": d}
    finally:
        stop_process(router)


def _bus(secure, cn: str, ca_dir: Path | None = None) -> Bus:
    ca_dir = ca_dir or secure["certs"]
    return Bus(with_tls_identity(secure["site"].bus, str(ca_dir / f"{cn}.crt"), str(ca_dir / f"{cn}.key"))).open()


@pytest.fixture()
def sessions(secure):
    opened: dict[str, Bus] = {}

    def get(cn: str) -> Bus:
        if cn not in opened:
            opened[cn] = _bus(secure, cn)
        return opened[cn]

    try:
        yield get
    finally:
        for b in opened.values():
            b.close()


def _burst(bus: Bus, key: str, tag: bytes, n: int = 5) -> list[bytes]:
    """Put ``n`` messages ``tag0 … tag{n-1}`` (a stream, not one put: a publisher that never
    learns of its subscribers stops sending after the first; see services.ops.acl)."""
    out = []
    for i in range(n):
        out.append(tag + str(i).encode())
        bus.put(key, out[-1])
        time.sleep(0.03)
    return out


def _collect_until(inbox, want, timeout_s: float = 5.0) -> list:
    """Drain ``inbox`` until an item satisfying ``want`` arrived, then GRACE_S more."""
    got, deadline, seen_at = [], time.monotonic() + timeout_s, None
    while time.monotonic() < (deadline if seen_at is None else seen_at + GRACE_S):
        item = inbox.get(0.05)
        if item is not None:
            got.append(item)
            if seen_at is None and want(item):
                seen_at = time.monotonic()
    assert seen_at is not None, f"the permitted control message never arrived (got {got})"
    return got


# -- connection ---------------------------------------------------------------------------

def test_valid_identity_connects_and_routes(sessions):
    fusion, west = sessions("fusion"), sessions("rooftop-west")
    assert fusion.routers() and west.routers()


def test_plain_tcp_to_tls_port_is_refused(secure):
    bus = secure["site"].bus.model_copy(update={"tls": None, "secure": False,
                                                "connect": [f"tcp/127.0.0.1:{secure['port']}"]})
    with pytest.raises(BusUnavailable):
        Bus(bus).open()


def test_certificate_from_another_ca_is_refused(secure):
    # same common name "fusion", valid chain, but signed by a CA the router does not trust
    with pytest.raises(BusUnavailable):
        _bus(secure, "fusion", ca_dir=secure["rogue"])


def test_client_without_certificate_is_refused(secure):
    # the client trusts the site CA but presents no certificate of its own (no mTLS)
    tls = secure["site"].bus.tls.model_copy(update={"enable_mtls": False})
    with pytest.raises(BusUnavailable):
        Bus(secure["site"].bus.model_copy(update={"tls": tls})).open()


# -- access control ------------------------------------------------------------------------

def test_rooftop_cannot_publish_detections_as_another_rooftop(sessions):
    fusion, west = sessions("fusion"), sessions("rooftop-west")
    inbox = fusion.subscribe(keys.all_detections(SITE))
    time.sleep(0.3)
    west.put(keys.detections(SITE, "east", "camera", "east-cam1"), b"spoofed")
    west.put(keys.detections(SITE, "north", "camera", "north-cam1"), b"spoofed")
    own = _burst(west, keys.detections(SITE, "west", "camera", "west-cam1"), b"own")
    got = _collect_until(inbox, lambda r: r.payload == own[-1])
    assert [r.payload for r in got] == own
    assert {r.key for r in got} == {keys.detections(SITE, "west", "camera", "west-cam1")}


def test_rooftop_cannot_publish_for_a_sensor_not_in_the_site(sessions):
    fusion, west = sessions("fusion"), sessions("rooftop-west")
    inbox = fusion.subscribe(keys.all_detections(SITE))
    time.sleep(0.3)
    west.put(keys.detections(SITE, "west", "camera", "ghost-cam"), b"ghost")
    own = _burst(west, keys.detections(SITE, "west", "radar", "west-radar"), b"own")
    got = _collect_until(inbox, lambda r: r.payload == own[-1])
    assert [r.payload for r in got] == own


def test_only_fusion_may_publish_alerts_and_tracks(sessions):
    fusion, west, alerts, sim, ops = (sessions(cn) for cn in ("fusion", "rooftop-west", "alerts", "simulator", "ops"))
    # watched from another session: a session's own puts reach its own subscribers locally
    inbox = ops.subscribe(f"{keys.ROOT}/{SITE}/fusion/**")
    time.sleep(0.3)
    for spoofer in (west, alerts, sim):
        spoofer.put(keys.fusion(SITE, "alerts"), b"spoofed-alert")
        spoofer.put(keys.fusion(SITE, "tracks"), b"spoofed-tracks")
    real = _burst(fusion, keys.fusion(SITE, "alerts"), b"real-alert")
    got = _collect_until(inbox, lambda r: r.payload == real[-1])
    assert [r.payload for r in got] == real


def test_rooftop_cannot_declare_another_rooftops_liveliness(sessions):
    fusion, west = sessions("fusion"), sessions("rooftop-west")
    events = fusion.watch_presence(keys.all_presence(SITE))
    time.sleep(0.3)
    west.declare_presence(keys.presence(SITE, "east", "radar", "east-radar"))
    west.declare_presence(keys.presence(SITE, "west", "camera", "west-cam1"))
    got = _collect_until(events, lambda e: e.alive and e.key.endswith("/west-cam1"))
    assert {e.key for e in got} == {keys.presence(SITE, "west", "camera", "west-cam1")}
    assert fusion.alive(keys.all_presence(SITE)) == [keys.presence(SITE, "west", "camera", "west-cam1")]


def test_alerts_identity_can_only_subscribe_and_query(sessions):
    fusion, alerts, west = sessions("fusion"), sessions("alerts"), sessions("rooftop-west")
    det = fusion.subscribe(keys.all_detections(SITE))
    events = fusion.watch_presence(keys.all_presence(SITE))
    fusion.serve(keys.fusion(SITE, "history"), lambda k, p: b"history")
    time.sleep(0.3)
    alerts.put(keys.detections(SITE, "west", "camera", "west-cam1"), b"from-alerts")
    alerts.declare_presence(keys.presence(SITE, "north", "camera", "north-cam1"))
    west.declare_presence(keys.presence(SITE, "west", "camera", "west-cam1"))
    own = _burst(west, keys.detections(SITE, "west", "camera", "west-cam1"), b"own")
    got = _collect_until(det, lambda r: r.payload == own[-1])
    assert [r.payload for r in got] == own
    pres = _collect_until(events, lambda e: e.key.endswith("/west-cam1"))
    assert all(not e.key.endswith("/north-cam1") for e in pres)
    # it may not even listen to the detections (only fusion's output), so a frozen CLI cannot stall them
    spy = alerts.subscribe(keys.all_detections(SITE))
    time.sleep(0.3)
    own = _burst(west, keys.detections(SITE, "west", "camera", "west-cam1"), b"again")
    _collect_until(det, lambda r: r.payload == own[-1])
    assert spy.drain() == []
    # what it may do: query the fusion history
    for _ in range(3):
        assert [r.payload for r in alerts.query(keys.fusion(SITE, "history"), timeout_s=3)] == [b"history"]


def test_only_the_operator_may_acknowledge_alerts(sessions):
    """A put on fusion/ack reaches fusion from the operator identity only (issue 16)."""
    fusion = sessions("fusion")
    inbox = fusion.subscribe(keys.fusion(SITE, "ack"))
    time.sleep(0.5)
    for cn in ("alerts", "ops", "rooftop-west"):
        _burst(sessions(cn), keys.fusion(SITE, "ack"), f"{cn}-ack".encode())
    sent = _burst(sessions("operator"), keys.fusion(SITE, "ack"), b"operator-ack")
    got = [r.payload for r in _collect_until(inbox, lambda r: r.payload == sent[-1])]
    assert sent[-1] in got
    assert all(p.startswith(b"operator-ack") for p in got), got


def test_the_console_identity_gets_camera_snapshots_and_the_alerts_one_does_not(sessions):
    """The web console (operator identity) subscribes to the camera agents' snapshot crops (issue 17);
    the read-only alerts identity may not, and a rooftop may not put another rooftop's snapshots."""
    console = sessions("operator")
    inbox = console.subscribe(keys.all_snapshots(SITE))
    spy = sessions("alerts").subscribe(keys.all_snapshots(SITE))
    time.sleep(0.5)
    _burst(sessions("rooftop-west"), keys.snapshot(SITE, "east", "east-cam1"), b"spoofed")
    sent = _burst(sessions("rooftop-west"), keys.snapshot(SITE, "west", "west-cam1"), b"snap")
    got = [r.payload for r in _collect_until(inbox, lambda r: r.payload == sent[-1])]
    assert all(p.startswith(b"snap") for p in got), got
    assert spy.drain() == []


def test_interop_identity_reads_alerts_and_owns_only_the_interop_keys(sessions):
    """The outward bridges' identity (sapient out, cot): alerts in, its status/token/cues out, nothing else."""
    fusion, bridge, ops = sessions("fusion"), sessions("interop"), sessions("ops")
    alerts_in = bridge.subscribe(keys.fusion(SITE, "alerts"))
    cues = fusion.subscribe(keys.interop(SITE, "sapient-out", "cue"))
    acks = fusion.subscribe(keys.fusion(SITE, "ack"))
    dets = fusion.subscribe(keys.all_detections(SITE))
    events = ops.watch_presence(f"uavfuse/{SITE}/**")
    bridge.serve(keys.interop(SITE, "sapient-out", "status"), lambda k, p: b"bridge-ok")
    bridge.declare_presence(keys.interop(SITE, "sapient-out", "service"))
    bridge.declare_presence(keys.presence(SITE, "west", "radar", "west-radar"))  # not its token
    time.sleep(0.5)
    sent = _burst(fusion, keys.fusion(SITE, "alerts"), b"alert-")
    assert [r.payload for r in _collect_until(alerts_in, lambda r: r.payload == sent[-1])] == sent
    cue = _burst(bridge, keys.interop(SITE, "sapient-out", "cue"), b"cue-")
    assert [r.payload for r in _collect_until(cues, lambda r: r.payload == cue[-1])] == cue
    _burst(bridge, keys.fusion(SITE, "ack"), b"bridge-ack")
    _burst(bridge, keys.detections(SITE, "west", "radar", "west-radar"), b"bridge-det")
    time.sleep(GRACE_S)
    assert acks.drain() == [] and dets.drain() == []
    for _ in range(3):
        assert [r.payload for r in ops.query(keys.interop(SITE, "sapient-out", "status"), timeout_s=3)] == [b"bridge-ok"]
    keys_seen = {e.key for e in _collect_until(events, lambda e: e.key.endswith("sapient-out/service"))}
    assert not any(k.endswith("/west-radar") for k in keys_seen), keys_seen


def test_alerts_ack_refuses_an_identity_other_than_the_operator(secure):
    certs = secure["certs"]
    res = subprocess.run(uavfuse_cmd("alerts", "ack", "1", "--by", "Jane", "--site", str(secure["dir"] / "site.toml")),
                         cwd=ROOT, capture_output=True, text=True, timeout=60,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin",
                              "UAVFUSE_TLS_CERT": str(certs / "alerts.crt"), "UAVFUSE_TLS_KEY": str(certs / "alerts.key")})
    assert res.returncode == 2 and "only the 'operator' identity may acknowledge" in res.stderr, res.stderr


def test_agents_get_their_frames_and_answer_status(sessions):
    west, sim, ops = sessions("rooftop-west"), sessions("simulator"), sessions("ops")
    frames = west.subscribe(keys.frames(SITE, "west", "camera", "west-cam1"))
    west.serve(keys.status(SITE, "west", "camera", "west-cam1"), lambda k, p: b"status-ok")
    time.sleep(0.3)
    sent = _burst(sim, keys.frames(SITE, "west", "camera", "west-cam1"), b"frame-")
    got = _collect_until(frames, lambda r: r.payload == sent[-1])
    assert [r.payload for r in got] == sent
    for _ in range(3):
        replies = ops.query(keys.status(SITE, "west", "camera", "west-cam1"), timeout_s=3)
        assert [r.payload for r in replies] == [b"status-ok"]


def test_rooftop_cannot_read_other_rooftops_or_feed_frames(sessions):
    west, east, sim = sessions("rooftop-west"), sessions("rooftop-east"), sessions("simulator")
    spy = west.subscribe(keys.all_detections(SITE))  # broader than west may see: denied as a whole
    frames = east.subscribe(keys.frames(SITE, "east", "camera", "east-cam1"))
    time.sleep(0.3)
    east.put(keys.detections(SITE, "east", "camera", "east-cam1"), b"east-det")
    west.put(keys.frames(SITE, "east", "camera", "east-cam1"), b"west-frame")  # only the simulator feeds frames
    sent = _burst(sim, keys.frames(SITE, "east", "camera", "east-cam1"), b"sim-frame")
    got = _collect_until(frames, lambda r: r.payload == sent[-1])
    assert [r.payload for r in got] == sent
    assert spy.drain() == []


# -- the generated files --------------------------------------------------------------------

def test_generated_router_config_is_a_valid_zenoh_config(secure):
    import zenoh

    res = _run("deploy", "acl", "--site", str(secure["dir"] / "site.toml"), "--format", "router")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["access_control"]["default_permission"] == "deny"
    zenoh.Config.from_json5(res.stdout)  # raises on an unknown or malformed field


def test_shipped_demo_acl_matches_the_demo_site(tmp_path):
    shipped = json.loads((ROOT / "deploy/secure/demo-acl.json").read_text())
    res = _run("deploy", "acl", "--site", str(ROOT / "deploy/sites/demo.toml"))
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout) == shipped, "regenerate with `uavfuse deploy acl --site deploy/sites/demo.toml`"


# -- the real fusion service in secure mode ---------------------------------------------------

@pytest.mark.slow
def test_secure_stack_fuses_real_rooftops_and_ignores_a_spoofing_one(secure, sessions, tmp_path):
    """Fusion (its own certificate via UAVFUSE_TLS_*) behind the TLS+ACL router: real alerts flow;
    rooftop-west posing as east-cam1 with a ghost target never reaches it."""
    import numpy as np

    from common.codec import decode, encode
    from common.messages import Alert
    from services.evaluation.synthetic import DetectionSynth, SyntheticTarget

    certs = secure["certs"]
    log = (tmp_path / "fusion.log").open("w")
    fusion = subprocess.Popen(
        uavfuse_cmd("fusion", "--site", str(secure["dir"] / "site.toml"), "--history-db", str(tmp_path / "h.sqlite")),
        cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "UAVFUSE_TLS_CERT": str(certs / "fusion.crt"),
             "UAVFUSE_TLS_KEY": str(certs / "fusion.key")})
    try:
        west, east, alerts, ops = (sessions(cn) for cn in ("rooftop-west", "rooftop-east", "alerts", "ops"))
        inbox = alerts.subscribe(keys.fusion(SITE, "alerts"))
        deadline = time.monotonic() + 30
        while not ops.alive(keys.fusion(SITE, "service"), 0.5):
            assert time.monotonic() < deadline and fusion.poll() is None, "secure fusion did not come up"
            time.sleep(0.2)
        synth = DetectionSynth(secure["site"], np.random.default_rng(5))
        t0 = time.time_ns()
        real = SyntheticTarget(1, "quadrotor", np.array([100.0, 70.0, 60.0]), np.array([1.0, 0.5, 0.0]), t0)
        ghost = SyntheticTarget(2, "helicopter", np.array([60.0, 110.0, 50.0]), np.zeros(3), t0)
        for roof, sess, kind, sid in (("west", west, "camera", "west-cam1"), ("east", east, "camera", "east-cam1"),
                                      ("west", west, "radar", "west-radar")):
            sess.declare_presence(keys.presence(SITE, roof, kind, sid))
        t_end, t = time.time() + 4.0, t0
        while time.time() < t_end:
            west.put(keys.detections(SITE, "west", "camera", "west-cam1"), encode(synth.camera("west-cam1", t, [real])))
            east.put(keys.detections(SITE, "east", "camera", "east-cam1"), encode(synth.camera("east-cam1", t, [real])))
            west.put(keys.detections(SITE, "west", "radar", "west-radar"), encode(synth.radar("west-radar", t, [real])))
            # the spoof: rooftop-west speaks for east-cam1 and invents a second target
            west.put(keys.detections(SITE, "east", "camera", "east-cam1"),
                     encode(synth.camera("east-cam1", t, [ghost])))
            t += 200_000_000
            time.sleep(max(0.0, (t - time.time_ns()) / 1e9))
        time.sleep(1.0)
        got = [decode(r.payload, Alert) for r in inbox.drain()]
        st = json.loads(ops.query(keys.fusion(SITE, "status"), timeout_s=3)[0].payload)
        print(f"\nsecure stack: {len(got)} alerts, labels {sorted({a.label for a in got})}, "
              f"fusion rejected {st['rejected']}, accepted {st['counters'].get('accepted')}")
        assert any(a.event == "new" and a.label == "quadrotor" for a in got), "no alert through the secure stack"
        near_ghost = [a for a in got if a.p_enu_m is not None
                      and np.linalg.norm(np.array(a.p_enu_m) - ghost.p0_enu_m) < 15.0]
        assert not near_ghost, "the spoofed target reached the fusion service"
        assert st["rejected_total"] == 0  # dropped at the router: fusion never even saw the spoof
    finally:
        stop_process(fusion)
        log.close()
        print((tmp_path / "fusion.log").read_text()[-2000:])


@pytest.mark.slow
def test_alerts_cli_with_its_own_certificate_shows_alerts(secure, sessions):
    from common.codec import encode
    from common.messages import Alert

    certs = secure["certs"]
    cli = subprocess.Popen(uavfuse_cmd("alerts", "--site", str(secure["dir"] / "site.toml"), "--json",
                                       "--duration", "6"), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin",
                                           "UAVFUSE_TLS_CERT": str(certs / "alerts.crt"),
                                           "UAVFUSE_TLS_KEY": str(certs / "alerts.key")})
    try:
        fusion = sessions("fusion")
        time.sleep(3.0)  # the CLI is up and subscribed
        for i in range(5):
            a = Alert(site=SITE, alert_id=100 + i, track_id=1, event="update", stamp_ns=time.time_ns(),
                      published_ns=time.time_ns(), p_enu_m=[100.0, 70.0, 60.0], label="quadrotor", confidence=0.9,
                      class_scores={"quadrotor": 0.9}, rule="max", sensors=["west-cam1"])
            fusion.put(keys.fusion(SITE, "alerts"), encode(a))
            time.sleep(0.1)
        out, err = cli.communicate(timeout=15)
    finally:
        stop_process(cli)
    shown = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert len(shown) == 5, f"the CLI showed {len(shown)} of 5 alerts (stderr: {err[-300:]})"


def test_notify_identity_reads_alerts_queries_history_and_owns_only_the_notify_keys(sessions):
    """The notify service's identity: alerts and the history in, its status/token out, no put anywhere."""
    fusion, notify, ops = sessions("fusion"), sessions("notify"), sessions("ops")
    alerts_in = notify.subscribe(keys.fusion(SITE, "alerts"))
    alerts_spy = ops.subscribe(keys.fusion(SITE, "alerts"))
    acks = fusion.subscribe(keys.fusion(SITE, "ack"))
    events = ops.watch_presence(f"uavfuse/{SITE}/**")
    fusion.serve(keys.fusion(SITE, "history"), lambda k, p: b"history-ok")
    notify.serve(keys.notify(SITE, "status"), lambda k, p: b"notify-ok")
    notify.declare_presence(keys.notify(SITE, "service"))
    notify.declare_presence(keys.fusion(SITE, "service"))  # not its token
    time.sleep(0.5)
    sent = _burst(fusion, keys.fusion(SITE, "alerts"), b"alert-")
    assert [r.payload for r in _collect_until(alerts_in, lambda r: r.payload == sent[-1])] == sent
    _collect_until(alerts_spy, lambda r: r.payload == sent[-1])
    assert [r.payload for r in notify.query(keys.fusion(SITE, "history"), timeout_s=3)] == [b"history-ok"]
    _burst(notify, keys.fusion(SITE, "alerts"), b"forged-")
    _burst(notify, keys.fusion(SITE, "ack"), b"notify-ack")
    time.sleep(GRACE_S)
    assert alerts_spy.drain() == [] and acks.drain() == []
    assert [r.payload for r in ops.query(keys.notify(SITE, "status"), timeout_s=3)] == [b"notify-ok"]
    keys_seen = {e.key for e in _collect_until(events, lambda e: e.key.endswith("notify/service"))}
    assert not any(k.endswith("fusion/service") for k in keys_seen), keys_seen
