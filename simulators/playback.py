"""Scenario playback: the simulated hardware, producing every sensor's raw stream.

A :class:`Player` walks a scenario's sensor clock (:func:`simulators.truth.sensor_schedule`)
and, for each tick, renders the camera frame (:func:`simulators.camera_render.render_frame`,
or :func:`simulators.thermal_render.render_frame` for a camera whose site entry says
``modality = "thermal"``; JPEG through ``cv2.imencode``) or synthesises the radar dwell
(:func:`simulators.radar_echo.synthesize_dwell`) from the scenario's target states. Each
tick draws from its own generator seeded with ``(scenario seed, sensor index, seq)``, so
a frame is the same whichever subset of sensors a process plays and whatever the speed.

Two sinks: :func:`play` publishes on Zenoh in real time (``speed`` x) -- ``CameraFrame`` on
``keys.frames(site, rooftop, "camera", id)``, ``RadarDwell`` on ``keys.frames(..., "radar",
id)`` -- and :func:`render_to_disk` writes frames, labels, dwells and truth to a folder.

Time: capture stamps follow the wall clock, ``stamp_ns = t0_ns + t_s / speed * 1e9``; ``t0_ns``
is chosen by the caller (the supervisor gives every playback process the same one). At
``speed`` > 1 the agents therefore see the scenario compressed in time (targets ``speed``
times faster), which keeps every service's lateness and future-stamp checks meaningful. A
real camera drops frames when it falls behind; so does playback: a tick more than
``max_lag_s`` behind its wall-clock slot is skipped and counted (``late_skipped``), and
its truth line is not written (no data was delivered for it).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from common import keys
from common.codec import encode
from common.messages import CameraFrame, RadarDwell
from common.sensors import build_cameras, build_radars
from simulators.truth import SensorTick, TruthWriter, sensor_schedule

__all__ = ["PlayStats", "Player", "dwell_message", "play", "production_lead_s", "render_to_disk"]

log = logging.getLogger("uavfuse.sim.playback")


def dwell_message(radar_cfg, geom, samples: np.ndarray, stamp_ns: int, seq: int) -> RadarDwell:
    """A :class:`RadarDwell` for complex samples (rx, chirps, samples): the radar simulator's helper."""
    from simulators.radar_echo import dwell_message as _dwell_message

    return _dwell_message(radar_cfg, geom, samples, stamp_ns, seq)


@dataclass
class PlayStats:
    """What a playback produced (counters by sensor kind)."""

    frames: int = 0
    dwells: int = 0
    bytes_out: int = 0
    late_skipped: int = 0
    max_lag_s: float = 0.0
    produce_s: dict[str, float] = field(default_factory=dict)  # CPU wall per sensor id, seconds
    wall_s: float = 0.0
    cpu_s: float = 0.0  # this process's user + system CPU over the playback, seconds

    def as_dict(self) -> dict:
        return {"frames": self.frames, "dwells": self.dwells, "bytes_out": self.bytes_out,
                "late_skipped": self.late_skipped, "max_lag_s": round(self.max_lag_s, 4),
                "produce_s": {k: round(v, 3) for k, v in self.produce_s.items()}, "wall_s": round(self.wall_s, 3),
                "cpu_s": round(self.cpu_s, 3)}


