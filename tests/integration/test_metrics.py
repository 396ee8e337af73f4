"""The optional Prometheus endpoint of a real fusion service process."""

import subprocess
import time
import urllib.request

from common.bus import Bus
from common.config import load_site
from tests.conftest import ROOT, SITES, free_port, stop_process, uavfuse_cmd


def _scrape(port: int, timeout_s: float = 15.0) -> str:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=1) as r:
                return r.read().decode()
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_fusion_metrics_endpoint_reports_its_counters(router, tmp_path):
    port = free_port()
    proc = subprocess.Popen(uavfuse_cmd("fusion", "--site", str(SITES / "demo.toml"), "--connect", router,
                                        "--history-db", str(tmp_path / "h.sqlite"), "--metrics-port", str(port)),
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        text = _scrape(port)
        assert 'uavfuse_uptime_s{service="fusion"}' in text
        site = load_site(SITES / "demo.toml")
        with Bus(site.bus.model_copy(update={"connect": [router]})) as bus:
            deadline = time.monotonic() + 10
            while 'key="malformed"' not in text and time.monotonic() < deadline:
                bus.put("uavfuse/demo/west/camera/west-cam1/detections", b"\xc1garbage")
                time.sleep(0.5)
                text = _scrape(port)
        assert 'uavfuse_rejected_total{key="malformed",service="fusion"}' in text
        types = dict(line.split()[2:4] for line in text.splitlines() if line.startswith("# TYPE "))
        assert types["uavfuse_rejected_total"] == types["uavfuse_counters_total"] == "counter"
        assert types["uavfuse_uptime_s"] == types["uavfuse_rates"] == "gauge"
        assert text.count("# TYPE uavfuse_rejected_total ") == 1  # the status's own sum is left out: no clash
        assert 'uavfuse_build_info{service="fusion",version="' in text
    finally:
        stop_process(proc)
