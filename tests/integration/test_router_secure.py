"""``uavfuse router`` on a secure site: no silent start without access control or with a
plain listener (real processes, real certificates)."""

from __future__ import annotations

import subprocess

import pytest

from common import exitcodes
from tests.conftest import ROOT, free_port, stop_process, uavfuse_cmd, wait_port
from tests.integration.test_security import _run, secure_site_text

pytestmark = pytest.mark.slow
ENV = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}


def test_secure_router_refuses_no_acl_and_plain_listeners(tmp_path):
    certs = tmp_path / "certs"
    assert _run("certs", "init", "--site", str(ROOT / "deploy/sites/demo.toml"), "--out", str(certs)).returncode == 0
    port = free_port()
    site = tmp_path / "site.toml"
    site.write_text(secure_site_text((ROOT / "deploy/sites/demo.toml").read_text(), f"tls/127.0.0.1:{port}",
                                     certs / "ca.crt", certs / "router.key", certs / "router.crt"))
    acl = tmp_path / "acl.json"
    assert _run("deploy", "acl", "--site", str(site), "--out", str(acl)).returncode == 0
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
