"""A stand-in for the fusion service's alert outputs (used by test_alerts_cli until the real
fusion service is wired in): a liveliness token, alerts published at a steady rate with
consecutive alert ids, and the history queryable answering ``since_ns``/``until_ns``/``label``.

Run: python -m tests.integration.alerts_fake_fusion ENDPOINT SITE RATE_HZ [HISTORY_DELAY_S]
(HISTORY_DELAY_S makes the history queryable slow, so live alerts arrive during the query.)
"""

from __future__ import annotations

import sys
import threading
import time

import msgpack

from common import keys
from common.bus import Bus, stop_event_on_signals
from common.codec import encode
from common.config import BusSettings
from common.messages import Alert

LABELS = ("quadrotor", "helicopter", "bird")


def make_alert(site: str, i: int) -> Alert:
    now = time.time_ns()
    return Alert(site=site, alert_id=i, track_id=i % 4, event="new" if i < 4 else "update", stamp_ns=now - 50_000_000,
                 published_ns=now, p_enu_m=[10.0 * (i % 4), 5.0, 50.0], v_enu_mps=[3.0, 4.0, 0.0],
                 label=LABELS[i % 3], confidence=0.5 + 0.1 * (i % 5), class_scores={LABELS[i % 3]: 0.9},
                 rule="max", sensors=["cam-a", "rad-b"])


def main() -> int:
    endpoint, site, rate = sys.argv[1], sys.argv[2], float(sys.argv[3])
    delay_s = float(sys.argv[4]) if len(sys.argv) > 4 else 0.0
    stop = stop_event_on_signals()
    history: list[tuple[Alert, bytes]] = []
    lock = threading.Lock()

    def answer(_key: str, params: str) -> bytes:
        p = dict(kv.split("=", 1) for kv in params.split(";") if "=" in kv)
        since, until = int(p.get("since_ns", 0)), int(p.get("until_ns", 2**63 - 1))
        with lock:
            snap = list(history)
        time.sleep(delay_s)
        return msgpack.packb([b for a, b in snap if since <= a.published_ns <= until
                              and p.get("label", a.label) == a.label], use_bin_type=True)

    with Bus(BusSettings(connect=[endpoint])) as bus:
        bus.serve(keys.fusion(site, "history"), answer, name="history")
        bus.declare_presence(keys.fusion(site, "service"))
        key = keys.fusion(site, "alerts")
        bus.publisher(key, fanout=True)
        print("ready", flush=True)
        i = 0
        while not stop.wait(1.0 / rate):
            a = make_alert(site, i)
            b = encode(a)
            with lock:
                history.append((a, b))
            bus.put(key, b, fanout=True)
            i += 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
