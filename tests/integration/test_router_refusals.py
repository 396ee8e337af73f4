"""A secure router counts what it refuses, and a refused client is told it was TLS (issue 14).

Real ``uavfuse router`` process (mutual TLS + the generated ACL, ``--metrics-port``), real
clients over TLS: a certificate from another CA, no client certificate, plain TCP to the
TLS port, and a rooftop publishing as another rooftop. Checked at both ends: the client's
``BusUnavailable`` message, the router's log lines and its Prometheus counters.
"""

from __future__ import annotations

import json
import re
import subprocess
import time
import urllib.request

import pytest

from common import keys
from common.bus import Bus, BusUnavailable, with_tls_identity
from common.config import BusSettings, load_site
from tests.conftest import ROOT, free_port, stop_process, uavfuse_cmd, wait_port
from tests.integration.test_security import _run, secure_site_text

ENV = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    d = tmp_path_factory.mktemp("refusals")
    certs, rogue = d / "certs", d / "rogue"
    for out in (certs, rogue):
        res = _run("certs", "init", "--site", str(ROOT / "deploy/sites/demo.toml"), "--out", str(out))
        assert res.returncode == 0, res.stderr
    port, metrics_port = free_port(), free_port()
    site_path = d / "site.toml"
    site_path.write_text(secure_site_text((ROOT / "deploy/sites/demo.toml").read_text(), f"tls/127.0.0.1:{port}",
                                          certs / "ca.crt", certs / "router.key", certs / "router.crt"))
    assert _run("deploy", "acl", "--site", str(site_path), "--out", str(d / "acl.json")).returncode == 0
    log_path = d / "router.log"
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen(uavfuse_cmd("router", "--site", str(site_path), "--acl", str(d / "acl.json"),
                                            "--metrics-port", str(metrics_port)),
                                cwd=ROOT, stdout=log_file, stderr=subprocess.STDOUT, env=ENV)
    try:
        wait_port(port)
        yield {"site": load_site(site_path), "certs": certs, "rogue": rogue, "port": port,
               "metrics": metrics_port, "log": log_path}
    finally:
        stop_process(proc)


def _metric(port: int, name: str, key: str) -> float:
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read().decode()
    m = re.search(rf'^{name}{{[^}}]*key="{re.escape(key)}"[^}}]*}} (\S+)$', text, re.MULTILINE)
    return float(m.group(1)) if m else 0.0


def _log_has(path, pattern: str, timeout_s: float = 5.0) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = re.search(pattern, path.read_text())
        if m:
            return m.group(0)
        time.sleep(0.1)
    raise AssertionError(f"{pattern!r} not in the router log:\n{path.read_text()[-3000:]}")


def test_refused_handshakes_are_counted_and_the_client_told_it_was_tls(router):
    site = router["site"]
    rogue = with_tls_identity(site.bus, str(router["rogue"] / "fusion.crt"), str(router["rogue"] / "fusion.key"))
    t0 = time.monotonic()
    with pytest.raises(BusUnavailable) as err:
        Bus(rogue).open()
    assert "TLS refused by the router" in str(err.value) and "fusion.crt" in str(err.value), err.value
    assert time.monotonic() - t0 < site.bus.connect_timeout_ms / 1000 + 3.5  # the probe adds little

    plain = BusSettings(connect=[f"tcp/127.0.0.1:{router['port']}"], connect_timeout_ms=1500)
    with pytest.raises(BusUnavailable) as err:
        Bus(plain).open()
    assert "is a TLS port" in str(err.value) and f"tls/127.0.0.1:{router['port']}" in str(err.value), err.value

    no_cert = site.bus.model_copy(update={"tls": site.bus.tls.model_copy(update={"enable_mtls": False})})
    with pytest.raises(BusUnavailable) as err:
        Bus(no_cert).open()
    assert "TLS refused by the router" in str(err.value), err.value

    _log_has(router["log"], r"tls handshake refused reason=bad_certificate:\w+ count=1 ")
    _log_has(router["log"], r"tls handshake refused reason=not_tls count=1 ")
    bad = _metric(router["metrics"], "uavfuse_tls_refused_total", "bad_certificate:BadSignature")
    not_tls = _metric(router["metrics"], "uavfuse_tls_refused_total", "not_tls")
    assert bad >= 1 and not_tls >= 1, (bad, not_tls)
    text = router["log"].read_text()
    # rate-limited: one line per reason per 5 s however often the clients retried
    assert text.count("reason=not_tls") <= 2, text
    # the router's status queryable, as doctor reads it (ops identity)
    ops = Bus(with_tls_identity(site.bus, str(router["certs"] / "ops.crt"), str(router["certs"] / "ops.key"))).open()
    try:
        replies = ops.query(keys.router(site.site.name), timeout_s=3.0)
    finally:
        ops.close()
    assert replies, "no reply from the router's status queryable"
    st = json.loads(replies[0].payload)
    assert st["tls_refused"].get("not_tls", 0) >= 1 and st["tls_refused_total"] >= 3, st
    doctor = subprocess.run(uavfuse_cmd("doctor", "--site", str(router["log"].parent / "site.toml"), "--listen", "0.5"),
                            cwd=ROOT, capture_output=True, text=True, timeout=60, check=False,
                            env={**ENV, "UAVFUSE_TLS_CERT": str(router["certs"] / "ops.crt"),
                                 "UAVFUSE_TLS_KEY": str(router["certs"] / "ops.key")})
    assert "[warn] router:" in doctor.stdout and "TLS handshakes refused" in doctor.stdout, doctor.stdout
    print(f"\nrefused handshakes: bad_certificate {bad:.0f}, not_tls {not_tls:.0f} "
          f"(a refused client retries for its whole connect timeout)")


