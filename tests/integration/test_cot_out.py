"""``uavfuse cot`` to a TAK receiver written in the tests (UDP multicast and TCP listeners parsing CoT XML),
behind a real router and the real fusion service fed by a synthetic player: every confirmed track is
seen, on both transports, at the right position, typed by class, with class and confidence in the remarks."""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.codec import decode
from common.config import BusSettings, load_site
from common.geodesy import geodetic2enu
from common.messages import TrackList
from services.evaluation.synthetic import SyntheticTarget
from tests.conftest import SITES, free_port, stop_process
from tests.integration.sapient_support import Player, start, start_fusion, wait_alive
from tests.integration.tak_receiver import TakReceiver

pytestmark = pytest.mark.slow
GROUP = "239.2.3.1"


def test_tak_receiver_sees_every_confirmed_track_at_its_position(router, tmp_path):
    site = load_site(SITES / "demo.toml")
    o = site.site.origin
    udp_port, tcp_port = free_port(), free_port()
    rx = TakReceiver(udp_port=udp_port, tcp_port=tcp_port, group=GROUP)
    fusion = start_fusion(router, tmp_path / "history.sqlite")
    cot = start("cot", "--site", str(SITES / "demo.toml"), "--connect", router, "--tak", f"udp://{GROUP}:{udp_port}",
                "--multicast-if", "127.0.0.1", "--tak", f"tcp://127.0.0.1:{tcp_port}", "--track-rate", "2")
    now = time.time_ns()
    targets = [SyntheticTarget(1, "quadrotor", np.array([95.0, 65.0, 60.0]), np.array([1.5, 0.5, 0.0]), now),
               SyntheticTarget(2, "helicopter", np.array([130.0, 90.0, 80.0]), np.array([-1.0, 0.0, 0.0]), now)]
    confirmed: set[int] = set()
    try:
        with Bus(BusSettings(connect=[router])) as bus:
            tracks = bus.subscribe(keys.fusion("demo", "tracks"))
            wait_alive(bus, keys.fusion("demo", "service"))
            wait_alive(bus, keys.interop("demo", "cot", "service"))
            player = Player(router, site, targets, duration_s=8.0)
            player.start()
            player.join(30)
            time.sleep(1.5)
            for r in tracks.drain():
                confirmed |= {t.track_id for t in decode(r.payload, TrackList).tracks if t.state == "confirmed"
                              and t.p_enu_m is not None}
        t0 = time.monotonic()
        cot.send_signal(signal.SIGTERM)
        rc = cot.wait(10)
        took = time.monotonic() - t0
    finally:
        for p in (cot, fusion):
            stop_process(p)
        rx.close()
    assert rc == 0 and took < 2.0
    assert confirmed and not rx.bad, rx.bad[:2]
    for kind in ("udp", "tcp"):
        evs = [e for e in rx.events[kind] if "-track-" in e["uid"]]
        seen = {int(e["uid"].rsplit("-", 1)[1]) for e in evs}
        assert confirmed <= seen, (kind, confirmed, seen)
        by_type = {}
        for e in evs:
            if "lost" in e["remarks"]:
                continue
            p = geodetic2enu(e["lat"], e["lon"], e["hae"], o.lat_deg, o.lon_deg, o.alt_m)
            t_ns = int(np.datetime64(e["time"].rstrip("Z"), "ns").astype(np.int64))
            truth = min((tg.p_at(t_ns) for tg in targets), key=lambda q: np.linalg.norm(q - p))
            horiz, vert = np.hypot(*(p - truth)[:2]), abs((p - truth)[2])
            assert horiz <= 3 * e["ce"] + 1.0 and vert <= 3 * e["le"] + 1.0, (kind, e, truth)
            label = e["remarks"].split()[0]
            by_type.setdefault(label, set()).add(e["type"])
            assert float(e["remarks"].split()[1].rstrip(";")) > 0.3 and e["how"] == "m-f" and e["stale"] > e["time"]
        assert by_type.get("quadrotor") == {"a-u-A-M-H-Q"} and by_type.get("helicopter") == {"a-u-A-C-H"}, by_type
