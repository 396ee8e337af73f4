"""``uavfuse radar``: the radar agent service, and ``uavfuse radar analyze FILE.npz``.

    uavfuse radar --site SITE.toml --radar ID [--replay DIR] [--connect EP]
    uavfuse radar analyze FILE_OR_DIR... [--json] [--plot OUT.png] [--site SITE.toml --radar ID]

The agent takes :class:`RadarDwell` messages from its frames key (or ``.npz`` files
from ``--replay``), runs the chain on each and publishes :class:`RadarDetections` on
its detections key, with a liveliness token and a status queryable. Every bad input
(undecodable payload, invalid schema, wrong radar, unusable dwell: wrong shape, NaN
samples, aliasing parameters) is counted by reason and logged at a limited rate; the
agent carries on. SIGINT/SIGTERM stop it within 2 s.
"""

from __future__ import annotations

import os

# The chain's matrix products are tiny; OpenBLAS worker threads only spin against the
# other processes on a small shared machine (265 ms instead of 2 ms for the clutter
# filter was measured on the loaded 2-core box). Must be set before numpy loads BLAS.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import logging
import statistics
import sys
import time
from collections import deque
from pathlib import Path

import numpy as np

from common import exitcodes, keys
from common.codec import WireError, decode, encode
from common.config import RadarConfig, RadarDetectionSettings
from common.dwell_file import DwellFileError, load_dwell
from common.logs import RejectCounter, kv, setup_logging
from common.messages import CLASSES, RadarDwell
from common.model_files import ModelMissing, radar_model_path, require_model
from common.sd_notify import Notifier
from services.common_args import add_service_arguments, check_identity, load_site_or_exit
from services.ops.acl import rooftop_identity
from services.ops.agent_health import InputWatch
from services.radar.chain import ChainResult, process_dwell
from services.radar.classifier import Classifier
from services.radar.dwell_check import DwellError, check_dwell
from services.radar.report import target_row, to_message

log = logging.getLogger("uavfuse.radar")
MAX_DWELL_BYTES = 72 * 2**20
STATUS_EVERY_S = 5.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_service_arguments(p, site_required=False)
    p.add_argument("--radar", help="radar id in the site config")
    p.add_argument("--replay", metavar="DIR", help="process the .npz dwells in DIR instead of the Zenoh stream")
    p.add_argument("--model", default=None, metavar="FILE",
                   help="classifier ONNX model (default: $UAVFUSE_RADAR_MODEL, else radar_classifier.onnx in the "
                        "model directory: $UAVFUSE_MODEL_DIR, deploy/models or <prefix>/share/uavfuse/models); "
                        f"missing: exit {exitcodes.MODEL_MISSING}")
    sub = p.add_subparsers(dest="action", metavar="analyze")
    a = sub.add_parser("analyze", help="run the chain on .npz dwells (files or folders) and print their targets")
    a.add_argument("files", nargs="+", metavar="FILE_OR_DIR",
                   help="dwell .npz files, or folders of them (taken in name order, one clutter map over them)")
    a.add_argument("--json", action="store_true", help="print one JSON line per dwell")
    a.add_argument("--plot", metavar="OUT.png", help="write range profile, Gabor spectrogram and cepstrum (last dwell)")
    a.add_argument("--site", dest="a_site", metavar="SITE", help="site TOML (detection settings and beamwidths of --radar)")
    a.add_argument("--radar", dest="a_radar", metavar="ID", help="radar id in --site")
    a.add_argument("--model", dest="a_model", default=None, metavar="FILE",
                   help="classifier ONNX model (default: as for the agent)")


