"""Zenoh's own router log, read back: refused TLS handshakes and access-control denials, counted.

zenoh-python gives a router no callback or counter for a refused TLS handshake or an ACL
denial; the only place either shows is Zenoh's Rust log, which ``zenoh.init_log_from_env_or``
writes to file descriptor 1. :func:`capture_router_log` points fd 1 at a pipe, turns on
``warn`` for everything (the TLS link layer warns on each refused handshake) and, with an
ACL, ``trace`` for ``zenoh::net::routing::interceptor::access_control`` (the one place a
denial is logged), and a reader thread feeds each line to :class:`RouterLogWatch`:

* ``zenoh_link_tls::unicast: invalid peer certificate: BadSignature`` and the like: one
  refused handshake, by reason (:data:`TLS_REASONS`; a client retries, so one misconfigured
  client is several refusals a second);
* ``Using cached result: <zid> is unauthorized to Put (ingress) on <key>``: one denied message
  (egress denials, what the router keeps from a client, are counted apart),
  and ``<zid> on …CertCommonName(<cn>)… is unauthorized to Declare Subscriber …``: one
  denied declaration, counted by the subject's certificate name and the action (both
  bounded: names come from certificates the site CA signed, actions from Zenoh's fixed set;
  the key, attacker-chosen, is only shown in the rate-limited line, never a counter key).
  Zenoh also logs, when it first sees a key, what every action on it *would* get (a block of
  lines after ``caching permissions for``): those are not denials and are skipped.

Other Zenoh warnings and errors go to the service log (rate-limited, Rust source paths
dropped); other text on fd 1 passes through unchanged. Lines are counted as Zenoh 1.10.2
words them (pinned in pyproject); :func:`tests.unit.test_router_log` holds real samples.
"""

from __future__ import annotations

import logging
import os
import re
import threading
from collections import Counter, OrderedDict

from common.bus_errors import strip_source_locations
from common.logs import RejectCounter

__all__ = ["ACL_TRACE", "TLS_REASONS", "RouterLogWatch", "capture_router_log"]

log = logging.getLogger("uavfuse.router")
ACL_TRACE = "zenoh::net::routing::interceptor::access_control=trace"
LOG_INTERVAL_S = 5.0  # at most one line per reason (or subject and action) per interval
MAX_ZIDS = 4096  # zid -> certificate name map (zids are not authenticated: bounded)

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_LEVEL = re.compile(r"^\S+\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s+(.*)$")
_THREAD = re.compile(r"ThreadId\((\d+)\)")
_TLS = re.compile(r"zenoh_link_tls::unicast: (.*?)(?:\. Hint:.*)?$")
_CHECK = re.compile(r"(?:Using cached result: )?([0-9a-f]{1,32})(?: on (\S*))? is (un)?authorized to "
                    r"([A-Za-z/ ]{1,48}) \((ingress|egress)\) on (\S*)")
_CN = re.compile(r"CertCommonName\(([^)]{1,64})\)")
# what a "caching permissions" block lists for each key and flow (not checks of real messages)
_CACHE_ACTIONS = frozenset({
    "Query", "Reply", "Put", "Delete", "Declare/Undeclare Subscriber", "Declare/Undeclare Queryable",
    "Declare/Undeclare Liveliness Token", "Liveliness Query", "Declare Liveliness Subscriber",
})
# a refused handshake's Zenoh wording -> reason (anything else: "other")
TLS_REASONS = (
    ("invalid peer certificate", "bad_certificate"),  # not signed by the site CA, expired, wrong use
    ("peer sent no certificates", "no_client_certificate"),
    ("no certificates", "no_client_certificate"),
    ("corrupt message", "not_tls"),  # plain TCP (or garbage) to the TLS port
    ("handshake eof", "handshake_eof"),  # connected and closed before a handshake (scanner, probe)
    ("alert", "client_refused_router_certificate"),  # the client's TLS alert: it does not trust us
)


def tls_reason(text: str) -> str:
    """A refused handshake's Zenoh message -> a bounded reason, e.g. ``bad_certificate:BadSignature``."""
    low = text.lower()
    for marker, reason in TLS_REASONS:
        if marker in low:
            if reason == "bad_certificate":
                m = re.search(r"certificate: ([A-Za-z]{1,40})", text)
                return f"{reason}:{m.group(1)}" if m else reason
            return reason
    return "other"


