"""Camera simulator benchmark: time to render a 1280x720 frame with three targets.

Measures :func:`simulators.camera_render.render_frame` on the demo site's ``west-cam1``
(background cached after the first frame, as in playback) in day / dusk / night and
clear / haze / rain, the uncached first frame (background build), and, as a peer in the
same run, the same frame with fresh full-frame Gaussian noise drawn per frame by numpy
(``rng.standard_normal``) instead of the renderer's noise bank. Writes
``results/camera_render.json`` and ``results/camera_render.md``.

Run: ``.venv/bin/python tests/benchmarks/camera_render.py``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from common.config import load_site
from common.sensors import build_cameras
from simulators import camera_render
from simulators.camera_render import render_frame
from simulators.environment import Environment
from simulators.targets import TargetState, draw_params

RESULTS = ROOT / "tests" / "benchmarks" / "results"
N = 60


def scene(camera, rng):
    states = []
    for i, (cls, uv, r) in enumerate([("quadrotor", (400, 300), 40.0), ("helicopter", (800, 350), 60.0),
                                      ("bird", (1000, 200), 25.0)]):
        o, d = camera.pixel_to_ray(np.array([uv], float))
        states.append(TargetState(i, draw_params(cls, rng), 0.0, o + d[0] * r, np.zeros(3), 0.5 * i))
    return states


def timed(fn, n=N):
    ts = []
    for k in range(n):
        t0 = time.perf_counter()
        fn(k)
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts)), 1e3 * float(np.percentile(ts, 90))


def main() -> int:
    cam = build_cameras(load_site(ROOT / "deploy" / "sites" / "demo.toml"))["west-cam1"]
    rng = np.random.default_rng(0)
    states = scene(cam, rng)
    rows = []
    t0 = time.perf_counter()
    render_frame(cam, states, Environment.preset("day"), 0.0, rng, background=77)
    first_ms = 1e3 * (time.perf_counter() - t0)
    for light in ("day", "dusk", "night"):
        for weather in ("clear", "haze", "rain"):
            env = Environment.preset(light, weather)
            render_frame(cam, states, env, 0.0, rng, background=1)  # warm the cache
            med, p90 = timed(lambda k, env=env: render_frame(cam, states, env, 0.1 * k, rng, background=1))
            rows.append({"light": light, "weather": weather, "median_ms": round(med, 2), "p90_ms": round(p90, 2)})
    # peer: the same renderer with per-frame numpy Gaussian noise over the whole frame
    env = Environment.preset("day")
    _, dn, sigma = camera_render._background_dn(cam, env, 1)

    def peer(k):
        render_frame(cam, states, env, 0.1 * k, rng, background=1)
        noise = rng.standard_normal(dn.shape, dtype=np.float32)
        np.clip(dn + noise * sigma, 0, 255).astype(np.uint8)

    peer_med, peer_p90 = timed(peer, 30)
    out = {"camera": "demo west-cam1 1280x720", "targets": 3, "frames_per_case": N, "cases": rows,
           "first_frame_ms_uncached": round(first_ms, 1),
           "peer_fresh_numpy_noise": {"median_ms": round(peer_med, 2), "p90_ms": round(peer_p90, 2)}}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "camera_render.json").write_text(json.dumps(out, indent=1))
    lines = ["## camera_render\n",
             "`render_frame` on the demo site's `west-cam1` (1280x720), three targets (quadrotor, helicopter, bird), "
             f"{N} frames per case, background cached after the first frame (target: < 20 ms).\n",
             "| light | weather | median ms | p90 ms |", "|---|---|---|---|"]
    lines += [f"| {r['light']} | {r['weather']} | {r['median_ms']} | {r['p90_ms']} |" for r in rows]
    lines += ["", f"First frame of a new camera / weather / background (builds and caches the background): "
                  f"{first_ms:.0f} ms.", "",
              f"Peer in the same run: the renderer plus fresh full-frame Gaussian noise from numpy "
              f"(`rng.standard_normal`, the obvious way) per frame: median {peer_med:.1f} ms, p90 {peer_p90:.1f} ms "
              "(that is the renderer's frame plus the extra noise pass; the renderer instead takes a random crop "
              "of a fixed noise field, scaled by the per-pixel shot + read noise sigma).\n"]
    (RESULTS / "camera_render.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