class RadarAgent:
    """Processing state of one radar: classifier, counters, timings (no I/O of its own)."""

    def __init__(self, site_name: str, radar: RadarConfig, classifier: Classifier | None):
        self.site_name = site_name
        self.radar = radar
        self.classifier = classifier
        self.rejects = RejectCounter(log)
        self.dwells = 0
        self.published = 0
        self.detections = 0
        self.times_ms: deque[float] = deque(maxlen=200)
        self.started = time.monotonic()
        self.last_result: ChainResult | None = None
        self.input = InputWatch(1.0 / radar.dwell_rate_hz)  # dwells flowing (status "input", doctor)
        self.clutter_map = None  # learned over dwells (services.radar.clutter_map)

    def handle(self, msg: RadarDwell, source: str) -> bytes | None:
        """Process one dwell message; the encoded RadarDetections, or None if rejected."""
        self.input.took_input()  # a dwell arrived (even a bad one: the source delivers)
        if msg.radar_id != self.radar.id:
            self.rejects.reject("wrong_radar", f"dwell from {msg.radar_id!r}", source)
            return None
        t0 = time.perf_counter()
        try:
            dwell = check_dwell(msg)
        except DwellError as err:
            self.rejects.reject(err.reason, str(err), source)
            return None
        try:
            res = process_dwell(dwell, self.radar.detection, self.classifier,
                                np.radians(self.radar.link.beamwidth_az_deg),
                                np.radians(self.radar.link.beamwidth_el_deg), clutter_map=self.clutter_map)
            self.clutter_map = res.clutter_map
            ms = (time.perf_counter() - t0) * 1e3
            out = encode(to_message(self.site_name, self.radar.rooftop, dwell, res, ms))
        except Exception as err:  # a chain failure on odd data must not kill the agent
            self.rejects.reject("processing_error", f"{type(err).__name__}: {err}", source)
            log.debug("processing error", exc_info=True)
            return None
        self.dwells += 1
        self.detections += len(res.targets)
        self.times_ms.append(ms)
        self.last_result = res
        return out

    def handle_payload(self, payload: bytes, source: str) -> bytes | None:
        self.input.took_input()
        try:
            msg = decode(payload, RadarDwell, max_bytes=MAX_DWELL_BYTES)
        except WireError as err:
            self.rejects.reject(err.reason, str(err), source)
            return None
        return self.handle(msg, source)

    def status(self, dropped: int = 0) -> dict:
        t = list(self.times_ms)
        return {"radar_id": self.radar.id, "dwells": self.dwells, "published": self.published,
                "detections": self.detections, "rejected": self.rejects.as_dict(), "dropped": dropped,
                "median_processing_ms": round(statistics.median(t), 3) if t else None,
                "uptime_s": round(time.monotonic() - self.started, 1), "input": self.input.status(),
                "model": ({"path": str(self.classifier.path),
                           "classes": list(getattr(self.classifier, "classes", CLASSES))}
                          if self.classifier is not None else None)}


def _load_classifier(path: str | None) -> Classifier:
    """The classifier named by ``--model``, ``$UAVFUSE_RADAR_MODEL`` or the model directory.

    Raises :class:`ModelMissing` when that file is not there or cannot be loaded: a radar
    without its model would only publish uniform scores.
    """
    p, how = radar_model_path(path)
    try:
        return Classifier(require_model(p, how))
    except ModelMissing:
        raise
    except Exception as err:  # onnxruntime's load errors: an unusable file is a missing model
        raise ModelMissing(p, f"{how}; cannot load: {type(err).__name__}: {err}") from err


def _model_missing(err: ModelMissing) -> int:
    log.error("classifier model missing %s", kv(model=err.path, chosen_by=err.how,
                                                 hint="set UAVFUSE_MODEL_DIR or UAVFUSE_RADAR_MODEL, or --model"))
    return exitcodes.MODEL_MISSING


