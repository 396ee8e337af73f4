"""Console test parts: the console process, a synthetic detections feed, a headless browser.

The feed plays camera and radar agents for moving targets (through the shared sensor models,
:class:`services.evaluation.synthetic.DetectionSynth`) in a thread of the test process, so a
real fusion service makes real tracks and alerts out of it. The browser is Debian's
Chromium (``/usr/bin/chromium``) driven by Playwright, never a downloaded one.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

from common import keys
from common.bus import Bus
from common.codec import encode
from common.config import BusSettings
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from tests.conftest import ROOT, free_port, uavfuse_cmd

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def have_browser() -> bool:
    if not os.path.exists(CHROMIUM):
        return False
    try:
        import playwright  # noqa: F401
    except ImportError:
        return False
    return True


def start_fusion(site_path, endpoint: str, db, log_path) -> subprocess.Popen:
    return subprocess.Popen(uavfuse_cmd("fusion", "--site", str(site_path), "--connect", endpoint, "--history-db",
                                        str(db)), cwd=ROOT, env=ENV, stdout=open(log_path, "a"),
                            stderr=subprocess.STDOUT)


def start_console(site_path, endpoint: str, log_path, *extra: str, port: int | None = None,
                  host: str = "127.0.0.1") -> tuple[subprocess.Popen, str]:
    """A console process on a free port; returns (process, base URL) once it answers /healthz."""
    port = port or free_port()
    proc = subprocess.Popen(uavfuse_cmd("console", "--site", str(site_path), "--connect", endpoint, "--listen",
                                        f"{host}:{port}", *extra), cwd=ROOT, env=ENV, stdout=open(log_path, "a"),  # noqa: SIM115
                            stderr=subprocess.STDOUT)
    base = f"http://{'127.0.0.1' if host == '0.0.0.0' else host}:{port}"
    deadline = time.monotonic() + 20
    while True:
        try:
            urllib.request.urlopen(base + "/healthz", timeout=1).read()
            return proc, base
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"console did not come up: {Path(log_path).read_text()[-3000:]}") from None
            time.sleep(0.1)


class Feed:
    """Real-time detections for ``targets`` from cameras at 5 Hz and radars at 4 Hz, in a thread."""

    def __init__(self, site, endpoint: str, targets: list[SyntheticTarget], cameras=("west-cam1", "east-cam1"),
                 radars=("west-radar",), seed: int = 7):
        self.site, self.endpoint, self.targets = site, endpoint, list(targets)
        self.cameras, self.radars = cameras, radars
        self.synth = DetectionSynth(site, np.random.default_rng(seed), camera_score=0.9, radar_score=0.85)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.sent = 0
        self.thread = threading.Thread(target=self._run, name="feed", daemon=True)

    def set_targets(self, targets: list[SyntheticTarget]) -> None:
        with self._lock:
            self.targets = list(targets)

    def start(self) -> Feed:
        self.thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(5)

    def _run(self) -> None:
        name = self.site.site.name
        with Bus(BusSettings(connect=[self.endpoint])) as bus:
            for s in (*self.cameras, *self.radars):
                kind = "camera" if s in self.cameras else "radar"
                bus.declare_presence(keys.presence(name, self.synth.suite.rooftop_of[s], kind, s))
            # (kind, sensors, message maker, period ns): cameras at 5 Hz, radars at 4 Hz
            kinds = [("camera", self.cameras, self.synth.camera, 200_000_000),
                     ("radar", self.radars, self.synth.radar, 250_000_000)]
            due = [time.time_ns()] * len(kinds)
            while not self._stop.is_set():
                now = time.time_ns()
                with self._lock:
                    targets = list(self.targets)
                for k, (kind, sensors, make, period_ns) in enumerate(kinds):
                    if now < due[k]:
                        continue
                    for sid in sensors:
                        key = keys.detections(name, self.synth.suite.rooftop_of[sid], kind, sid)
                        bus.put(key, encode(make(sid, due[k], targets)))
                    due[k] += period_ns
                    self.sent += 1
                self._stop.wait(0.01)

def launch_browser(pw):
    return pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)


def wait_for(fn, timeout_s: float, what: str, poll_s: float = 0.05):
    """``fn()`` once it is truthy; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        v = fn()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(poll_s)


def add_account(accounts, user: str, role: str, password: str) -> None:
    subprocess.run(uavfuse_cmd("console", "passwd", "--accounts", str(accounts), "--user", user, "--role", role),
                   input=password + "\n", text=True, cwd=ROOT, env=ENV, check=True, capture_output=True)


def console_json(base: str, path: str, cookie: str | None = None) -> dict:
    req = urllib.request.Request(base + path, headers={"Cookie": cookie} if cookie else {})
    return json.loads(urllib.request.urlopen(req, timeout=5).read())


def which_chromium() -> str | None:
    return shutil.which("chromium")