def test_acl_denials_are_counted_by_certificate_name_and_logged(router):
    site, certs = router["site"], router["certs"]
    west = Bus(with_tls_identity(site.bus, str(certs / "rooftop-west.crt"), str(certs / "rooftop-west.key"))).open()
    try:
        t0 = time.monotonic()
        for _ in range(20):
            west.put("uavfuse/demo/east/camera/east-cam1/detections", b"spoof")
        # the router reads Zenoh's trace log on a thread: on a loaded 2-core machine it can lag by seconds
        line = _log_has(router["log"], r"acl denied reason=rooftop-west:put count=1 .*", timeout_s=15.0)
        seen_s = time.monotonic() - t0
        assert "key=uavfuse/demo/east/camera/east-cam1/detections" in line, line
        deadline = time.monotonic() + 10
        while _metric(router["metrics"], "uavfuse_acl_denied_total", "rooftop-west:put") < 20:
            assert time.monotonic() < deadline, "20 denied puts not counted"
            time.sleep(0.1)
        assert router["log"].read_text().count("reason=rooftop-west:put") == 1
        print(f"\n20 denied puts counted, first log line {seen_s * 1000:.0f} ms after the first put")
    finally:
        west.close()


def test_a_client_dialling_a_name_the_router_certificate_lacks_is_told_which(router, tmp_path):
    """The certificates name 127.0.0.1 and localhost; a client dialling 127.0.0.2 is told to add a SAN."""
    port = free_port()
    site_path = tmp_path / "site.toml"
    certs = router["certs"]
    site_path.write_text(secure_site_text((ROOT / "deploy/sites/demo.toml").read_text(), f"tls/127.0.0.2:{port}",
                                          certs / "ca.crt", certs / "router.key", certs / "router.crt"))
    log_path = tmp_path / "router.log"
    acl = router["log"].parent / "acl.json"
    with open(log_path, "w") as log_file:
        proc = subprocess.Popen(uavfuse_cmd("router", "--site", str(site_path), "--acl", str(acl), "--listen",
                                            f"tls/0.0.0.0:{port}"), cwd=ROOT, stdout=log_file,
                                stderr=subprocess.STDOUT, env=ENV)
    try:
        wait_port(port)
        site = load_site(site_path)
        with pytest.raises(BusUnavailable) as err:
            Bus(with_tls_identity(site.bus, str(certs / "fusion.crt"), str(certs / "fusion.key"))).open()
        assert "does not name 127.0.0.2" in str(err.value) and "--san IP:127.0.0.2" in str(err.value), err.value
        _log_has(log_path, r"tls handshake refused reason=client_refused_router_certificate")
        assert "does not dial itself" in log_path.read_text()  # the site's connect is this router
    finally:
        stop_process(proc)
