"""A SAPIENT Decision Making Module for the tests, written from BSI Flex 335 v2.0 (its own framing code).

Run as a process: ``python -m tests.integration.sapient_dmm --port P --out FILE [--task-after S]``.
Listens on 127.0.0.1:P; for each node that connects it reads frames (4-byte little-endian
length, then a ``SapientMessage``), answers a Registration with a RegistrationAck
(acceptance true), optionally sends one ``look_at`` Task ``--task-after`` seconds after the
registration, and writes one JSON line per message received to ``--out`` (flushed): the
arrival wall time, the content kind, and the fields the tests check. Uses only the
standard's classes and the standard library: none of uavfuse's framing or validation.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import struct
import sys
import threading
import time

from services.interop.sapient_pb.bsi_flex_335_v2_0 import (
    location_pb2,
    range_bearing_pb2,
    registration_ack_pb2,
    sapient_message_pb2,
    task_pb2,
)

DMM_NODE = "7d0c6c8e-0a41-4b6e-9b55-0d7e4f1b2a11"


def frame(msg) -> bytes:
    body = msg.SerializeToString()
    return struct.pack("<I", len(body)) + body


def split_frames(buf: bytes) -> tuple[list[bytes], bytes]:
    """The bodies of the whole frames at the start of ``buf``, and the bytes left (a partial frame)."""
    out = []
    while len(buf) >= 4:
        (n,) = struct.unpack_from("<I", buf)
        if len(buf) < 4 + n:
            break
        out.append(buf[4:4 + n])
        buf = buf[4 + n:]
    return out, buf


def registration_ack_frame() -> bytes:
    return frame(envelope(registration_ack=registration_ack_pb2.RegistrationAck(acceptance=True)))


def envelope(**content):
    m = sapient_message_pb2.SapientMessage(node_id=DMM_NODE, **content)
    m.timestamp.GetCurrentTime()
    return m


def record(msg, arrival_ns: int) -> dict:
    kind = msg.WhichOneof("content")
    rec = {"arrival_ns": arrival_ns, "kind": kind, "node_id": msg.node_id,
           "sent_ns": msg.timestamp.ToNanoseconds()}
    if kind == "detection_report":
        d = msg.detection_report
        loc = d.location
        rec.update(object_id=d.object_id, report_id=d.report_id, state=d.state, lon=loc.x, lat=loc.y, alt=loc.z,
                   lon_err=loc.x_error, lat_err=loc.y_error, alt_err=loc.z_error,
                   cls=[(c.type, c.confidence, [s.type for s in c.sub_class]) for c in d.classification],
                   info={i.type: i.value for i in d.track_info},
                   track_ns=d.associated_detection[0].timestamp.ToNanoseconds() if d.associated_detection else None)
    elif kind == "status_report":
        s = msg.status_report
        rec.update(system=s.System.Name(s.system), coverage=len(s.coverage), faults=[x.status_value for x in s.status])
    elif kind == "registration":
        r = msg.registration
        rec.update(icd=r.icd_version, nodes=[n.node_type for n in r.node_definition],
                   classes=[c.type for d in r.mode_definition for dd in d.detection_definition
                            for k in dd.detection_class_definition for c in k.class_definition])
    elif kind == "task_ack":
        rec.update(task_id=msg.task_ack.task_id, status=msg.task_ack.TaskStatus.Name(msg.task_ack.task_status),
                   reason=list(msg.task_ack.reason))
    elif kind == "alert":
        rec.update(alert_id=msg.alert.alert_id, description=msg.alert.description)
    return rec


def look_at_task(task_id: str, lat: float, lon: float, alt: float):
    loc = location_pb2.Location(x=lon, y=lat, z=alt, coordinate_system=location_pb2.LOCATION_COORDINATE_SYSTEM_LAT_LNG_DEG_M,
                                datum=location_pb2.LOCATION_DATUM_WGS84_E)
    cmd = task_pb2.Task.Command(look_at=range_bearing_pb2.LocationOrRangeBearing(
        location_list=location_pb2.LocationList(locations=[loc])))
    return envelope(task=task_pb2.Task(task_id=task_id, task_name="look", control=task_pb2.Task.CONTROL_START,
                                       command=cmd))


def serve_connection(conn: socket.socket, out, lock: threading.Lock, task_after_s: float | None) -> None:
    buf = b""
    task_at = None
    conn.settimeout(0.2)
    while True:
        if task_at is not None and time.monotonic() >= task_at:
            conn.sendall(frame(look_at_task("01JAAAAAAAAAAAAAAAAAAAAAAA", 51.5078, -0.1265, 60.0)))
            task_at = None
        try:
            data = conn.recv(1 << 16)
        except TimeoutError:
            continue
        except OSError:
            return
        if not data:
            return
        now = time.time_ns()
        bodies, buf = split_frames(buf + data)
        for body in bodies:
            msg = sapient_message_pb2.SapientMessage.FromString(body)
            rec = record(msg, now)
            with lock:
                out.write(json.dumps(rec) + "\n")
                out.flush()
            if rec["kind"] == "registration":
                conn.sendall(registration_ack_frame())
                if task_after_s is not None:
                    task_at = time.monotonic() + task_after_s


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--task-after", type=float, default=None)
    args = p.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: os._exit(0))
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", args.port))
    srv.listen(8)
    lock = threading.Lock()
    with open(args.out, "a") as out:
        print("listening", flush=True)
        while True:
            conn, _ = srv.accept()
            threading.Thread(target=serve_connection, args=(conn, out, lock, args.task_after), daemon=True).start()


if __name__ == "__main__":
    sys.exit(main())
