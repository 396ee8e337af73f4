"""The router's Zenoh log read back: refused handshakes and ACL denials counted from real lines.

The lines are Zenoh 1.10.2's own (a secure router with ``RUST_LOG=warn,…access_control=trace``,
captured while a rogue-CA client, a plain-TCP client and denied puts and declarations hit it),
with zids shortened.
"""

from __future__ import annotations

import logging

from common.bus_errors import explain
from services.ops.router_log import ACL_TRACE, RouterLogWatch, rust_log_filter, tls_reason

T = "2026-12-20T16:52:16.193581Z"
ACL = "zenoh::net::routing::interceptor::access_control:"
ALERTS = "b670f2 on Interface(lo)+CertCommonName(alerts)+Transport(Tls)+b670f2"
WEST = "261cd4 on Interface(lo)+CertCommonName(rooftop-west)+Transport(Tls)+261cd4"
CACHE_BLOCK = [f"{T} TRACE  rx-0 ThreadId(09) {ACL} ACL (ingress): caching permissions for `uavfuse/demo/fusion/alerts` ..."] + [
    f"{T} TRACE  rx-0 ThreadId(09) {ACL} {ALERTS} is {verdict} to {action} (ingress) on uavfuse/demo/fusion/alerts"
    for verdict, action in [("authorized", "Query"), ("unauthorized", "Reply"), ("unauthorized", "Put"),
                            ("unauthorized", "Delete"), ("authorized", "Declare/Undeclare Subscriber"),
                            ("unauthorized", "Declare/Undeclare Queryable"),
                            ("unauthorized", "Declare/Undeclare Liveliness Token"),
                            ("authorized", "Liveliness Query"), ("authorized", "Declare Liveliness Subscriber")]]
DENIED_PUT = f"{T} TRACE  rx-0 ThreadId(09) {ACL} Using cached result: b670f2 is unauthorized to Put (ingress) on uavfuse/demo/fusion/alerts"
ALLOWED_PUT = f"{T} TRACE  rx-1 ThreadId(10) {ACL} Using cached result: 261cd4 is authorized to Put (ingress) on uavfuse/demo/west/camera/west-cam1/detections"
DENIED_SUB = f"{T} TRACE  rx-0 ThreadId(09) {ACL} {WEST} is unauthorized to Declare Subscriber (ingress) on uavfuse/demo/east/**"
WITHHELD_SUB = f"{T} TRACE  rx-0 ThreadId(09) {ACL} {ALERTS} is unauthorized to Declare Subscriber (egress) on uavfuse/demo/**"
TLS_ROGUE = (f"\x1b[2m{T}\x1b[0m \x1b[33m WARN\x1b[0m acc-0 ThreadId(06) \x1b[2mzenoh_link_tls::unicast\x1b[0m\x1b[2m:\x1b[0m "
             "invalid peer certificate: BadSignature. Hint: increase the system open file limit.")
TLS_PLAIN = (f"{T}  WARN acc-0 ThreadId(06) zenoh_link_tls::unicast: received corrupt message of type "
             "InvalidContentType. Hint: increase the system open file limit.")


def test_refused_handshakes_are_counted_by_reason_and_logged_once_per_interval(caplog):
    watch = RouterLogWatch(logging.getLogger("t.router"), interval_s=60)
    with caplog.at_level(logging.WARNING, "t.router"):
        for _ in range(7):  # one rogue client retrying for 2 s
            watch.feed(TLS_ROGUE)
        watch.feed(TLS_PLAIN)
    st = watch.status()
    assert st["tls_refused"] == {"bad_certificate:BadSignature": 7, "not_tls": 1}
    assert st["tls_refused_total"] == 8
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 2 and all(x.startswith("tls handshake refused") for x in lines), lines
    assert "Hint" not in lines[0] and "\x1b" not in lines[0]


