"""The fusion step's batched maths equals the per-sensor, per-track forms it replaces.

The tracker asks many small questions per window (project every track into every camera,
which sensors see each track, triangulate each track, one Hungarian per sensor frame);
the batched helpers must give the answers the one-at-a-time models give.
"""

from __future__ import annotations

import numpy as np
import pytest

from common.config import load_site, validate_site
from common.triangulation import triangulate_rays
from services.fusion import kalman
from services.fusion.assignment import gated_assignment, gated_assignment_blocks
from services.fusion.batch_triangulation import triangulate_ray_groups
from services.fusion.data_association import image_pairs
from services.fusion.initiation import combine_points
from services.fusion.observations import CameraObs, RadarObs, SensorSuite
from services.fusion.sensor_bank import SensorBank
from tests.benchmarks.fusion import ring_site
from tests.conftest import SITES


def ring_suite(distorted: bool) -> SensorSuite:
    cfg = ring_site(6)
    if distorted:
        cfg["cameras"][2]["distortion"] = [-0.2, 0.05, 0.001, -0.002]
    return SensorSuite(validate_site(cfg))


@pytest.fixture(scope="module", params=[False, True], ids=["pinhole", "one-distorted"])
def suite(request):
    return ring_suite(request.param)


def points(rng, n=60):
    """Points all around the ring: in view, out of view, behind cameras, out of radar range."""
    return rng.uniform([-400.0, -400.0, -30.0], [400.0, 400.0, 300.0], size=(n, 3))


# -- sensor bank ---------------------------------------------------------------------------
def test_bank_projection_and_view_equal_each_camera_model(suite):
    bank = SensorBank(suite)
    P = points(np.random.default_rng(1))
    rows = np.arange(len(bank.camera_ids))
    uv, front = bank.project(rows, np.broadcast_to(P, (len(rows),) + P.shape))
    inside = bank.in_view(rows, np.broadcast_to(P, (len(rows),) + P.shape), margin_px=10.0)
    for r, cam_id in enumerate(bank.camera_ids):
        cam = suite.cameras[cam_id]
        uv1, front1 = cam.project(P)
        assert np.array_equal(front1, front[r])
        assert np.allclose(uv1[front1], uv[r][front1], rtol=0, atol=1e-8)
        assert np.isnan(uv[r][~front1]).all()
        assert np.array_equal(cam.in_view(P, margin_px=10.0), inside[r])
    assert front.any() and (~front).any() and inside.any()


def test_bank_jacobian_equals_the_camera_model_jacobian(suite):
    bank = SensorBank(suite)
    P = points(np.random.default_rng(2), 30)
    rows = np.array([0, 2, 2, 5])  # repeats, and the distorted camera (row 2) when there is one
    uv, front = bank.project(rows, np.broadcast_to(P, (4,) + P.shape))
    J = bank.projection_jacobians(rows, np.broadcast_to(P, (4,) + P.shape))
    for f, r in enumerate(rows):
        cam = suite.cameras[bank.camera_ids[r]]
        for k in np.flatnonzero(front[f]):
            expect = cam.projection_jacobian(P[k])
            assert np.allclose(J[f, k], expect, rtol=1e-9, atol=1e-9 * np.abs(expect).max())
    # the derivative is the derivative: a small step moves the pixel by J @ step
    k = int(np.flatnonzero(front[0])[0])
    step = np.array([0.01, -0.02, 0.015])
    uv2, _ = bank.project(rows[:1], (P[k] + step)[None, None])
    assert np.allclose(uv2[0, 0] - uv[0, k], J[0, k] @ step, atol=1e-4)