class RouterLogWatch:
    """Counts refused TLS handshakes and ACL denials in Zenoh's router log lines (pure: no I/O).

    ``tls_refused`` (by reason) and ``acl_denied`` (``<cn>:<action>``: what a client sent and
    the router dropped) are the status's counter fields; each writes at most one warning
    per reason per ``interval_s``. ``acl_withheld`` counts egress denials, what the router
    kept from a client that may not see it (fusion's subscriptions from the alerts CLI): the
    ACL working as designed, counted without a log line.
    """

    def __init__(self, logger: logging.Logger = log, interval_s: float = LOG_INTERVAL_S):
        self.tls_refused: Counter[str] = Counter()
        self.acl_denied: Counter[str] = Counter()
        self.acl_withheld: Counter[str] = Counter()
        self.zenoh_warnings = 0
        self.unparsed = 0  # lines the reader could not handle (see capture_router_log)
        self._tls_log = RejectCounter(logger, interval_s, message="tls handshake refused")
        self._acl_log = RejectCounter(logger, interval_s, message="acl denied")
        self._other_log = RejectCounter(logger, interval_s, message="zenoh")
        self._cn_of_zid: OrderedDict[str, str] = OrderedDict()
        self._in_cache_block: set[str] = set()  # threads whose next lines list a key's permissions
        self._lock = threading.Lock()

    def status(self) -> dict:
        with self._lock:
            return {"tls_refused": dict(self.tls_refused), "tls_refused_total": sum(self.tls_refused.values()),
                    "acl_denied": dict(self.acl_denied), "acl_denied_total": sum(self.acl_denied.values()),
                    "acl_withheld": dict(self.acl_withheld),
                    "zenoh_warnings": self.zenoh_warnings, "log_lines_unparsed": self.unparsed}

    def feed(self, raw: str) -> None:
        """One line of Zenoh's log (ANSI colours allowed)."""
        line = _ANSI.sub("", raw).rstrip()
        m = _LEVEL.match(line)
        if m is None:
            return
        level, rest = m.groups()
        th = _THREAD.search(rest)
        thread = th.group(1) if th else "?"
        if "access_control" in rest:
            self._acl_line(rest, thread)
            return
        if level == "WARN" and "zenoh_link_tls" in rest:
            t = _TLS.search(rest)
            text = t.group(1) if t else rest
            reason = tls_reason(text)
            with self._lock:
                self.tls_refused[reason] += 1
            self._tls_log.reject(reason, detail=strip_source_locations(text), source="zenoh_link_tls")
        elif level in ("WARN", "ERROR"):
            with self._lock:
                self.zenoh_warnings += 1
            target = rest.split(": ", 1)[0].split()[-1] if ": " in rest else "zenoh"
            self._other_log.reject(target[:64], detail=strip_source_locations(rest.split(": ", 1)[-1]))

    def _acl_line(self, rest: str, thread: str) -> None:
        if "caching permissions for" in rest:
            self._in_cache_block.add(thread)
            return
        m = _CHECK.search(rest)
        if m is None:
            return
        zid, subject, denied, action, flow, key = m.groups()
        cached = "Using cached result" in rest
        cn_m = _CN.search(subject or "")
        if cn_m:
            self._remember(zid, cn_m.group(1))
        if not cached and thread in self._in_cache_block and action in _CACHE_ACTIONS:
            return  # a permission listed for the cache, not a message checked
        self._in_cache_block.discard(thread)
        if not denied:
            return
        cn = cn_m.group(1) if cn_m else self._cn_of_zid.get(zid, "unknown")
        name = f"{cn}:{action.replace('/Undeclare', '').replace(' ', '_').lower()}"
        if flow == "egress":  # the router kept something from a client that may not see it: by design
            with self._lock:
                self.acl_withheld[name] += 1
            return
        with self._lock:
            self.acl_denied[name] += 1
        self._acl_log.reject(name, detail=f"key={key[:120]}", source=f"zid={zid}")

    def _remember(self, zid: str, cn: str) -> None:
        self._cn_of_zid[zid] = cn
        self._cn_of_zid.move_to_end(zid)
        while len(self._cn_of_zid) > MAX_ZIDS:
            self._cn_of_zid.popitem(last=False)


def rust_log_filter(acl: bool, environ: dict | None = None) -> str:
    """The ``RUST_LOG`` filter the router needs: the user's, plus warn and (with an ACL) the ACL trace."""
    env = os.environ if environ is None else environ
    parts = [env.get("RUST_LOG") or "warn"]
    if acl:
        parts.append(ACL_TRACE)
    return ",".join(parts)


def capture_router_log(watch: RouterLogWatch, acl: bool) -> bool:
    """Send Zenoh's log (fd 1) through ``watch`` from now on; call before the router opens.

    Lines that are not Zenoh's go on to the original stdout. The reader is a daemon thread
    reading large chunks, and it never stops while the router runs: a line it cannot
    handle is counted (``unparsed``) and skipped, a stdout that went away is given up, so
    Zenoh's writer never blocks on a full pipe. Returns False (counts unavailable, logged)
    when fd 1 cannot be redirected.
    """
    import zenoh

    try:
        out_fd = os.dup(1)
        read_fd, write_fd = os.pipe()
        os.dup2(write_fd, 1)
        os.close(write_fd)
    except OSError as err:
        log.warning("cannot read Zenoh's log: refused handshakes and ACL denials are not counted (%s)", err)
        return False
    os.environ["RUST_LOG"] = rust_log_filter(acl)
    threading.Thread(target=_read_lines, args=(read_fd, out_fd, watch), name="router-log", daemon=True).start()
    zenoh.init_log_from_env_or("warn")
    return True


def _read_lines(read_fd: int, out_fd: int | None, watch: RouterLogWatch) -> None:
    pending = b""
    while True:
        try:
            chunk = os.read(read_fd, 1 << 20)
        except OSError:
            return
        if not chunk:
            return
        *lines, pending = (pending + chunk).split(b"\n")
        pending = pending[-65536:]  # a line without an end is cut, not grown without bound
        for b in lines:
            if b"Using cached result" in b and b" is authorized" in b:
                continue  # a permitted message: the hot path, nothing to count
            try:
                text = b.decode("utf-8", "replace")
                if _LEVEL.match(_ANSI.sub("", text)):
                    watch.feed(text)
                elif out_fd is not None:
                    os.write(out_fd, b + b"\n")
            except OSError:
                out_fd = None  # stdout went away: Zenoh's lines are still counted
            except Exception:  # noqa: BLE001 -- a line we cannot parse must not stop the reader (the pipe would fill)
                watch.unparsed += 1
