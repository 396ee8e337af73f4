"""Bus throughput: uavfuse's :class:`common.bus.Bus` against raw zenoh-python, same sizes.

Three processes per measurement, on loopback TCP: a router (``uavfuse router``), a
subscriber and a publisher. The publisher puts as fast as it can for ``--seconds`` (reliable,
congestion control BLOCK, so nothing is dropped); the subscriber counts what arrives. The
rate is counted at the subscriber between its first and last sample.

* ``bus``  -- publisher ``Bus.put`` (declared publisher), subscriber ``Bus.subscribe`` with the
  project's Inbox drained by a worker thread (what every service does);
* ``raw``  -- ``zenoh.open`` + ``declare_publisher().put`` and a callback subscriber that
  only counts (the peer: the least a Python subscriber can do);
* ``raw_copy`` -- the raw subscriber that also copies each payload out to a deque (what any
  subscriber that hands samples to another thread must at least do), to show where the
  Bus's cost is: copying out vs its queue and worker thread.

Sizes: 200 B (an alert), 2 kB (a detections message), 20 kB, 200 kB (a JPEG frame) and
3 MB (a radar dwell). Writes ``tests/benchmarks/results/bus.json`` and ``bus.md``.

    python -m benchmarks.bus [--seconds 2] [--sizes 200,2000,...]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
KEY = "uavfuse/bench/roof/camera/c0/detections"
SIZES = (200, 2_000, 20_000, 200_000, 3_000_000)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _raw_config(endpoint: str):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def role_sub(impl: str, endpoint: str) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    n, first, last, nbytes = 0, 0, 0, 0
    if impl in ("raw", "raw_copy"):
        import collections

        import zenoh

        lock = threading.Lock()
        keep = collections.deque(maxlen=1024)
        copy = impl == "raw_copy"
        state = [0, 0, 0, 0]

        def cb(sample):
            t = time.perf_counter_ns()
            with lock:
                if state[0] == 0:
                    state[1] = t
                state[0] += 1
                state[2] = t
                state[3] += len(sample.payload)
            if copy:
                keep.append(sample.payload.to_bytes())

        with zenoh.open(_raw_config(endpoint)) as s:
            sub = s.declare_subscriber(KEY, cb)
            print("ready", flush=True)
            stop.wait()
            sub.undeclare()
        n, first, last, nbytes = state
    else:
        from common.bus import Bus
        from common.config import BusSettings

        with Bus(BusSettings(connect=[endpoint])) as bus:
            box = bus.subscribe(KEY)
            print("ready", flush=True)
            while not stop.is_set():
                item = box.get(0.1)
                if item is None:
                    continue
                batch = [item, *box.drain()]
                t = time.perf_counter_ns()
                if n == 0:
                    first = t
                n += len(batch)
                last = t
                nbytes += sum(len(r.payload) for r in batch)
    print(json.dumps({"n": n, "first_ns": first, "last_ns": last, "bytes": nbytes}), flush=True)
    return 0


def role_pub(impl: str, endpoint: str, size: int, seconds: float) -> int:
    payload = os.urandom(size)
    sent = 0
    if impl in ("raw", "raw_copy"):
        import zenoh

        with zenoh.open(_raw_config(endpoint)) as s:
            pub = s.declare_publisher(KEY, congestion_control=zenoh.CongestionControl.BLOCK,
                                      reliability=zenoh.Reliability.RELIABLE)
            time.sleep(0.5)
            end = time.perf_counter() + seconds
            while time.perf_counter() < end:
                pub.put(payload)
                sent += 1
            time.sleep(0.5)
    else:
        from common.bus import Bus
        from common.config import BusSettings

        with Bus(BusSettings(connect=[endpoint])) as bus:
            bus.publisher(KEY)
            time.sleep(0.5)
            end = time.perf_counter() + seconds
            while time.perf_counter() < end:
                bus.put(KEY, payload)
                sent += 1
            time.sleep(0.5)
    print(json.dumps({"sent": sent}), flush=True)
    return 0


def measure(impl: str, size: int, seconds: float) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = subprocess.Popen([sys.executable, "-m", "services.cli", "router", "--listen", ep, "--log-level", "error"],
                              cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.05)
        sub = subprocess.Popen([sys.executable, "-m", "benchmarks.bus", "--role", "sub", "--impl", impl, "--endpoint", ep],
                               cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
        assert sub.stdout.readline().strip() == "ready"
        pub = subprocess.run([sys.executable, "-m", "benchmarks.bus", "--role", "pub", "--impl", impl, "--endpoint", ep,
                              "--size", str(size), "--seconds", str(seconds)], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=seconds + 60)
        sent = json.loads(pub.stdout.strip().splitlines()[-1])["sent"]
        time.sleep(0.3)
        sub.send_signal(signal.SIGTERM)
        got = json.loads(sub.communicate(timeout=20)[0].strip().splitlines()[-1])
    finally:
        router.terminate()
        router.wait(10)
    span_s = max((got["last_ns"] - got["first_ns"]) / 1e9, 1e-9)
    rate = (got["n"] - 1) / span_s if got["n"] > 1 else 0.0
    return {"impl": impl, "size_bytes": size, "sent": sent, "received": got["n"], "msgs_per_s": round(rate, 1),
            "MB_per_s": round(rate * size / 1e6, 2), "lost": sent - got["n"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--role", choices=["sub", "pub"])
    p.add_argument("--impl", choices=["bus", "raw", "raw_copy"], default="bus")
    p.add_argument("--endpoint")
    p.add_argument("--size", type=int, default=200)
    p.add_argument("--seconds", type=float, default=2.0)
    p.add_argument("--sizes", default=",".join(map(str, SIZES)))
    args = p.parse_args(argv)
    if args.role == "sub":
        return role_sub(args.impl, args.endpoint)
    if args.role == "pub":
        return role_pub(args.impl, args.endpoint, args.size, args.seconds)
    rows = []
    for size in (int(s) for s in args.sizes.split(",")):
        for impl in ("raw", "raw_copy", "bus"):
            r = measure(impl, size, args.seconds)
            rows.append(r)
            print(json.dumps(r), flush=True)
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    (out / "bus.json").write_text(json.dumps({"machine": platform.platform(), "cpus": os.cpu_count(),
                                              "seconds": args.seconds, "rows": rows}, indent=1))
    md = ["## Bus throughput (uavfuse Bus vs raw zenoh-python)", "",
          f"Router, publisher and subscriber as separate processes on loopback TCP, reliable + BLOCK, "
          f"{args.seconds:g} s of puts per cell, rate counted at the subscriber "
          "(`python -m benchmarks.bus`).", "",
          "| size | raw zenoh msgs/s | raw + copy-out msgs/s | Bus msgs/s | Bus / raw | raw MB/s | Bus MB/s | "
          "lost (raw/copy/Bus) |", "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    by = {(r["impl"], r["size_bytes"]): r for r in rows}
    for size in sorted({r["size_bytes"] for r in rows}):
        raw, cp, bus = by[("raw", size)], by[("raw_copy", size)], by[("bus", size)]
        ratio = bus["msgs_per_s"] / raw["msgs_per_s"] if raw["msgs_per_s"] else float("nan")
        md.append(f"| {size:,} B | {raw['msgs_per_s']:,.0f} | {cp['msgs_per_s']:,.0f} | {bus['msgs_per_s']:,.0f} | "
                  f"{ratio:.2f} | {raw['MB_per_s']:,.1f} | {bus['MB_per_s']:,.1f} | "
                  f"{raw['lost']}/{cp['lost']}/{bus['lost']} |")
    (out / "bus.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
