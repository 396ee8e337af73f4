"""Score calibration of the radar classifier: an SNR-dependent temperature and the calibration error.

The classifier's logits ``z`` are divided by a temperature that depends on the dwell's SNR,
so the confidence of a weak echo is softened more than that of a strong one (a single
temperature either over-trusts 5 dB dwells or under-trusts 30 dB ones). Two forms, both
fitted by minimising the negative log-likelihood of a calibration split that the optimiser
never saw (:mod:`services.radar_training.splits`), never on the reported held-out grid:

* per SNR band (what the shipped model uses): ``log T`` takes its own value at each knot
  of :data:`BAND_KNOTS_DB` (the centres of the reported SNR bands), linear in between and
  constant beyond the ends (:func:`fit_band_temperature`, :func:`band_log_temperature`),
  never rising with the SNR (a stronger echo is never scored less certainly);
  a small penalty on the knots' second differences keeps a sparse band near its neighbours;
* ``T(snr) = exp(a + b * s)``, ``s = clip(snr_db, -10, 60) / 30`` (the ``snr`` feature;
  :func:`fit_snr_temperature`): one slope over every SNR.

:func:`expected_calibration_error` is the usual top-label ECE: dwells binned by their
highest score (equal-width bins over [1/C, 1]), the mean |accuracy - confidence| weighted
by the bins' counts. Pure numpy/scipy.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize
import scipy.special

__all__ = ["BAND_KNOTS_DB", "ECE_BINS", "band_log_temperature", "expected_calibration_error", "fit_band_temperature",
           "fit_snr_temperature", "snr_scale", "temperature"]

ECE_BINS = 10
BAND_KNOTS_DB = (2.5, 7.5, 12.5, 17.5, 22.5, 30.0, 45.0)  # centres of the reported SNR bands
SMOOTHNESS = 0.05  # weight of the knots' squared second differences (log T) in the fit


def snr_scale(snr_db: np.ndarray) -> np.ndarray:
    """The classifier's ``snr`` feature: clip(snr_db, -10, 60) / 30."""
    return np.clip(np.asarray(snr_db, float), -10.0, 60.0) / 30.0


def temperature(params: tuple[float, float], snr_db: np.ndarray) -> np.ndarray:
    """T(snr) = exp(a + b * snr_scale(snr_db)) for ``params`` = (a, b)."""
    a, b = params
    return np.exp(a + b * snr_scale(snr_db))


def _mean_nll(z: np.ndarray, y: np.ndarray, log_t: np.ndarray) -> float:
    """Mean NLL of softmax(z / exp(log_t)) for (n, C) logits, (n,) labels and (n,) log temperatures."""
    lp = scipy.special.log_softmax(z / np.exp(log_t)[:, None], axis=1)
    return -float(lp[np.arange(y.size), y].mean())


def fit_snr_temperature(logits: np.ndarray, y: np.ndarray, snr_db: np.ndarray) -> tuple[float, float]:
    """(a, b) minimising the mean NLL of softmax(logits / T(snr)) on labelled dwells.

    Parameters
    ----------
    logits : (n, C) uncalibrated logits.
    y : (n,) true class indices.
    snr_db : (n,) dwell SNRs, dB.
    """
    z = np.asarray(logits, float)
    y = np.asarray(y, int)
    s = snr_scale(snr_db)

    def nll(p):
        return _mean_nll(z, y, p[0] + p[1] * s)

    res = scipy.optimize.minimize(nll, x0=np.zeros(2), method="Nelder-Mead",
                                  options={"xatol": 1e-4, "fatol": 1e-7, "maxiter": 2000})
    return float(res.x[0]), float(res.x[1])


def band_log_temperature(values: np.ndarray, snr_db: np.ndarray, knots_db=BAND_KNOTS_DB) -> np.ndarray:
    """log T at ``snr_db``: ``values`` (one per knot) linear between the knots, constant beyond."""
    return np.interp(np.asarray(snr_db, float), np.asarray(knots_db, float), np.asarray(values, float))


def fit_band_temperature(logits: np.ndarray, y: np.ndarray, snr_db: np.ndarray,
                         knots_db=BAND_KNOTS_DB) -> np.ndarray:
    """log T per knot of ``knots_db`` minimising the mean NLL of softmax(logits / T(snr)) (module docstring);
    ``logits``, ``y``, ``snr_db`` as for :func:`fit_snr_temperature`."""
    k = np.asarray(knots_db, float)
    z, y = np.asarray(logits, float), np.asarray(y, int)
    # the interpolation weights of every dwell on the knots (fixed): log T = W @ values
    W = np.stack([np.interp(np.asarray(snr_db, float), k, np.eye(k.size)[j]) for j in range(k.size)], axis=1)

    def values(p):  # log T at the lowest knot, then non-negative falls: never more certain at a weaker SNR
        return p[0] - np.concatenate([[0.0], np.cumsum(p[1:])])

    def nll(p):
        v = values(p)
        return _mean_nll(z, y, W @ v) + SMOOTHNESS * float(np.sum(np.diff(v, 2) ** 2))

    res = scipy.optimize.minimize(nll, x0=np.zeros(k.size), method="L-BFGS-B",
                                  bounds=[(-3.0, 4.0)] + [(0.0, 3.0)] * (k.size - 1))
    return values(np.asarray(res.x, float))


def expected_calibration_error(probs: np.ndarray, y: np.ndarray, n_bins: int = ECE_BINS) -> float | None:
    """Top-label ECE of (n, C) scores against (n,) true indices; None for no dwells."""
    p = np.asarray(probs, float)
    if p.shape[0] == 0:
        return None
    conf = p.max(axis=1)
    right = (p.argmax(axis=1) == np.asarray(y)).astype(float)
    lo = 1.0 / p.shape[1]
    edges = np.linspace(lo, 1.0, n_bins + 1)
    idx = np.clip(np.searchsorted(edges, conf, side="right") - 1, 0, n_bins - 1)
    err = 0.0
    for b in range(n_bins):
        m = idx == b
        if m.any():
            err += m.sum() * abs(right[m].mean() - conf[m].mean())
    return float(err / conf.size)
