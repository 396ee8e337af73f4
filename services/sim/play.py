"""``uavfuse sim play`` and ``uavfuse sim render``: thin entry points over :mod:`simulators.playback`.

``sim render --labels yolo|coco`` also writes the rendered camera frames' labels as an
Ultralytics YOLO folder (``OUT/yolo/``: ``data.yaml``, ``images/train/`` hard links to the
frames, ``labels/train/*.txt``) or one COCO JSON (``OUT/coco.json``, file names relative to
``OUT``), through :mod:`services.detector.format_writers`.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time

from common import exitcodes
from common.bus import Bus, BusUnavailable, stop_event_on_signals, tls_identity_from_env
from common.config import ConfigError
from common.logs import kv, setup_logging
from services.sim.progress import ProgressBar

log = logging.getLogger("uavfuse.sim")


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario TOML (deploy/scenarios/...)")
    p.add_argument("--sensors", default=None, help="comma-separated sensor ids to play (default: all)")
    p.add_argument("--rate-scale", type=float, default=1.0,
                   help="multiply every camera fps and radar dwell rate (thin the streams to fit the CPU)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def add_play_arguments(p: argparse.ArgumentParser) -> None:
    _common(p)
    p.add_argument("--speed", type=float, default=1.0, help="scenario seconds per wall second")
    p.add_argument("--truth", default=None, metavar="FILE", help="write the ground truth (JSON lines) here")
    p.add_argument("--t0-ns", type=int, default=None, help="Unix ns of scenario time 0 (default: now + 0.2 s)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="router endpoint (default: the site's bus.connect)")
    p.add_argument("--t0-from-stdin", action="store_true",
                   help="connect, then wait for a line with t0_ns on stdin (the supervisor's start signal)")
    p.add_argument("--max-lag", type=float, default=0.5, help="skip ticks more than this late, seconds")
    p.add_argument("--stats", default=None, metavar="FILE", help="write playback counters (JSON) here at the end")


def add_render_arguments(p: argparse.ArgumentParser) -> None:
    _common(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--format", default="jpg", choices=["jpg", "png"], help="frame image format")
    p.add_argument("--no-radar", action="store_true", help="skip radar dwells (large files)")
    p.add_argument("--labels", default=None, choices=["yolo", "coco"],
                   help="also write the camera frames' labels as a YOLO folder (OUT/yolo) or COCO JSON (OUT/coco.json)")


def _load(args):
    from simulators.playback import Player
    from simulators.scenario import load_scenario

    setup_logging(args.log_level)
    try:
        scenario = load_scenario(args.scenario)
    except ConfigError as err:
        log.error("bad scenario %s", str(err).replace("\n", " |"))
        return None
    sensors = args.sensors.split(",") if args.sensors else None
    try:
        player = Player(scenario, sensors, rate_scale=args.rate_scale)
    except ValueError as err:
        log.error("bad arguments %s", kv(error=err))
        return None
    for kind, why in player.missing.items():
        log.warning("no %s simulator: those sensors are not played %s", kind, kv(reason=why))
    return player


def run_play(args: argparse.Namespace) -> int:
    import json

    from simulators.playback import play

    player = _load(args)
    if player is None:
        return exitcodes.BAD_CONFIG
    site = player.scenario.site
    bus_settings = tls_identity_from_env(site.bus)
    settings = bus_settings if not args.connect else bus_settings.model_copy(update={"connect": list(args.connect)})
    stop = stop_event_on_signals()
    bar = None if args.no_progress else ProgressBar(f"play {player.scenario.name}")
    try:
        with Bus(settings) as bus:
            t0_ns = args.t0_ns
            if args.t0_from_stdin:
                for key in {player.key(t) for t in player.ticks}:
                    bus.publisher(key)  # declare every publisher before the start signal
                player.warm_up()
                log.info("connected; waiting for t0 on stdin")
                line = _read_start_line(stop)
                if not line.strip():
                    log.info("no start signal (stdin closed): not playing")
                    return exitcodes.OK
                t0_ns = int(line.strip())
            log.info("playing %s", kv(scenario=player.scenario.name, sensors=",".join(player.sensor_ids),
                                      ticks=len(player.ticks), speed=args.speed))
            stats = play(player, bus.put, t0_ns=t0_ns, speed=args.speed, truth_path=args.truth, stop=stop,
                         max_lag_s=args.max_lag, on_progress=bar.update if bar else None)
    except BusUnavailable as err:
        log.error("cannot reach the router %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    finally:
        if bar:
            bar.close()
    log.info("playback done %s", kv(**{k: v for k, v in stats.as_dict().items() if k != "produce_s"}))
    if args.stats:
        with open(args.stats, "w") as f:
            json.dump(stats.as_dict(), f)
    return exitcodes.OK


def _read_start_line(stop) -> str:
    """One line from stdin, or "" once ``stop`` is set or stdin closes (SIGTERM stays prompt)."""
    import select

    buf = b""
    fd = sys.stdin.fileno()
    while not stop.is_set():
        ready, _, _ = select.select([fd], [], [], 0.2)
        if not ready:
            continue
        chunk = os.read(fd, 64)
        if not chunk:
            return buf.decode()
        buf += chunk
        if b"\n" in buf:
            return buf.split(b"\n", 1)[0].decode()
    return ""


def run_render(args: argparse.Namespace) -> int:
    from simulators.playback import render_to_disk

    player = _load(args)
    if player is None:
        return exitcodes.BAD_CONFIG
    bar = None if args.no_progress else ProgressBar(f"render {player.scenario.name}")
    t = time.perf_counter()
    try:
        summary = render_to_disk(player, args.out, image_format=args.format, radar=not args.no_radar,
                                 on_progress=bar.update if bar else None)
    except OSError as err:
        log.error("cannot write %s", kv(out=args.out, error=err))
        return exitcodes.FAILURE
    finally:
        if bar:
            bar.close()
    log.info("rendered %s", kv(out=summary["out_dir"], items=sum(summary["counts"].values()),
                               seconds=time.perf_counter() - t))
    if args.labels:
        sizes = {c.id: tuple(c.image_size_px) for c in player.scenario.site.cameras}
        try:
            written = write_render_labels(args.out, args.labels, sizes)
        except OSError as err:
            log.error("cannot write labels %s", kv(out=args.out, error=err))
            return exitcodes.FAILURE
        log.info("labels written %s", kv(**written))
    return exitcodes.OK


def write_render_labels(out_dir, kind: str, image_sizes_wh_px: dict[str, tuple[int, int]]) -> dict:
    """Write the labels of the camera frames ``render_to_disk`` put under ``out_dir`` as YOLO or COCO.

    Parameters
    ----------
    out_dir : the render folder (``camera/<id>/labels.jsonl`` beside the frames).
    kind : ``"yolo"`` (``out_dir/yolo/``) or ``"coco"`` (``out_dir/coco.json``).
    image_sizes_wh_px : camera id -> (width, height) of its frames, pixels.

    Returns
    -------
    dict : ``path`` written, ``images``, ``boxes``, and ``empty_boxes`` (labels of zero area
    after the renderer's clipping to the image, left out).
    """
    import json
    from pathlib import Path

    import numpy as np

    from services.detector.format_writers import write_coco, write_yolo
    from services.detector.formats import LabelledImage

    if kind not in ("yolo", "coco"):
        raise ValueError(f"labels kind must be yolo or coco, got {kind!r}")
    out = Path(out_dir)
    items, stems, empty = [], [], 0
    for labels_file in sorted((out / "camera").glob("*/labels.jsonl")):
        cam = labels_file.parent.name
        w, h = image_sizes_wh_px[cam]
        for line in labels_file.read_text().splitlines():
            rec = json.loads(line)
            boxes, classes = [], []
            for lab in rec["labels"]:
                x1, y1, x2, y2 = np.clip(lab["bbox_px"], 0.0, [w, h, w, h])
                if x2 <= x1 or y2 <= y1:
                    empty += 1
                    continue
                boxes.append([x1, y1, x2, y2])
                classes.append(lab["cls"])
            items.append(LabelledImage(labels_file.parent / rec["image"], (int(w), int(h)),
                                       np.asarray(boxes, float).reshape(-1, 4), tuple(classes)))
            stems.append(f"{cam}_{Path(rec['image']).stem}")
    path = write_yolo(items, out / "yolo", stems=stems) if kind == "yolo" else write_coco(items, out / "coco.json")
    return {"path": str(path), "images": len(items), "boxes": sum(len(i.classes) for i in items),
            "empty_boxes": empty}
