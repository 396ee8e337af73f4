"""Decision-level fusion per track: the configured rule, weight tables, the class belief over time.

Weight tables (``fusion.recall_table`` / ``fusion.precision_table`` in the site config) are
JSON files measured by the camera and radar evaluations. Accepted layouts::

    {"recall": {"camera": {"helicopter": 0.93, ...}, "radar": {...}},
     "precision": {"camera": {...}, "radar": {...}}}        # one file for both tables
    {"camera": {"helicopter": 0.93, ...}, "radar": {...}}    # one file per table
    {"recall": {"helicopter": 0.98, ...}, "precision": {...}}  # one file per sensor kind,
                                   # named as "camera=cam.json,radar=radar.json" in the config

A key naming a sensor id (e.g. ``"cam0"``) overrides its kind's row. A class missing from
a row is one that sensor is not weighed for (NaN): under the recall and accuracy rules its
score for that class counts as missing, like a class it cannot score (the radar's table has
no airplane; see :mod:`common.decision`). Relative paths are resolved against the site
file's folder.

A class a sensor cannot score is NaN in its score vector (:func:`services.fusion.observations.scores_vector`)
and the rule treats it as :mod:`common.decision` says; a class no sensor of the window
scored is NaN in the fused vector.

:class:`ClassBelief` keeps the track's class over time (``fusion.classification``):

* ``belief = "bayes"`` (default): a recursive Bayes filter -- the forward pass of a hidden
  Markov model whose hidden state is the track's class. Between windows the class may
  change at ``change_rate_hz`` per second of capture time (a mis-association, a wrong early
  call), to any class alike: after ``dt`` the prior is ``e^(-r dt) b + (1 - e^(-r dt)) / M``.
  Each window's fused vector ``F`` is then a likelihood, floored at ``score_floor`` (no one
  window rules a class out) and tempered by the exponent ``temper`` (consecutive windows'
  errors are correlated -- the same view, the same clutter -- so treating them as
  independent would be overconfident): ``b ∝ prior * max(F, floor) ** temper``. A window
  whose floored vector is flat (every class alike) carries no evidence and changes neither
  the belief nor the label, nor the filter's clock: the next informative window applies the class dynamics over
  the whole gap, so the result is as if the flat window had never come. A class the window
  did not score (NaN in ``F``) has a flat likelihood -- the prior-weighted mean of the
  scored classes' -- so its probability is carried over unchanged: the window moves
  probability only among the classes it scored. The belief is kept over the classes some
  window of the track has scored (:attr:`ClassBelief.known`; a class no sensor has ever
  scored has no belief and is absent on the wire): it is the belief of the filter over
  every class, conditioned on those, so with no airplane-scoring sensor the three classes'
  belief is the three-class filter's exactly, and a class first scored later enters with
  ``1 / (number of known classes)``, the share a flat likelihood would have left it. The transition
  keeps every class above ``floor ** temper * (1 - e^(-r dt)) / M`` after each window, so
  the belief never reaches 1 and contrary evidence always turns it in bounded time.
* ``belief = "ema"``: the fused vector of each window blended into an exponentially
  smoothed belief (time constant ``ema_tau_s``); a class a window does not score keeps its
  average (and its clock) until a window scores it again.

Either way the label changes only when another class has led the belief by ``margin`` for
at least ``sustain_s`` of capture time, and stays "unknown" until the belief of some class
reaches ``min_confidence``. Pure numpy; only :func:`load_weight_table` reads a file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from common.config import ClassificationSettings
from common.decision import fuse
from common.messages import CLASSES

__all__ = ["ClassBelief", "SensorFusion", "WeightTable", "bayes_class_step", "ema_class_step", "load_weight_table"]


class WeightTable:
    """U[i, j] or V[i, j] looked up by sensor id, falling back to the sensor's kind."""

    def __init__(self, rows: dict[str, dict[str, float]]):
        self.rows = {k: np.array([float(v[c]) if c in v else np.nan for c in CLASSES]) for k, v in rows.items()}
        for k, r in self.rows.items():
            w = r[~np.isnan(r)]
            if not np.all((w >= 0) & (w <= 1)):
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
        """(M,) fused vector from {sensor_id: (M,) scores, NaN where not scored}, NaN for a class
        no sensor scored; None when no sensor gave a class."""
        ids = [s for s, v in sensor_scores.items() if v is not None]
        if not ids:
            return None
        P = np.clip(np.array([sensor_scores[s] for s in ids]), 0.0, 1.0)
        U = V = None
        if self.rule == "recall":
            U = np.array([self.recall.row(s, kinds.get(s, "")) for s in ids])
        elif self.rule == "accuracy":
            V = np.array([self.precision.row(s, kinds.get(s, "")) for s in ids])
        winner, F = fuse(P, self.rule, recall=U, precision=V)
        return None if winner < 0 else np.clip(F, 0.0, 1.0)


