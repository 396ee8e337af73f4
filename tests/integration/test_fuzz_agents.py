"""The real radar agent process under a stream of hostile dwells (issue 8, bad input).

``uavfuse radar`` behind a real router is sent a corpus of bad dwells over Zenoh (wrong
shapes, NaN/inf samples, aliasing chirp rates, impossible sampling, duplicate antennas,
truncated or bit-flipped payloads, random bytes, another radar's dwell), then a good one:
it keeps running, counts every bad input (rejected by reason, or dropped from its bounded
inbox, which it also reports), logs at most one line per reason per interval, and still
processes the good dwell. Odd-but-valid dwells (duplicate antenna positions, bit flips that
land in the samples) may be processed; every input is accounted for one way or the other. (The camera agent's frame path is fuzzed in-process in
``tests/unit/test_fuzz_agents.py``; no detector model is shipped to run its process here.)
"""

from __future__ import annotations

import json
import os
import subprocess
import time

import msgpack
import numpy as np
import pytest

from common import keys
from common.bus import Bus
from common.codec import decode, encode
from common.messages import RadarDetections
from tests.conftest import ROOT, SITES, stop_process, uavfuse_cmd
from tests.unit.test_fuzz_agents import RADAR, SITE, _dwell

pytestmark = pytest.mark.slow


def _corpus(rng: np.random.Generator) -> list[bytes]:
    out = []
    for i in range(6):
        x = (rng.normal(size=(3, 512, 32)) + 1j * rng.normal(size=(3, 512, 32))).astype(np.complex64)
        x.ravel()[rng.integers(0, x.size, 5)] = (np.nan, np.inf, -np.inf)[i % 3]
        out.append(encode(_dwell(samples=x, seq=i)))
        out.append(encode(_dwell(shape=(3, 512, 1 + i))))                      # too few samples per chirp
        out.append(encode(_dwell(shape=(3, 8 + 9 * i, 32))))                   # too few chirps
        out.append(encode(_dwell(chirp_interval_s=1e-3 * (1 + i))))            # aliasing
        out.append(encode(_dwell(sample_rate_hz=2e3 * (1 + i))))               # samples do not fit the ramp
        out.append(encode(_dwell(rx_positions_m=[[0.0, 0.0]] * 3)))            # duplicate antennas
        out.append(encode(_dwell(radar_id="east-radar")))                      # another radar's dwell
        raw = bytearray(encode(_dwell()))
        for j in rng.integers(0, len(raw), 8):
            raw[j] ^= 0xFF
        out.append(bytes(raw))                                                  # bit flips
        obj = msgpack.unpackb(encode(_dwell()), raw=False)
        obj["samples"] = obj["samples"][: 1000 * (i + 1)]
        out.append(msgpack.packb(obj, use_bin_type=True))                       # short sample buffer
        out.append(rng.bytes(int(rng.integers(1, 4096))))                      # random bytes
    return out


def test_radar_agent_survives_and_counts_a_stream_of_hostile_dwells(router, tmp_path):
    log_path = tmp_path / "radar.log"
    proc = subprocess.Popen(uavfuse_cmd("radar", "--site", str(SITES / "demo.toml"), "--radar", RADAR.id,
                                        "--connect", router), cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)},
                            stdout=log_path.open("w"), stderr=subprocess.STDOUT)
    name = SITE.site.name
    try:
        with Bus(SITE.bus.model_copy(update={"connect": [router]})) as bus:
            deadline = time.monotonic() + 30
            while not bus.alive(keys.presence(name, RADAR.rooftop, "radar", RADAR.id), 1.0):
                assert time.monotonic() < deadline and proc.poll() is None, "radar agent did not come up"
            out = bus.subscribe(keys.detections(name, RADAR.rooftop, "radar", RADAR.id))
            frames = keys.frames(name, RADAR.rooftop, "radar", RADAR.id)
            corpus = _corpus(np.random.default_rng(3))
            for payload in corpus:
                bus.put(frames, payload)
                time.sleep(0.02)
            time.sleep(0.5)
            bus.put(frames, encode(_dwell(seq=99, stamp_ns=time.time_ns())))
            got = out.get(10)
            status_key = keys.status(name, RADAR.rooftop, "radar", RADAR.id)
            st = None
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline:
                st = json.loads(bus.query(status_key, timeout_s=3)[0].payload)
                if sum(st["rejected"].values()) + st["dropped"] + st["dwells"] >= len(corpus) + 1:
                    break
                time.sleep(0.2)
        assert proc.poll() is None, "the agent died"
        counted = sum(st["rejected"].values()) + st["dropped"] + st["dwells"]  # refused or processed
        lines = log_path.read_text().count(" rejected ")
        print(f"\nradar agent: {len(corpus)} hostile dwells -> rejected {st['rejected']}, dropped {st['dropped']}, "
              f"processed {st['dwells']} (the good one and odd-but-valid ones), {lines} reject log lines; "
              f"good dwell published: {got is not None}")
        assert got is not None, "the good dwell after the garbage was not processed"
        assert decode(got.payload, RadarDetections).radar_id == RADAR.id
        assert counted == len(corpus) + 1, "a dwell was neither counted as rejected nor processed"
        assert sum(st["rejected"].values()) >= len(corpus) - 12  # at most the duplicate-antenna and bit-flip ones pass
        assert st["published"] >= 1
        assert lines <= 2 * len(st["rejected"]), "rejections logged per message, not per reason"
    finally:
        stop_process(proc)
