"""A third-party SAPIENT sensor node for the tests, written from BSI Flex 335 v2.0 (its own framing code).

``python -m tests.integration.sapient_node --port P --node-id UUID --out FILE [--duration S] [--rate HZ]
[--bad] [--p0 E,N,U --v E,N,U]``: connects to a DMM on 127.0.0.1:P, registers, and sends a
DetectionReport of one simulated target (WGS84 position with 2 m Gaussian noise and 2 m stated
1-sigma errors, classification UAV / Multirotor 0.8) ``--rate`` times a second, a StatusReport
every second, and with ``--bad`` five refused messages after registering (random bytes, a report
missing its object_id, a report with a non-ULID report_id, a Task, a report with latitude 95).
Writes one JSON line per message received from the DMM (kind, acceptance, errors) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import socket
import struct
import threading
import time

import numpy as np

from common.config import load_site
from common.geodesy import enu2geodetic
from services.interop.sapient_pb.bsi_flex_335_v2_0 import (
    detection_report_pb2,
    location_pb2,
    registration_pb2,
    sapient_message_pb2,
    status_report_pb2,
    task_pb2,
)
from tests.conftest import SITES
from tests.integration.sapient_dmm import split_frames

CROCK = "0123456789ABCDEFGHJKMNPQRSTVWXYZ"


def ulid() -> str:
    v = ((time.time_ns() // 1_000_000) << 80) | random.getrandbits(80)
    return "".join(CROCK[(v >> (5 * i)) & 31] for i in range(25, -1, -1))


def frame(msg) -> bytes:
    b = msg.SerializeToString()
    return struct.pack("<I", len(b)) + b


def env(node: str, **content):
    m = sapient_message_pb2.SapientMessage(node_id=node, **content)
    m.timestamp.GetCurrentTime()
    return m


def registration(node: str):
    R = registration_pb2.Registration
    dur = R.Duration(units=R.TIME_UNITS_SECONDS, value=1.0)
    lt = R.LocationType(location_units=location_pb2.LOCATION_COORDINATE_SYSTEM_LAT_LNG_DEG_M,
                        location_datum=location_pb2.LOCATION_DATUM_WGS84_E)
    mode = R.ModeDefinition(mode_name="default", mode_type=R.MODE_TYPE_DEFAULT, settle_time=dur,
                            detection_definition=[R.DetectionDefinition(location_type=lt)],
                            task=R.TaskDefinition(region_definition=R.RegionDefinition(
                                region_type=[R.REGION_TYPE_AREA_OF_INTEREST], region_area=[lt])))
    return env(node, registration=R(node_definition=[R.NodeDefinition(node_type=R.NODE_TYPE_RADAR)],
                                    icd_version="BSI Flex 335 v2.0", name="test radar", short_name="test-radar",
                                    capabilities=[R.Capability(category="Radar", type="Band", value="X")],
                                    status_definition=R.StatusDefinition(status_interval=dur), mode_definition=[mode],
                                    config_data=[R.ConfigurationData(manufacturer="tests", model="node")]))


def report(node: str, lat: float, lon: float, alt: float, object_id: str, sigma_m: float, stamp_ns: int,
           m_e: float, m_n: float):
    D = detection_report_pb2.DetectionReport
    loc = location_pb2.Location(x=lon, y=lat, z=alt, x_error=sigma_m / m_e, y_error=sigma_m / m_n, z_error=sigma_m,
                                coordinate_system=location_pb2.LOCATION_COORDINATE_SYSTEM_LAT_LNG_DEG_M,
                                datum=location_pb2.LOCATION_DATUM_WGS84_E)
    cls = D.DetectionReportClassification(type="UAV", confidence=0.8,
                                          sub_class=[D.SubClass(type="Multirotor", confidence=0.8, level=1)])
    m = env(node, detection_report=D(report_id=ulid(), object_id=object_id, location=loc, classification=[cls],
                                     detection_confidence=0.9))
    m.timestamp.FromNanoseconds(stamp_ns)
    return m


def bad_frames(node: str, good) -> list[bytes]:
    out = [struct.pack("<I", 40) + os.urandom(40)]
    for change in ("object_id", "report_id", "lat"):
        m = sapient_message_pb2.SapientMessage()
        m.CopyFrom(good)
        if change == "object_id":
            m.detection_report.ClearField("object_id")
        elif change == "report_id":
            m.detection_report.report_id = "not-a-ulid"
        else:
            m.detection_report.location.y = 95.0
        out.append(frame(m))
    out.insert(3, frame(env(node, task=task_pb2.Task(task_id=ulid(), control=task_pb2.Task.CONTROL_START))))
    return out


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--node-id", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--duration", type=float, default=10.0)
    p.add_argument("--rate", type=float, default=4.0)
    p.add_argument("--bad", action="store_true")
    p.add_argument("--p0", default="95,65,60")
    p.add_argument("--v", default="1.5,0.5,0")
    p.add_argument("--t0-ns", type=int, default=None)
    a = p.parse_args()
    site = load_site(SITES / "demo.toml")
    o = site.site.origin
    from services.interop.sapient_geo import metres_per_deg

    m_e, m_n = metres_per_deg(o.lat_deg, o.lon_deg, o.alt_m)
    p0, v = np.array([float(x) for x in a.p0.split(",")]), np.array([float(x) for x in a.v.split(",")])
    t0 = a.t0_ns or time.time_ns()
    rng = np.random.default_rng(5)
    sock = socket.create_connection(("127.0.0.1", a.port), timeout=5)
    out = open(a.out, "a")

    def read_loop():
        buf = b""
        while True:
            try:
                data = sock.recv(65536)
            except OSError:
                return
            if not data:
                return
            bodies, buf = split_frames(buf + data)
            for body in bodies:
                msg = sapient_message_pb2.SapientMessage.FromString(body)
                kind = msg.WhichOneof("content")
                rec = {"kind": kind, "arrival_ns": time.time_ns()}
                if kind == "registration_ack":
                    rec.update(acceptance=msg.registration_ack.acceptance,
                               reasons=list(msg.registration_ack.ack_response_reason))
                elif kind == "error":
                    rec.update(errors=list(msg.error.error_message))
                out.write(json.dumps(rec) + "\n")
                out.flush()

    threading.Thread(target=read_loop, daemon=True).start()
    sock.sendall(frame(registration(a.node_id)))
    time.sleep(0.3)
    object_id = ulid()
    if a.bad:
        lla = enu2geodetic(p0, o.lat_deg, o.lon_deg, o.alt_m)
        good = report(a.node_id, *lla, object_id, 2.0, time.time_ns(), m_e, m_n)
        sock.sendall(b"".join(bad_frames(a.node_id, good)))
    end, next_status = time.time() + a.duration, 0.0
    while time.time() < end:
        now = time.time_ns()
        truth = p0 + v * (now - t0) * 1e-9
        lat, lon, alt = enu2geodetic(truth + rng.normal(0, 2.0, 3), o.lat_deg, o.lon_deg, o.alt_m)
        sock.sendall(frame(report(a.node_id, lat, lon, alt, object_id, 2.0, now, m_e, m_n)))
        if time.time() >= next_status:
            sr = status_report_pb2.StatusReport
            sock.sendall(frame(env(a.node_id, status_report=sr(report_id=ulid(), system=sr.SYSTEM_OK,
                                                               info=sr.INFO_NEW, mode="default"))))
            next_status = time.time() + 1.0
        time.sleep(1.0 / a.rate)
    time.sleep(0.5)
    sock.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
