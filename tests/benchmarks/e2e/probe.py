"""Child processes of the fusion-ingest probe (driven by :mod:`tests.benchmarks.e2e.ladders`).

Two child roles (``python -m tests.benchmarks.e2e.probe ROLE ...``), both clients of the router:

* ``flood`` -- the publisher. Builds one valid :class:`CameraDetections` or
  :class:`RadarDetections` template per sensor of the site (detections of a few targets over
  the site, through the shared sensor models: :class:`services.evaluation.synthetic.DetectionSynth`),
  encodes each once, and then, per step asked for on stdin, puts them round-robin over the
  sensors at a given rate. Before each put the template's ``stamp_ns`` and ``seq`` are
  rewritten in place (both are encoded as msgpack uint64, 8 bytes at a fixed offset), so every
  message is stamped at its send time and the publisher itself costs a few microseconds per
  message, not an encode. Puts are reliable with congestion control BLOCK (raw zenoh-python
  publishers, one per sensor key; the same publisher serves both subscribers compared).
* ``count`` -- the peer subscriber: raw zenoh-python, a callback that only counts (no decode,
  no copy), on the same key expression the fusion service subscribes to.
* ``drain`` -- the fusion service's receive path alone (:meth:`common.bus.Bus.subscribe_stream`,
  drained in bulk, payloads copied out, counted; no decode): where the receive path stands
  between raw and the service.

Protocol on stdin/stdout (one line each, JSON replies)::

    flood:  -> "ready {sizes json}"   <- "step RATE_PER_S DURATION_S MAX_MESSAGES"   -> {"sent": ...}
    count, drain:  -> "ready"         <- "snap" (counts since the last snap)          -> {"n": ...}

``RATE_PER_S`` 0 means as fast as the publisher can. :func:`per_message_costs` replays the
same templates in one process to split a fusion message's CPU into decode / admit / steps.
"""

from __future__ import annotations

import json
import struct
import sys
import threading
import time
from pathlib import Path

__all__ = ["build_templates", "main", "per_message_costs"]

SEQ_BASE = 1 << 40  # a seq this large is encoded as a uint64 (0xcf + 8 bytes) like the stamp


def _raw_session(endpoint: str):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def _uint64_offset(payload: bytes, field: str) -> int:
    """Byte offset of the 8-byte big-endian value of a uint64 ``field`` in a msgpack map."""
    import msgpack

    tag = msgpack.packb(field) + b"\xcf"
    i = payload.find(tag)
    if i < 0 or payload.find(tag, i + 1) >= 0:
        raise ValueError(f"field {field!r} not found once as a uint64")
    return i + len(tag)


def build_templates(site, n_targets: int = 3, seed: int = 1) -> list[dict]:
    """One encoded detections message per sensor of ``site``.

    Returns a list of {"key", "sensor", "kind", "payload" (bytearray), "stamp_at", "seq_at"}:
    the key the sensor's agent publishes on, and the byte offsets of ``stamp_ns`` and ``seq``.
    Camera detections carry an appearance vector (``DESCRIPTOR_DIM`` components, unit norm, as
    ``appearance_i8``) as the camera agent's do.
    Targets hover over the centroid of the rooftops at 45-60 m, so most sensors see some.
    """
    import numpy as np

    from common import keys
    from common.codec import encode, pack_appearance
    from services.camera.appearance import DESCRIPTOR_DIM
    from services.evaluation.synthetic import DetectionSynth, SyntheticTarget

    rng = np.random.default_rng(seed)
    synth = DetectionSynth(site, rng)
    centre = np.mean([r.enu_m for r in site.rooftops], axis=0)
    classes = ("quadrotor", "helicopter", "bird")
    targets = [SyntheticTarget(i + 1, classes[i % 3],
                               np.array([centre[0] + 15.0 * (i - 1), centre[1] + 10.0 * (i % 2), 45.0 + 5.0 * i]),
                               np.zeros(3)) for i in range(n_targets)]
    t_ns = time.time_ns()
    out = []
    for kind, sensors in (("camera", site.cameras), ("radar", site.radars)):
        for s in sensors:
            msg = (synth.camera if kind == "camera" else synth.radar)(s.id, t_ns, targets)
            if kind == "camera":  # the camera agent sends each detection's appearance vector too
                dets = []
                for d in msg.detections:
                    f = rng.random(DESCRIPTOR_DIM)
                    dets.append(d.model_copy(update={"appearance_i8": pack_appearance(f / np.linalg.norm(f))}))
                msg = msg.model_copy(update={"detections": dets})
            payload = encode(msg.model_copy(update={"seq": SEQ_BASE}))
            out.append({"key": keys.detections(site.site.name, s.rooftop, kind, s.id), "sensor": s.id, "kind": kind,
                        "detections": len(msg.detections), "payload": bytearray(payload),
                        "stamp_at": _uint64_offset(payload, "stamp_ns"), "seq_at": _uint64_offset(payload, "seq")})
    return out


