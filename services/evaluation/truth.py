"""Ground truth and run records for evaluation (never read by agents or fusion).

Truth files are the simulator's JSON lines (:mod:`simulators.truth`): a header line, then
one line per sensor tick ``{"stamp_ns", "sensor", "kind", "targets": [{"target_id",
"cls", "p_enu_m", "v_enu_mps", "in_fov": {sensor: bool}, "uv_px", ...}]}``.

Run records are JSON lines of either

* alerts as ``uavfuse alerts --json`` prints them (an ``Alert`` as JSON, ``kind = "alert"``), or
* the run recorder's lines ``{"type": ..., "arrival_ns": ..., "msg": {...}}``
  (:mod:`services.sim.recorder`), which also carry camera/radar detections and track lists.

:class:`TruthTracks` turns the ticks into per-target trajectories and interpolates a
target's position at any capture time.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["RunRecords", "TruthTracks", "read_records", "read_truth"]


def _json_lines(path: str | Path):
    """Yield (line number, parsed object) for each non-blank line; ValueError names the bad line."""
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line:
                continue
            try:
                yield n, json.loads(line)
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}:{n}: not JSON ({e})") from None


def read_truth(path: str | Path) -> tuple[dict, list[dict]]:
    """Read a truth file -> (header, tick records in file order)."""
    header: dict = {}
    records: list[dict] = []
    for n, obj in _json_lines(path):
        if obj.get("header"):
            header = obj
        elif "stamp_ns" in obj and "targets" in obj:
            records.append(obj)
        else:
            raise ValueError(f"{path}:{n}: not a truth record (needs stamp_ns and targets)")
    return header, records


@dataclass
class RunRecords:
    """What the system output, split by kind; each item a JSON-ready dict (the message)."""

    alerts: list[dict]
    camera: list[dict]
    radar: list[dict]
    tracks: list[dict]
    arrival_ns: dict[int, int]  # alert_id -> arrival at the recorder (when known)


def read_records(path: str | Path) -> RunRecords:
    """Read alerts (``uavfuse alerts --json``) or a recorder file (see module doc)."""
    out = RunRecords([], [], [], [], {})
    for _n, obj in _json_lines(path):
        msg, arrival = (obj.get("msg"), obj.get("arrival_ns")) if "msg" in obj else (obj, None)
        if not isinstance(msg, dict):
            continue
        kind = msg.get("kind")
        if kind == "alert":
            out.alerts.append(msg)
            if arrival is not None:
                out.arrival_ns[msg["alert_id"]] = int(arrival)
        elif kind == "camera_detections":
            out.camera.append(msg)
        elif kind == "radar_detections":
            out.radar.append(msg)
        elif kind == "track_list":
            out.tracks.append(msg)
    return out


class TruthTracks:
    """Per-target trajectories from truth ticks, with linear interpolation in time."""

    def __init__(self, records: list[dict]):
        samples: dict[int, dict[int, tuple]] = {}
        self.cls: dict[int, str] = {}
        self.visible: dict[int, list[tuple[int, bool]]] = {}
        for r in records:
            for t in r["targets"]:
                tid = int(t["target_id"])
                self.cls[tid] = t["cls"]
                samples.setdefault(tid, {})[int(r["stamp_ns"])] = (t["p_enu_m"], t.get("v_enu_mps", [0, 0, 0]))
                seen = any(bool(v) for v in (t.get("in_fov") or t.get("in_view") or {}).values())
                self.visible.setdefault(tid, []).append((int(r["stamp_ns"]), seen))
        self.t_ns: dict[int, np.ndarray] = {}
        self.p: dict[int, np.ndarray] = {}
        for tid, s in samples.items():
            ts = np.array(sorted(s), dtype=np.int64)
            self.t_ns[tid] = ts
            self.p[tid] = np.array([s[t][0] for t in ts], float)
        self._seen_t: dict[int, np.ndarray] = {}
        for tid in self.visible:
            self.visible[tid].sort()
            self._seen_t[tid] = np.array([t for t, v in self.visible[tid] if v], dtype=np.int64)

    @property
    def ids(self) -> list[int]:
        return sorted(self.t_ns)

    def position(self, target_id: int, t_ns: int) -> np.ndarray | None:
        """Interpolated ENU position (3,) at ``t_ns``; None outside the target's time span."""
        ts = self.t_ns[target_id]
        if len(ts) == 0 or t_ns < ts[0] - 1e8 or t_ns > ts[-1] + 1e8:
            return None
        x = (np.asarray(t_ns, float) - ts[0]) * 1e-9
        tt = (ts - ts[0]) * 1e-9
        return np.array([np.interp(x, tt, self.p[target_id][:, k]) for k in range(3)])

    def present(self, t_ns: int) -> dict[int, np.ndarray]:
        """Targets that exist at ``t_ns`` -> position."""
        out = {}
        for tid in self.ids:
            p = self.position(tid, t_ns)
            if p is not None:
                out[tid] = p
        return out

    def seen_by_any(self, target_id: int, t_ns: int, tol_ns: int = 500_000_000) -> bool:
        """True if some sensor had the target in view at a tick within ``tol_ns``."""
        ts = self._seen_t.get(target_id)
        if ts is None or len(ts) == 0:
            return False
        i = int(np.searchsorted(ts, t_ns - tol_ns))
        return i < len(ts) and ts[i] <= t_ns + tol_ns
