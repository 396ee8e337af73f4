"""Multi-target 3D tracker in ENU: gating, GNN association, initiation, lifecycle.

Per fusion window (:meth:`Tracker.step`):

1. every track is predicted to the window's reference time for gating;
2. camera detections are gated against the tracks projected into each camera
   (Mahalanobis in pixels, 2 dof, ``pixel_gate_chi2``; a detection keeping the camera
   agent's track id gets a bonus) and radar detections against the tracks in 3D
   (``track_gate_chi2``, 3 dof); Hungarian per sensor frame (all tracks, frames and
   cameras in batched numpy: :class:`~services.fusion.sensor_bank.SensorBank`);
3. the detections no track took are fused at data level (camera<->camera pairing and
   triangulation, radar<->camera projection; :mod:`services.fusion.initiation`) and each
   resulting cluster starts a tentative track (from a radar point, a triangulated point, or a single camera's ray
   with a range prior from the box size and a large along-ray uncertainty);
4. each track is updated, in capture-time order and predicted to each measurement's own
   stamp, by its triangulated point (cameras on >= 2 rooftops, ray origins shifted by the
   track's velocity so frames captured apart still meet), its radar points, or
   bearing-only ray updates where one rooftop sees it (all tracks' triangulations in
   one batch); points that share a stamp are one update;
5. one object tracked twice loses a track (:mod:`services.fusion.duplicates`: consistent
   position and class; a ray a ranged track explains; a stale track beside the one that took up its object).

:meth:`Tracker.maintain` promotes tentative tracks to confirmed after
``confirm_after_s`` of capture time with repeated hits (optionally only if the sensors
that should see them corroborate them: ``confirm_min_support``), and drops tracks unseen for
``lose_after_s`` (tentative ones after half of it) or of too low quality. Pure
numpy/scipy; no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from common.config import FusionSettings
from services.fusion.batch_triangulation import triangulate_tracks
from services.fusion.classification import ClassBelief, SensorFusion
from services.fusion.data_association import (
    RadarCameraMatch,
    class_distance_matrix,
    normalised_scores,
)
from services.fusion.duplicates import camera_orphans, duplicate_tracks, stale_beside_fresh, superseded_bearings
from services.fusion.gating import gate_cameras, gate_radars
from services.fusion.initiation import cluster_detections, combine_points
from services.fusion.observations import CameraObs, RadarObs, SensorSuite
from services.fusion.sensor_bank import SensorBank
from services.fusion.track import CONFIRMED, LOST, TENTATIVE, Track

__all__ = ["StepResult", "Tracker", "TrackerParams"]


@dataclass(frozen=True)
class TrackerParams:
    """Tuning that is not part of the site config (documented defaults).

    q_m2ps3 : white-acceleration spectral density of the CV model, m^2/s^3.
    init_speed_sigma_mps : prior 1-sigma speed of a new track, m/s.
    nominal_size_m : assumed target span for a single camera's range prior, metres.
    ray_range_rel_sigma : 1-sigma of that range prior, as a fraction of the range.
    max_speed_mps : ray-pairing gate growth per second between frames.
    motion_sigma_mps : radar->camera covariance inflation per second between captures.
    camera_track_bonus : cost bonus for keeping the camera agent's own track id.
    max_class_distance : class scores further apart (total variation) never pair.
    label_margin, label_sustain_s : class label hysteresis (the belief itself: ``fusion.classification``).
    class_cost_weight, max_track_class_distance : class disagreement in track association
        (see ``Tracker._class_cost``).
    confirm_hits : updates a tentative track needs (besides ``confirm_after_s``) to confirm.
    min_quality : tracks whose detection ratio (see ``Tracker._score_quality``) falls
        below this are dropped; quality_min_sensors : only where this many should see it.
    stale_s : a confirmed track this long without detections goes as soon as a younger one takes up its
        object (:func:`services.fusion.duplicates.stale_beside_fresh`); range_lost_s : ``Track.lose_range``.
    confirm_min_support : share of the expected detections a tentative track needs since its start to be
        confirmed (``Tracker.maintain``); off (0): at 0.5 it stopped the daylight demo's radar-outlier ghosts
        (identity switches 9 -> 5) but kept real targets tentative at dusk in rain (detection 0.93 -> 0.71).
    """

    q_m2ps3: float = 4.0
    init_speed_sigma_mps: float = 15.0
    nominal_size_m: float = 0.6
    ray_range_rel_sigma: float = 0.6
    max_speed_mps: float = 20.0
    motion_sigma_mps: float = 10.0
    camera_track_bonus: float = 4.0
    max_class_distance: float = 0.8
    label_margin: float = 0.1
    label_sustain_s: float = 0.4
    class_cost_weight: float = 4.0
    max_track_class_distance: float = 0.9
    confirm_hits: int = 3
    min_quality: float = 0.25
    quality_min_sensors: int = 3
    confirm_min_support: float = 0.0
    stale_s: float = 0.5
    range_lost_s: float = 1.5


@dataclass
class StepResult:
    """What one window did: new track ids and the radar<->camera matches (Table 1)."""

    new_track_ids: list[int] = field(default_factory=list)
    merged_track_ids: list[int] = field(default_factory=list)
    radar_camera: list[RadarCameraMatch] = field(default_factory=list)
    triangulated: int = 0


class Tracker:
    """Owns the tracks and the track id counter."""

    def __init__(self, suite: SensorSuite, settings: FusionSettings, fusion: SensorFusion,
                 params: TrackerParams | None = None, first_track_id: int = 1):
        self.suite = suite
        self.bank = SensorBank(suite)
        self.settings = settings
        self.fusion = fusion
        self.params = params or TrackerParams()
        self.tracks: list[Track] = []
        self.next_id = first_track_id
        self.removed: list[Track] = []  # dropped or merged since the last maintain() call
        self._evidence: dict[str, np.ndarray] = {}  # this window's camera detections, for the ghost test
        self._beliefs: tuple = normalised_scores([])  # the tracks' class beliefs at the start of this window

    # -- association -----------------------------------------------------------------
    def _gate_cameras(self, cam_obs: list[CameraObs], Xp, Pp, t_ref_ns) -> dict[int, list[int]]:
        return gate_cameras(cam_obs, self.tracks, Xp, Pp, t_ref_ns, self.bank, self._class_cost,
                            self.settings.pixel_gate_chi2, self.params.q_m2ps3, self.params.camera_track_bonus)

    def _gate_radars(self, radar_obs: list[RadarObs], Xp, Pp, t_ref_ns) -> dict[int, list[int]]:
        return gate_radars(radar_obs, Xp, Pp, t_ref_ns, self._class_cost, self.settings.track_gate_chi2,
                           self.params.q_m2ps3)

    def _class_cost(self, det_scores: list) -> np.ndarray:
        """(T, D) association cost from class disagreement between each track's belief and
        each detection's scores: ``class_cost_weight`` x total-variation distance, and
        impossible beyond ``max_track_class_distance`` (two near-certain, different
        classes). Where objects cross, this keeps each track on the object of its class."""
        D = class_distance_matrix(self._beliefs, det_scores)
        return np.where(D > self.params.max_track_class_distance, np.inf, self.params.class_cost_weight * D)

    # -- measurement application -------------------------------------------------------
    def _apply(self, tr: Track, cams: list[CameraObs], rads: list[RadarObs], result: StepResult,
               seed: tuple[list[CameraObs], list[RadarObs]] = ([], []), tri=...) -> None:
        """Update ``tr`` with its detections of one window; ``seed`` (already used to start
        the track) only counts for the books and the class decision. ``tri``: this
        track's item of :func:`triangulate_tracks` when the caller batched it (computed here if
        not given).

        Measurements are applied in capture-time order, each after a prediction to its
        own stamp: the rays (where no triangulation was used), then the 3D points. Points
        that share a stamp (the triangulated point and radar dwells) are one
        information-weighted point (:func:`combine_points`), exactly the sequential
        position updates of a linear Kalman filter, in one step."""
        q = self.params.q_m2ps3
        if tri is ...:
            tri = triangulate_tracks([(tr, cams)], 2 * self.settings.ray_gate_m)[0]
        points: dict[int, tuple[list, list]] = {}
        if tri is not None:
            points[tri[0]] = ([tri[1]], [tri[2]])
            result.triangulated += 1
        for r in rads:
            ps, covs = points.setdefault(r.stamp_ns, ([], []))
            ps.append(r.p_enu_m)
            covs.append(r.cov_enu_m2)
        meas: list[tuple] = [] if tri is not None else [(c.stamp_ns, 0, c) for c in cams]
        meas += [(stamp, 1, pc) for stamp, pc in points.items()]
        for stamp, kind, m in sorted(meas, key=lambda m: m[:2]):
            if kind:
                tr.update_point(stamp, *combine_points(*m), q)
            else:
                tr.update_ray(stamp, m.origin_enu_m, m.dir_enu, m.sigma_rad, q, self._box_range_m(m))
        if cams or rads:
            tr.ray_only_window = bool(cams) and tri is None and not rads
        self._bookkeep(tr, [*seed[0], *cams], [*seed[1], *rads], result)

    def _bookkeep(self, tr: Track, cams: list[CameraObs], rads: list[RadarObs], result: StepResult) -> None:
        per_sensor: dict[str, list[np.ndarray]] = {}
        seen = tr.sensors_seen_ns
        for o in [*cams, *rads]:
            seen[o.sensor_id] = max(seen.get(o.sensor_id, 0), o.stamp_ns)
            if o.scores is not None:
                per_sensor.setdefault(o.sensor_id, []).append(o.scores)
        tr.newest_measurement_ns = max([tr.newest_measurement_ns, *(o.stamp_ns for o in cams),
                                        *(o.stamp_ns for o in rads)])
        for c in cams:
            if c.camera_track_id is not None:
                tr.camera_tracks[c.sensor_id] = c.camera_track_id
        scores = {s: (v[0] if len(v) == 1 else np.mean(v, axis=0)) for s, v in per_sensor.items()}
        if scores:
            tr.sensor_scores = scores
            fused = self.fusion.fuse(scores, self.suite.kind_of)
            if fused is not None:
                tr.belief.update(fused, tr.newest_measurement_ns)
        if cams and rads:
            tr.last_pair_obs = (list(cams), list(rads))

    # -- initiation --------------------------------------------------------------------
    def _new_track(self, stamp_ns: int, p, cov) -> Track:
        P = np.zeros((6, 6))
        P[:3, :3] = cov
        P[3:, 3:] = self.params.init_speed_sigma_mps ** 2 * np.eye(3)
        x = np.concatenate([np.asarray(p, float), np.zeros(3)])
        tr = Track(self.next_id, x, P, stamp_ns, stamp_ns, self.new_belief(), last_update_ns=stamp_ns)
        self.next_id += 1
        self.tracks.append(tr)
        return tr

    def _box_range_m(self, c: CameraObs) -> float:
        """Range implied by the box size for a target of ``nominal_size_m``, metres."""
        size_px = max(c.bbox_px[2] - c.bbox_px[0], c.bbox_px[3] - c.bbox_px[1], 2.0)
        return float(np.clip(self.suite.cameras[c.sensor_id].focal_px * self.params.nominal_size_m / size_px,
                             2.0, 2000.0))

    def _ray_prior(self, c: CameraObs) -> tuple[np.ndarray, np.ndarray]:
        r = self._box_range_m(c)
        d = c.dir_enu
        along = (self.params.ray_range_rel_sigma * r) ** 2
        perp = (3 * r * c.sigma_rad) ** 2
        cov = along * np.outer(d, d) + perp * (np.eye(3) - np.outer(d, d))
        return c.origin_enu_m + r * d, cov

    def _initiate(self, cams: list[CameraObs], rads: list[RadarObs], result: StepResult) -> None:
        """Start a tentative track per cluster of detections no track took."""
        clusters, matches, n_tri = cluster_detections(cams, rads, self.suite, self.settings, self.params,
                                                      self._evidence)
        result.radar_camera.extend(matches)
        result.triangulated += n_tri
        for ci, ri, seed in clusters:
            cc = [cams[i] for i in ci]
            rr = [rads[i] for i in ri]
            if seed is not None:  # a triangulated and/or radar point
                p, cov, stamp = seed
                tr = self._new_track(stamp, p, cov)
                tr.mark_ranged(stamp)
                if len({c.rooftop for c in cc}) >= 2 or not cc:
                    self._bookkeep(tr, cc, rr, result)
                else:  # radar seed plus camera(s) of one rooftop: the rays refine it
                    self._apply(tr, cc, [], result, seed=([], rr))
            else:  # one rooftop, no radar: a ray with a range prior
                first = min(cc, key=lambda c: c.stamp_ns)
                p, cov = self._ray_prior(first)
                tr = self._new_track(first.stamp_ns, p, cov)
                tr.range_prior_m = self._box_range_m(first)
                tr.last_ray = (first.origin_enu_m, first.dir_enu)
                tr.last_ray_sigma_rad = first.sigma_rad
                tr.ray_only_window = True
                self._apply(tr, [c for c in cc if c is not first], [], result, seed=([first], []))
            result.new_track_ids.append(tr.track_id)

    # -- the window step ---------------------------------------------------------------
    def step(self, cam_obs: list[CameraObs], radar_obs: list[RadarObs], t_ref_ns: int,
             reporting: set[str] | None = None) -> StepResult:
        """Associate, initiate and update with one window's detections (see module doc).

        ``reporting``: sensors that sent a message in this window (with or without
        detections). A camera's silence where a new triangulated point would be is evidence
        of a ghost (see :func:`pair_camera_rays`), and each track's detection ratio over
        the reporting sensors that should see it is its quality (see :meth:`_score_quality`).
        """
        result = StepResult()
        self._beliefs = normalised_scores([t.belief.signature() for t in self.tracks])
        ev: dict[str, list] = {c: [] for c in (reporting or ()) if c in self.suite.cameras}
        for o in cam_obs:
            ev.setdefault(o.sensor_id, []).append(o.uv_px)
        self._evidence = {c: np.array(v, float).reshape(-1, 2) for c, v in ev.items()}
        q = self.params.q_m2ps3
        if self.tracks:
            preds = [t.predicted(t_ref_ns, q) for t in self.tracks]
            Xp = np.array([x for x, _ in preds])
            Pp = np.array([P for _, P in preds])
        else:
            Xp, Pp = np.zeros((0, 6)), np.zeros((0, 6, 6))
        cam_of = self._gate_cameras(cam_obs, Xp, Pp, t_ref_ns)
        rad_of = self._gate_radars(radar_obs, Xp, Pp, t_ref_ns)
        used_c = {i for v in cam_of.values() for i in v}
        used_r = {i for v in rad_of.values() for i in v}
        tracks = list(self.tracks)
        work = [(tracks[ti], [cam_obs[i] for i in cam_of.get(ti, [])], [radar_obs[i] for i in rad_of.get(ti, [])])
                for ti in sorted(set(cam_of) | set(rad_of))]
        tris = triangulate_tracks([(tr, cams) for tr, cams, _ in work], 2 * self.settings.ray_gate_m)
        for (tr, cams, rads), tri in zip(work, tris):
            self._apply(tr, cams, rads, result, tri=tri)
        self._score_quality(tracks, cam_of, rad_of, cam_obs, radar_obs, reporting or set())
        left_c = [o for i, o in enumerate(cam_obs) if i not in used_c]
        left_r = [o for i, o in enumerate(radar_obs) if i not in used_r]
        if left_c or left_r:
            self._initiate(left_c, left_r, result)
        fed_by = {tr.track_id: {o.sensor_id for o in [*cams, *rads]} for tr, cams, rads in work}
        result.merged_track_ids = self._remove(duplicate_tracks(self.tracks, self.params.q_m2ps3,  # one object twice
                                                                self.settings.track_gate_chi2,
                                                                self.params.max_class_distance))
        result.merged_track_ids += self._drop_camera_orphans(fed_by, reporting or set(), t_ref_ns)
        for tr in self.tracks:  # rays alone for range_lost_s: bearing-only again, so a ranged track can supersede it
            tr.lose_range(t_ref_ns, self.params.range_lost_s)
        result.merged_track_ids += self._drop_superseded_bearings(fed_by, reporting or set())
        result.merged_track_ids += self._remove(stale_beside_fresh(self.tracks, fed_by, t_ref_ns, self.params.stale_s,
                                                                   self.params.max_class_distance))
        return result

    def _score_quality(self, tracks: list[Track], cam_of, rad_of, cam_obs, radar_obs, reporting: set[str]) -> None:
        """Track quality: smoothed share of the reporting sensors that should see a track and
        did detect it. A track that most sensors looking at it never confirm (a ghost living
        off other objects' detections) falls below ``min_quality`` and is dropped by
        :meth:`maintain`. Only applied where at least ``quality_min_sensors`` should see it.
        While tentative, a track also counts its detections against those expected
        (``support_got`` / ``support_expected``, unsmoothed): see ``confirm_min_support``."""
        if not tracks or not reporting:
            return
        X = np.array([t.x[:3] for t in tracks])
        expected = self.bank.sees_matrix(sorted(reporting), X).sum(0)
        for ti, t in enumerate(tracks):
            if expected[ti] < self.params.quality_min_sensors or not t.ranged:
                continue
            got = {cam_obs[i].sensor_id for i in cam_of.get(ti, [])} | {radar_obs[i].sensor_id for i in rad_of.get(ti, [])}
            ratio = min(1.0, len(got) / expected[ti])
            t.quality = 0.7 * t.quality + 0.3 * ratio
            if t.state == TENTATIVE:
                t.support_got += min(len(got), expected[ti])
                t.support_expected += expected[ti]

    def _drop_camera_orphans(self, fed_by: dict[int, set[str]], reporting: set[str], now_ns: int) -> list[int]:
        """Drop a confirmed ranged track that a reporting camera has stopped seeing beside one it
        sees in the same place (see :func:`camera_orphans`)."""
        cams = sorted(s for s in reporting if s in self.suite.cameras)
        if len(self.tracks) < 2 or not cams:
            return []
        return self._remove(camera_orphans(self.tracks, fed_by, cams, self.bank.sees_matrix, now_ns,
                                           self.params.q_m2ps3, self.settings.track_gate_chi2))

    def _drop_superseded_bearings(self, fed_by: dict[int, set[str]], reporting: set[str]) -> list[int]:
        """Drop bearing-only tracks a confirmed ranged track fed this window (``fed_by``) accounts for."""
        cams = {s for s in reporting if s in self.suite.cameras}
        return self._remove(superseded_bearings(self.tracks, fed_by, cams, self.settings.pixel_gate_chi2,
                                                self.params.motion_sigma_mps))

    def _remove(self, gone: set[int]) -> list[int]:
        """Take the tracks at indices ``gone`` out as lost (``maintain`` reports them)."""
        dropped = [self.tracks[i] for i in sorted(gone)]
        for t in dropped:
            t.state = LOST
        self.removed.extend(dropped)
        self.tracks = [t for i, t in enumerate(self.tracks) if i not in gone]
        return [t.track_id for t in dropped]

    # -- lifecycle ---------------------------------------------------------------------
    def maintain(self, now_ns: int, periods_ns: dict[str, float] | None = None) -> tuple[list[Track], list[Track]]:
        """Confirm and drop tracks at capture time ``now_ns``.

        A confirmed track is lost after ``lose_after_s`` without an update, a tentative one
        after half of that; both at least a few revisits of the fastest sensor that has seen
        it (``periods_ns``: each sensor's measured frame period), so a 1 Hz radar's tracks
        are not dropped between two dwells.

        A tentative track is confirmed after ``confirm_after_s`` and ``confirm_hits`` updates,
        and only if, where enough sensors should see it, at least ``confirm_min_support`` of
        their reports since its start detected it: a track fed by one sensor's outliers,
        which the others looking at that place never corroborate, stays tentative (and
        raises no alert) until the quality rule drops it.

        Returns (newly confirmed tracks, tracks removed since the last call: lost or merged).
        """
        s = self.settings
        periods_ns = periods_ns or {}
        confirmed, keep = [], []
        for t in self.tracks:
            quiet_s = (now_ns - t.last_update_ns) * 1e-9
            revisit_s = min((periods_ns[x] for x in t.sensors_seen_ns if x in periods_ns), default=0.0) * 1e-9
            supported = t.support_got >= self.params.confirm_min_support * t.support_expected
            if (t.state == TENTATIVE and t.hits >= self.params.confirm_hits and supported
                    and (t.last_update_ns - t.first_ns) * 1e-9 >= s.confirm_after_s):
                t.state = CONFIRMED
                confirmed.append(t)
            if (t.state == TENTATIVE and quiet_s > max(0.5 * s.lose_after_s, 2.5 * revisit_s)) or (
                    t.state == CONFIRMED and quiet_s > max(s.lose_after_s, 3.5 * revisit_s)) or (
                    t.quality < self.params.min_quality):
                t.state = LOST
                self.removed.append(t)
            else:
                keep.append(t)
        self.tracks = keep
        removed, self.removed = self.removed, []
        return confirmed, removed

    def new_belief(self) -> ClassBelief:  # state hand-off (city shards): services.city.handover
        return ClassBelief(self.settings.classification, self.params.label_margin, self.params.label_sustain_s,
                           self.settings.alerts.min_confidence)

    def id_in_use(self, track_id: int) -> bool:
        return any(t.track_id == track_id for t in self.tracks)

    def drop(self, tr: Track) -> None:
        """Take ``tr`` out as a copy of another track (reported lost by :meth:`maintain`)."""
        self._remove({self.tracks.index(tr)})

    def adopt(self, tr: Track) -> None:
        """Take a handed-over track under its global id (unused here: each shard counts ids in its own range)."""
        if self.id_in_use(tr.track_id):
            raise ValueError(f"track {tr.track_id} is already here")
        self.tracks.append(tr)
