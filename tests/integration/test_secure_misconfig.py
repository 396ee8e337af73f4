"""Secure-mode misconfigurations that used to start silently, as real processes with real
certificates: a router without access control or with a plain listener, and a service
running under another identity's certificate."""

from __future__ import annotations

import subprocess

import pytest

from common import exitcodes
from tests.conftest import ROOT, free_port, stop_process, uavfuse_cmd, wait_port
from tests.integration.test_security import _run, secure_site_text

pytestmark = pytest.mark.slow
ENV = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}


@pytest.fixture(scope="module")
def secure_site(tmp_path_factory):
    """(site path, certs dir, acl path, port): a secure demo site whose [bus.tls] pair is the router's."""
    d = tmp_path_factory.mktemp("misconfig")
    certs = d / "certs"
    assert _run("certs", "init", "--site", str(ROOT / "deploy/sites/demo.toml"), "--out", str(certs)).returncode == 0
    port = free_port()
    site = d / "site.toml"
    site.write_text(secure_site_text((ROOT / "deploy/sites/demo.toml").read_text(), f"tls/127.0.0.1:{port}",
                                     certs / "ca.crt", certs / "router.key", certs / "router.crt"))
    acl = d / "acl.json"
    assert _run("deploy", "acl", "--site", str(site), "--out", str(acl)).returncode == 0
    return site, certs, acl, port


def test_secure_router_refuses_no_acl_and_plain_listeners(secure_site):
    site, _certs, acl, port = secure_site
    no_acl = _run("router", "--site", str(site))
    assert no_acl.returncode == exitcodes.BAD_CONFIG and "no --acl" in no_acl.stderr, no_acl.stderr
    plain = _run("router", "--site", str(site), "--acl", str(acl), "--listen", f"tcp/127.0.0.1:{free_port()}")
    assert plain.returncode == exitcodes.BAD_CONFIG and "plain (non-TLS) listener" in plain.stderr, plain.stderr
    # the explicit escape hatch starts, and says so
    proc = subprocess.Popen(uavfuse_cmd("router", "--site", str(site), "--insecure"), cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_port(port)
    finally:
        stop_process(proc)
    assert "router INSECURE on a secure site" in proc.stdout.read()


def test_a_service_under_another_identitys_certificate_refuses_to_start(secure_site):
    site, certs, _acl, _port = secure_site
    cases = [  # (command, certificate it is given, the CN its role needs)
        (["fusion", "--site", str(site), "--history-db", str(site.parent / "h.sqlite")], None, "fusion"),
        (["radar", "--site", str(site), "--radar", "west-radar"], None, "rooftop-west"),
        (["camera", "--site", str(site), "--camera", "east-cam1"], "fusion", "rooftop-east"),
    ]
    for cmd, cert, expected in cases:
        extra = ["--tls-cert", str(certs / f"{cert}.crt"), "--tls-key", str(certs / f"{cert}.key")] if cert else []
        res = _run(*cmd, *extra)
        assert res.returncode == exitcodes.BAD_CONFIG, (cmd, res.returncode, res.stderr[-1500:])
        assert "wrong TLS identity" in res.stderr and f"expected_cn={expected}" in res.stderr, res.stderr[-1500:]
        assert "UAVFUSE_TLS_CERT" in res.stderr
    # its own pair passes the check (and then finds no router: exit 3, not 2)
    own = _run("fusion", "--site", str(site), "--history-db", str(site.parent / "h.sqlite"),
               "--tls-cert", str(certs / "fusion.crt"), "--tls-key", str(certs / "fusion.key"))
    assert own.returncode == exitcodes.BUS_UNAVAILABLE, own.stderr[-1500:]


def test_doctor_under_another_identitys_certificate_says_so(secure_site):
    """Doctor under the site file's pair (the router's) saw every agent as NOT alive; now it names the fix."""
    site, certs, _acl, _port = secure_site
    res = subprocess.run(uavfuse_cmd("doctor", "--site", str(site)), cwd=ROOT, env=ENV, capture_output=True, check=False,
                         text=True, timeout=60)
    assert res.returncode == exitcodes.BAD_CONFIG, (res.returncode, res.stdout, res.stderr[-1500:])
    assert "[FAIL] TLS identity" in res.stdout and "UAVFUSE_TLS_CERT" in res.stdout and "NOT alive" not in res.stdout
    own = subprocess.run(uavfuse_cmd("doctor", "--site", str(site)), cwd=ROOT, capture_output=True, text=True, check=False,
                         timeout=60, env={**ENV, "UAVFUSE_TLS_CERT": str(certs / "ops.crt"),
                                          "UAVFUSE_TLS_KEY": str(certs / "ops.key")})
    assert own.returncode == exitcodes.BUS_UNAVAILABLE, own.stdout  # past the check; no router runs
