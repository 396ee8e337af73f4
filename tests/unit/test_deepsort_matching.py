"""Association in indices: Hungarian matching, the cascade, IoU and cosine costs."""

import numpy as np
import pytest

from services.camera.deepsort import Detection, KalmanFilter, NearestNeighborDistanceMetric
from services.camera.deepsort.iou_matching import iou
from services.camera.deepsort.linear_assignment import matching_cascade, min_cost_matching
from services.camera.deepsort.nn_matching import cosine_distance


class _T:
    def __init__(self, last_update_s):
        self.last_update_s = last_update_s


def _table_metric(table):
    table = np.asarray(table, float)

    def metric(tracks, dets, ti, di):
        return table[np.ix_(ti, di)]
    return metric


def test_min_cost_matching_returns_indices_and_respects_the_gate():
    metric = _table_metric([[0.1, 0.9, 0.8], [0.7, 0.2, 0.9], [0.95, 0.99, 0.97]])
    m, ut, ud = min_cost_matching(metric, 0.5, [None] * 3, [None] * 3)
    assert sorted(m) == [(0, 0), (1, 1)]
    assert ut == [2] and ud == [2]
    m, ut, ud = min_cost_matching(metric, 0.5, [None] * 3, [None] * 3, [1, 2], [0, 1])
    assert m == [(1, 1)] and ut == [2] and ud == [0]


def test_cascade_gives_the_recently_updated_track_priority():
    # track 0 missing for a while (last update 1.0 s), track 1 updated at 2.0 s;
    # track 0 is slightly cheaper for the single detection but must not win it
    tracks = [_T(1.0), _T(2.0)]
    metric = _table_metric([[0.10], [0.15]])
    m, ut, ud = matching_cascade(metric, 0.5, tracks, [None])
    assert m == [(1, 0)] and ut == [0] and ud == []
    m, _, _ = min_cost_matching(metric, 0.5, tracks, [None])
    assert m == [(0, 0)]  # without the cascade the global optimum takes track 0


def test_iou_values():
    b = np.array([0.0, 0.0, 10.0, 10.0])
    c = np.array([[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30]], float)
    np.testing.assert_allclose(iou(b, c), [1.0, 50 / 150, 0.0])


def test_cosine_gallery_nearest_sample_budget_and_forgetting():
    metric = NearestNeighborDistanceMetric(0.3, budget=2)
    e = np.eye(4, dtype=np.float32)
    metric.partial_fit([e[0], e[1], e[2]], [7, 7, 7], [7, 8])
    assert len(metric.samples[7]) == 2  # the oldest (e0) left the gallery
    d = metric.distance(np.stack([e[0], e[2]]), [7, 8])
    assert d[0, 0] == pytest.approx(1.0) and d[0, 1] == pytest.approx(0.0)
    assert np.all(d[1] == pytest.approx(1.3))  # no samples for track 8: threshold + 1
    metric.partial_fit([], [], [8])
    assert 7 not in metric.samples
    np.testing.assert_allclose(cosine_distance([[1, 0]], [[1, 0], [0, 2], [-3, 0]]), [[0, 1, 2]], atol=1e-6)


def test_detection_box_conversions_round_trip():
    d = Detection([10.0, 20.0, 40.0, 35.0], 0.9, [0.2, 0.7, 0.1])
    xyah = d.to_xyah()
    np.testing.assert_allclose(xyah, [25.0, 27.5, 2.0, 15.0])
    from services.camera.deepsort.detection import xyah_to_tlbr
    np.testing.assert_allclose(xyah_to_tlbr(xyah), d.tlbr_px)
    assert KalmanFilter().initiate(xyah)[0].shape == (8,)