class Player:
    """Produces the raw sensor data of a scenario, tick by tick.

    Parameters
    ----------
    scenario : a loaded :class:`simulators.scenario.Scenario`.
    sensors : ids to play (None: every sensor of the site).
    rate_scale : multiplies every sensor rate (``< 1`` thins the streams to fit a CPU budget).
    jpeg_quality : JPEG quality of published frames (0-100).
    """

    def __init__(self, scenario, sensors: list[str] | None = None, rate_scale: float = 1.0,
                 jpeg_quality: int = 85):
        self.scenario = scenario
        site = scenario.site
        known = [c.id for c in site.cameras] + [r.id for r in site.radars]
        if sensors is not None:
            unknown = sorted(set(sensors) - set(known))
            if unknown:
                raise ValueError(f"unknown sensors {unknown}; the site has {known}")
        self.sensor_ids = list(known if sensors is None else [s for s in known if s in set(sensors)])
        self._index = {sid: i for i, sid in enumerate(known)}
        self.rate_scale = float(rate_scale)
        self.jpeg_quality = int(jpeg_quality)
        self.cameras = build_cameras(site)
        self.radars = build_radars(site)
        self._cam_cfg = {c.id: c for c in site.cameras}
        self._rad_cfg = {r.id: r for r in site.radars}
        self._env = None
        self.missing: dict[str, str] = {}  # sensor kind -> why it cannot be simulated here
        for kind, module in (("camera", "simulators.camera_render"), ("radar", "simulators.radar_echo")):
            try:
                __import__(module)
            except ImportError as err:
                self.missing[kind] = f"{module} not importable: {err}"
        wanted = set(self.sensor_ids)
        self.ticks = [t for t in sensor_schedule(site, scenario.duration_s, self.rate_scale, scenario.sensor_rates_hz)
                      if t.sensor_id in wanted and t.kind not in self.missing]

    def ready_offset_s(self, tick: SensorTick) -> float:
        """When the data of a tick exists after its capture stamp: 0 for a frame, the dwell length for a dwell."""
        return 0.0 if tick.kind == "camera" else self._rad_cfg[tick.sensor_id].waveform.dwell_s

    def warm_up(self) -> None:
        """Produce each played sensor's first tick once (builds renderer caches before the clock starts)."""
        seen = set()
        for tick in self.ticks:
            if tick.sensor_id not in seen:
                seen.add(tick.sensor_id)
                self.produce(tick, 0)

    def key(self, tick: SensorTick) -> str:
        return keys.frames(self.scenario.site.site.name, tick.rooftop, tick.kind, tick.sensor_id)

    def rng(self, tick: SensorTick) -> np.random.Generator:
        return np.random.default_rng([self.scenario.seed, self._index[tick.sensor_id], tick.seq])

    @property
    def env(self):
        if self._env is None:
            self._env = self.scenario.environment()
        return self._env

    def render_camera(self, tick: SensorTick, states) -> tuple[np.ndarray, list]:
        """(H, W, 3) uint8 BGR frame and its labels for a camera tick (a ``modality = "thermal"``
        camera gets :func:`simulators.thermal_render.render_frame`: grey, white hot)."""
        if self._cam_cfg[tick.sensor_id].modality == "thermal":
            from simulators.thermal_render import render_frame
        else:
            from simulators.camera_render import render_frame

        return render_frame(self.cameras[tick.sensor_id], states, self.env, tick.t_s, self.rng(tick),
                            scenery=self.scenario.scenery)

    def synth_radar(self, tick: SensorTick, states) -> np.ndarray:
        """Complex beat samples (rx, chirps, samples per chirp) for a radar tick."""
        from simulators.radar_echo import synthesize_dwell

        out = synthesize_dwell(self._rad_cfg[tick.sensor_id], self.radars[tick.sensor_id], states, tick.t_s,
                               self.rng(tick))
        return out[0] if isinstance(out, tuple) else out

    def produce(self, tick: SensorTick, stamp_ns: int, states=None):
        """The wire message for one tick, and the camera labels (empty for a radar).

        Returns (message, labels).
        """
        states = self.scenario.states_at(tick.t_s) if states is None else states
        if tick.kind == "camera":
            bgr, labels = self.render_camera(tick, states)
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if not ok:
                raise RuntimeError("JPEG encoding failed")
            return CameraFrame(camera_id=tick.sensor_id, stamp_ns=int(stamp_ns), seq=tick.seq,
                               jpeg=buf.tobytes()), labels
        samples = self.synth_radar(tick, states)
        msg = dwell_message(self._rad_cfg[tick.sensor_id], self.radars[tick.sensor_id], samples, stamp_ns, tick.seq)
        return msg, []


