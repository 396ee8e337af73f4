"""The Zenoh seam: with its channels (:mod:`common.bus_channels`), the only common code that imports zenoh.

Sessions are opened from :class:`common.config.BusSettings`. Everything that arrives is
handed to the caller through bounded channels (:class:`Inbox`), never processed inside a
Zenoh callback: each callback only copies the payload out and enqueues it, so one slow
consumer cannot stall the session's other subscriptions (ZENOH_NOTES pitfall 2).

Congestion control is chosen per path: ``publisher(key, fanout=False)`` blocks briefly
when the network is congested (detections into fusion must not be lost);
``fanout=True`` drops instead, so a frozen subscriber (an alerts CLI under SIGSTOP)
cannot freeze the publisher (pitfall 4).

A client whose router is not up waits ``connect_timeout_ms`` (from the settings) and
then raises :class:`BusUnavailable`; once connected, Zenoh reconnects on its own after a
router restart (retry from 100 ms, at most 500 ms apart). Sessions must be closed:
use ``with Bus(settings) as bus:`` (pitfall 1).
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from typing import Any, Callable

import zenoh

from common.bus_channels import Inbox, PresenceEvent, Received, SampleStream, discard_until
from common.config import BusSettings, TlsSettings

__all__ = [
    "Bus", "BusUnavailable", "Inbox", "Received", "PresenceEvent", "SampleStream", "build_zenoh_config",
    "stop_event_on_signals", "run_router", "with_tls_identity", "tls_identity_from_env",
]

log = logging.getLogger("uavfuse.bus")
ENCODING = "application/msgpack"


class BusUnavailable(RuntimeError):
    """The session could not be opened (router unreachable, bad endpoint, TLS refused)."""


def _tls_json(tls: TlsSettings, listening: bool) -> dict:
    d: dict[str, Any] = {"root_ca_certificate": tls.root_ca_certificate, "enable_mtls": tls.enable_mtls}
    if listening:
        d.update(listen_private_key=tls.private_key, listen_certificate=tls.certificate)
    d.update(connect_private_key=tls.private_key, connect_certificate=tls.certificate)
    return d


def build_zenoh_config(settings: BusSettings, *, mode: str | None = None, listen: list[str] | None = None,
                       access_control: dict | None = None, extra: dict[str, Any] | None = None) -> zenoh.Config:
    """Translate bus settings into a ``zenoh.Config`` (also used by the router)."""
    mode = mode or settings.mode
    listen = settings.listen if listen is None else listen
    conf = zenoh.Config()
    items: dict[str, Any] = {
        "mode": mode,
        "scouting/multicast/enabled": settings.multicast_scouting,
        "scouting/gossip/enabled": mode != "client",
        "transport/link/tx/lease": settings.lease_ms,
        "transport/link/tx/keep_alive": 4,
        "connect/retry": {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5},
    }
    if mode != "router":
        items["connect/endpoints"] = settings.connect
        items["connect/timeout_ms"] = settings.connect_timeout_ms
    elif settings.connect:
        items["connect/endpoints"] = [e for e in settings.connect if e not in listen]
    if mode != "client" and listen:
        items["listen/endpoints"] = listen
    if settings.tls is not None:
        items["transport/link/tls"] = _tls_json(settings.tls, listening=mode != "client")
    if access_control is not None:
        items["access_control"] = access_control
    for k, v in (extra or {}).items():
        items[k] = v
    for key, value in items.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


class Bus:
    """An open Zenoh session with uavfuse's idioms.

    Parameters
    ----------
    settings : bus settings from the site config.
    mode, listen : overrides (the router uses ``mode="router"``).
    """

    def __init__(self, settings: BusSettings, *, mode: str | None = None, listen: list[str] | None = None,
                 access_control: dict | None = None):
        self.settings = settings
        self._mode, self._listen = mode or settings.mode, list(listen if listen is not None else settings.listen)
        self._conf = build_zenoh_config(settings, mode=mode, listen=listen, access_control=access_control)
        self._session: zenoh.Session | None = None
        self._entities: list[Any] = []
        self._publishers: dict[tuple[str, bool], Any] = {}
        self._workers: list[threading.Thread] = []
        self._streams: list[SampleStream] = []
        self._closed = threading.Event()

    # -- lifecycle ---------------------------------------------------------------
    def open(self) -> "Bus":
        try:
            self._session = zenoh.open(self._conf)
        except zenoh.ZError as err:
            from common.bus_errors import explain

            raise BusUnavailable(explain(err, self._mode, list(self.settings.connect), self._listen,
                                         tls=self.settings.tls, probe=True)) from None
        return self

    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        s = self._session
        # a full FIFO holds Zenoh's reader, and closing waits for it: empty them while closing
        fifos = [st for st in self._streams if st.lossless]
        done = threading.Event()
        drainer = None
        if fifos and s is not None:
            drainer = threading.Thread(target=discard_until, args=(fifos, done), name="bus-close-drain", daemon=True)
            drainer.start()
        if s is not None:
            try:
                s.close()
            except Exception:  # closing twice or after a router loss must not raise at exit
                pass
        done.set()
        if drainer is not None:
            drainer.join(1.0)

    def __enter__(self) -> "Bus":
        return self.open() if self._session is None else self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def session(self) -> zenoh.Session:
        if self._session is None:
            raise RuntimeError("bus is not open")
        return self._session

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def zid(self) -> str:
        return str(self.session.zid())

    def routers(self) -> list[str]:
        return [str(z) for z in self.session.info.routers_zid()]

    # -- publishing ----------------------------------------------------------------
    def publisher(self, key: str, *, fanout: bool = False):
        """Declare (once) and return a publisher for ``key``."""
        k = (key, fanout)
        pub = self._publishers.get(k)
        if pub is None:
            cc = zenoh.CongestionControl.DROP if fanout else zenoh.CongestionControl.BLOCK
            pub = self.session.declare_publisher(key, encoding=zenoh.Encoding(ENCODING), congestion_control=cc,
                                                 reliability=zenoh.Reliability.RELIABLE)
            self._publishers[k] = pub
        return pub

    def put(self, key: str, payload: bytes, *, fanout: bool = False) -> None:
        self.publisher(key, fanout=fanout).put(payload)

    # -- receiving -----------------------------------------------------------------
    def subscribe(self, key_expr: str, capacity: int = 65536, inbox: Inbox | None = None) -> Inbox:
        """Subscribe; samples arrive as :class:`Received` in the returned inbox."""
        box = inbox if inbox is not None else Inbox(capacity)

        def _on_sample(sample, _push=box._push):
            _push(Received(str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

        self._entities.append(self.session.declare_subscriber(key_expr, _on_sample))
        return box

    def subscribe_stream(self, key_expr: str, capacity: int = 16384, *, lossless: bool = True) -> SampleStream:
        """Subscribe into Zenoh's own channel of ``capacity`` samples, drained by :class:`SampleStream`.

        For high-rate inputs: no Python callback per sample. ``lossless``: a FIFO that
        pushes back when full (see the module docs); else a ring that drops the oldest.
        """
        handler = (zenoh.handlers.FifoChannel if lossless else zenoh.handlers.RingChannel)(capacity)
        sub = self.session.declare_subscriber(key_expr, handler)
        self._entities.append(sub)
        stream = SampleStream(sub, self._closed, lossless)
        self._streams.append(stream)
        return stream

    def declare_presence(self, key: str):
        """Declare a liveliness token (presence) that lives as long as the session."""
        tok = self.session.liveliness().declare_token(key)
        self._entities.append(tok)
        return tok

    def watch_presence(self, key_expr: str, capacity: int = 4096, inbox: Inbox | None = None) -> Inbox:
        """Liveliness subscriber with history; events arrive as :class:`PresenceEvent`."""
        box = inbox if inbox is not None else Inbox(capacity)

        def _on_token(sample, _push=box._push):
            _push(PresenceEvent(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT, time.time_ns()))

        self._entities.append(self.session.liveliness().declare_subscriber(key_expr, _on_token, history=True))
        return box

    def alive(self, key_expr: str, timeout_s: float = 2.0) -> list[str]:
        """Keys of the liveliness tokens currently matching ``key_expr``."""
        out = []
        for reply in self.session.liveliness().get(key_expr, timeout=timeout_s):
            ok = reply.ok
            if ok is not None:
                out.append(str(ok.key_expr))
        return sorted(set(out))

    def serve(self, key_expr: str, handler: Callable[[str, str], bytes | None], name: str = "queryable") -> None:
        """Answer queries on ``key_expr`` with ``handler(key, parameters) -> payload``.

        The handler runs on a worker thread of its own, not in the Zenoh callback.
        """
        box = Inbox(1024)
        self._entities.append(self.session.declare_queryable(key_expr, box._push))

        def _worker():
            while not self._closed.is_set():
                q = box.get(0.2)
                if q is None:
                    continue
                try:
                    key = str(q.selector.key_expr)
                    params = str(q.selector.parameters)
                    payload = handler(key, params)
                    if payload is not None:
                        q.reply(q.selector.key_expr, payload, encoding=zenoh.Encoding(ENCODING))
                except Exception as err:  # a bad query must not kill the queryable
                    log.warning("query on %s failed: %s", key_expr, err)
                    try:
                        q.reply_err(str(err).encode())
                    except Exception:
                        pass
                finally:
                    q.drop()

        t = threading.Thread(target=_worker, name=f"bus-{name}", daemon=True)
        t.start()
        self._workers.append(t)

    def query(self, selector: str, timeout_s: float = 5.0) -> list[Received]:
        """Send a query; returns the successful replies (errors and timeouts are logged)."""
        out = []
        for reply in self.session.get(selector, timeout=timeout_s):
            ok = reply.ok
            if ok is not None:
                out.append(Received(str(ok.key_expr), ok.payload.to_bytes(), time.time_ns()))
            else:
                err = reply.err
                log.debug("query %s: error reply %s", selector, err.payload.to_bytes() if err else None)
        return out


def stop_event_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM (install from the main thread)."""
    ev = threading.Event()

    def _handler(signum, _frame):
        ev.set()

    signal.signal(signal.SIGINT, _handler)
    signal.signal(signal.SIGTERM, _handler)
    return ev


