"""One third-party SAPIENT node's session with ``uavfuse sapient in`` (the DMM side; pure: no sockets).

:meth:`NodeSession.on_frame` takes one frame's bytes and returns the frames to send back and
the ``RadarDetections`` messages to publish. The rules:

* the first message must be a Registration from a node mapped to a radar of the site
  (``--sensor UUID=RADAR_ID``, or a Registration ``short_name``/``name`` equal to the radar id);
  it is answered with a RegistrationAck (refused, with the reason, for an unknown node or a
  radar already held by another connection);
* a refused message (undecodable, wrong type, a mandatory field missing, a bad ULID/UUID, a
  value out of range, a report before registering, a message from another node id, a
  message a DMM does not take) is answered with a SAPIENT ``Error`` (the packet and the
  reason) and counted by reason; the connection stays open (framing errors close it: see
  :mod:`services.interop.sapient_in`);
* DetectionReports are converted (:mod:`services.interop.sapient_in_convert`) and batched:
  reports with one timestamp (one scan) become one ``RadarDetections`` (at most 256); a scan
  is published once a report with another timestamp has arrived, or when the node goes quiet
  (:meth:`flush`);
* StatusReports are counted and their system state kept (``system``); ``SYSTEM_GOODBYE`` is
  noted; a later disconnect then is not a fault.
"""

from __future__ import annotations

import logging
import time
from collections import Counter

from common.messages import RadarDetection, RadarDetections
from common.sensors import build_radar_geometry
from services.interop import sapient_out_msgs as build
from services.interop.errors import MessageError, UnexpectedMessage
from services.interop.framing import encode_frame, parse_message
from services.interop.sapient_in_convert import to_radar_detections
from services.interop.sapient_pb.bsi_flex_335_v2_0 import registration_ack_pb2

__all__ = ["NodeSession"]

log = logging.getLogger("uavfuse.sapient.in")
MAX_BATCH = 256