def _run_agent(args: argparse.Namespace) -> int:
    from common.bus import Bus, BusUnavailable, stop_event_on_signals

    if not args.site or not args.radar:
        print("uavfuse radar: --site and --radar are required (or use 'radar analyze FILE.npz')", file=sys.stderr)
        return exitcodes.BAD_CONFIG
    site = load_site_or_exit(args)
    if site is None:
        return exitcodes.BAD_CONFIG
    try:
        radar = site.radar(args.radar)
    except KeyError as err:
        log.error("bad config %s", kv(error=err))
        return exitcodes.BAD_CONFIG
    if not check_identity(site, rooftop_identity(radar.rooftop)):
        return exitcodes.BAD_CONFIG
    replay_files = None
    if args.replay:
        d = Path(args.replay)
        if not d.is_dir():
            log.error("replay folder missing %s", kv(path=d))
            return exitcodes.INPUT_UNAVAILABLE
        replay_files = sorted(d.glob("*.npz"))
    try:
        classifier = _load_classifier(args.model)
    except ModelMissing as err:
        return _model_missing(err)
    stop = stop_event_on_signals()
    agent = RadarAgent(site.site.name, radar, classifier)
    name = site.site.name
    k_in = keys.frames(name, radar.rooftop, "radar", radar.id)
    k_out = keys.detections(name, radar.rooftop, "radar", radar.id)
    try:
        bus = Bus(site.bus).open()
    except BusUnavailable as err:
        log.error("bus unavailable %s", kv(error=err))
        return exitcodes.BUS_UNAVAILABLE
    inbox = None
    try:
        bus.declare_presence(keys.presence(name, radar.rooftop, "radar", radar.id))
        bus.serve(keys.status(name, radar.rooftop, "radar", radar.id),
                  lambda _k, _p: json.dumps(agent.status(inbox.dropped if inbox else 0)).encode(), name="status")
        pub = bus.publisher(k_out)
        if getattr(args, "metrics_port", None):
            from services.ops.metrics import start_metrics_endpoint

            start_metrics_endpoint(args.metrics_port, f"radar-{radar.id}",
                                   lambda: agent.status(inbox.dropped if inbox else 0))
        log.info("radar agent up %s", kv(radar=radar.id, listen=k_in if replay_files is None else args.replay,
                                        publish=k_out, model=agent.classifier.path if agent.classifier else None))
        if replay_files is None:
            inbox = bus.subscribe(k_in, capacity=4)  # dwells are MBs: keep the newest few, count the rest
        last_status = time.monotonic()

        def publish(out: bytes | None) -> None:
            if out is not None:
                pub.put(out)
                agent.published += 1

        systemd = Notifier()  # Type=notify / WatchdogSec in the unit; nothing outside systemd
        systemd.ready(f"radar agent up radar={radar.id}")
        while not stop.is_set():
            systemd.ping()  # a hung loop stops pinging: systemd restarts the agent
            if replay_files is not None:
                if not replay_files:
                    break
                f = replay_files.pop(0)
                try:
                    publish(agent.handle(load_dwell(f, MAX_DWELL_BYTES), str(f)))
                except DwellFileError as err:
                    agent.rejects.reject(err.reason, str(err), str(f))
            else:
                item = inbox.get(0.2)
                if item is not None:
                    publish(agent.handle_payload(item.payload, item.key))
                elif agent.input.newly_stalled():
                    log.warning("source stalled %s", kv(listen=k_in, no_dwells_s=agent.input.stall_after_s,
                                                        stalls=agent.input.stalls))
            now = time.monotonic()
            if now - last_status >= STATUS_EVERY_S:
                last_status = now
                st = agent.status(inbox.dropped if inbox else 0)
                log.info("status %s", kv(dwells=st["dwells"], published=st["published"], detections=st["detections"],
                                         rejected=sum(st["rejected"].values()), dropped=st["dropped"],
                                         median_ms=st["median_processing_ms"]))
    finally:
        bus.close()
    st = agent.status(inbox.dropped if inbox else 0)
    log.info("radar agent stopped %s", kv(dwells=st["dwells"], published=st["published"],
                                           rejected=sum(st["rejected"].values())))
    return exitcodes.OK


DEFAULT_BEAMWIDTHS_DEG = (60.0, 40.0)  # radar analyze without --site (az, el)


def _analysis_settings(args: argparse.Namespace):
    """``radar analyze``'s settings per radar id: the site's, or (no --site) the defaults, said loudly.

    Returns ``(settings_for, code)``: ``settings_for(radar_id)`` gives ``(settings, bw_az_rad,
    bw_el_rad, source)`` or raises KeyError for a radar not in the site; ``code`` is not OK
    when the command line or the site file is bad (the error already logged).
    """
    site_path, radar_id = args.a_site or args.site, args.a_radar or args.radar
    if not site_path:
        if radar_id:
            log.error("--radar needs --site %s", kv(radar=radar_id, fix="--site SITE.toml --radar ID"))
            return None, exitcodes.BAD_CONFIG
        d = RadarDetectionSettings()
        log.warning("no --site: default detection settings %s", kv(
            min_snr_db=d.min_snr_db, microdoppler_min_snr_db=d.microdoppler_min_snr_db, cfar_pfa=d.cfar_pfa,
            beamwidth_az_deg=DEFAULT_BEAMWIDTHS_DEG[0], beamwidth_el_deg=DEFAULT_BEAMWIDTHS_DEG[1],
            fix="--site SITE.toml for the site's (radar from each dwell, or --radar ID)"))
        bw = np.radians(DEFAULT_BEAMWIDTHS_DEG)
        return (lambda _rid: (d, bw[0], bw[1], "defaults")), exitcodes.OK
    from common.config import ConfigError, load_site

    try:
        site = load_site(site_path)
        if radar_id:
            site.radar(radar_id)
    except (ConfigError, KeyError) as err:
        log.error("bad config %s", kv(error=str(err).replace("\n", " |")))
        return None, exitcodes.BAD_CONFIG

    def settings_for(dwell_radar_id: str):
        r = site.radar(radar_id or dwell_radar_id)
        return r.detection, np.radians(r.link.beamwidth_az_deg), np.radians(r.link.beamwidth_el_deg), "site"

    return settings_for, exitcodes.OK


