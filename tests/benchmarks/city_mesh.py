"""City router mesh: messages per second from one district to another through the core, beside one router.

Real router processes (``uavfuse city router``): a core and two district routers peered
with it. A publisher (the uavfuse Bus, BLOCK congestion control, 200 B and 2 KB payloads)
connects to the west district router and a subscriber to the east one, so every message
crosses west -> core -> east; the peer in the same run is the same pair on one router (the
core alone). Rate = messages received / (last - first arrival) at the subscriber; loss =
published - received. Writes ``results/city_mesh.json`` and ``results/city_mesh.md``.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common.bus import Bus
from common.config import BusSettings
from simulators.city_layout import city_site_toml, two_district_city_toml
from tests.conftest import free_port, wait_port

OUT = Path(__file__).resolve().parent / "results"
N = 20_000
SIZES = (200, 2000)


def _rate(pub_ep: str, sub_ep: str, size: int) -> dict:
    got, first, last = [0], [0.0], [0.0]
    done = threading.Event()
    with Bus(BusSettings(connect=[sub_ep])) as sub_bus, Bus(BusSettings(connect=[pub_ep])) as pub_bus:
        stream = sub_bus.subscribe_stream("bench/mesh", capacity=65536)

        def drain():
            while not done.is_set() or got[0] < N:
                batch = stream.drain_wait(0.05, 65536)
                if batch:
                    now = time.perf_counter()
                    first[0] = first[0] or now
                    last[0] = now
                    got[0] += len(batch)
                elif done.is_set() and time.perf_counter() - last[0] > 2.0:
                    return

        t = threading.Thread(target=drain)
        t.start()
        time.sleep(1.0)  # the subscription reaches the routers
        pub = pub_bus.publisher("bench/mesh")
        payload = b"x" * size
        for _ in range(N):
            pub.put(payload)
        done.set()
        t.join(30)
    span = max(last[0] - first[0], 1e-9)
    return {"received": got[0], "lost": N - got[0], "msg_per_s": round(got[0] / span)}


def main() -> int:
    load0 = os.getloadavg()
    ports = {k: free_port() for k in ("core", "west", "east")}
    with tempfile.TemporaryDirectory() as tmp:
        city = Path(tmp) / "city.toml"
        site = Path(tmp) / "site.toml"
        site.write_text(city_site_toml(cols=4, rows=1))
        city.write_text(two_district_city_toml(str(site), ports["core"], ports["west"], ports["east"]))
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        cmd = [sys.executable, "-m", "services.cli", "city", "router", "--city", str(city)]
        procs = [subprocess.Popen([*cmd, "--core"], cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        wait_port(ports["core"], 60)
        for d in ("west", "east"):
            procs.append(subprocess.Popen([*cmd, "--district", d], cwd=ROOT, env=env, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
            wait_port(ports[d], 60)
        time.sleep(2.0)
        ep = {k: f"tcp/127.0.0.1:{p}" for k, p in ports.items()}
        rows = []
        try:
            for size in SIZES:
                rows.append({"size_b": size, "one_router": _rate(ep["core"], ep["core"], size),
                             "district_core_district": _rate(ep["west"], ep["east"], size)})
        finally:
            for p in procs:
                p.terminate()
            for p in procs:
                p.wait(10)
    out = {"when": dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"), "load_before": load0,
           "load_after": os.getloadavg(), "messages": N, "rows": rows}
    OUT.mkdir(exist_ok=True)
    (OUT / "city_mesh.json").write_text(json.dumps(out, indent=2))
    head = (f"Load {load0[0]:.1f} before / {out['load_after'][0]:.1f} after. {N} messages per row, uavfuse Bus "
            "(BLOCK), publisher and subscriber in this process, routers as `uavfuse city router` processes "
            "(`tests/benchmarks/city_mesh.py`).")
    lines = [f"## City router mesh: district -> core -> district beside one router ({out['when']})", "", head, "",
             "| payload | one router: msg/s (lost) | west -> core -> east: msg/s (lost) | ratio |", "|---|---|---|---|"]
    for r in rows:
        a, b = r["one_router"], r["district_core_district"]
        lines.append(f"| {r['size_b']} B | {a['msg_per_s']} ({a['lost']}) | {b['msg_per_s']} ({b['lost']}) | "
                     f"{b['msg_per_s'] / max(a['msg_per_s'], 1):.2f} |")
    (OUT / "city_mesh.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
