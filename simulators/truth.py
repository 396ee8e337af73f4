"""Ground truth: the sensor timestamps of a scenario and what was true at each of them.

Every simulated sensor fires on a fixed clock from the scenario start: camera ``c`` at
``t = k / fps``, radar ``r`` at ``t = k / dwell_rate_hz`` (a scenario may play a sensor at a
lower rate than its site config, to fit a CPU budget; the dwell *start*, like the
``stamp_ns`` of a :class:`common.messages.RadarDwell`). :func:`sensor_schedule` lists those
ticks in time order; playback and rendering both walk it, so the truth and the data share
one clock.

Field of view, with the shared sensor models of :mod:`common.sensors`:

* camera -- the target's centre projects inside the image (:meth:`PinholeCamera.in_view`);
* radar -- within half the -3 dB beamwidth of boresight in azimuth and elevation (boresight
  frame) and inside the instrumented range window
  ``range_offset_m < range <= range_offset_m + samples_per_chirp * range_bin_m``.

Truth file (JSON lines, one object per sensor tick, written by :class:`TruthWriter`)::

    {"t_s": 0.2, "stamp_ns": 1765...000, "sensor": "cam0", "kind": "camera", "rooftop": "lab",
     "seq": 2, "scenario": "paper-good-short", "site": "paper",
     "targets": [{"target_id": 1, "cls": "helicopter", "p_enu_m": [..3], "v_enu_mps": [..3],
                  "in_fov": {"cam0": true, "rad0": true},     # every sensor of the site
                  "uv_px": [u, v] | null,                     # camera ticks: projected centre
                  "range_m": r | null, "az_rad": a | null, "el_rad": e | null}]}   # radar ticks

The first line is a header ``{"header": true, "scenario": ..., "site": ..., "t0_ns": ...,
"duration_s": ..., "seed": ..., "sensors": {id: kind}, "targets": {id: {params}},
"zone_visits": [{"target_id", "cls", "zone", "enter_s", "exit_s"}]}``: when each target's true
position is inside each of the site's ``[[zones]]`` (:func:`zone_visits`; ``exit_s`` null if
it is still inside at the end). Agents never read this file; evaluation does.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.config import RadarConfig, SiteConfig
from common.sensors import build_cameras, build_radars

__all__ = [
    "FovModel",
    "SensorTick",
    "TruthWriter",
    "radar_max_range_m",
    "read_truth",
    "sensor_schedule",
    "truth_record",
    "zone_visits",
]


@dataclass(frozen=True)
class SensorTick:
    """One sensor timestamp: ``t_s`` seconds from the scenario start."""

    t_s: float
    kind: str  # "camera" | "radar"
    sensor_id: str
    rooftop: str
    seq: int


def radar_max_range_m(radar: RadarConfig) -> float:
    """Far edge of the radar's instrumented range window, metres."""
    w = radar.waveform
    return float(w.range_offset_m + w.samples_per_chirp * w.range_bin_m)


def sensor_schedule(site: SiteConfig, duration_s: float, rate_scale: float = 1.0,
                    rates_hz: dict[str, float] | None = None) -> list[SensorTick]:
    """Every camera frame and radar dwell time in ``[0, duration_s)``, in time order.

    ``rates_hz`` overrides a sensor's configured rate (frames or dwells per second) by id;
    ``rate_scale`` then multiplies every rate (``< 1`` thins the streams).
    """
    rates_hz = rates_hz or {}
    ticks: list[SensorTick] = []
    for kind, sensors in (("camera", site.cameras), ("radar", site.radars)):
        for s in sensors:
            hz = rates_hz.get(s.id, s.fps if kind == "camera" else s.dwell_rate_hz) * rate_scale
            dt = 1.0 / hz
            n = int(np.floor(duration_s / dt - 1e-9)) + 1
            ticks += [SensorTick(k * dt, kind, s.id, s.rooftop, k) for k in range(n)]
    ticks.sort(key=lambda t: (t.t_s, t.kind, t.sensor_id))
    return ticks


class FovModel:
    """Per-sensor field-of-view tests built from the site (one forward model)."""

    def __init__(self, site: SiteConfig):
        self.site = site
        self.cameras = build_cameras(site)
        self.radars = build_radars(site)
        self._radar_cfg = {r.id: r for r in site.radars}

    @property
    def sensors(self) -> dict[str, str]:
        return {**{c: "camera" for c in self.cameras}, **{r: "radar" for r in self.radars}}

    def radar_in_fov(self, radar_id: str, p_enu_m) -> np.ndarray:
        """(N,) bool: inside the radar's beam and range window."""
        cfg = self._radar_cfg[radar_id]
        rae = self.radars[radar_id].enu_to_boresight(np.atleast_2d(p_enu_m))
        half_az = np.radians(cfg.link.beamwidth_az_deg) / 2
        half_el = np.radians(cfg.link.beamwidth_el_deg) / 2
        r = rae[:, 0]
        return ((np.abs(rae[:, 1]) <= half_az) & (np.abs(rae[:, 2]) <= half_el)
                & (r > cfg.waveform.range_offset_m) & (r <= radar_max_range_m(cfg)))

    def in_fov(self, p_enu_m) -> dict[str, np.ndarray]:
        """Sensor id -> (N,) bool for the (N, 3) ENU points."""
        p = np.atleast_2d(np.asarray(p_enu_m, float))
        out = {cid: cam.in_view(p) for cid, cam in self.cameras.items()}
        out.update({rid: self.radar_in_fov(rid, p) for rid in self.radars})
        return out