def role_flood(endpoint: str, site_path: str) -> int:
    import zenoh

    from common.config import load_site

    site = load_site(site_path)
    templates = build_templates(site)
    pack = struct.pack_into
    with _raw_session(endpoint) as session:
        pubs = [session.declare_publisher(t["key"], congestion_control=zenoh.CongestionControl.BLOCK,
                                          reliability=zenoh.Reliability.RELIABLE) for t in templates]
        sizes = {t["sensor"]: {"kind": t["kind"], "bytes": len(t["payload"]), "detections": t["detections"]}
                 for t in templates}
        print("ready " + json.dumps(sizes), flush=True)
        seq = [0] * len(templates)
        for line in sys.stdin:
            parts = line.split()
            if not parts or parts[0] != "step":
                break
            rate, duration_s, max_n = float(parts[1]), float(parts[2]), int(parts[3])
            n, k, nt = 0, 0, len(templates)
            t_start = time.perf_counter()
            t_end = t_start + duration_s
            first_ns = time.time_ns()
            while n < max_n:
                now = time.perf_counter()
                if now >= t_end:
                    break
                due = max_n if rate <= 0 else min(max_n, int((now - t_start) * rate) + 1)
                if n >= due:
                    time.sleep(min(0.001, (due - n + 1) / rate))
                    continue
                while n < due:
                    t = templates[k]
                    buf = t["payload"]
                    pack(">Q", buf, t["stamp_at"], time.time_ns())
                    pack(">Q", buf, t["seq_at"], SEQ_BASE + seq[k])
                    seq[k] += 1
                    pubs[k].put(bytes(buf))
                    n += 1
                    k = k + 1 if k + 1 < nt else 0
                    if rate <= 0 and (n & 255) == 0 and time.perf_counter() >= t_end:
                        break
            wall_s = time.perf_counter() - t_start
            print(json.dumps({"sent": n, "wall_s": round(wall_s, 4), "send_rate_per_s": round(n / wall_s, 1),
                              "first_ns": first_ns, "last_ns": time.time_ns()}), flush=True)
        for p in pubs:
            p.undeclare()
    return 0


def _answer_snaps(lock: threading.Lock, state: dict) -> None:
    """Answer each "snap" on stdin with the counts since the last one; return at anything else."""
    for line in sys.stdin:
        if line.strip() != "snap":
            break
        with lock:
            print(json.dumps(state), flush=True)
            state.update(n=0, first_ns=0, last_ns=0, bytes=0)


def _count(lock: threading.Lock, state: dict, n: int, n_bytes: int) -> None:
    t = time.time_ns()
    with lock:
        if state["n"] == 0:
            state["first_ns"] = t
        state["n"] += n
        state["last_ns"] = t
        state["bytes"] += n_bytes


def role_count(endpoint: str, key_expr: str) -> int:
    lock = threading.Lock()
    state = {"n": 0, "first_ns": 0, "last_ns": 0, "bytes": 0}

    def on_sample(sample):  # counts only: the least a Python subscriber can do
        _count(lock, state, 1, len(sample.payload))

    with _raw_session(endpoint) as session:
        sub = session.declare_subscriber(key_expr, on_sample)
        print("ready", flush=True)
        _answer_snaps(lock, state)
        sub.undeclare()
    return 0


