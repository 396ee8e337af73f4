"""A stand-in for the fusion service's alert stream, for the notify tests and benchmark.

Publishes COUNT alerts on the site's alerts key at RATE_HZ (``fanout=True``, as fusion does),
tracks in a cycle ``new, update, update, lost`` (track ids from 1), severities cycling
``info, warning, critical`` per track when the wire has a ``severity`` field (schema 3), and
consecutive alert ids from 0. Like fusion, it keeps every alert in a history (before
publishing it) and answers the history queryable (``since_ns``/``until_ns`` on
``published_ns``, one msgpack array of encoded alerts). With SKIP_EVERY = k > 0, every
alert whose id is 5 modulo k goes to the history but is not published: an alert lost on
Zenoh. It waits until the notify service's liveliness token is up (when WAIT_NOTIFY is 1),
prints ``ready``, publishes, then prints ``done COUNT`` and stays up (answering history
queries) for LINGER_S more seconds.

Alert ids run from FIRST_ID (default 0).

Run: python -m tests.integration.notify_alert_source ENDPOINT SITE COUNT RATE_HZ [WAIT_NOTIFY [SKIP_EVERY [LINGER_S
[FIRST_ID]]]]
"""

from __future__ import annotations

import sys
import time

import msgpack

from common import keys
from common.bus import Bus
from common.codec import encode
from common.config import BusSettings
from common.messages import Alert

EVENTS = ("new", "update", "update", "lost")
SEVERITIES = ("info", "warning", "critical")
HAS_SEVERITY = "severity" in Alert.model_fields


def make_alert(site: str, i: int) -> Alert:
    """Alert ``i`` of the stream: track ``i // 4 + 1``, event ``EVENTS[i % 4]``."""
    now = time.time_ns()
    track = i // 4 + 1
    extra = {"severity": SEVERITIES[track % 3]} if HAS_SEVERITY else {}
    return Alert(site=site, alert_id=i, track_id=track, event=EVENTS[i % 4], stamp_ns=now - 50_000_000,
                 published_ns=now, p_enu_m=[10.0 * (i % 7), 5.0, 50.0], v_enu_mps=[3.0, 4.0, 0.0], label="quadrotor",
                 confidence=0.9, class_scores={"quadrotor": 0.9}, rule="max", sensors=["cam-a", "rad-b"], **extra)


def main() -> int:
    endpoint, site, count, rate = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    wait_notify = len(sys.argv) > 5 and sys.argv[5] == "1"
    skip_every = int(sys.argv[6]) if len(sys.argv) > 6 else 0
    linger_s = float(sys.argv[7]) if len(sys.argv) > 7 else 0.0
    first_id = int(sys.argv[8]) if len(sys.argv) > 8 else 0
    history: list[tuple[int, bytes]] = []

    def answer(_key: str, params: str) -> bytes:
        p = dict(kv.split("=", 1) for kv in params.replace("&", ";").split(";") if "=" in kv)
        since, until = int(p.get("since_ns", 0)), int(p.get("until_ns", 2**63 - 1))
        return msgpack.packb([b for t, b in list(history) if since <= t <= until], use_bin_type=True)

    with Bus(BusSettings(connect=[endpoint])) as bus:
        bus.serve(keys.fusion(site, "history"), answer, name="history")
        key = keys.fusion(site, "alerts")
        bus.publisher(key, fanout=True)
        deadline = time.monotonic() + 20
        while wait_notify and not bus.alive(keys.notify(site, "service"), 0.5):
            if time.monotonic() > deadline:
                print("no notify service", flush=True)
                return 1
        time.sleep(0.3)  # let the router learn every subscriber of the key
        print("ready", flush=True)
        t0 = time.monotonic()
        for k, i in enumerate(range(first_id, first_id + count)):
            time.sleep(max(0.0, t0 + k / rate - time.monotonic()))
            a = make_alert(site, i)
            payload = encode(a)
            history.append((a.published_ns, payload))
            if not (skip_every and i % skip_every == 5):
                bus.put(key, payload, fanout=True)
        time.sleep(0.2)
        print(f"done {count}", flush=True)
        time.sleep(linger_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
