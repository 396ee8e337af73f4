"""Uncooled microbolometer core: optics shading, fixed-pattern and temporal noise, 8-bit AGC.

Signal chain of one frame, per pixel (all (H, W) float32):

1. the lens: scene band radiance ``L`` (W m^-2 sr^-1) blurred by the optics' point-spread
   function (``PSF_SIGMA_PX``, Gaussian: an f/1 lens at 10 um has an Airy disc about two
   12 um pixels wide) and shaded by vignetting: transmission ``v = 1 - VIGNETTE_CORNER r^2``
   (``r`` = 1 in the image corners), the rest filled by the housing's own emission at
   ``T_air + HOUSING_RISE_K``: ``v L + (1 - v) L(T_housing)``;
2. the detector: counts in kelvin-equivalent at 300 K from the shutter's flat field (at the
   housing's temperature), ``(L' - L(T_housing)) / (dL/dT)(300)``, times a per-pixel gain
   (``FPN_GAIN`` rms, the residual of a two-point correction) plus a per-pixel and per-column offset
   (``FPN_OFFSET_K``, ``FPN_COLUMN_K`` rms; the residual after the core's non-uniformity
   correction), all FIXED per camera (:func:`sensor_pattern`, seeded from the camera), plus
   temporal noise of ``NETD_K`` rms drawn per frame;
3. the AGC of a radiometric-less core (:func:`agc_8bit`): plateau histogram equalisation
   blended with a linear stretch between tail-rejected limits (the pixels beyond them, hot
   targets first, go into a headroom at each end, as in the real thermal videos), a maximum gain (a uniform
   scene does not blow its noise up to the full range), then detail enhancement (a local
   contrast boost that leaves the dark halos real cores show around large hot objects; around
   targets a few pixels across the real ir videos show almost none); white hot.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["NETD_K", "PSF_SIGMA_PX", "AgcSettings", "SensorPattern", "agc_8bit", "camera_seed", "sensor_pattern"]

NETD_K = 0.05  # noise-equivalent temperature difference at 300 K, kelvin rms
FPN_OFFSET_K = 0.04
FPN_COLUMN_K = 0.03
FPN_GAIN = 0.002
VIGNETTE_CORNER = 0.12
HOUSING_RISE_K = 5.0
PSF_SIGMA_PX = 0.6
REF_K = 300.0
_AGC_BINS = 1024


@dataclass(frozen=True)
class AgcSettings:
    """Automatic gain control of the 8-bit output.

    Attributes
    ----------
    plateau : largest share of the pixels one of the 1024 histogram bins may hold.
    linear_share : weight of the linear stretch against the equalisation (0..1).
    tail_reject : share of pixels clipped at each end before the stretch.
    max_gain_dn_per_k : the steepest mapping allowed, output levels per kelvin.
    headroom_dn : output levels kept at each end for the tail-rejected pixels (hot targets
        saturate there; the scene's bulk spans ``headroom_dn .. 255 - headroom_dn``).
    detail_gain, detail_sigma_px : local contrast boost and the size of its base layer, pixels.
    """

    plateau: float = 0.07
    linear_share: float = 0.2
    tail_reject: float = 0.002
    max_gain_dn_per_k: float = 40.0
    headroom_dn: float = 20.0
    detail_gain: float = 0.25
    detail_sigma_px: float = 8.0


@dataclass(frozen=True)
class SensorPattern:
    """The fixed pattern of one camera's core, (H, W) float32 each."""

    offset_k: np.ndarray  # per-pixel plus per-column offset, kelvin-equivalent
    gain: np.ndarray  # per-pixel responsivity, near 1
    vignette: np.ndarray  # optics transmission, 1 at the centre


def camera_seed(key: bytes) -> int:
    """A stable 63-bit seed from bytes describing a camera (the same camera, the same pattern)."""
    return int.from_bytes(hashlib.blake2b(key, digest_size=8).digest(), "little") >> 1


_PATTERNS: dict = {}
_BANK: dict = {}


def sensor_pattern(image_size_px: tuple[int, int], seed: int) -> SensorPattern:
    """The fixed-pattern noise and vignetting of the core with ``seed`` (cached)."""
    key = (tuple(image_size_px), int(seed))
    if key not in _PATTERNS:
        w, h = image_size_px
        rng = np.random.default_rng([int(seed), 0xF1A7])
        offset = rng.normal(0.0, FPN_OFFSET_K, (h, w)) + rng.normal(0.0, FPN_COLUMN_K, (1, w))
        gain = 1.0 + rng.normal(0.0, FPN_GAIN, (h, w))
        v, u = np.mgrid[:h, :w]
        r2 = ((u - (w - 1) / 2) / ((w - 1) / 2)) ** 2 * 0.5 + ((v - (h - 1) / 2) / ((h - 1) / 2)) ** 2 * 0.5
        vig = 1.0 - VIGNETTE_CORNER * r2
        if len(_PATTERNS) > 16:
            _PATTERNS.clear()
        _PATTERNS[key] = SensorPattern(offset.astype(np.float32), gain.astype(np.float32), vig.astype(np.float32))
    return _PATTERNS[key]


def noise_crop(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float32 standard normal noise: a random crop (and sign) of a fixed larger field."""
    if (h, w) not in _BANK:
        _BANK[(h, w)] = np.random.default_rng(0x7E57).standard_normal((h + 89, w + 127), dtype=np.float32)
    bank = _BANK[(h, w)]
    oy, ox = int(rng.integers(0, bank.shape[0] - h + 1)), int(rng.integers(0, bank.shape[1] - w + 1))
    crop = bank[oy:oy + h, ox:ox + w]
    return crop if rng.random() < 0.5 else -crop


def agc_8bit(counts_k: np.ndarray, settings: AgcSettings = AgcSettings()) -> np.ndarray:
    """(H, W) uint8 from kelvin-equivalent counts: see the module docstring, step 3."""
    x = np.asarray(counts_k, np.float32)
    sample = x.ravel()[::7]
    lo, hi = (float(v) for v in np.quantile(sample, (settings.tail_reject, 1.0 - settings.tail_reject)))
    span_min = 255.0 / settings.max_gain_dn_per_k
    if hi - lo < span_min:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - span_min / 2, mid + span_min / 2
    n_bins = _AGC_BINS
    q = ((x - np.float32(lo)) * np.float32(n_bins / (hi - lo))).astype(np.int32)
    np.clip(q, 0, n_bins - 1, out=q)
    hist = np.bincount(q.ravel(), minlength=n_bins).astype(float)
    hc = np.minimum(hist, settings.plateau * x.size)
    g, width, total = settings.max_gain_dn_per_k, (hi - lo) / n_bins, hc.sum()
    denom = g * width * n_bins - 255.0
    floor = max(0.0, (255.0 * hc.max() - g * width * total) / denom) if denom > 1e-6 else 1e12
    hc += floor  # a uniform floor caps the equalisation's slope at the maximum gain
    he = (np.cumsum(hc) - 0.5 * hc) / hc.sum()  # each bin at the middle of its share
    lin = (np.arange(n_bins) + 0.5) / n_bins
    lo_dn, hi_dn = settings.headroom_dn, 255.0 - settings.headroom_dn
    lut = (lo_dn + (hi_dn - lo_dn) * ((1.0 - settings.linear_share) * he + settings.linear_share * lin)).astype(np.float32)
    y = lut[q]
    tail = np.float32(min(g, 4.0 * (hi_dn - lo_dn) / (hi - lo)))  # beyond the limits: steep, into the headroom
    np.copyto(y, np.float32(hi_dn) + (x - np.float32(hi)) * tail, where=x > hi)
    np.copyto(y, np.float32(lo_dn) + (x - np.float32(lo)) * tail, where=x < lo)
    if settings.detail_gain > 0:
        small = cv2.resize(y, (max(1, y.shape[1] // 4), max(1, y.shape[0] // 4)), interpolation=cv2.INTER_AREA)
        base = cv2.resize(cv2.GaussianBlur(small, (0, 0), settings.detail_sigma_px / 4), (y.shape[1], y.shape[0]),
                          interpolation=cv2.INTER_LINEAR)
        y = cv2.addWeighted(y, 1.0 + settings.detail_gain, base, -settings.detail_gain, 0.0)
    return np.clip(np.rint(y), 0, 255).astype(np.uint8)