def _sleep_until(t_mono: float, stop) -> bool:
    """Sleep until the monotonic instant ``t_mono``; False if ``stop`` was set meanwhile."""
    while True:
        if stop is not None and stop.is_set():
            return False
        now = time.monotonic()
        if now >= t_mono:
            return True
        time.sleep(min(0.05, t_mono - now))


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def production_lead_s(produce_est_s: float, period_s: float, speed: float = 1.0) -> float:
    """How long before a tick's delivery its playback process starts producing it, seconds.

    The simulated hardware shares the machine with the system under test, and every
    agent works just after the delivery instants. Producing a tick about half a sensor
    period ahead (never less than 1.5 x the measured production time + 10 ms, at most
    1 s) puts the renderer's and the echo synthesiser's CPU in the idle middle of the
    period instead of in the agents' busy moments, and the message is ready on time.

    Parameters
    ----------
    produce_est_s : running estimate of this sensor's production time, wall seconds.
    period_s : scenario time since this sensor's previous tick (0 for its first tick), seconds.
    speed : playback speed, scenario seconds per wall second.
    """
    return min(1.0, max(1.5 * produce_est_s + 0.01, 0.45 * period_s / speed))


def play(player: Player, put: Callable[[str, bytes], None], *, t0_ns: int | None = None, speed: float = 1.0,
         truth_path: str | Path | None = None, stop=None, max_lag_s: float = 0.5,
         on_progress: Callable[[float, float], None] | None = None) -> PlayStats:
    """Publish a scenario's raw streams in real time (``speed`` times faster).

    Parameters
    ----------
    player : what to play.
    put : ``put(key, payload)``, e.g. ``bus.put``.
    t0_ns : epoch of scenario time 0 (Unix ns); default: now + 0.2 s. Playback sleeps until then.
    speed : scenario seconds per wall second.
    truth_path : write the truth JSON lines here (only for ticks delivered).
    stop : a ``threading.Event``; playback ends early when it is set.
    max_lag_s : ticks later than this behind their wall slot are skipped.
    on_progress : called with (scenario time, duration) about twice a second.
    """
    if speed <= 0:
        raise ValueError("speed must be positive")
    t0 = time.time_ns() + 200_000_000 if t0_ns is None else int(t0_ns)
    stats = PlayStats()
    truth = TruthWriter(truth_path, player.scenario, t0) if truth_path else None
    wall0 = time.monotonic() + (t0 - time.time_ns()) / 1e9  # monotonic instant of scenario t = 0
    last_progress = 0.0
    cpu0 = _cpu_s()
    try:
        est_s: dict[str, float] = {}  # running estimate of each sensor's produce time, seconds
        prev_t_s: dict[str, float] = {}  # scenario time of each sensor's previous tick
        for tick in player.ticks:
            # a real sensor delivers a frame at its capture time and a dwell once it is complete
            deliver = wall0 + (tick.t_s + player.ready_offset_s(tick)) / speed
            start = deliver - production_lead_s(est_s.get(tick.sensor_id, 0.05),
                                                tick.t_s - prev_t_s.get(tick.sensor_id, tick.t_s), speed)
            prev_t_s[tick.sensor_id] = tick.t_s
            if not _sleep_until(start, stop):
                return stats
            lag = time.monotonic() - deliver
            if lag > max_lag_s:
                stats.max_lag_s = max(stats.max_lag_s, lag)
                stats.late_skipped += 1
                continue
            stamp = t0 + int(round(tick.t_s / speed * 1e9))  # capture time on the wall clock
            states = player.scenario.states_at(tick.t_s)
            c0 = time.perf_counter()
            msg, _ = player.produce(tick, stamp, states)
            payload = encode(msg)
            took = time.perf_counter() - c0
            est_s[tick.sensor_id] = took if tick.sensor_id not in est_s else 0.7 * est_s[tick.sensor_id] + 0.3 * took
            stats.produce_s[tick.sensor_id] = stats.produce_s.get(tick.sensor_id, 0.0) + took
            if not _sleep_until(deliver, stop):
                return stats
            stats.max_lag_s = max(stats.max_lag_s, time.monotonic() - deliver)
            put(player.key(tick), payload)
            stats.bytes_out += len(payload)
            if tick.kind == "camera":
                stats.frames += 1
            else:
                stats.dwells += 1
            if truth is not None:
                truth.write(tick, states, stamp)
            if on_progress is not None and time.monotonic() - last_progress > 0.5:
                last_progress = time.monotonic()
                on_progress(tick.t_s, player.scenario.duration_s)
        # hold until the scenario's end so late subscribers see the whole duration
        end = wall0 + player.scenario.duration_s / speed
        while time.monotonic() < end and not (stop is not None and stop.is_set()):
            time.sleep(min(0.05, max(0.0, end - time.monotonic())))
        if on_progress is not None:
            on_progress(player.scenario.duration_s, player.scenario.duration_s)
        return stats
    finally:
        stats.wall_s = time.monotonic() - wall0
        stats.cpu_s = _cpu_s() - cpu0
        if truth is not None:
            truth.close()


