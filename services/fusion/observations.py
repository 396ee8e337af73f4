"""Wire detections -> the engine's measurements, and what each sensor should see.

The engine works on :class:`CameraObs` (one camera detection, with its ray in the site
ENU frame) and :class:`RadarObs` (one radar detection, an ENU point with covariance).
:class:`SensorSuite` holds the shared geometric models built by :mod:`common.sensors`
(the same ones the simulators use) and answers "should sensor S see point p?".
Pure numpy; no I/O.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass, field

import numpy as np

from common.camera_model import PinholeCamera, resize_uv_px
from common.config import SiteConfig
from common.messages import CLASSES, SCHEMA_VERSION, V1_CLASSES, CameraDetections, RadarDetections
from common.radar_model import RadarGeometry
from common.sensors import build_all_radars, build_cameras

__all__ = [
    "CameraObs",
    "RadarObs",
    "RayTables",
    "SensorSuite",
    "camera_observations",
    "camera_observations_many",
    "radar_observations",
    "radar_observations_many",
    "ray_tables",
    "score_rows",
    "scores_vector",
]

C_MPS = 299_792_458.0


UNINFORMATIVE_SPREAD = 0.02  # scores this flat (max - min) say nothing about the class
_NOT_SCORED = float("nan")
_NEW_CLASSES = CLASSES[len(V1_CLASSES):]  # classes after schema version 1 (airplane)
_V1_CLASSES_T = tuple(V1_CLASSES)
_TAKE_ALL = operator.itemgetter(*CLASSES)  # a score map with every class -> its row in CLASSES order
_TAKE_V1 = operator.itemgetter(*V1_CLASSES)
_ALL_KEYS, _V1_KEYS = frozenset(CLASSES), frozenset(V1_CLASSES)
_NOT_NEW = (_NOT_SCORED,) * len(_NEW_CLASSES)  # the classes after v1, in a map of the v1 classes only
_NO_ROW = [_NOT_SCORED] * len(CLASSES)     # no class reported


def scores_vector(class_scores: dict, schema_version: int = SCHEMA_VERSION) -> np.ndarray | None:
    """Class-score mapping -> (M,) vector in :data:`CLASSES` order, NaN where not scored.

    A class absent from the map is one the sensor cannot score (NaN: no evidence for or
    against it, see :mod:`common.decision`), except in a ``schema_version`` 1 message,
    whose contract scored an absent v1 class 0 (airplane, unknown to v1, stays NaN).
    None when the sensor gave no class, or gave scores that are flat over the classes it
    scores (every one within ``UNINFORMATIVE_SPREAD``, e.g. the radar's "uninformative"
    scores below its micro-Doppler SNR gate): such a detection still counts for position,
    not for class.
    """
    if not class_scores:
        return None
    absent = 0.0 if schema_version == 1 else _NOT_SCORED
    get = class_scores.get
    v = [get(c, absent) for c in V1_CLASSES] + [get(c, _NOT_SCORED) for c in _NEW_CLASSES]
    scored = [x for x in v if not math.isnan(x)]  # plain Python: this runs for every detection
    if not scored or max(scored) - min(scored) < UNINFORMATIVE_SPREAD:
        return None
    return np.array(v, float)


@dataclass(slots=True)
class CameraObs:
    """One camera detection.

    Attributes
    ----------
    sensor_id, rooftop : where it came from.
    stamp_ns : capture time, ns since the epoch.
    uv_px : (2,) detection centre, pixels.
    sigma_px : 1-sigma centre noise, pixels (from the camera's config).
    origin_enu_m, dir_enu : (3,) ray origin (optical centre) and unit direction, site ENU.
    sigma_rad : angular 1-sigma of the ray, radians (sigma_px / focal length).
    scores : (M,) class scores in CLASSES order (NaN: a class the camera cannot score), or None (no class reported).
    det_score : detection score in [0, 1].
    bbox_px : (4,) x1, y1, x2, y2.
    camera_track_id : the agent's own (DeepSORT) track id, or None.
    """

    sensor_id: str
    rooftop: str
    stamp_ns: int
    uv_px: np.ndarray
    sigma_px: float
    origin_enu_m: np.ndarray
    dir_enu: np.ndarray
    sigma_rad: float
    scores: np.ndarray | None
    det_score: float
    bbox_px: np.ndarray
    camera_track_id: int | None = None
    kind: str = field(default="camera", init=False)


@dataclass(slots=True)
class RadarObs:
    """One radar detection.

    Attributes
    ----------
    p_enu_m : (3,) position, site ENU metres; cov_enu_m2 : (3, 3) its covariance.
    range_m, az_rad, el_rad : the raw measurement (site angles).
    scores : (M,) class scores (NaN: not scored) or None; snr_db : signal-to-noise ratio, dB.
    """

    sensor_id: str
    rooftop: str
    stamp_ns: int
    p_enu_m: np.ndarray
    cov_enu_m2: np.ndarray
    range_m: float
    az_rad: float
    el_rad: float
    radial_velocity_mps: float
    scores: np.ndarray | None
    snr_db: float
    kind: str = field(default="radar", init=False)


class SensorSuite:
    """The site's sensors as geometric models (built once through :mod:`common.sensors`)."""

    def __init__(self, site: SiteConfig):
        self.site = site
        self.cameras: dict[str, PinholeCamera] = build_cameras(site)
        self.radars: dict[str, RadarGeometry] = build_all_radars(site)  # FMCW and plot-level
        self.camera_cfg = {c.id: c for c in site.cameras}
        self.radar_cfg = {r.id: r for r in site.all_radars}
        self.rooftop_of = {**{c.id: c.rooftop for c in site.cameras}, **{r.id: r.rooftop for r in site.all_radars}}
        self.kind_of = {**{c.id: "camera" for c in site.cameras}, **{r.id: "radar" for r in site.all_radars}}
        self.radar_max_range_m = {r.id: r.max_range_m for r in site.all_radars}

    @property
    def sensor_ids(self) -> list[str]:
        return list(self.kind_of)

    def sees(self, sensor_id: str, p_enu_m) -> bool:
        """True when ``p_enu_m`` (3,) lies inside the sensor's field of view (and radar range)."""
        p = np.asarray(p_enu_m, float).reshape(1, 3)
        if sensor_id in self.cameras:
            return bool(self.cameras[sensor_id].in_view(p)[0])
        geo = self.radars[sensor_id]
        cfg = self.radar_cfg[sensor_id]
        r, az, el = geo.enu_to_boresight(p)[0]
        return bool(r <= self.radar_max_range_m[sensor_id]
                    and abs(az) <= np.radians(cfg.coverage_az_deg) / 2
                    and abs(el) <= np.radians(cfg.coverage_el_deg) / 2)

    def sees_many(self, sensor_id: str, p_enu_m) -> np.ndarray:
        """:meth:`sees` for (T, 3) points at once, (T,) bool."""
        p = np.atleast_2d(np.asarray(p_enu_m, float))
        if sensor_id in self.cameras:
            return self.cameras[sensor_id].in_view(p)
        cfg = self.radar_cfg[sensor_id]
        rae = self.radars[sensor_id].enu_to_boresight(p)
        return ((rae[:, 0] <= self.radar_max_range_m[sensor_id])
                & (np.abs(rae[:, 1]) <= np.radians(cfg.coverage_az_deg) / 2)
                & (np.abs(rae[:, 2]) <= np.radians(cfg.coverage_el_deg) / 2))

    def sees_ray(self, sensor_id: str, origin_enu_m, dir_enu, ranges_m=(5.0, 20.0, 50.0, 100.0, 200.0)) -> bool:
        """For a track known only as a ray: does any point along it fall in the sensor's view?"""
        o, d = np.asarray(origin_enu_m, float), np.asarray(dir_enu, float)
        return any(self.sees(sensor_id, o + r * d) for r in ranges_m)


def camera_observations(msg: CameraDetections, suite: SensorSuite) -> list[CameraObs]:
    """Turn one camera message into rays (the camera must be in the suite)."""
    return camera_observations_many([msg], suite)


def score_rows(dets, versions) -> list[np.ndarray | None]:
    """:func:`scores_vector` for many detections at once (the hot path of a fusion window).

    ``dets``: detections (read by ``class_scores``); ``versions``: each one's message
    ``schema_version``. Returns per detection what :func:`scores_vector` returns for it
    (each vector a row of one (N, M) array), built with one numpy array for the window.
    """
    rows, nan = [], _NOT_SCORED
    take_all, take_v1, v1_get, new_get = _TAKE_ALL, _TAKE_V1, _V1_CLASSES_T, _NEW_CLASSES
    all_keys, v1_keys, n_all, n_v1, not_new = _ALL_KEYS, _V1_KEYS, len(_ALL_KEYS), len(_V1_KEYS), _NOT_NEW
    for d, version in zip(dets, versions):
        cs = d.class_scores
        if not cs:
            rows.append(_NO_ROW)
            continue
        n = len(cs)
        if n == n_all and cs.keys() == all_keys:  # every class scored: one C-level lookup
            rows.append(take_all(cs))
        elif n == n_v1 and cs.keys() == v1_keys:  # the first classes only: the rest not scored
            rows.append(take_v1(cs) + not_new)
        else:
            absent = 0.0 if version == 1 else nan
            get = cs.get
            rows.append([get(c, absent) for c in v1_get] + [get(c, nan) for c in new_get])
    if not rows:
        return []
    S = np.array(rows, float).reshape(len(rows), len(CLASSES))
    with np.errstate(invalid="ignore"):
        spread = np.fmax.reduce(S, axis=1) - np.fmin.reduce(S, axis=1)  # NaN where nothing is scored
        informative = spread >= UNINFORMATIVE_SPREAD
    return [S[i] if ok else None for i, ok in enumerate(informative.tolist())]


class RayTables:
    """The suite's cameras stacked, so that a window's pixels become rays in one numpy pass.

    ``principal_px`` (C, 2), ``inv_k2_t`` (C, 2, 2) the transposed inverse of each ``K``'s
    upper-left block, ``r_t`` (C, 3, 3) each ``R_enu_from_cam`` transposed: exactly the
    factors :meth:`PinholeCamera.pixel_to_ray` uses, so every ray equals the per-camera one.
    A camera with lens distortion goes through its own model (OpenCV's undistortion).
    """

    def __init__(self, suite: SensorSuite):
        ids = list(suite.cameras)
        cams = [suite.cameras[c] for c in ids]
        self.row = {c: i for i, c in enumerate(ids)}
        self.principal_px = np.array([c.K[:2, 2] for c in cams], float).reshape(-1, 2)
        self.inv_k2_t = np.array([np.linalg.inv(c.K[:2, :2]).T for c in cams], float).reshape(-1, 2, 2)
        self.r_t = np.array([c.R_enu_from_cam.T for c in cams], float).reshape(-1, 3, 3)
        self.distorted = np.array([c.distortion is not None for c in cams], bool)
        self.model_wh_px = np.array([c.image_size_px for c in cams], float).reshape(-1, 2)
        self.sigma_px = [suite.camera_cfg[c].pixel_noise_px for c in ids]
        self.sigma_rad = [suite.camera_cfg[c].pixel_noise_px / cam.focal_px for c, cam in zip(ids, cams)]

    def rays(self, rows: np.ndarray, uv_px: np.ndarray, suite: SensorSuite, ids: list[str]) -> np.ndarray:
        """(N, 3) unit ENU directions of pixels ``uv_px`` (N, 2) of cameras ``rows`` (N,)."""
        xy = ((uv_px - self.principal_px[rows])[:, None, :] @ self.inv_k2_t[rows])[:, 0, :]
        d_cam = np.column_stack([xy, np.ones(len(xy))])
        d_cam /= np.linalg.norm(d_cam, axis=1, keepdims=True)
        dirs = (d_cam[:, None, :] @ self.r_t[rows])[:, 0, :]
        if self.distorted.any():
            for c in np.unique(rows[self.distorted[rows]]):
                sel = rows == c
                dirs[sel] = suite.cameras[ids[c]].pixel_to_ray(uv_px[sel])[1]
        return dirs


def ray_tables(suite: SensorSuite) -> RayTables:
    """The suite's :class:`RayTables`, built on first use."""
    t = suite.__dict__.get("_ray_tables")
    if t is None:
        t = suite._ray_tables = RayTables(suite)
    return t


def camera_observations_many(msgs, suite: SensorSuite) -> list[CameraObs]:
    """Turn camera messages (a fusion window's, any cameras of the suite) into rays.

    One vectorised pixel -> ray conversion for all the window's detections
    (:class:`RayTables`) and one class-score array (:func:`score_rows`). Messages are read
    by attribute, so the codec's fast views and the pydantic models both serve. Returns the
    observations camera by camera (in the order the cameras first appear), each camera's
    in message order.
    """
    by_cam: dict[str, list] = {}
    for m in msgs:
        if m.detections:
            by_cam.setdefault(m.camera_id, []).append(m)
    if not by_cam:
        return []
    tab = ray_tables(suite)
    ms = [m for cam_ms in by_cam.values() for m in cam_ms]
    cam_rows = [tab.row[m.camera_id] for m in ms]
    counts = [len(m.detections) for m in ms]
    dets = [d for m in ms for d in m.detections]
    owner = [m for m in ms for _ in m.detections]
    rows = np.repeat(np.array(cam_rows, int), counts)
    msg_wh = np.array([m.image_size_px for m in ms], float).reshape(-1, 2)
    scale = np.repeat(msg_wh / tab.model_wh_px[cam_rows], counts, axis=0)  # (N, 2) message px per model px
    uv = np.array([d.center_uv_px for d in dets], float).reshape(-1, 2)
    uv_cam = resize_uv_px(uv, 1.0 / scale)  # detections in a resized image: back to the model's pixels
    bbox = np.array([d.bbox_px for d in dets], float).reshape(-1, 4) / np.tile(scale, 2)
    ids = list(suite.cameras)
    dirs = tab.rays(rows, uv_cam, suite, ids)
    origins = {c: suite.cameras[c].position_enu_m.copy() for c in by_cam}  # one per camera, shared by its rays
    scores = score_rows(dets, [m.schema_version for m in owner])
    sig_px, sig_rad = tab.sigma_px, tab.sigma_rad
    return [CameraObs(m.camera_id, m.rooftop, m.stamp_ns, u, sig_px[r], origins[m.camera_id], dr, sig_rad[r], sc,
                      d.score, b, d.track_id)
            for m, d, r, u, dr, sc, b in zip(owner, dets, rows.tolist(), uv_cam, dirs, scores, bbox)]


def radar_observations(msg: RadarDetections) -> list[RadarObs]:
    """Turn one radar message into ENU points with covariance (as the agent computed them)."""
    return radar_observations_many([msg])


def radar_observations_many(msgs) -> list[RadarObs]:
    """:func:`radar_observations` for many radar messages (a fusion window's), in message order,
    with one numpy conversion for all their detections."""
    owner = [m for m in msgs for _ in m.detections]
    if not owner:
        return []
    dets = [d for m in msgs for d in m.detections]
    P = np.array([d.p_enu_m for d in dets], float).reshape(-1, 3)
    C = np.array([d.cov_enu_m2 for d in dets], float).reshape(-1, 3, 3)
    C = 0.5 * (C + C.transpose(0, 2, 1)) + 1e-6 * np.eye(3)
    scores = score_rows(dets, [m.schema_version for m in owner])
    return [RadarObs(m.radar_id, m.rooftop, m.stamp_ns, p, c, d.range_m, d.az_rad, d.el_rad,
                     d.radial_velocity_mps, sc, d.snr_db)
            for m, d, p, c, sc in zip(owner, dets, P, C, scores)]
