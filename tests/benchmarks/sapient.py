"""SAPIENT bridges benchmark: 200 tracks at 10 Hz through ``sapient out``; ``sapient in`` ingest rate.

Part 1 (issue 18: "200 tracks updated at 10 Hz leave the SAPIENT bridge with <= 20 ms added
latency p99"): a real router, ``uavfuse sapient out`` and a peer DMM (this file's ``peer``
mode: acknowledges the Registration, stamps each DetectionReport's arrival) as separate
processes; this process publishes a ``TrackList`` of 200 confirmed tracks every 100 ms on
fusion's key, its tracks stamped with an id of the update (the report's associated-detection
timestamp carries it through) and the instant of the put recorded (building and encoding
the TrackList is the publisher's, not the bridge's). Latency = arrival at the peer's socket - put on Zenoh: the
bridge's added latency plus one Zenoh hop (~0.5 ms here). Then, in the same run, the same
frames (as the peer captured them) are written by a raw socket to a raw reader: the
throughput of the bytes alone, for scale.

Part 2 ("sapient in ingests >= 5,000 DetectionReports/s"): ``uavfuse sapient in`` as a process;
a client registers as a mapped node and writes N DetectionReports as fast as TCP takes them
(one object per scan, the worst case: one RadarDetections per report; and 10 objects per
scan); a Zenoh subscriber counts the detections published. Rate = reports / (last detection
seen - first report sent).

Writes ``tests/benchmarks/results/sapient.json`` and ``sapient.md``. ``--quick``: shorter.
"""

from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np

from tests.conftest import free_port, start_router, stop_process, uavfuse_cmd, wait_port

ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
PRIO = ["nice", "-n", "-10"] if os.geteuid() == 0 else []  # as the notify benchmark: the box is shared and loaded


def cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used (``/proc/<pid>/stat``)."""
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
SITE = ROOT / "deploy" / "sites" / "demo.toml"
NODE = "3b0f1e9a-5c2d-4e8f-9a1b-7c6d5e4f3a21"


# -- the peer DMM (a process of its own) ------------------------------------------------
def peer(port: int, out: str, capture: str) -> None:
    from services.interop.sapient_pb.bsi_flex_335_v2_0 import sapient_message_pb2
    from tests.integration.sapient_dmm import registration_ack_frame, split_frames

    srv = socket.create_server(("127.0.0.1", port))
    srv.settimeout(0.5)
    print("listening", flush=True)
    rows, cap = [], open(capture, "wb")
    while not os.path.exists(out + ".stop"):
        try:
            conn, _ = srv.accept()  # the first may be a port probe that closes at once
        except TimeoutError:
            continue
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(0.5)
        buf = b""
        while not os.path.exists(out + ".stop"):
            try:
                data = conn.recv(1 << 20)
            except TimeoutError:
                continue
            if not data:
                break
            now = time.time_ns()
            bodies, buf = split_frames(buf + data)
            for body in bodies:
                m = sapient_message_pb2.SapientMessage.FromString(body)
                kind = m.WhichOneof("content")
                if kind == "registration":
                    conn.sendall(registration_ack_frame())
                elif kind == "detection_report":
                    rows.append((now, m.detection_report.associated_detection[0].timestamp.ToNanoseconds()))
                    cap.write(struct.pack("<I", len(body)) + body)
        conn.close()
    cap.close()
    Path(out).write_text(json.dumps(rows))


def tracklist(n: int, t_ns: int, rng):
    from common.messages import FusedTrack, TrackList

    tracks = [FusedTrack(track_id=i, stamp_ns=t_ns, p_enu_m=[float(x) for x in rng.uniform([-300, -300, 20],
                                                                                            [300, 300, 150])],
                         cov_enu_m2=[4.0, 0, 0, 0, 4.0, 0, 0, 0, 2.0], v_enu_mps=[3.0, 1.0, 0.0], label="quadrotor",
                         class_scores={"quadrotor": 0.8, "bird": 0.1, "helicopter": 0.1}, rule="max",
                         sensors=["west-cam1", "west-radar"], state="confirmed") for i in range(n)]
    return TrackList(site="demo", stamp_ns=t_ns, tracks=tracks)


def raw_throughput(capture: bytes) -> dict:
    """The captured frames through a plain socket pair on loopback: frames/s and MB/s."""
    import threading

    srv = socket.create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]
    got = [0]

    def reader():
        c, _ = srv.accept()
        while True:
            d = c.recv(1 << 20)
            if not d:
                break
            got[0] += len(d)

    th = threading.Thread(target=reader)
    th.start()
    s = socket.create_connection(("127.0.0.1", port))
    frames = capture.count(b"") and None
    t0 = time.perf_counter()
    for _ in range(5):
        s.sendall(capture)
    s.close()
    th.join()
    dt = time.perf_counter() - t0
    n = 0
    pos = 0
    while pos + 4 <= len(capture):
        (ln,) = struct.unpack_from("<I", capture, pos)
        pos += 4 + ln
        n += 1
    del frames
    return {"frames_per_s": round(5 * n / dt), "mb_per_s": round(got[0] / dt / 1e6, 1), "frame_bytes": round(len(capture) / max(n, 1))}


def part_out(endpoint: str, tmp: Path, seconds: float) -> dict:
    from common import keys
    from common.bus import Bus
    from common.codec import encode
    from common.config import BusSettings

    port = free_port()
    out, capture = tmp / "peer.json", tmp / "frames.bin"
    p = subprocess.Popen(PRIO + [sys.executable, str(Path(__file__)), "peer", str(port), str(out), str(capture)], cwd=ROOT,
                         env=ENV, stdout=subprocess.PIPE, text=True)
    wait_port(port)
    bridge = subprocess.Popen(PRIO + uavfuse_cmd("sapient", "out", "--site", str(SITE), "--connect", endpoint, "--dmm",
                                          f"127.0.0.1:{port}", "--status-period", "5", "--log-level", "warning"),
                              cwd=ROOT, env=ENV)
    rng = np.random.default_rng(1)
    sent, put_ns = 0, {}
    try:
        with Bus(BusSettings(connect=[endpoint])) as bus:
            key = keys.fusion("demo", "tracks")
            deadline = time.monotonic() + 30
            while not bus.alive(keys.interop("demo", "sapient-out", "service"), 0.5) and time.monotonic() < deadline:
                pass
            time.sleep(1.0)
            cpu0 = cpu_s(bridge.pid)
            base = tracklist(200, 0, rng)
            t_next = time.monotonic()
            t_end = t_next + seconds
            while time.monotonic() < t_end:
                now = time.time_ns()
                q = rng.uniform(0.6, 0.95, 200)  # new scores every update: no cache in the bridge helps
                tl = base.model_copy(update={"stamp_ns": now, "tracks": [t.model_copy(update={
                    "stamp_ns": now, "class_scores": {"quadrotor": float(q[i]), "bird": float(1 - q[i])}})
                    for i, t in enumerate(base.tracks)]})
                payload = encode(tl)
                put_ns[now] = time.time_ns()  # the publish instant: building this TrackList is not the bridge's
                bus.put(key, payload, fanout=True)
                sent += 1
                t_next += 0.1
                time.sleep(max(0.0, t_next - time.monotonic()))
            time.sleep(2.0)
            cpu_used = cpu_s(bridge.pid) - cpu0
            import json as _json

            st = _json.loads(bus.query(keys.interop("demo", "sapient-out", "status"), 5)[0].payload)
    finally:
        (tmp / "peer.json.stop").write_text("")
        stop_process(bridge)
        p.wait(30)
    rows = json.loads(out.read_text())
    lat = np.array([(a - put_ns[b]) / 1e6 for a, b in rows])  # arrival at the DMM - put on Zenoh
    first: dict[int, float] = {}
    for a, b in rows:  # each update's first report: what comes before the building (Zenoh, the decode)
        first[b] = min(first.get(b, 1e18), (a - put_ns[b]) / 1e6)
    first_ms = np.array(list(first.values()))[len(first) // 10:]
    warm = lat[len(lat) // 10:]  # the first second: connection set-up, imports
    raw = raw_throughput(capture.read_bytes())
    return {"tracklists_sent": sent, "reports_expected": sent * 200, "reports_received": len(rows),
            "latency_ms": {"p50": round(float(np.percentile(warm, 50)), 2), "p99": round(float(np.percentile(warm, 99)), 2),
                           "max": round(float(warm.max()), 2)},
            "first_report_of_update_ms": {"p50": round(float(np.percentile(first_ms, 50)), 2),
                                          "p99": round(float(np.percentile(first_ms, 99)), 2)},
            "needed_frames_per_s": 2000, "raw_socket": raw,
            "tracklists_superseded": st["counters"].get("tracklists_superseded", 0),
            "bridge_cpu_ms_per_tracklist": round(cpu_used * 1e3 / max(sent - st["counters"].get(
                "tracklists_superseded", 0), 1), 2),
            "bridge_cpu_us_per_report": round(cpu_used * 1e6 / max(len(rows), 1), 1)}


def part_in(endpoint: str, count: int, per_scan: int) -> dict:
    from common import keys
    from common.bus import Bus
    from common.config import BusSettings, load_site
    from common.geodesy import enu2geodetic
    from services.interop.sapient_geo import metres_per_deg
    from tests.integration.sapient_node import frame, registration, report

    site = load_site(SITE)
    o = site.site.origin
    m_e, m_n = metres_per_deg(o.lat_deg, o.lon_deg, o.alt_m)
    port = free_port()
    dmm = subprocess.Popen(PRIO + uavfuse_cmd("sapient", "in", "--site", str(SITE), "--connect", endpoint, "--listen",
                                       f"127.0.0.1:{port}", "--sensor", f"{NODE}=east-radar", "--log-level", "warning"),
                           cwd=ROOT, env=ENV)
    wait_port(port, 30)
    rng = np.random.default_rng(2)
    t0 = time.time_ns()
    frames = []
    for i in range(count):
        lat, lon, alt = enu2geodetic(rng.uniform([50, 50, 30], [150, 120, 100]), o.lat_deg, o.lon_deg, o.alt_m)
        frames.append(frame(report(NODE, lat, lon, alt, "01JBBBBBBBBBBBBBBBBBBBBBBB", 2.0, t0 + (i // per_scan) * 1000,
                                   m_e, m_n)))
    try:
        with Bus(BusSettings(connect=[endpoint])) as bus:
            stream = bus.subscribe_stream(keys.detections("demo", "east", "radar", "east-radar"), 65536)
            s = socket.create_connection(("127.0.0.1", port))
            s.sendall(frame(registration(NODE)))
            time.sleep(1.0)
            from common.codec import decode
            from common.messages import RadarDetections

            seen, last = 0, None
            cpu0 = cpu_s(dmm.pid)
            start = time.monotonic()
            blob = b"".join(frames)
            s.sendall(blob)
            deadline = time.monotonic() + 120
            while seen < count and time.monotonic() < deadline:
                for _k, payload, _t in stream.drain_wait(0.2):
                    seen += len(decode(payload, RadarDetections).detections)
                    last = time.monotonic()
            cpu_used = cpu_s(dmm.pid) - cpu0
            s.close()
    finally:
        stop_process(dmm)
    dt = (last or time.monotonic()) - start
    return {"reports": count, "per_scan": per_scan, "detections_seen": seen, "seconds": round(dt, 3),
            "reports_per_s": round(seen / dt), "cpu_us_per_report": round(cpu_used * 1e6 / max(seen, 1), 1),
            "reports_per_cpu_s": round(seen / max(cpu_used, 1e-9))}


def _router(port: int) -> subprocess.Popen:
    proc = subprocess.Popen(PRIO + uavfuse_cmd("router", "--listen", f"tcp/127.0.0.1:{port}"), cwd=ROOT, env=ENV,
                            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    wait_port(port)
    return proc


def main(argv: list[str]) -> int:
    if argv and argv[0] == "peer":
        peer(int(argv[1]), argv[2], argv[3])
        return 0
    quick = "--quick" in argv
    import tempfile

    load = os.getloadavg()
    port = free_port()
    router = start_router(port, *()) if not PRIO else _router(port)
    endpoint = f"tcp/127.0.0.1:{port}"
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = part_out(endpoint, Path(tmp), 10.0 if quick else 30.0)
        ins = [part_in(endpoint, 5000 if quick else 20000, 1), part_in(endpoint, 5000 if quick else 20000, 10)]
    finally:
        stop_process(router)
    res = {"load_avg_before": [round(x, 1) for x in load], "load_avg_after": [round(x, 1) for x in os.getloadavg()],
           "cpus": os.cpu_count(), "sapient_out": out, "sapient_in": ins}
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "sapient.json").write_text(json.dumps(res, indent=1))
    lo = out["latency_ms"]
    md = ["## SAPIENT bridges (issue 18)", "",
          f"Machine: {os.cpu_count()} cores, load average {res['load_avg_before'][0]} before, "
          f"{res['load_avg_after'][0]} after (shared machine).", "",
          "| figure | value | target |", "|---|---|---|",
          f"| `sapient out`: 200 tracks at 10 Hz, publish on Zenoh -> DMM socket, p50 / p99 / max | "
          f"{lo['p50']} / {lo['p99']} / {lo['max']} ms | p99 <= 20 ms |",
          f"| the first report of each update (Zenoh hop, decode: before any building), p50 / p99 | "
          f"{out['first_report_of_update_ms']['p50']} / {out['first_report_of_update_ms']['p99']} ms | |",
          f"| reports received / expected (TrackLists superseded by a newer one while the bridge was behind) | "
          f"{out['reports_received']} / {out['reports_expected']} ({out['tracklists_superseded']}) | all |",
          f"| `sapient out` CPU per TrackList of 200 (per report) | {out['bridge_cpu_ms_per_tracklist']} ms "
          f"({out['bridge_cpu_us_per_report']} us) | (100 ms of one core per update would be the limit) |",
          f"| raw socket, the same frames ({out['raw_socket']['frame_bytes']} B each) | "
          f"{out['raw_socket']['frames_per_s']} frames/s, {out['raw_socket']['mb_per_s']} MB/s | (2,000 frames/s needed) |"]
    for r in ins:
        md.append(f"| `sapient in`: {r['reports']} DetectionReports, {r['per_scan']} per scan | "
                  f"{r['reports_per_s']} reports/s wall ({r['detections_seen']} detections published); "
                  f"{r['cpu_us_per_report']} us CPU each = {r['reports_per_cpu_s']} per CPU-second | >= 5,000/s |")
    (HERE / "results" / "sapient.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