def run_router(settings: BusSettings, listen: list[str], stop: threading.Event,
               access_control: dict | None = None, on_ready: Callable[[str], None] | None = None) -> None:
    """Run a Zenoh router (the library's router mode) until ``stop`` is set."""
    bus = Bus(settings, mode="router", listen=listen, access_control=access_control)
    with bus.open():
        if on_ready:
            on_ready(bus.zid())
        while not stop.wait(0.5):
            pass


TLS_CERT_ENV = "UAVFUSE_TLS_CERT"
TLS_KEY_ENV = "UAVFUSE_TLS_KEY"


def with_tls_identity(settings: BusSettings, certificate: str | None = None,
                      private_key: str | None = None) -> BusSettings:
    """Bus settings with this process's own certificate and key in place of the site's.

    The site file has one ``[bus.tls]`` (the CA and the router's pair); every other
    process presents its own identity (``rooftop-<id>``, ``fusion``, ``alerts`` …), given
    by ``--tls-cert/--tls-key`` or the ``UAVFUSE_TLS_CERT``/``UAVFUSE_TLS_KEY`` environment
    variables (see :func:`tls_identity_from_env`). Both or neither must be given.

    Raises
    ------
    ValueError : only one of the two given, a file missing, or the site has no ``[bus.tls]``.
    """
    if certificate is None and private_key is None:
        return settings
    if certificate is None or private_key is None:
        raise ValueError("give both the TLS certificate and its private key, not one")
    if settings.tls is None:
        raise ValueError("a TLS identity was given but the site has no [bus.tls] (CA) section")
    import os.path

    for path in (certificate, private_key):
        if not os.path.isfile(path):
            raise ValueError(f"TLS file {path} does not exist")
    tls = settings.tls.model_copy(update={"certificate": os.path.abspath(certificate),
                                          "private_key": os.path.abspath(private_key)})
    return settings.model_copy(update={"tls": tls})


def tls_identity_from_env(settings: BusSettings, environ: dict[str, str] | None = None) -> BusSettings:
    """:func:`with_tls_identity` from ``UAVFUSE_TLS_CERT`` / ``UAVFUSE_TLS_KEY`` (unset: unchanged)."""
    import os

    env = os.environ if environ is None else environ
    return with_tls_identity(settings, env.get(TLS_CERT_ENV) or None, env.get(TLS_KEY_ENV) or None)