class NodeSession:
    """State of one connected node: registered or not, its radar, the scan being batched."""

    def __init__(self, site, dmm_node_id: str, mapping: dict[str, str], held: set[str], rejects, counts: Counter,
                 default_error_m: float = 5.0, error_scale: float = 1.0):
        self.site, self.dmm_node_id, self.mapping, self.held = site, dmm_node_id, mapping, held
        self.rejects, self.counts = rejects, counts
        self.default_error_m, self.error_scale = default_error_m, error_scale
        self.node_id: str | None = None
        self.radar_id: str | None = None
        self.system = "UNSPECIFIED"
        self.said_goodbye = False
        self._pending: list = []  # (stamp_ns, DetectionReport) not yet published
        self._seq = 0
        self._geom = None
        self._radars = {r.id: r for r in site.all_radars}  # FMCW or plot-level

    # -- frames in ---------------------------------------------------------------------
    def on_frame(self, payload: bytes, now_ns: int) -> tuple[list[bytes], list[RadarDetections]]:
        try:
            msg = parse_message(payload)
            return self._on_message(msg, now_ns)
        except MessageError as e:
            self.rejects.reject(e.reason, str(e), self.node_id or "unregistered")
            self.counts["errors_sent"] += 1
            return [encode_frame(build.error(self.dmm_node_id, now_ns, payload, [f"{e.reason}: {e}"],
                                             self.node_id))], []

    def _on_message(self, msg, now_ns: int):
        kind = msg.WhichOneof("content")
        if self.radar_id is None:
            if kind != "registration":
                raise UnexpectedMessage(f"{kind} before a Registration: register first")
            return [self._register(msg, now_ns)], []
        if msg.node_id != self.node_id:
            raise UnexpectedMessage(f"message from node {msg.node_id} on the connection of node {self.node_id}")
        if kind == "detection_report":
            return [], self._add(msg, now_ns)
        if kind == "status_report":
            sr = msg.status_report
            self.system = sr.System.Name(sr.system).removeprefix("SYSTEM_")
            self.said_goodbye = self.system == "GOODBYE"
            self.counts["status_reports"] += 1
            return [], []
        if kind == "registration":  # a node may re-register (e.g. after a mode change): ack it again
            return [self._register(msg, now_ns)], []
        if kind in ("alert", "task_ack", "error"):
            self.counts[f"{kind}_received"] += 1
            if kind == "error":
                log.warning("node reported an error %s", " ".join(msg.error.error_message)[:300])
            return [], []
        raise UnexpectedMessage(f"a DMM does not take {kind} from a sensor node")

    def _register(self, msg, now_ns: int) -> bytes:
        reg = msg.registration
        radar = self.mapping.get(msg.node_id)
        if radar is None:
            radar = next((n for n in (reg.short_name, reg.name) if n in self._radars), None)
        reasons = []
        if radar is None or radar not in self._radars:
            reasons.append(f"node {msg.node_id} ({reg.name or '-'}) is not a sensor of site {self.site.site.name}: "
                           "map it to a radar of the site file (sapient in --sensor UUID=RADAR_ID)")
        elif radar in self.held and radar != self.radar_id:
            reasons.append(f"radar {radar} is already served by another connection")
        ack = registration_ack_pb2.RegistrationAck(acceptance=not reasons, ack_response_reason=reasons)
        if reasons:
            self.counts["registrations_refused"] += 1
            log.warning("registration refused %s", reasons[0][:200])
        else:
            if self.radar_id is None:
                self.held.add(radar)
            self.node_id, self.radar_id = msg.node_id, radar
            self._geom = build_radar_geometry(self.site, self._radars[radar])
            self.counts["registrations"] += 1
            log.info("node registered node=%s radar=%s name=%s", msg.node_id, radar, reg.name or "-")
        return encode_frame(build.envelope(self.dmm_node_id, now_ns, msg.node_id, registration_ack=ack))

    # -- reports -> RadarDetections ----------------------------------------------------
    def _add(self, msg, now_ns: int) -> list[RadarDetections]:
        self._pending.append((msg.timestamp.ToNanoseconds(), msg.detection_report))
        self.counts["detection_reports"] += 1
        return []

    def flush(self, complete_only: bool = False) -> list[RadarDetections]:
        """The batched scans, one ``RadarDetections`` per scan (timestamp), at most 256 detections each.

        ``complete_only``: keep the newest scan back (more of its reports may follow); the
        server flushes everything when the node has been quiet for ``IDLE_FLUSH_S``. All the
        scans of one flush are converted in one vectorised call; a report that cannot be used
        is counted and left out, the others are published.
        """
        pending = self._pending
        if complete_only:
            k = len(pending)
            while k > 0 and pending[k - 1][0] == pending[-1][0]:
                k -= 1
            todo, self._pending = pending[:k], pending[k:]
        else:
            todo, self._pending = pending, []
        if not todo:
            return []
        reports = [dr for _s, dr in todo]
        try:
            fields = self._convert(reports)
        except (MessageError, ValueError):  # one bad report: convert one by one to find it
            fields = []
            for dr in reports:
                try:
                    fields += self._convert([dr])
                except (MessageError, ValueError) as e:
                    self.rejects.reject(getattr(e, "reason", "invalid"), str(e)[:300], self.node_id or "-")
                    fields.append(None)
        radar = self._radars[self.radar_id]
        out, group, stamp = [], [], None
        for (s, _dr), f in zip(todo, fields):
            if group and (s != stamp or len(group) >= MAX_BATCH):
                out.append(self._message(radar, stamp, group))
                group = []
            stamp = s
            if f is not None:
                group.append(f)
        if group:
            out.append(self._message(radar, stamp, group))
        return out

    def _convert(self, reports) -> list:
        fields = to_radar_detections(reports, self._geom, self.site.site.origin, self.default_error_m, self.error_scale)
        return [RadarDetection(**f) for f in fields]  # pydantic's ValidationError is a ValueError

    def _message(self, radar, stamp: int, dets: list) -> RadarDetections:
        self._seq += 1
        self.counts["detections_published"] += len(dets)
        return RadarDetections(site=self.site.site.name, rooftop=radar.rooftop, radar_id=radar.id, stamp_ns=stamp,
                               seq=self._seq, detections=dets,
                               processing_ms=min(max(0.0, (time.time_ns() - stamp) / 1e6), 1e6))

    def close(self) -> None:
        if self.radar_id is not None:
            self.held.discard(self.radar_id)
