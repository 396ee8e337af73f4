"""The CoT TLS transport (``tls://``, a TAK server's TLS input) against a TLS listener in the tests: events
arrive over TLS, whole and parseable; a client that does not trust the server's CA sends nothing."""

from __future__ import annotations

import ssl
import subprocess
import time

from services.interop.tak_link import StreamSender, make_sender, parse_tak_endpoint
from tests.conftest import free_port
from tests.integration.tak_receiver import TakReceiver

EVENT = ('<event version="2.0" uid="u{i}" type="a-u-A" how="m-f" time="2026-01-01T00:00:00.000Z" '
         'start="2026-01-01T00:00:00.000Z" stale="2026-01-01T00:00:05.000Z"><point lat="51.5" lon="-0.1" '
         'hae="10" ce="1" le="1"/><detail><remarks>quadrotor 0.9</remarks></detail></event>')


def _cert(tmp, name: str):
    key, crt = tmp / f"{name}.key", tmp / f"{name}.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
                    "-nodes", "-keyout", str(key), "-out", str(crt), "-days", "1", "-subj", f"/CN={name}",
                    "-addext", "subjectAltName=IP:127.0.0.1"], check=True, capture_output=True)
    return crt, key


def _wait(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not cond():
        time.sleep(0.05)
    return cond()


def test_events_cross_a_tls_stream_and_an_untrusted_server_gets_none(tmp_path):
    crt, key = _cert(tmp_path, "tak")
    other, _ = _cert(tmp_path, "other")
    srv = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    srv.load_cert_chain(crt, key)
    port = free_port()
    rx = TakReceiver(tcp_port=port, tls=srv)
    good = make_sender(parse_tak_endpoint(f"tls://127.0.0.1:{port}"), ca=str(crt)).start()
    bad = make_sender(parse_tak_endpoint(f"tls://127.0.0.1:{port}"), ca=str(other)).start()
    try:
        assert isinstance(good, StreamSender)
        good.send([EVENT.format(i=i).encode() for i in range(50)])
        bad.send([EVENT.format(i=1000).encode()])
        assert _wait(lambda: len(rx.events["tcp"]) >= 50, 10), len(rx.events["tcp"])
        time.sleep(0.5)
    finally:
        good.stop()
        bad.stop()
        rx.close()
    assert [e["uid"] for e in rx.events["tcp"]] == [f"u{i}" for i in range(50)]
    assert good.counts["sent"] == 50 and bad.counts["sent"] == 0 and bad.counts["connect_failures"] >= 1