def _run_analyze(args: argparse.Namespace) -> int:
    setup_logging(args.log_level)
    if args.plot:
        from services.radar.plot import PlotPathError, check_plot_path

        try:
            check_plot_path(args.plot)
        except PlotPathError as err:
            log.error("bad --plot %s", kv(error=err))
            return exitcodes.BAD_CONFIG
    settings_for, code = _analysis_settings(args)
    if settings_for is None:
        return code
    files = _dwell_files(args.files)
    if not files:
        log.error("no dwell files %s", kv(paths=" ".join(args.files)))
        return exitcodes.INPUT_UNAVAILABLE
    try:
        classifier = _load_classifier(args.a_model or args.model)
    except ModelMissing as err:
        return _model_missing(err)
    res, cmap = None, None
    for f in files:
        try:
            dwell = check_dwell(load_dwell(f))
            settings, bw_az, bw_el, source = settings_for(dwell.radar_id)
        except (DwellFileError, DwellError) as err:
            log.error("cannot use dwell %s", kv(file=f, reason=err.reason, detail=str(err)))
            code = exitcodes.INPUT_UNAVAILABLE
            continue
        except KeyError:
            log.error("cannot use dwell %s", kv(file=f, reason="unknown_radar", detail=f"radar {dwell.radar_id} "
                                                "is not in the site file (give --radar ID to use another's settings)"))
            code = exitcodes.INPUT_UNAVAILABLE
            continue
        res = process_dwell(dwell, settings, classifier, bw_az, bw_el, clutter_map=cmap)
        cmap = res.clutter_map
        rows = [target_row(t) for t in res.targets]
        if args.json:
            print(json.dumps({"file": str(f), "radar_id": dwell.radar_id, "seq": int(dwell.seq),
                              "stamp_ns": int(dwell.stamp_ns), "processing_ms": round(res.timings_ms["total"], 2),
                              "settings": source, "targets": rows}), flush=True)
            continue
        print(f"{f}: {len(rows)} target(s), {res.timings_ms['total']:.1f} ms")
        for i, r in enumerate(rows):
            scores = " ".join(f"{k}={v:.2f}" for k, v in r["class_scores"].items())
            print(f"  [{i}] range={r['range_m']:.2f} m az={r['az_deg']:.2f} deg el={r['el_deg']:.2f} deg "
                  f"v_r={r['radial_velocity_mps']:+.2f} m/s snr={r['snr_db']:.1f} dB flash={r['flash_rate_hz']} Hz "
                  f"rotation={r['rotation_rate_hz']} rev/s blades={r['blade_count']} {scores} -> {r['label']}")
    if args.plot and res is not None:
        import cv2

        from services.radar.plot import render_analysis

        try:
            render_analysis(res, args.plot)
        except (OSError, cv2.error) as err:
            log.error("cannot write plot %s", kv(path=args.plot, error=err))
            return exitcodes.FAILURE
    return code


def _dwell_files(paths: list[str]) -> list[Path]:
    """The .npz files named, folders expanded to their .npz files in name order."""
    out: list[Path] = []
    for p in map(Path, paths):
        out.extend(sorted(p.glob("*.npz")) if p.is_dir() else [p])
    return out


def run(args: argparse.Namespace) -> int:
    if getattr(args, "action", None) == "analyze":
        return _run_analyze(args)
    code = _run_agent(args)
    # The session is closed and the last line logged: leave without the interpreter's
    # module teardown, which took 2-3 s on the loaded 2-core machine (zenoh, scipy,
    # onnxruntime finalisers) and would break the 2 s SIGTERM budget.
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