def test_acl_denials_count_what_a_client_sent_not_the_permission_cache(caplog):
    watch = RouterLogWatch(logging.getLogger("t.router"), interval_s=60)
    with caplog.at_level(logging.WARNING, "t.router"):
        for line in CACHE_BLOCK:
            watch.feed(line)
        for _ in range(5):
            watch.feed(DENIED_PUT)
        watch.feed(ALLOWED_PUT)
        watch.feed(DENIED_SUB)
        watch.feed(WITHHELD_SUB)
    st = watch.status()
    # the cache block lists 6 "unauthorized" permissions: none is a denial of something sent
    assert st["acl_denied"] == {"alerts:put": 5, "rooftop-west:declare_subscriber": 1}
    assert st["acl_denied_total"] == 6
    assert st["acl_withheld"] == {"alerts:declare_subscriber": 1}
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 2 and "key=uavfuse/demo/fusion/alerts" in msgs[0], msgs


def test_subject_names_come_from_certificates_and_unknown_zids_stay_bounded():
    watch = RouterLogWatch(logging.getLogger("t.router"))
    watch.feed(DENIED_PUT.replace("b670f2", "abcdef"))  # a zid never seen with its certificate name
    assert watch.status()["acl_denied"] == {"unknown:put": 1}
    for i in range(5000):
        watch.feed(f"{T} TRACE  rx-0 ThreadId(09) {ACL} {i:x} on CertCommonName(x)+{i:x} is authorized to Declare "
                   f"Subscriber (ingress) on k")
    assert len(watch._cn_of_zid) <= 4096


def test_tls_reasons_and_the_log_filter():
    assert tls_reason("invalid peer certificate: UnknownIssuer") == "bad_certificate:UnknownIssuer"
    assert tls_reason("tls handshake eof") == "handshake_eof"
    assert tls_reason("something new") == "other"
    assert rust_log_filter(True, {}) == f"warn,{ACL_TRACE}"
    assert rust_log_filter(False, {"RUST_LOG": "info"}) == "info"


def test_a_tls_client_timeout_is_told_apart_by_the_probe(tmp_path):
    """A client whose connect timed out is told what a probe found (here: nothing listens)."""
    from common.config import TlsSettings
    from tests.conftest import free_port

    port = free_port()
    (tmp_path / "ca.crt").write_text("")
    tls = TlsSettings(root_ca_certificate=str(tmp_path / "ca.crt"), private_key="k", certificate="c")
    err = "Unable to connect to any of [Single(tls/127.0.0.1:1)]. Timeout! at /x/orchestrator.rs:388."
    msg = explain(err, "client", [f"tls/127.0.0.1:{port}"], [], tls=tls, probe=True)
    assert "cannot read the CA file" in msg, msg
    (tmp_path / "ca.crt").unlink()
    tls_ok = TlsSettings(root_ca_certificate="/etc/ssl/certs/ca-certificates.crt", private_key="k",
                         certificate="c", enable_mtls=False)
    msg = explain(err, "client", [f"tls/127.0.0.1:{port}"], [], tls=tls_ok, probe=True)
    assert f"nothing listens at 127.0.0.1:{port}" in msg and ".rs:" not in msg, msg


def test_the_reader_survives_what_it_cannot_handle_and_a_closed_stdout():
    """The reader must never stop: Zenoh's writer would block on the full pipe and stall the router."""
    import os
    import threading

    from services.ops import router_log

    watch = RouterLogWatch(logging.getLogger("t.router"), interval_s=60)
    boom = {"n": 0}
    real_feed = watch.feed

    def feed(line):
        boom["n"] += 1
        if boom["n"] == 1:
            raise RuntimeError("a line we did not foresee")
        real_feed(line)

    watch.feed = feed
    r, w = os.pipe()
    out_r, out_w = os.pipe()
    os.close(out_r)  # stdout gone: writing to it raises BrokenPipeError
    t = threading.Thread(target=router_log._read_lines, args=(r, out_w, watch), daemon=True)
    t.start()
    os.write(w, (TLS_PLAIN + "\n" + "plain text for stdout\n" + TLS_PLAIN + "\n").encode())
    os.close(w)
    t.join(5)
    assert not t.is_alive()  # ended at EOF, not by an exception
    assert watch.unparsed == 1 and watch.status()["tls_refused"] == {"not_tls": 1}
