"""Processes and helpers for the SAPIENT / CoT bridge tests: the bridges, the test DMM, a detections player."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from common import keys
from common.bus import Bus
from common.codec import encode
from common.config import BusSettings
from common.geodesy import geodetic2enu
from services.evaluation.synthetic import DetectionSynth, SyntheticTarget
from tests.conftest import ROOT, start_service, wait_port
from tests.integration.test_fusion_service import start_fusion, wait_alive  # noqa: F401 -- re-exported for the bridge tests

ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
SITE = "demo"


start = start_service  # the bridge tests' name for it


def start_dmm(port: int, out: Path, task_after_s: float | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "tests.integration.sapient_dmm", "--port", str(port), "--out", str(out)]
    if task_after_s is not None:
        cmd += ["--task-after", str(task_after_s)]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wait_port(port)
    return proc


def read_jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


class Player(threading.Thread):
    """Publishes real-time detections of ``targets``: two cameras at 5 Hz, one radar at 4 Hz, for ``duration_s``."""

    def __init__(self, endpoint: str, site, targets: list[SyntheticTarget], duration_s: float, seed: int = 11,
                 radars: tuple[str, ...] = ("west-radar",)):
        super().__init__(daemon=True)
        self.endpoint, self.targets, self.duration_s, self.radars = endpoint, targets, duration_s, radars
        self.synth = DetectionSynth(site, np.random.default_rng(seed), camera_score=0.9, radar_score=0.8)
        self.done = threading.Event()

    def run(self) -> None:
        synth = self.synth
        with Bus(BusSettings(connect=[self.endpoint])) as bus:
            t_end = time.time() + self.duration_s
            next_cam = next_rad = time.time_ns()
            while time.time() < t_end:
                now = time.time_ns()
                if now >= next_cam:
                    for cam in ("west-cam1", "east-cam1"):
                        roof = synth.suite.rooftop_of[cam]
                        bus.put(keys.detections(SITE, roof, "camera", cam),
                                encode(synth.camera(cam, next_cam, self.targets)))
                    next_cam += 200_000_000
                if now >= next_rad:
                    for radar in self.radars:
                        bus.put(keys.detections(SITE, synth.suite.rooftop_of[radar], "radar", radar),
                                encode(synth.radar(radar, next_rad, self.targets)))
                    next_rad += 250_000_000
                time.sleep(0.01)
        self.done.set()


def normalised_errors(rec: dict, origin, target: SyntheticTarget) -> np.ndarray:
    """(error / stated 1-sigma error) per axis (east, north, up) of one DetectionReport record against the truth."""
    from services.interop.sapient_geo import metres_per_deg

    p = geodetic2enu(rec["lat"], rec["lon"], rec["alt"], origin.lat_deg, origin.lon_deg, origin.alt_m)
    truth = target.p_at(rec["track_ns"])
    m_e, m_n = metres_per_deg(origin.lat_deg, origin.lon_deg, origin.alt_m)
    sigma = np.array([rec["lon_err"] * m_e, rec["lat_err"] * m_n, rec["alt_err"]])
    return (np.asarray(p) - truth) / sigma
