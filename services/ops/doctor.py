"""``uavfuse doctor --site FILE``: pre-flight checks of a site.

1. the config validates (every problem by field path);
2. the router answers (``--connect`` or the site's ``bus.connect``);
3. which agents and the fusion service are alive (liveliness tokens) and which are missing,
   and, from each live agent's status reply, that it runs with its model and its input flows
   (:mod:`services.ops.agent_health`); from the fusion service's status, that no sensor is
   ``stale`` there (its token up but nothing of it reaching fusion) and none arrives later than
   ``fusion.late_allowance_s`` after capture (refused as late: nothing of it is fused);
   under TLS, doctor itself must run as ``ops`` (else exit 2, naming ``UAVFUSE_TLS_CERT``);
4. camera calibration against the radars: for ``--listen`` seconds, every radar detection
   is projected into every camera with the shared camera model (the paper's radar -> image
   transform) and paired with the nearest camera detection of a frame within
   ``fusion.time_window_s``; per camera, the mean pixel offset (camera - projected radar)
   and its spread. A consistent offset means the camera's pose (or the radar's) in the
   site file is wrong: a camera whose mean offset exceeds ``--max-offset-px`` and three
   standard errors is flagged. Over the same window, a sensor whose detections (10 or more)
   all have uniform class scores fails (:class:`services.ops.agent_health.ScoreCheck`).

Exit codes: 0 all good; 2 bad config; 3 router unreachable; 5 an agent missing or unhealthy,
or a camera flagged.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from common import exitcodes, keys
from common.logs import RejectCounter, setup_logging
from services.ops.agent_health import MAX_INPUT_AGE_S, ScoreCheck, agent_problems

__all__ = ["CalibrationCheck", "add_arguments", "run"]

log = logging.getLogger("uavfuse.doctor")


@dataclass
class CalibrationCheck:
    """Accumulates camera-vs-projected-radar pixel offsets (pure: no I/O).

    Parameters
    ----------
    cameras : camera id -> :class:`common.camera_model.PinholeCamera` (from the site).
    time_window_s : camera and radar stamps closer than this are the same moment.
    gate_px : pairs further apart than this are not the same object.
    """

    cameras: dict
    time_window_s: float = 0.2
    gate_px: float = 150.0
    offsets_px: dict[str, list] = field(default_factory=lambda: defaultdict(list))
    _cam_frames: dict[str, list] = field(default_factory=lambda: defaultdict(list))  # id -> [(stamp_ns, (K,2) uv)]

    def add_camera(self, camera_id: str, stamp_ns: int, centers_uv_px) -> None:
        uv = np.asarray(centers_uv_px, float).reshape(-1, 2)
        frames = self._cam_frames[camera_id]
        frames.append((int(stamp_ns), uv))
        if len(frames) > 400:
            del frames[:100]

    def add_radar(self, stamp_ns: int, points_enu_m) -> None:
        """Pair every radar point with the nearest camera detection of the nearest frame."""
        pts = np.asarray(points_enu_m, float).reshape(-1, 3)
        if not len(pts):
            return
        for cid, cam in self.cameras.items():
            frames = self._cam_frames.get(cid)
            if not frames:
                continue
            stamp, uv_det = min(frames, key=lambda f: abs(f[0] - stamp_ns))
            if abs(stamp - stamp_ns) > self.time_window_s * 1e9 or not len(uv_det):
                continue
            uv_proj, front = cam.project(pts)
            for p, ok in zip(uv_proj, front):
                w, h = cam.image_size_px
                if not ok or not (0 <= p[0] < w and 0 <= p[1] < h):
                    continue
                d = uv_det - p
                k = int(np.argmin(np.linalg.norm(d, axis=1)))
                if np.linalg.norm(d[k]) <= self.gate_px:
                    self.offsets_px[cid].append(d[k])

    def result(self, max_offset_px: float, min_pairs: int = 5) -> dict[str, dict]:
        """Per camera: pairs, mean offset (du, dv), its magnitude, spread, verdict."""
        out = {}
        for cid in self.cameras:
            d = np.array(self.offsets_px.get(cid, []), float).reshape(-1, 2)
            if len(d) < min_pairs:
                out[cid] = {"pairs": len(d), "verdict": "no data (need camera and radar detections of one target)"}
                continue
            mean = d.mean(axis=0)
            se = d.std(axis=0, ddof=1) / np.sqrt(len(d))
            mag = float(np.linalg.norm(mean))
            significant = bool(np.any(np.abs(mean) > 3 * se))
            bad = mag > max_offset_px and significant
            out[cid] = {"pairs": len(d), "mean_offset_px": [round(float(x), 2) for x in mean],
                        "mean_offset_norm_px": round(mag, 2),
                        "spread_px": [round(float(x), 2) for x in d.std(axis=0)],
                        "verdict": "POSE WRONG? camera and radar disagree" if bad else "ok"}
        return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--site", default=os.environ.get("UAVFUSE_SITE"), help="site TOML (env UAVFUSE_SITE)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT", help="router endpoint override")
    p.add_argument("--listen", type=float, default=5.0, help="seconds of detections to check calibration with")
    p.add_argument("--max-offset-px", type=float, default=20.0, help="flag a camera whose mean offset exceeds this")
    p.add_argument("--max-input-age", type=float, default=MAX_INPUT_AGE_S, metavar="S",
                   help="fail an agent that took in no frame or dwell for this many seconds")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])


def run(args: argparse.Namespace) -> int:
    from common.bus import Bus, BusUnavailable
    from common.config import ConfigError, load_site
    from common.sensors import build_cameras

    setup_logging(args.log_level)
    out = sys.stdout
    if not args.site:
        print("doctor: give --site FILE", file=sys.stderr)
        return exitcodes.BAD_CONFIG
    try:
        site = load_site(args.site)
    except ConfigError as err:
        print(f"[FAIL] config {args.site}", file=out)
        for path, reason in err.problems:
            print(f"         {path}: {reason}", file=out)
        return exitcodes.BAD_CONFIG
    name = site.site.name
    print(f"[ ok ] config {args.site}: site {name}, {len(site.rooftops)} rooftops, {len(site.cameras)} cameras, "
          f"{len(site.all_radars)} radars", file=out)
    from common.bus import tls_identity_from_env

    settings = tls_identity_from_env(site.bus).model_copy(update={"connect_timeout_ms": 3000, **({"connect": list(args.connect)}
                                                                       if args.connect else {})})
    if not _own_identity(site, settings, out):
        return exitcodes.BAD_CONFIG
    try:
        bus = Bus(settings).open()
    except BusUnavailable as err:
        print(f"[FAIL] router {', '.join(settings.connect)} unreachable: {err}", file=out)
        return exitcodes.BUS_UNAVAILABLE
    problems = 0
    try:
        print(f"[ ok ] router {', '.join(settings.connect)} (routers seen: {len(bus.routers())})", file=out)
        _router_refusals(bus, name, out)
        expected = {keys.presence(name, s.rooftop, "camera", s.id): f"camera {s.id} on {s.rooftop}" for s in site.cameras}
        expected.update({keys.presence(name, s.rooftop, "radar", s.id): f"radar {s.id} on {s.rooftop}"
                         for s in site.all_radars})
        expected[keys.fusion(name, "service")] = "fusion service"
        alive = set(bus.alive(keys.all_presence(name), timeout_s=2.0)) | set(bus.alive(keys.fusion(name, "service")))
        for key, what in expected.items():
            ok = key in alive
            problems += not ok
            print(f"[{' ok ' if ok else 'MISS'}] {what}: {'alive' if ok else 'NOT alive'} ({key})", file=out)
        for key in sorted(alive - set(expected)):
            print(f"[warn] unexpected token {key} (not in the site file)", file=out)
        if keys.fusion(name, "service") in alive:
            problems += _fusion_view(bus, name, out)
        problems += _agent_health(bus, [k for k in expected if k in alive and "/fusion/" not in k],
                                  expected, args, out)
        problems += _calibration(bus, site, build_cameras(site), args, out)
    finally:
        bus.close()
    print(f"doctor: {'all checks passed' if not problems else f'{problems} problem(s)'}", file=out)
    return exitcodes.OK if not problems else exitcodes.CHECK_FAILED


def _own_identity(site, settings, out) -> bool:
    """With TLS, doctor must run as ``ops``: under the site file's pair (the router's) the ACL shows it nothing.

    Without this every agent reads ``NOT alive`` and the real cause (no ``UAVFUSE_TLS_CERT``)
    stays hidden. Prints a ``[FAIL]`` line naming the variables and returns False then.
    """
    from services.common_args import check_identity
    from services.ops.acl import OPS_CN

    if settings.tls is None or check_identity(site.model_copy(update={"bus": settings}), OPS_CN):
        return True
    print(f"[FAIL] TLS identity {settings.tls.certificate} is not doctor's (CN {OPS_CN}): set UAVFUSE_TLS_CERT and "
          f"UAVFUSE_TLS_KEY to the {OPS_CN} pair (uavfuse certs init made ops.crt/ops.key)", file=out)
    return False


def _router_refusals(bus, name: str, out) -> None:
    """What the router refused since it started (``[warn]``: a scanner, or a client with the wrong files)."""
    import json

    replies = bus.query(keys.router(name), timeout_s=2.0)
    try:
        st = json.loads(replies[0].payload) if replies else None
    except (ValueError, UnicodeDecodeError):
        st = None
    if not isinstance(st, dict):
        return  # an older router, or one started without --site
    tls, acl = st.get("tls_refused") or {}, st.get("acl_denied") or {}
    tls = {k: v for k, v in tls.items() if k != "handshake_eof"}  # a port probe (ours included), not a client
    for what, counts in (("TLS handshakes refused", tls), ("ACL denials", acl)):
        if counts:
            worst = ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1])[:4])
            print(f"[warn] router: {sum(counts.values())} {what} since it started ({worst}); its journal says "
                  f"which client", file=out)


def _fusion_view(bus, name: str, out) -> int:
    """Sensors the fusion service calls stale, or whose messages it refuses as late: one [FAIL] line each."""
    import json

    replies = bus.query(keys.fusion(name, "status"), timeout_s=2.0)
    try:
        st = json.loads(replies[0].payload) if replies else None
    except (ValueError, UnicodeDecodeError):
        st = None
    if not isinstance(st, dict):
        print("[FAIL] fusion service: no status reply", file=out)
        return 1
    problems = fusion_problems(st)
    for line in problems:
        print(f"[FAIL] {line}", file=out)
    if not problems:
        print(f"[ ok ] fusion hears {len(st.get('sensors_online') or [])} sensor(s), none stale or late", file=out)
    return len(problems)


def fusion_problems(st: dict) -> list[str]:
    """What the fusion service's status says is wrong, one line per sensor (pure).

    ``sensors_stale``: its token up, nothing of it arriving; ``clock_skew_flagged``: what it
    sends arrives later than ``fusion.late_allowance_s`` after capture, so it is refused as
    late and nothing of it is fused (the rooftop's clock, or an agent too slow for its rate).
    """
    stale = [s for s in st.get("sensors_stale") or [] if isinstance(s, str)]
    out = [f"{s}: stale at fusion (token up, nothing received for {st.get('stale_after_s', {}).get(s, '?')} s "
           f"or more)" for s in stale]
    skew = st.get("clock_skew_s") if isinstance(st.get("clock_skew_s"), dict) else {}
    late = st.get("late") if isinstance(st.get("late"), dict) else {}
    for s in st.get("clock_skew_flagged") or []:
        if isinstance(s, str) and s not in stale:
            out.append(f"{s}: arrives {skew.get(s, '?')} s after capture at fusion ({late.get(s, 0)} messages "
                       f"refused as late so far): the rooftop's clock (NTP) or an agent too slow for its rate "
                       f"(fusion.late_allowance_s)")
    return out


def _agent_health(bus, alive_agents: list[str], what: dict[str, str], args, out) -> int:
    """Ask every live agent for its status; one line per agent; returns the unhealthy count."""
    import json

    if not alive_agents:
        return 0
    bad = 0
    for key in alive_agents:
        status = None
        sk = keys.parse_sensor_key(key)
        for r in bus.query(keys.status(sk.site, sk.rooftop, sk.kind, sk.sensor_id), timeout_s=2.0):
            try:
                status = json.loads(r.payload)
            except (ValueError, UnicodeDecodeError):
                continue
        status = status if isinstance(status, dict) else None
        found = agent_problems(status, args.max_input_age)
        bad += bool(found)
        model = (status or {}).get("model") or {}
        detail = "; ".join(found) if found else f"model {str(model.get('path', '?')).rsplit('/', 1)[-1]}"
        print(f"[{'FAIL' if found else ' ok '}] {what[key]}: {detail}", file=out)
    return bad


def _calibration(bus, site, cameras, args, out) -> int:
    from common.codec import WireError, decode
    from common.messages import CameraDetections, RadarDetections

    if not site.cameras or not site.all_radars:
        print("[skip] calibration: needs at least one camera and one radar", file=out)
        return 0
    rejects = RejectCounter(log)
    check = CalibrationCheck(cameras, site.fusion.time_window_s)
    scores = ScoreCheck()  # do the detections tell classes apart?
    inbox = bus.subscribe(keys.all_detections(site.site.name))
    radar_batches = []
    deadline = time.monotonic() + args.listen
    while time.monotonic() < deadline:
        item = inbox.get(0.2)
        for r in ([item] if item else []) + inbox.drain():
            try:
                kind = keys.parse_sensor_key(r.key).kind
                msg = decode(r.payload, CameraDetections if kind == "camera" else RadarDetections)
            except (WireError, ValueError) as err:
                rejects.reject(getattr(err, "reason", "bad_key"), str(err), r.key)
                continue
            scores.add(keys.parse_sensor_key(r.key).sensor_id, [d.class_scores for d in msg.detections])
            if kind == "camera":
                check.add_camera(msg.camera_id, msg.stamp_ns, [d.center_uv_px for d in msg.detections])
            else:
                radar_batches.append((msg.stamp_ns, [d.p_enu_m for d in msg.detections]))
    for stamp, pts in radar_batches:  # after the window: every camera frame of the window is in
        check.add_radar(stamp, pts)
    flagged = 0
    for sensor, why in sorted(scores.problems().items()):
        print(f"[FAIL] scores {sensor}: {why}", file=out)
        flagged += 1
    for cid, res in check.result(args.max_offset_px).items():
        if "mean_offset_px" not in res:
            print(f"[skip] calibration {cid}: {res['verdict']}", file=out)
            continue
        bad = res["verdict"] != "ok"
        flagged += bad
        du, dv = res["mean_offset_px"]
        print(f"[{'FAIL' if bad else ' ok '}] calibration {cid}: mean offset camera - projected radar "
              f"({du:+.1f}, {dv:+.1f}) px = {res['mean_offset_norm_px']:.1f} px over {res['pairs']} pairs "
              f"(spread {res['spread_px'][0]:.1f}, {res['spread_px'][1]:.1f} px){': ' + res['verdict'] if bad else ''}",
              file=out)
    return flagged