def render_to_disk(player: Player, out_dir: str | Path, *, t0_ns: int = 1_800_000_000_000_000_000,
                   image_format: str = "jpg", radar: bool = True,
                   on_progress: Callable[[float, float], None] | None = None) -> dict:
    """Write frames, labels, dwells and truth under ``out_dir`` (as fast as it can).

    Layout::

        out_dir/truth.jsonl
        out_dir/camera/<id>/<seq:06d>.jpg|png     frames
        out_dir/camera/<id>/labels.jsonl          {"seq", "stamp_ns", "t_s", "labels": [...]}
        out_dir/radar/<id>/<seq:06d>.npz          dwells (common.dwell_file format)

    Returns a summary dict (counts per sensor).
    """
    if image_format not in ("jpg", "png"):
        raise ValueError("image_format must be 'jpg' or 'png'")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    counts: dict[str, int] = {}
    label_files: dict[str, object] = {}
    truth = TruthWriter(out / "truth.jsonl", player.scenario, t0_ns)
    try:
        for tick in player.ticks:
            if tick.kind == "radar" and not radar:
                continue
            stamp = t0_ns + int(round(tick.t_s * 1e9))
            states = player.scenario.states_at(tick.t_s)
            folder = out / tick.kind / tick.sensor_id
            folder.mkdir(parents=True, exist_ok=True)
            if tick.kind == "camera":
                bgr, labels = player.render_camera(tick, states)
                params = [cv2.IMWRITE_JPEG_QUALITY, player.jpeg_quality] if image_format == "jpg" else []
                if not cv2.imwrite(str(folder / f"{tick.seq:06d}.{image_format}"), bgr, params):
                    raise OSError(f"cannot write a frame under {folder}")
                f = label_files.get(tick.sensor_id)
                if f is None:
                    f = label_files[tick.sensor_id] = open(folder / "labels.jsonl", "w", encoding="utf-8")
                f.write(json.dumps({"seq": tick.seq, "stamp_ns": stamp, "t_s": round(tick.t_s, 9),
                                    "image": f"{tick.seq:06d}.{image_format}",
                                    "labels": [lb.as_dict() for lb in labels]}) + "\n")
            else:
                try:
                    from common.dwell_file import save_dwell  # the radar agent's file contract
                except ImportError:
                    log.warning("common.dwell_file is not there yet: radar dwells not written")
                    radar = False
                    continue

                msg, _ = player.produce(tick, stamp, states)
                save_dwell(folder / f"{tick.seq:06d}.npz", msg)
            truth.write(tick, states, stamp)
            counts[tick.sensor_id] = counts.get(tick.sensor_id, 0) + 1
            if on_progress is not None:
                on_progress(tick.t_s, player.scenario.duration_s)
    finally:
        truth.close()
        for f in label_files.values():
            f.close()
    return {"out_dir": str(out), "counts": counts, "truth": str(out / "truth.jsonl")}
