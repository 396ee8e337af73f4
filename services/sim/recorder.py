"""The run recorder: a subscriber that writes every detection, alert and track list of a
simulated run to JSON lines (``arrival_ns`` + the decoded message), for the summary.

Run by the supervisor as its own process::

    python -m services.sim.recorder --connect tcp/127.0.0.1:PORT --site-name demo --out run/recorded.jsonl

It prints ``recorder ready`` once its subscriptions are declared and stops on SIGTERM.
Bad payloads are counted by reason (RejectCounter) and the counts are the last line.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from common import keys
from common.bus import Bus, BusUnavailable, stop_event_on_signals
from common.codec import WireError, decode
from common.config import BusSettings
from common.logs import RejectCounter, setup_logging
from common.messages import Alert, CameraDetections, RadarDetections, TrackList

log = logging.getLogger("uavfuse.sim.recorder")


def compact(msg) -> dict:
    """The message as JSON-ready data, without appearance vectors (large, not scored)."""
    if isinstance(msg, CameraDetections):
        return msg.model_dump(mode="json", exclude={"detections": {"__all__": {"appearance", "appearance_i8"}}})
    return msg.model_dump(mode="json")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--connect", required=True)
    p.add_argument("--site-name", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--log-level", default="info")
    args = p.parse_args(argv)
    setup_logging(args.log_level)
    stop = stop_event_on_signals()
    rejects = RejectCounter(log)
    site = args.site_name
    try:
        bus = Bus(BusSettings(connect=[args.connect])).open()
    except BusUnavailable as err:
        log.error("cannot reach the router: %s", err)
        return 3
    counts = {"camera_detections": 0, "radar_detections": 0, "alert": 0, "track_list": 0}
    try:
        # one inbox per subscription (Bus.subscribe(inbox=...) treats an empty Inbox as None)
        boxes = [bus.subscribe(keys.all_detections(site)), bus.subscribe(keys.fusion(site, "alerts")),
                 bus.subscribe(keys.fusion(site, "tracks"))]
        print("recorder ready", flush=True)
        alerts_key, tracks_key = keys.fusion(site, "alerts"), keys.fusion(site, "tracks")
        with open(args.out, "w", encoding="utf-8") as f:
            while True:
                batch = [r for b in boxes for r in b.drain()]
                item = batch[0] if batch else None
                if not batch:
                    item = boxes[0].get(0.1)
                    batch = [] if item is None else [item]
                for r in batch:
                    try:
                        if r.key == alerts_key:
                            msg = decode(r.payload, Alert)
                        elif r.key == tracks_key:
                            msg = decode(r.payload, TrackList, max_bytes=8 << 20)
                        else:
                            kind = keys.parse_sensor_key(r.key).kind
                            msg = decode(r.payload, CameraDetections if kind == "camera" else RadarDetections)
                    except (WireError, ValueError) as err:
                        rejects.reject(getattr(err, "reason", "bad_key"), str(err), r.key)
                        continue
                    counts[msg.kind] += 1
                    f.write(json.dumps({"arrival_ns": r.arrival_ns, "key": r.key, "type": msg.kind,
                                        "msg": compact(msg)}, separators=(",", ":")) + "\n")
                if stop.is_set() and item is None:
                    break
            f.write(json.dumps({"type": "recorder_summary", "counts": counts, "rejected": rejects.as_dict(),
                                "dropped": sum(b.dropped for b in boxes)}) + "\n")
    finally:
        bus.close()
    log.info("recorder stopped %s", counts)
    return 0


if __name__ == "__main__":
    sys.exit(main())