def zone_visits(scenario, step_s: float = 0.02) -> list[dict]:
    """When each target is truly inside each zone of the scenario's site, sampled every ``step_s``.

    Returns visits ``{"target_id", "cls", "zone", "enter_s", "exit_s"}`` (scenario seconds;
    ``exit_s`` None when still inside at the end, or when the target leaves the scenario inside).
    """
    from common.zones_config import inside_polygon, prism_enu

    site = scenario.site
    prisms = [(z.name, *prism_enu(z, site.site.origin)) for z in site.zones]
    out: list[dict] = []
    if not prisms:
        return out
    inside_now: dict[tuple[int, str], dict] = {}
    for t_s in np.arange(0.0, scenario.duration_s, step_s):
        states = scenario.states_at(float(t_s))
        present = {s.target_id for s in states}
        for key in [k for k in inside_now if k[0] not in present]:
            inside_now.pop(key)  # left the scenario inside: no exit time
        if not states:
            continue
        p = np.array([s.p_enu_m for s in states], float)
        for name, poly, floor_z, ceil_z in prisms:
            ins = inside_polygon(poly, p[:, :2]) & (p[:, 2] >= floor_z) & (p[:, 2] <= ceil_z)
            for s, flag in zip(states, ins):
                key = (s.target_id, name)
                if flag and key not in inside_now:
                    inside_now[key] = v = {"target_id": int(s.target_id), "cls": s.cls, "zone": name,
                                           "enter_s": round(float(t_s), 3), "exit_s": None}
                    out.append(v)
                elif not flag and key in inside_now:
                    inside_now.pop(key)["exit_s"] = round(float(t_s), 3)
    return out


def _floats(a) -> list[float]:
    return [round(float(x), 6) for x in np.asarray(a).ravel()]


def truth_record(tick: SensorTick, states, fov: FovModel, stamp_ns: int, scenario: str = "") -> dict:
    """The truth line for one sensor tick (see the module docstring)."""
    targets = []
    if states:
        p = np.array([s.p_enu_m for s in states], float)
        flags = fov.in_fov(p)
        if tick.kind == "camera":
            uv, front = fov.cameras[tick.sensor_id].project(p)
        else:
            rae = fov.radars[tick.sensor_id].enu_to_rae(p)
        for i, s in enumerate(states):
            rec = {"target_id": int(s.target_id), "cls": s.cls, "p_enu_m": _floats(s.p_enu_m),
                   "v_enu_mps": _floats(s.v_enu_mps), "in_fov": {k: bool(v[i]) for k, v in flags.items()},
                   "uv_px": None, "range_m": None, "az_rad": None, "el_rad": None}
            if tick.kind == "camera":
                rec["uv_px"] = _floats(uv[i]) if front[i] else None
            else:
                rec["range_m"], rec["az_rad"], rec["el_rad"] = _floats(rae[i])
            targets.append(rec)
    return {"t_s": round(tick.t_s, 9), "stamp_ns": int(stamp_ns), "sensor": tick.sensor_id, "kind": tick.kind,
            "rooftop": tick.rooftop, "seq": tick.seq, "scenario": scenario, "site": fov.site.site.name,
            "targets": targets}


class TruthWriter:
    """Writes the truth JSON-lines file: a header, then one line per sensor tick."""

    def __init__(self, path: str | Path, scenario, t0_ns: int):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.scenario = scenario
        self.fov = FovModel(scenario.site)
        self.t0_ns = int(t0_ns)
        self._f = open(self.path, "w", encoding="utf-8")
        header = {"header": True, "scenario": scenario.name, "site": scenario.site.site.name, "t0_ns": self.t0_ns,
                  "duration_s": scenario.duration_s, "seed": scenario.seed, "light_lux": scenario.light_lux,
                  "weather": scenario.weather, "sensors": self.fov.sensors,
                  "targets": {str(tid): {"cls": p.cls, "size_m": round(p.size_m, 4),
                                         "rotors": [{"blades": r.blades, "blade_length_m": round(r.blade_length_m, 4),
                                                     "rate_hz": round(r.rate_hz, 3)} for r in p.rotors],
                                         "wing_span_m": round(p.wing_span_m, 4),
                                         "flap_rate_hz": round(p.flap_rate_hz, 3)}
                              for tid, p in scenario.target_params.items()},
                  "zone_visits": zone_visits(scenario)}
        self._write(header)

    def _write(self, obj: dict) -> None:
        self._f.write(json.dumps(obj, separators=(",", ":")) + "\n")

    def write(self, tick: SensorTick, states, stamp_ns: int | None = None) -> dict:
        stamp = self.t0_ns + int(round(tick.t_s * 1e9)) if stamp_ns is None else int(stamp_ns)
        rec = truth_record(tick, states, self.fov, stamp, self.scenario.name)
        self._write(rec)
        return rec

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> TruthWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_truth(path: str | Path) -> tuple[dict, list[dict]]:
    """Read a truth file -> (header, records in file order)."""
    header: dict = {}
    records: list[dict] = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            obj = json.loads(line)
            if obj.get("header"):
                header = obj
            else:
                records.append(obj)
    return header, records