def test_bank_sees_matrix_equals_the_suite_per_sensor():
    for suite in (ring_suite(True), SensorSuite(load_site(SITES / "demo.toml"))):
        bank = SensorBank(suite)
        P = points(np.random.default_rng(3), 200) * 0.5
        ids = [*suite.sensor_ids, "not-a-sensor"]
        M = bank.sees_matrix(ids, P)
        for k, s in enumerate(ids[:-1]):
            assert np.array_equal(M[k], suite.sees_many(s, P)), s
        assert not M[-1].any()
        assert M.any() and not M.all()
        assert bank.sees_matrix(ids, np.zeros((0, 3))).shape == (len(ids), 0)


# -- batched triangulation -------------------------------------------------------------------
def test_ray_groups_triangulate_as_each_group_alone():
    rng = np.random.default_rng(4)
    G, N = 9, 12
    O, D = np.zeros((G, N, 3)), rng.normal(size=(G, N, 3))  # padding directions are garbage
    sig, mask = np.ones((G, N)), np.zeros((G, N), bool)
    for g in range(G):
        n = int(rng.integers(2, N + 1))
        target = rng.uniform([-50, -50, 40], [50, 50, 90])
        o = np.column_stack([rng.uniform(-200, 200, (n, 2)), np.full(n, 30.0)])
        d = target - o + rng.normal(0, 0.2, (n, 3))
        if g == 0:  # parallel rays: no intersection
            d[:] = d[0]
            o = o[0] + np.outer(np.arange(n), d[0]) * 0.01
        if g == 1:  # one camera looking away: the point lies behind it
            d[0] = -d[0]
        O[g, :n], D[g, :n], sig[g, :n], mask[g, :n] = o, d, rng.uniform(5e-4, 2e-3, n), True
    res = triangulate_ray_groups(O, D, sig, mask)
    for g in range(G):
        n = int(mask[g].sum())
        one = triangulate_rays(O[g, :n], D[g, :n], sig[g, :n])
        assert one.valid == res.valid[g]
        if np.isfinite(one.miss_m):
            assert np.allclose(one.p_enu_m, res.p_enu_m[g], rtol=1e-9, atol=1e-9)
            assert np.allclose(one.cov_enu_m2, res.cov_enu_m2[g], rtol=1e-7, atol=1e-12)
            assert res.miss_m[g] == pytest.approx(one.miss_m, rel=1e-9, abs=1e-12)
    assert not res.valid[0] and not res.valid[1] and res.valid[2:].all()
    with pytest.raises(ValueError):
        triangulate_ray_groups(O[:1], D[:1], sig[:1], np.eye(1, N, dtype=bool))


# -- assignment per block ------------------------------------------------------------------------
def test_blockwise_assignment_equals_one_assignment_per_block():
    rng = np.random.default_rng(5)
    solved_somewhere = False
    for _ in range(2000):
        R = int(rng.integers(0, 6))
        sizes = rng.integers(0, 5, size=int(rng.integers(1, 5)))
        cost = rng.uniform(-3, 10, size=(R, int(sizes.sum())))
        cost[rng.uniform(size=cost.shape) < rng.uniform()] = np.inf
        if cost.size and rng.uniform() < 0.1:
            cost.flat[0] = np.nan
        gate = float(rng.choice([np.inf, 5.0]))
        expect, lo = [], 0
        for s in sizes:
            m, _, _ = gated_assignment(cost[:, lo:lo + s], gate) if R and s else ([], [], [])
            expect += [(r, lo + j) for r, j in m]
            solved_somewhere |= len(m) > 1
            lo += s
        assert gated_assignment_blocks(cost, gate, sizes) == expect
    assert solved_somewhere
    with pytest.raises(ValueError):
        gated_assignment_blocks(np.zeros((2, 3)), 1.0, [1, 1])


def test_assignment_without_competition_takes_every_candidate():
    cost = np.full((4, 5), np.inf)
    cost[0, 3], cost[2, 1], cost[3, 0] = 5.0, -2.0, 1e6  # disjoint rows and columns
    m, ur, uc = gated_assignment(cost, np.inf)
    assert m == [(0, 3), (2, 1), (3, 0)] and ur == [1] and uc == [2, 4]
    cost[2, 3] = 0.0  # now rows 0 and 2 compete for column 3: the cheaper total wins
    m, _, _ = gated_assignment(cost, np.inf)
    assert m == [(0, 3), (2, 1), (3, 0)]