def role_drain(endpoint: str, key_expr: str) -> int:
    """The fusion service's receive path alone: :meth:`Bus.subscribe_stream`, drained and counted."""
    from common.bus import Bus
    from common.config import BusSettings

    lock = threading.Lock()
    state = {"n": 0, "first_ns": 0, "last_ns": 0, "bytes": 0}
    with Bus(BusSettings(connect=[endpoint])) as bus:
        stream = bus.subscribe_stream(key_expr, 4096)
        snaps = threading.Thread(target=_answer_snaps, args=(lock, state), daemon=True)
        print("ready", flush=True)
        snaps.start()
        while snaps.is_alive():
            batch = stream.drain_wait(0.05)
            if batch:
                _count(lock, state, len(batch), sum(len(p) for _, p, _ in batch))
    return 0


def per_message_costs(site_path: Path, rate_per_s: float = 20000.0, n: int = 20000) -> dict:
    """Where a fusion message's time goes, in this process: decode, admit, and the engine steps.

    The flood's templates are replayed through the service's decoder
    (:func:`common.codec.decode_fast`) and the real engine
    (:func:`services.fusion.engine.build_engine`) on a simulated clock: message ``i`` is
    stamped and arrives at ``t0 + i / rate_per_s``, the engine steps every 20 ms of that clock
    (as the service's loop does). Returns microseconds of thread CPU per message for each
    stage, the pydantic decoder's (:func:`common.codec.decode`, the former path) beside it,
    and how many of the messages the engine fused (the rest are ``over_rate``: the site's
    sensors are configured far slower than ``rate_per_s / 6``).
    """
    from common.codec import decode, decode_fast
    from common.config import load_site
    from common.messages import CameraDetections, RadarDetections
    from services.fusion.engine import build_engine

    site = load_site(site_path)
    engine = build_engine(site, Path(site_path).resolve().parent)
    templates = build_templates(site)
    t0 = time.time_ns()
    dt_ns, step_ns = int(1e9 / rate_per_s), 20_000_000
    cost = {"decode": 0.0, "admit": 0.0, "step": 0.0}
    pydantic_s = 0.0
    next_step = t0 + step_ns
    clock = time.thread_time
    for i in range(n):
        t = templates[i % len(templates)]
        stamp = t0 + i * dt_ns
        buf = t["payload"]
        struct.pack_into(">Q", buf, t["stamp_at"], stamp)
        struct.pack_into(">Q", buf, t["seq_at"], SEQ_BASE + i // len(templates))
        payload = bytes(buf)
        model = CameraDetections if t["kind"] == "camera" else RadarDetections
        a = clock()
        msg = decode_fast(payload, model)
        b = clock()
        (engine.admit_camera if t["kind"] == "camera" else engine.admit_radar)(msg, stamp)
        c = clock()
        cost["decode"] += b - a
        cost["admit"] += c - b
        if stamp >= next_step:
            engine.step(stamp)
            cost["step"] += clock() - c
            next_step += step_ns
        d = clock()
        decode(payload, model)
        pydantic_s += clock() - d
    out = {k: round(v / n * 1e6, 1) for k, v in cost.items()}
    out["total"] = round(sum(cost.values()) / n * 1e6, 1)
    al = engine.aligner
    out.update(rate_per_s=rate_per_s, messages=n, tracks_end=len(engine.tracker.tracks),
               decode_pydantic=round(pydantic_s / n * 1e6, 1), fused=sum(al.released.values()),
               over_rate=sum(al.over_rate.values()), pending=al.pending())
    return out


def main(argv: list[str]) -> int:
    if argv[:1] == ["flood"]:
        return role_flood(argv[1], argv[2])
    if argv[:1] == ["count"]:
        return role_count(argv[1], argv[2])
    if argv[:1] == ["drain"]:
        return role_drain(argv[1], argv[2])
    print("usage: python -m tests.benchmarks.e2e.probe flood ENDPOINT SITE | count|drain ENDPOINT KEY_EXPR",
          file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
