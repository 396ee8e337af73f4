"""Detector datasets from the camera simulator: random scenes, rendered frames, labels on disk.

A scene is a random camera pose and field of view, a random light level and weather, and
0-5 targets (helicopters, quadrotors, birds) placed in front of the camera at ranges that
give a log-uniform spread of pixel sizes. Frames go through a JPEG round trip (the camera
agent receives JPEG) before they are stored.

Each label carries ``detectable``: the target's contrast-to-noise ratio is at least
``MIN_CNR`` and it is at least ``MIN_HEIGHT_PX`` tall. Training uses only detectable
targets as positives and the others as *ignore* regions (neither object nor background),
so night frames teach nothing that the physics does not show; evaluation reports every
target, so detection weakens in poor light as the physics says.

Layout of a dataset directory:

* ``meta.json``: seed, frame count, source size, stored scale, generator version,
  ``"modality": "thermal"`` for thermal frames (``modality="thermal"``; absent for visible), and
  ``"scenery": true`` when the frames show ground scenery below the horizon (``scenery=True``:
  fields, treelines, buildings; :mod:`simulators.scenery`), absent otherwise;
* ``labels.json``: one record per frame: ``lux``, ``weather``, ``light`` (day/dusk/night),
  ``labels`` (list of Label dicts, boxes in SOURCE pixels, plus ``detectable``);
* ``frames.npy`` (``store="array"``): (N, h, w, 3) uint8 BGR at ``scale`` of the source;
  or ``frames/NNNNN.jpg`` (``store="jpeg"``): full-resolution JPEG files.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from common.camera_model import K_from_fov, PinholeCamera
from simulators.camera_render import render_frame
from simulators.environment import Environment
from simulators.targets import TargetState, draw_params
from simulators.thermal_render import render_frame as render_thermal_frame

__all__ = [
    "CLASS_MIX",
    "MIN_CNR",
    "MIN_HEIGHT_PX",
    "THERMAL_HFOV_DEG",
    "THERMAL_SIZE_PX",
    "build_dataset",
    "load_labels",
    "random_camera",
    "random_environment",
    "random_targets",
]

MIN_CNR = 1.0
MIN_HEIGHT_PX = 3.0
CLASS_MIX = {"helicopter": 0.33, "quadrotor": 0.37, "bird": 0.30}
THERMAL_SIZE_PX = (640, 512)
THERMAL_HFOV_DEG = (18.0, 95.0)  # thermal cores' lens range (narrow telephoto to wide)
JPEG_QUALITY = 90


def random_camera(rng: np.random.Generator, image_size_px=(1280, 720), hfov_deg=(45.0, 100.0)) -> PinholeCamera:
    """A rooftop camera with random heading, pitch 0-35 deg, hfov within ``hfov_deg`` (45-100 deg), square pixels."""
    w, h = image_size_px
    hfov = np.radians(rng.uniform(*hfov_deg))
    vfov = 2 * np.arctan(np.tan(hfov / 2) * h / w)
    K = K_from_fov(w, h, hfov, vfov)
    pos = np.array([0.0, 0.0, rng.uniform(10, 40)])
    return PinholeCamera.from_pose(K, pos, rng.uniform(0, 2 * np.pi), np.radians(rng.uniform(0, 35)),
                                   np.radians(rng.uniform(-3, 3)), (w, h))


def random_environment(rng: np.random.Generator) -> Environment:
    """Light log-uniform within day (300-30000 lux, 55 %), dusk (10-300, 25 %), night (0.3-10)."""
    r = rng.random()
    lo, hi = (300, 30000) if r < 0.55 else (10, 300) if r < 0.8 else (0.3, 10)
    weather = rng.choice(["clear", "haze", "rain"], p=[0.6, 0.25, 0.15])
    return Environment(float(np.exp(rng.uniform(np.log(lo), np.log(hi)))), str(weather))


def random_targets(camera: PinholeCamera, rng: np.random.Generator, t_s: float, n_max: int = 5,
                   height_px=(4.0, 160.0)) -> list[TargetState]:
    """0..n_max targets in front of ``camera``; pixel span log-uniform within ``height_px``."""
    n = int(rng.integers(0, n_max + 1)) if rng.random() > 0.1 else 0
    w, h = camera.image_size_px
    out = []
    classes = list(CLASS_MIX)
    for i in range(n):
        cls = classes[int(rng.choice(3, p=list(CLASS_MIX.values())))]
        params = draw_params(cls, rng)
        span_px = float(np.exp(rng.uniform(np.log(height_px[0] * 2), np.log(height_px[1] * 2))))
        range_m = camera.focal_px * params.size_m / span_px
        uv = rng.uniform((0.02 * w, 0.02 * h), (0.98 * w, 0.98 * h))
        origin, d = camera.pixel_to_ray(uv)
        p = origin + d[0] * range_m
        v = rng.normal(0, 5, 3) * (0.3 if cls == "bird" else 1.0)
        out.append(TargetState(i, params, t_s, p, v, float(rng.uniform(0, 2 * np.pi))))
    return out


def _record(env: Environment, labels) -> dict:
    labs = []
    for lab in labels:
        d = lab.as_dict()
        d["detectable"] = bool(lab.cnr >= MIN_CNR and lab.height_px >= MIN_HEIGHT_PX)
        labs.append(d)
    return {"lux": env.light_lux, "weather": env.weather, "light": env.light_name, "labels": labs}


def _render_span(out: Path, k0: int, k1: int, rng: np.random.Generator, store: str, image_size_px,
                 frames_per_camera: int, n_total: int, progress=None, t0: float = 0.0,
                 scenery: bool = False, modality: str = "visible") -> list[dict]:
    """Render frames ``k0..k1-1`` from one random stream into ``out``; returns their label records."""
    arr = np.load(out / "frames.npy.tmp", mmap_mode="r+") if store == "array" else None
    sw_sh = (arr.shape[2], arr.shape[1]) if arr is not None else None  # the stored (w, h)
    records = []
    camera, bg_seed = None, 0
    render = render_frame if modality == "visible" else render_thermal_frame
    lens_deg = THERMAL_HFOV_DEG if modality == "thermal" else (45.0, 100.0)
    for k in range(k0, k1):
        if (k - k0) % frames_per_camera == 0:
            camera = random_camera(rng, image_size_px, lens_deg)
            bg_seed = int(rng.integers(1 << 30))
        env = random_environment(rng)
        t_s = float(rng.uniform(0, 100))
        states = random_targets(camera, rng, t_s)
        bgr, labels = render(camera, states, env, t_s, rng, background=bg_seed, scenery=scenery)
        _, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if arr is not None:
            arr[k] = cv2.resize(cv2.imdecode(jpg, cv2.IMREAD_COLOR), sw_sh, interpolation=cv2.INTER_AREA)
        else:
            (out / "frames" / f"{k:05d}.jpg").write_bytes(jpg.tobytes())
        records.append(_record(env, labels))
        if progress and (k + 1) % 200 == 0:
            el = time.monotonic() - t0
            progress(f"rendered {k + 1}/{n_total} frames eta_s={el / (k + 1) * (n_total - k - 1):.0f}")
    if arr is not None:
        arr.flush()
    return records


def _render_chunk(args) -> list[dict]:
    out, k0, k1, seed, chunk, store, size, fpc, n, scenery, modality = args
    rng = np.random.default_rng([seed, chunk])
    return _render_span(Path(out), k0, k1, rng, store, size, fpc, n, scenery=scenery, modality=modality)


def build_dataset(out_dir: str | Path, n_frames: int, seed: int, store: str = "array", scale: float = 0.5,
                  image_size_px=None, frames_per_camera: int = 3, progress=None,
                  chunk_frames: int | None = None, workers: int = 1, scenery: bool = False,
                  modality: str = "visible") -> Path:
    """Render ``n_frames`` random scenes into ``out_dir`` (see the module docstring).

    ``store="array"`` keeps frames resized by ``scale`` in one ``frames.npy`` (training);
    ``store="jpeg"`` keeps full-resolution JPEG files (held-out evaluation).

    With ``chunk_frames=None`` every frame comes from one random stream seeded by ``seed``
    (generator version 1; the held-out sets are built this way). With an integer, frames are
    rendered in independent chunks of that many frames, chunk ``c`` seeded by ``(seed, c)``
    (version 2), by ``workers`` processes; the frames do not depend on ``workers``.

    ``scenery=True`` draws ground, fields, treelines and buildings below the horizon (the
    false-positive sources of real rooftop cameras); the random scenes are the same draws, so
    the boxes match the dataset without it (the CNR, measured against what lies behind each
    target, does not). Off (the default) renders exactly as before.

    ``modality="thermal"`` renders the same kind of random scenes with the thermal simulator
    (:func:`simulators.thermal_render.render_frame`: white-hot grey frames, the CNR against
    the core's NETD) through thermal lenses (hfov ``THERMAL_HFOV_DEG``), at 640x512 unless
    ``image_size_px`` says otherwise; same labels, ``"modality": "thermal"`` in ``meta.json``.
    ``image_size_px`` None is 1280x720 for visible frames.
    """
    if modality not in ("visible", "thermal"):
        raise ValueError(f"modality must be 'visible' or 'thermal', got {modality!r}")
    if image_size_px is None:
        image_size_px = THERMAL_SIZE_PX if modality == "thermal" else (1280, 720)
    if chunk_frames is not None and (chunk_frames < 1 or chunk_frames % frames_per_camera):
        raise ValueError(f"chunk_frames must be a positive multiple of frames_per_camera, got {chunk_frames}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    w, h = image_size_px
    sw, sh = int(round(w * scale)), int(round(h * scale))
    if store == "array":
        arr = np.lib.format.open_memmap(out / "frames.npy.tmp", mode="w+", dtype=np.uint8, shape=(n_frames, sh, sw, 3))
        del arr
    else:
        (out / "frames").mkdir(exist_ok=True)
    t0 = time.monotonic()
    if chunk_frames is None:
        records = _render_span(out, 0, n_frames, np.random.default_rng(seed), store, image_size_px,
                               frames_per_camera, n_frames, progress, t0, scenery, modality)
    else:
        jobs = [(str(out), k0, min(k0 + chunk_frames, n_frames), seed, c, store, tuple(image_size_px),
                 frames_per_camera, n_frames, scenery, modality)
                for c, k0 in enumerate(range(0, n_frames, chunk_frames))]
        records = []
        with (ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) if workers > 1
              else contextlib.nullcontext()) as pool:
            for part in (pool.map if pool else map)(_render_chunk, jobs):
                records.extend(part)
                if progress:
                    el, done = time.monotonic() - t0, len(records)
                    progress(f"rendered {done}/{n_frames} frames eta_s={el / done * (n_frames - done):.0f}")
    if store == "array":
        (out / "frames.npy.tmp").rename(out / "frames.npy")
    (out / "labels.json").write_text(json.dumps(records))
    meta = {"seed": seed, "n_frames": n_frames, "source_size_px": [w, h],
            "scale": scale if store == "array" else 1.0, "store": store,
            "min_cnr": MIN_CNR, "min_height_px": MIN_HEIGHT_PX, "version": 1}
    if chunk_frames is not None:
        meta.update(version=2, chunk_frames=chunk_frames)
    if scenery:
        meta["scenery"] = True
    if modality == "thermal":
        meta["modality"] = "thermal"
    (out / "meta.json").write_text(json.dumps(meta))
    return out


def load_labels(data_dir: str | Path) -> tuple[dict, list[dict]]:
    """(meta, per-frame records) of a dataset directory."""
    d = Path(data_dir)
    return json.loads((d / "meta.json").read_text()), json.loads((d / "labels.json").read_text())
