"""Class scores from micro-Doppler features: a small MLP exported to ONNX, run by onnxruntime.

The feature vector (:func:`feature_vector`) holds physical, radar-independent
quantities (flash rate in Hz, tip speed and Doppler spread in m/s, dB ratios, SNR), so
one model serves every FMCW radar that writes the dwell format. The model file
``deploy/models/radar_classifier.onnx`` takes ``features`` (n, F) float32 and returns
``probs`` (n, C) in the order of the classes its ``.json`` lists (:data:`RADAR_CLASSES`
by default: the radar scores helicopter, quadrotor and bird; a wire class it does not
score, such as ``airplane``, is left out of its score maps: no evidence either way).

Its scores are calibrated at every SNR: the model is trained on dwells from the detection
floor up; its MLP reads every feature but the SNR, and its logits are divided by a
temperature fitted per SNR band on a calibration split (``log T`` at the band centres,
linear in between; ``services/radar_training/calibration.py``), so a weak echo's scores are
as certain as its SNR allows, and a 5 dB dwell gives honest partial evidence rather than none.
Besides the scalar micro-Doppler features, it reads fixed-grid profiles of the Doppler
spectrum and of the flash envelope's spectrum (:mod:`services.radar.spectral_profile`). The agent's
``microdoppler_min_snr_db`` stays an operator's floor below which scores are uniform
(:func:`gated_scores`); the sites set it at their detection floor.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from services.radar.microdoppler import MicroFeatures
from services.radar.spectral_profile import N_ENV, N_VEL

__all__ = [
    "DEFAULT_MODEL_PATH",
    "FEATURE_NAMES",
    "RADAR_CLASSES",
    "UNIFORM",
    "Classifier",
    "ClassifierModelError",
    "feature_vector",
    "gated_scores",
    "probs_to_scores",
]

RADAR_CLASSES: tuple[str, ...] = ("helicopter", "quadrotor", "bird")  # what the radar tells apart
UNIFORM = {c: 1.0 / len(RADAR_CLASSES) for c in RADAR_CLASSES}
DEFAULT_MODEL_PATH = Path(__file__).resolve().parents[2] / "deploy" / "models" / "radar_classifier.onnx"
FEATURE_NAMES = ("log2_flash_rate", "has_flash", "tip_speed", "v_spread", "periodicity", "parity",
                 "blade_ratio", "cepstral_prominence", "snr", "has_tip", "side_periodicity", "flash_confidence",
                 "v_share_0p3_2", "v_share_2_8", "v_share_8_25", "v_share_25_up",
                 *(f"v_occ_{i}" for i in range(N_VEL)), *(f"v_level_{i}" for i in range(N_VEL)),
                 *(f"env_{i}" for i in range(N_ENV)))


def feature_vector(f: MicroFeatures, snr_db: float) -> np.ndarray:
    """(F,) float32 feature vector in :data:`FEATURE_NAMES` order (scaled to ~unit range)."""
    has_flash = f.flash_rate_hz is not None
    return np.array([
        np.log2(f.flash_rate_hz / 100.0) if has_flash else -3.0,
        1.0 if has_flash else 0.0,
        (f.tip_speed_mps or 0.0) / 100.0,
        f.v_spread_mps / 30.0,
        f.periodicity,
        f.parity,
        np.clip(f.blade_power_ratio_db, -40, 40) / 20.0,
        np.clip(f.cepstral_prominence, -5, 30) / 10.0,
        np.clip(snr_db, -10, 60) / 30.0,
        1.0 if f.tip_doppler_hz > 0 else 0.0,
        f.side_periodicity,
        f.flash_confidence,
        *f.v_band_shares,
        *f.v_profile,
        *f.env_profile,
    ], dtype=np.float32)


class ClassifierModelError(ValueError):
    """The model file's card lists other features than :data:`FEATURE_NAMES` (a model of another release)."""


class Classifier:
    """onnxruntime session over the radar classifier model (its card, the ``.json`` beside it, names the features)."""

    def __init__(self, path: str | Path = DEFAULT_MODEL_PATH):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        self.path = Path(path)
        self._sess = ort.InferenceSession(str(self.path), opts, providers=["CPUExecutionProvider"])
        self._input = self._sess.get_inputs()[0].name
        meta = self.path.with_suffix(".json")
        card = json.loads(meta.read_text()) if meta.is_file() else {}
        self.classes: tuple[str, ...] = tuple(card.get("classes", RADAR_CLASSES))
        if "features" in card and tuple(card["features"]) != FEATURE_NAMES:
            raise ClassifierModelError(f"{self.path}: the model takes features {card['features']}, this release "
                                       f"computes {list(FEATURE_NAMES)}; retrain it (python -m services.radar_training.train)")

    def probs(self, X: np.ndarray) -> np.ndarray:
        """(n, F) features -> (n, 3) class probabilities."""
        return self._sess.run(None, {self._input: np.asarray(X, np.float32)})[0]

    def scores(self, feats: MicroFeatures, snr_db: float) -> dict[str, float]:
        return probs_to_scores(self.probs(feature_vector(feats, snr_db)[None])[0], self.classes)


def probs_to_scores(p: np.ndarray, classes: tuple[str, ...] = RADAR_CLASSES) -> dict[str, float]:
    """(C,) probabilities -> {class: score}, renormalised, in the order of ``classes``."""
    p = np.clip(np.asarray(p, float), 0.0, 1.0)
    p = p / p.sum()
    return {c: float(v) for c, v in zip(classes, p)}


def gated_scores(classifier: Classifier | None, X: np.ndarray, snr_db: np.ndarray,
                 microdoppler_min_snr_db: float) -> np.ndarray:
    """(n, 3) scores as the agent reports them: the calibrated model's, uniform below the operator's floor.

    Below ``microdoppler_min_snr_db`` (or with no model) the radar says it cannot classify
    with uninformative scores; above it the model's own confidence falls with the SNR.
    """
    X = np.atleast_2d(X)
    n_cls = len(classifier.classes) if classifier is not None else len(RADAR_CLASSES)
    out = np.full((X.shape[0], n_cls), 1.0 / n_cls)
    ok = np.asarray(snr_db) >= microdoppler_min_snr_db
    if classifier is not None and ok.any():
        out[ok] = classifier.probs(X[ok])
    return out
