"""Decision-level fusion per track: the configured rule, weight tables, a smoothed belief.

Weight tables (``fusion.recall_table`` / ``fusion.precision_table`` in the site config) are
JSON files measured by the camera and radar evaluations. Accepted layouts::

    {"recall": {"camera": {"helicopter": 0.93, ...}, "radar": {...}},
     "precision": {"camera": {...}, "radar": {...}}}        # one file for both tables
    {"camera": {"helicopter": 0.93, ...}, "radar": {...}}    # one file per table
    {"recall": {"helicopter": 0.98, ...}, "precision": {...}}  # one file per sensor kind,
                                   # named as "camera=cam.json,radar=radar.json" in the config

A key naming a sensor id (e.g. ``"cam0"``) overrides its kind's row. A class missing from
a row weighs 0. Relative paths are resolved against the site file's folder.

:class:`ClassBelief` keeps the track's label honest over time: the fused vector of each
window is blended into an exponentially smoothed belief (time constant ``tau_s``), and
the label changes only when another class has led the belief by ``margin`` for at least
``sustain_s`` of capture time. Pure numpy; only :func:`load_weight_table` reads a file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from common.decision import fuse
from common.messages import CLASSES

__all__ = ["ClassBelief", "SensorFusion", "WeightTable", "load_weight_table"]


class WeightTable:
    """U[i, j] or V[i, j] looked up by sensor id, falling back to the sensor's kind."""

    def __init__(self, rows: dict[str, dict[str, float]]):
        self.rows = {k: np.array([float(v.get(c, 0.0)) for c in CLASSES]) for k, v in rows.items()}
        for k, r in self.rows.items():
            if not np.all((r >= 0) & (r <= 1)):
                raise ValueError(f"weight table row {k!r} must lie within [0, 1]")

    def row(self, sensor_id: str, kind: str) -> np.ndarray:
        if sensor_id in self.rows:
            return self.rows[sensor_id]
        if kind in self.rows:
            return self.rows[kind]
        raise KeyError(f"weight table has no row for sensor {sensor_id!r} or kind {kind!r}")


def load_weight_table(spec: str | Path, which: str, base_dir: str | Path | None = None) -> WeightTable:
    """Load the ``which`` ("recall" or "precision") table (layouts in the module doc).

    ``spec`` is one path, or comma-separated ``kind=path`` items for per-kind files such as
    ``"camera=models/camera_rp.json,radar=models/radar_rp.json"``.
    """
    rows: dict[str, dict] = {}
    for item in str(spec).split(","):
        kind, _, path = item.strip().rpartition("=") if "=" in item else ("", "", item.strip())
        p = Path(path)
        if not p.is_absolute() and base_dir is not None:
            p = Path(base_dir) / p
        data = json.loads(p.read_text())
        if not isinstance(data, dict):
            raise TypeError(f"{p}: expected a JSON object")
        table = data[which] if which in data else {k: v for k, v in data.items() if k not in ("recall", "precision")}
        if not isinstance(table, dict):
            raise TypeError(f"{p}: {which!r} must be a JSON object")
        per_class = {k: v for k, v in table.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
        nested = {k: v for k, v in table.items() if isinstance(v, dict)}
        if per_class and any(k in CLASSES for k in per_class):
            if not kind:
                raise ValueError(f"{p}: a per-class table needs its sensor kind: write kind={path}")
            rows[kind] = per_class
        rows.update(nested)
    if not rows:
        raise ValueError(f"{spec}: no {which!r} table of class weights")
    return WeightTable(rows)


class SensorFusion:
    """Fuse the sensors' class scores of one window with the configured rule."""

    def __init__(self, rule: str, recall: WeightTable | None = None, precision: WeightTable | None = None):
        if rule == "recall" and recall is None:
            raise ValueError("rule 'recall' needs fusion.recall_table")
        if rule == "accuracy" and precision is None:
            raise ValueError("rule 'accuracy' needs fusion.precision_table")
        self.rule = rule
        self.recall = recall
        self.precision = precision

    def fuse(self, sensor_scores: dict[str, np.ndarray], kinds: dict[str, str]) -> np.ndarray | None:
        """(M,) fused vector from {sensor_id: (M,) scores}; None when no sensor gave a class."""
        ids = [s for s, v in sensor_scores.items() if v is not None]
        if not ids:
            return None
        P = np.clip(np.array([sensor_scores[s] for s in ids]), 0.0, 1.0)
        U = V = None
        if self.rule == "recall":
            U = np.array([self.recall.row(s, kinds.get(s, "")) for s in ids])
        elif self.rule == "accuracy":
            V = np.array([self.precision.row(s, kinds.get(s, "")) for s in ids])
        _, F = fuse(P, self.rule, recall=U, precision=V)
        return np.clip(F, 0.0, 1.0)


class ClassBelief:
    """Smoothed class belief with a label that changes only on sustained evidence.

    Parameters
    ----------
    tau_s : smoothing time constant, seconds of capture time.
    margin : lead (in belief) another class needs over the current label.
    sustain_s : how long that lead must last before the label changes, seconds.
    min_confidence : belief needed for any label; below it the label is "unknown".
    """

    def __init__(self, tau_s: float = 0.4, margin: float = 0.1, sustain_s: float = 0.4,
                 min_confidence: float = 0.5):
        self.tau_s, self.margin, self.sustain_s = tau_s, margin, sustain_s
        self.min_confidence = min_confidence
        self.belief = np.zeros(len(CLASSES))
        self.label = "unknown"
        self.last_fused: np.ndarray | None = None
        self._t_ns: int | None = None
        self._challenger: str | None = None
        self._challenge_since_ns: int | None = None

    @property
    def confidence(self) -> float:
        return 0.0 if self.label == "unknown" else float(self.belief[CLASSES.index(self.label)])

    def update(self, fused: np.ndarray, stamp_ns: int) -> bool:
        """Blend one window's fused vector in; returns True when the label changed."""
        self.last_fused = np.asarray(fused, float)
        if self._t_ns is None:
            self.belief = self.last_fused.copy()
        else:
            dt = max(stamp_ns - self._t_ns, 0) * 1e-9
            a = 1.0 - math.exp(-dt / self.tau_s) if self.tau_s > 0 else 1.0
            self.belief = (1 - a) * self.belief + a * self.last_fused
        self._t_ns = stamp_ns if self._t_ns is None else max(self._t_ns, stamp_ns)
        best = CLASSES[int(np.argmax(self.belief))]
        top = float(self.belief.max())
        if self.label == "unknown":
            if top >= self.min_confidence:
                self.label = best
                self._challenger = None
                return True
            return False
        lead = top - float(self.belief[CLASSES.index(self.label)])
        if best != self.label and lead >= self.margin:
            if self._challenger != best:
                self._challenger, self._challenge_since_ns = best, stamp_ns
            if (stamp_ns - self._challenge_since_ns) * 1e-9 >= self.sustain_s:
                self.label = best
                self._challenger = None
                return True
        else:
            self._challenger = None
        return False