def ema_class_step(belief: np.ndarray, fused: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """(M,) moving average after blending in one window's (M,) fused vector ``dt_s`` later
    (elementwise: scalars for one class work alike)."""
    a = 1.0 - math.exp(-dt_s / tau_s) if tau_s > 0 else 1.0
    return (1 - a) * belief + a * fused


def bayes_class_step(posterior: np.ndarray, fused: np.ndarray, dt_s: float, change_rate_hz: float,
                     temper: float, score_floor: float) -> np.ndarray:
    """(M,) class posterior after ``dt_s`` seconds of class dynamics and one window's evidence.

    Parameters
    ----------
    posterior : (M,) class probabilities before (sums to 1).
    fused : (M,) the window's fused class scores in [0, 1], used as a likelihood; NaN for a
        class it did not score (flat likelihood: that class's probability is carried over).
    dt_s : capture time since the previous informative window, seconds (>= 0).
    change_rate_hz, temper, score_floor : see the module docstring.
    """
    stay = math.exp(-change_rate_hz * max(dt_s, 0.0))
    prior = stay * posterior + (1.0 - stay) / len(posterior)
    like = np.maximum(fused, score_floor) ** temper
    scored = ~np.isnan(like)
    if not scored.all():  # flat: the prior-weighted mean likelihood leaves these classes' mass as it was
        like = np.where(scored, like, (prior[scored] @ like[scored]) / max(prior[scored].sum(), 1e-300))
    post = prior * like
    return post / post.sum()


def _elapsed_s(since_ns: int, stamp_ns: int) -> float:
    return max(stamp_ns - since_ns, 0) * 1e-9


def _flat(fused: np.ndarray, score_floor: float) -> bool:
    """True when the classes ``fused`` scores are all alike once floored (or it scores none)."""
    g = np.maximum(fused[~np.isnan(fused)], score_floor)
    return g.size == 0 or bool(g.max() - g.min() <= 1e-9 * g.max())


class ClassBelief:
    """The track's class belief over time, and a label that changes only on sustained evidence.

    Parameters
    ----------
    settings : how the belief is kept (``fusion.classification``; see the module docstring).
    margin : lead (in belief) another class needs over the current label.
    sustain_s : how long that lead must last before the label changes, seconds.
    min_confidence : belief needed for any label; below it the label is "unknown".

    Attributes
    ----------
    belief : (M,) in :data:`CLASSES` order, the label source (the posterior in ``bayes``
        mode, the moving average in ``ema`` mode); all zeros until the first window with a
        class, and zero outside :attr:`known`.
    known : (M,) bool, the classes the belief is kept over (some window of the track scored them).
    scores_ema : (M,) the moving average of the fused vectors (``ema_tau_s``) in either mode,
        NaN for a class no window has scored: the track's class signature for association
        (:meth:`signature`).
    last_fused : (M,) the newest window's fused vector (the rule's output, no memory; NaN for a
        class it did not score), or None.
    label : a class name or "unknown".
    """

    def __init__(self, settings: ClassificationSettings = ClassificationSettings(), margin: float = 0.1,
                 sustain_s: float = 0.4, min_confidence: float = 0.5):
        self.settings = settings
        self.margin, self.sustain_s = margin, sustain_s
        self.min_confidence = min_confidence
        self.belief = np.zeros(len(CLASSES))
        self.known = np.zeros(len(CLASSES), bool)
        self.scores_ema = np.full(len(CLASSES), np.nan)
        self.label = "unknown"
        self.last_fused: np.ndarray | None = None
        self._t_ns: int | None = None
        self._t_ema_ns: list[int | None] = [None] * len(CLASSES)  # per class: newest window scoring it
        self._challenger: str | None = None
        self._challenge_since_ns: int | None = None

    @property
    def confidence(self) -> float:
        return 0.0 if self.label == "unknown" else float(self.belief[CLASSES.index(self.label)])

    def signature(self) -> np.ndarray | None:
        """(M,) the class scores tracks are associated and merged by (the moving average of the
        fused vectors, whatever the belief mode), or None before any window gave a class."""
        return self.scores_ema if np.nan_to_num(self.scores_ema).any() else None

    def update(self, fused: np.ndarray, stamp_ns: int) -> bool:
        """Take one window's (M,) fused vector (capture stamp ``stamp_ns``); True when the label changed."""
        self.last_fused = f = np.asarray(fused, float)
        s = self.settings
        self._blend_ema(f, stamp_ns)
        if s.belief == "ema":
            self.known = ~np.isnan(self.scores_ema)
            self.belief = np.nan_to_num(self.scores_ema)
        elif _flat(f, s.score_floor):
            return False  # no evidence: neither belief nor label changes (module docstring)
        else:
            self._bayes(f, stamp_ns)
        self._t_ns = stamp_ns if self._t_ns is None else max(self._t_ns, stamp_ns)
        return self._relabel(stamp_ns)

    def _blend_ema(self, f: np.ndarray, stamp_ns: int) -> None:
        """Blend the window's scored classes into :attr:`scores_ema`, each on its own clock
        (plain Python over the M classes: this runs for every track in every window)."""
        ema, clock, tau_s = self.scores_ema.tolist(), self._t_ema_ns, self.settings.ema_tau_s
        for j, x in enumerate(f.tolist()):
            if math.isnan(x):  # not scored: its average and its clock stay
                continue
            if clock[j] is None:
                ema[j], clock[j] = x, stamp_ns
            else:
                ema[j] = ema_class_step(ema[j], x, _elapsed_s(clock[j], stamp_ns), tau_s)
                clock[j] = max(clock[j], stamp_ns)
        self.scores_ema = np.array(ema)

    def _bayes(self, f: np.ndarray, stamp_ns: int) -> None:
        """One Bayes step over the known classes; classes first scored now join them (module docstring)."""
        s = self.settings
        scored = ~np.isnan(f)
        if self._t_ns is None:  # the prior of a new track: every class it scored alike
            self.known = scored.copy()
            k = int(scored.sum())
            prior, dt_s = np.full(k, 1.0 / k), 0.0
        else:
            b = self.belief
            new = scored & ~self.known
            if new.any():
                k_old, k_new = int(self.known.sum()), int((self.known | new).sum())
                b = b * (k_old / k_new)
                b[new] = 1.0 / k_new
                self.known = self.known | new
            prior, dt_s = b[self.known], _elapsed_s(self._t_ns, stamp_ns)
        post = bayes_class_step(prior, f[self.known], dt_s, s.change_rate_hz, s.temper, s.score_floor)
        self.belief = np.zeros(len(CLASSES))
        self.belief[self.known] = post

    def _relabel(self, stamp_ns: int) -> bool:
        """The label hysteresis on the current belief; True when the label changed."""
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