# -- Kalman helpers ----------------------------------------------------------------------------
def test_position_update_and_mahalanobis_equal_the_general_forms():
    rng = np.random.default_rng(6)
    for _ in range(50):
        A, B = rng.normal(size=(6, 6)), rng.normal(size=(3, 3))
        P, R = A @ A.T + np.eye(6), B @ B.T + 0.1 * np.eye(3)
        x, z = rng.normal(size=6), rng.normal(size=3)
        x1, P1 = kalman.update(x, P, z, kalman.H_POS, R)
        x2, P2 = kalman.update_position(x, P, z, R)
        assert np.allclose(x1, x2, atol=1e-10) and np.allclose(P1, P2, atol=1e-10)
        r = rng.normal(size=(4, 3))
        S = np.broadcast_to(R + P[:3, :3], (4, 3, 3))
        assert np.allclose(kalman.mahalanobis2_3d(r, S), np.einsum("ni,ni->n", r, np.linalg.solve(S, r[..., None])[..., 0]))
    assert not np.isfinite(kalman.mahalanobis2_3d(np.ones(3), np.zeros((3, 3))))


def test_one_combined_point_update_equals_sequential_point_updates():
    """The tracker fuses points sharing a stamp (triangulation + radars) in one update."""
    rng = np.random.default_rng(7)
    A = rng.normal(size=(6, 6))
    x, P = rng.normal(size=6), A @ A.T + np.eye(6)
    zs = rng.normal(size=(3, 3))
    Rs = [B @ B.T + 0.05 * np.eye(3) for B in rng.normal(size=(3, 3, 3))]
    xs, Ps = x, P
    for z, R in zip(zs, Rs):
        xs, Ps = kalman.update_position(xs, Ps, z, R)
    xc, Pc = kalman.update_position(x, P, *combine_points(list(zs), Rs))
    assert np.allclose(xs, xc, atol=1e-9) and np.allclose(Ps, Pc, atol=1e-9)


# -- image pairs -------------------------------------------------------------------------------
def test_image_pairs_prefer_the_cameras_own_rooftop_radar():
    suite = SensorSuite(load_site(SITES / "demo.toml"))
    bank = SensorBank(suite)
    p = np.array([100.0, 70.0, 60.0])
    cams = []
    for cam_id, cam in suite.cameras.items():
        uv, front = cam.project(p[None])
        if front[0]:
            o, d = cam.pixel_to_ray(uv)
            cams.append(CameraObs(cam_id, suite.rooftop_of[cam_id], 0, uv[0], 1.0, o, d[0], 1e-3, None, 0.9,
                                  np.zeros(4)))
    radars = list(suite.radars)

    def radar(rid, offset, var):
        return RadarObs(rid, suite.rooftop_of[rid], 0, p + offset, var * np.eye(3), 0.0, 0.0, 0.0, 0.0, None, 20.0)

    rads = [radar(radars[0], np.array([1.0, 0, 0]), 4.0), radar(radars[1], np.array([0, 2.0, 0]), 1.0)]
    out = image_pairs(cams, rads, bank)
    assert set(out) == {c.sensor_id for c in cams}
    for c in cams:
        uv_det, uv_proj, rid = out[c.sensor_id]
        same = [r for r in rads if r.rooftop == c.rooftop]
        r = same[0] if same else rads[1]  # else the most precise one
        assert rid == r.sensor_id
        assert np.allclose(uv_proj, suite.cameras[c.sensor_id].project(r.p_enu_m[None])[0][0])
        assert np.allclose(uv_det, c.uv_px)
    assert image_pairs(cams, [], bank) == {} and image_pairs([], rads, bank) == {}
