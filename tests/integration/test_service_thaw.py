"""A service frozen past its lease (SIGSTOP, like a partition), then thawed, still stops within 2 s of SIGTERM.

A bare zenoh peer in this state can take more than 5 s to close its session (see
test_faults); the services must not: an operator's ``systemctl stop`` after a network
partition has the same 2 s budget as any other stop.
"""

import os
import signal
import subprocess
import time

import pytest

from common import keys
from common.bus import Bus
from common.config import load_site
from tests.conftest import ROOT, SITES, assert_stops_on_sigterm, stop_process, uavfuse_cmd

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("service", [("radar", "--radar", "west-radar"), ("fusion", "--history-db", "{tmp}/h.sqlite")])
def test_service_frozen_past_its_lease_then_thawed_stops_within_2s(router, tmp_path, service):
    site_path = SITES / "demo.toml"
    site = load_site(site_path)
    lease_s = site.bus.lease_ms / 1e3
    cmd, flag, value = service
    proc = subprocess.Popen(uavfuse_cmd(cmd, "--site", str(site_path), "--connect", router, flag,
                                        value.format(tmp=tmp_path)),
                            cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        if cmd == "radar":
            token = keys.presence(site.site.name, "west", "radar", "west-radar")
        else:
            token = keys.fusion(site.site.name, "service")
        with Bus(site.bus.model_copy(update={"connect": [router]})) as bus:
            deadline = time.monotonic() + 30
            while not bus.alive(token, timeout_s=1.0):
                assert time.monotonic() < deadline, "service never announced itself"
            proc.send_signal(signal.SIGSTOP)
            time.sleep(lease_s + 2.0)
            assert not bus.alive(token, timeout_s=1.0), "the frozen service's token outlived its lease"
            proc.send_signal(signal.SIGCONT)
            time.sleep(1.0)
        assert_stops_on_sigterm(proc)
    finally:
        stop_process(proc)
        print((proc.stdout.read() if proc.stdout else "")[-2000:])
