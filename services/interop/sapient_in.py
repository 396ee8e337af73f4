"""``uavfuse sapient in``: listen as a DMM for third-party SAPIENT sensor nodes; their detections into fusion.

A TCP server (``--listen HOST:PORT``, default 0.0.0.0:5020) with one thread per connected
node. Each connection's frames go through :class:`services.interop.sapient_session.NodeSession`
(registration, validation, an ``Error`` back for every refused message, batching per scan) and
the results are published on the radar's own key, ``uavfuse/<site>/<rooftop>/radar/<radar_id>/
detections``, as ``RadarDetections`` (the contract fusion already ingests: the node's radar must
be in the site file), with the radar's liveliness token held while the node is registered and
connected (so fusion's online/offline/stale logic works for it as for ours). A framing error
(a length prefix over the limit, the stream cut inside a frame) sends an Error and closes that
connection; nothing else is affected. Status queryable ``uavfuse/<site>/interop/sapient-in/status``;
``--metrics-port``; stops within 2 s of SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import logging
import select
import socket
import threading
import time
from collections import Counter

from common import exitcodes, keys
from common.bus import Bus, BusUnavailable, stop_event_on_signals
from common.codec import encode
from common.logs import RejectCounter, kv
from services.common_args import add_service_arguments, exit_now, load_site_or_exit
from services.interop import sapient_out_msgs as build
from services.interop.errors import FramingError
from services.interop.framing import FrameReader, encode_frame
from services.interop.ids import node_uuid
from services.interop.sapient_out import parse_endpoint
from services.interop.sapient_session import NodeSession
from services.interop.validation import is_uuid

log = logging.getLogger("uavfuse.sapient.in")
IDLE_FLUSH_S = 0.02  # a scan's reports are published at most this long after its last one arrived


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p)
    p.add_argument("--listen", default="0.0.0.0:5020", metavar="HOST:PORT", help="SAPIENT TCP listen address")
    p.add_argument("--sensor", action="append", default=[], metavar="UUID=RADAR_ID",
                   help="a node's UUID and the site radar it is (repeatable); else its Registration short_name")
    p.add_argument("--default-error", type=float, default=5.0, metavar="M",
                   help="1-sigma position error, m, for reports that state none (default 5)")
    p.add_argument("--error-scale", type=float, default=1.0, help="multiply stated errors (1: they are 1-sigma)")
    p.add_argument("--max-nodes", type=int, default=32, help="connections served at once")


def parse_mapping(items: list[str], radar_ids: set[str]) -> dict[str, str]:
    out = {}
    for item in items:
        uid, sep, radar = item.partition("=")
        if not sep or not is_uuid(uid) or radar not in radar_ids:
            raise ValueError(f"--sensor wants UUID=RADAR_ID with a radar of the site, got {item!r}")
        out[uid] = radar
    return out


class SapientIn:
    """The listening DMM: accepts nodes, one thread each; publishes their detections."""

    def __init__(self, site, bus, mapping: dict[str, str], stop: threading.Event, max_nodes: int,
                 default_error_m: float, error_scale: float):
        self.site, self.bus, self.mapping, self.stop, self.max_nodes = site, bus, mapping, stop, max_nodes
        self.default_error_m, self.error_scale = default_error_m, error_scale
        self.node_id = node_uuid(site.site.name, "sapient-in")
        self.rejects = RejectCounter(log)
        self.counts: Counter = Counter()
        self.held: set[str] = set()
        self.sessions: dict[int, NodeSession] = {}
        self._lock = threading.Lock()

    def serve(self, srv: socket.socket) -> None:
        srv.settimeout(0.2)
        while not self.stop.is_set():
            try:
                conn, addr = srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if len(self.sessions) >= self.max_nodes:
                self.counts["connections_refused"] += 1
                conn.close()
                continue
            self.counts["connections"] += 1
            threading.Thread(target=self._connection, args=(conn, addr), name="sapient-in-node", daemon=True).start()

    def _publish(self, msgs, session: NodeSession) -> None:
        for m in msgs:
            roof = session._radars[session.radar_id].rooftop
            self.bus.put(keys.detections(self.site.site.name, roof, "radar", session.radar_id), encode(m))
            self.counts["messages_published"] += 1

    def _connection(self, conn: socket.socket, addr) -> None:
        session = NodeSession(self.site, self.node_id, self.mapping, self.held, self.rejects, self.counts,
                              self.default_error_m, self.error_scale)
        with self._lock:
            self.sessions[id(session)] = session
        reader, token, peer = FrameReader(), None, f"{addr[0]}:{addr[1]}"
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        log.info("node connected %s", kv(peer=peer))
        try:
            while not self.stop.is_set():
                ready, _, _ = select.select([conn], [], [], IDLE_FLUSH_S)
                if not ready:
                    self._publish(session.flush(), session)
                    continue
                data = conn.recv(1 << 16)
                if not data:
                    reader.close()
                    break
                replies = []
                for payload in reader.feed(data):
                    out, _msgs = session.on_frame(payload, time.time_ns())
                    replies += out
                self._publish(session.flush(complete_only=True), session)
                if token is None and session.radar_id is not None:
                    token = self.bus.declare_presence(keys.presence(self.site.site.name, session._radars[
                        session.radar_id].rooftop, "radar", session.radar_id))
                if replies:
                    conn.sendall(b"".join(replies))
        except FramingError as e:
            self.rejects.reject(e.reason, str(e), peer)
            try:
                conn.sendall(encode_frame(build.error(self.node_id, time.time_ns(), b"", [f"{e.reason}: {e}"],
                                                      session.node_id)))
            except OSError:
                pass
        except OSError as e:
            self.counts["link_errors"] += 1
            log.warning("node link lost %s", kv(peer=peer, error=e))
        except Exception as e:  # noqa: BLE001 -- one node's bad data ends its connection, never the service
            self.rejects.reject("processing", f"{type(e).__name__}: {e}", peer)
        finally:
            self._publish(session.flush(), session)
            session.close()
            if token is not None:
                try:
                    token.undeclare()
                except Exception:  # noqa: BLE001, S110 -- the session may be closing: nothing to undo
                    pass
            with self._lock:
                self.sessions.pop(id(session), None)
            conn.close()
            log.info("node disconnected %s", kv(peer=peer, radar=session.radar_id or "-",
                                                goodbye=session.said_goodbye))

    def status(self, _k="", _p="") -> bytes:
        with self._lock:
            nodes = [{"node_id": s.node_id, "radar_id": s.radar_id, "system": s.system} for s in self.sessions.values()]
        return json.dumps({"service": "sapient-in", "node_id": self.node_id, "nodes": nodes,
                           "counters": dict(self.counts), "rejected": self.rejects.as_dict(),
                           "rejected_total": self.rejects.total}).encode()


def run(args: argparse.Namespace) -> int:
    site = load_site_or_exit(args)
    if site is None:
        return exitcodes.BAD_CONFIG
    try:
        host, port = parse_endpoint(args.listen)
        mapping = parse_mapping(args.sensor, {r.id for r in site.all_radars})
    except ValueError as e:
        log.error("bad arguments %s", kv(error=e))
        return exitcodes.BAD_CONFIG
    stop = stop_event_on_signals()
    name = site.site.name
    try:
        srv = socket.create_server((host, port), reuse_port=False)
    except OSError as e:
        log.error("cannot listen %s", kv(listen=args.listen, error=e))
        return exitcodes.BAD_CONFIG
    try:
        with Bus(site.bus) as bus:
            dmm = SapientIn(site, bus, mapping, stop, args.max_nodes, args.default_error, args.error_scale)
            bus.serve(keys.interop(name, "sapient-in", "status"), dmm.status, name="status")
            if args.metrics_port:
                from services.ops.metrics import start_metrics_endpoint

                start_metrics_endpoint(args.metrics_port, "sapient_in", lambda: json.loads(dmm.status()))
            bus.declare_presence(keys.interop(name, "sapient-in", "service"))
            log.info("sapient in up %s", kv(site=name, listen=f"{host}:{port}", node_id=dmm.node_id,
                                            mapped=len(mapping)))
            dmm.serve(srv)
            time.sleep(IDLE_FLUSH_S * 3)  # node threads see the stop and flush
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    finally:
        srv.close()
    log.info("sapient in stopped %s", kv(**{k: v for k, v in dmm.counts.items() if k in (
        "detection_reports", "detections_published", "errors_sent")}))
    exit_now(exitcodes.OK)  # the interpreter's exit after Zenoh can take seconds
    return exitcodes.OK
