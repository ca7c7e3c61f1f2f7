import math

import numpy as np
import pytest
from conftest import cast, room_segments

from vecloc.geometry import compose, relative, wrap_angle
from vecloc.localizer import Localizer, Status, predict, process_scan
from vecloc.params import LocalizerParams, MotionParams
from vecloc.scan import Scan
from vecloc.vmap import VectorMap

ANGLES = np.linspace(-np.pi / 2, np.pi / 2, 361)


def _drive(segs, poses, *, noise=0.01, odom_noise=0.0, seed=0, map_segs=None):
    """Scans along true ``poses`` with odometry whose increments carry relative noise."""
    rng = np.random.default_rng(seed)
    scans = []
    odom = tuple(poses[0])
    for i, p in enumerate(poses):
        if i:
            d = relative(poses[i - 1], p)
            d = (
                d[0] * (1 + rng.normal(0, odom_noise)),
                d[1],
                d[2] + rng.normal(0, odom_noise) * (abs(d[0]) + abs(d[2])),
            )
            odom = compose(odom, d)
        r = cast(p, ANGLES, segs) + rng.normal(0, noise, ANGLES.size)
        scans.append(Scan(0.02664 * i, ANGLES, r, odom_pose=odom))
    return scans


def _line(p0, p1, n):
    th = math.atan2(p1[1] - p0[1], p1[0] - p0[0])
    return [(p0[0] + (p1[0] - p0[0]) * u, p0[1] + (p1[1] - p0[1]) * u, th) for u in np.linspace(0, 1, n)]


def _run(vm, scans, init, params=None, init_cov=None):
    loc = Localizer(vm, params or LocalizerParams(), init_pose=init, init_cov=init_cov)
    return [loc.step(s) for s in scans]


def test_known_pose_in_same_pose_out_in_a_room():
    segs = room_segments(10, 6)
    poses = _line((2, 2), (7, 4), 200)
    scans = _drive(segs, poses, noise=0.0)
    res = _run(VectorMap.from_segments(segs), scans, poses[0])
    err = [math.hypot(r.pose[0] - p[0], r.pose[1] - p[1]) for r, p in zip(res, poses)]
    # exact but for the corner points a vector absorbs (within the point-to-line threshold)
    assert max(err) < 1e-3 and np.median(err) < 2e-4
    assert sum(r.status is Status.OK for r in res) > 0.9 * len(res)
    assert all(r.status in (Status.OK, Status.SINGULAR) for r in res)


def test_odometry_error_is_corrected_and_more_noise_gives_more_error():
    segs = room_segments(10, 6)
    poses = _line((2, 2), (8, 4.5), 300)
    vm = VectorMap.from_segments(segs)
    mean_err = {}
    for noise in (0.002, 0.03):
        scans = _drive(segs, poses, noise=noise, odom_noise=0.1, seed=3)
        res = _run(vm, scans, (2.05, 1.95, poses[0][2] + 0.02))
        e = np.array([math.hypot(r.pose[0] - p[0], r.pose[1] - p[1]) for r, p in zip(res, poses)])
        odo = np.array([math.hypot(s.odom_pose[0] - p[0], s.odom_pose[1] - p[1]) for s, p in zip(scans, poses)])
        mean_err[noise] = e[50:].mean()
        assert e[50:].max() < 0.05 and odo[-1] > 5 * e[-1]
    assert mean_err[0.002] < mean_err[0.03]


def test_plain_corridor_corrects_across_and_in_heading_but_not_along():
    # a 200 m corridor, 2 m wide: from the middle the ends are out of range
    segs = np.array([[-100, 0, 100, 0], [100, 2, -100, 2]], float)
    vm = VectorMap.from_segments(segs)
    poses = _line((0, 1), (6, 1), 300)
    scans = _drive(segs, poses, noise=0.01, seed=1)
    init = (0.3, 1.06, 0.01)  # off along (0.3 m), across (6 cm) and in heading
    res = _run(vm, scans, init, init_cov=np.diag([0.3**2, 0.1**2, 0.02**2]))
    last = res[-1]
    assert all(r.status is Status.SINGULAR for r in res)
    assert abs(last.pose[1] - 1.0) < 0.01  # across: recovered
    assert abs(wrap_angle(last.pose[2])) < 0.003  # heading: recovered
    assert last.pose[0] - poses[-1][0] == pytest.approx(0.3, abs=0.02)  # along: the odometry's
    sx, sy = math.sqrt(last.cov[0, 0]), math.sqrt(last.cov[1, 1])
    # the along-corridor uncertainty grows with the distance driven; across it stays small
    assert sx > math.sqrt(res[0].cov[0, 0]) >= 0.3
    assert sy < 0.03  # the floor: estimation.model_sigma_xy_m
    assert res[-1].estimate.observable.shape == (2, 3)


def test_corridor_with_a_door_is_fully_observed():
    segs = np.array(
        [[-100, 0, 3, 0], [3, 0, 3, -0.3], [3, -0.3, 4, -0.3], [4, -0.3, 4, 0], [4, 0, 100, 0], [100, 2, -100, 2]],
        float,
    )
    vm = VectorMap.from_segments(segs)
    poses = _line((0, 1), (3, 1), 150)
    scans = _drive(segs, poses, noise=0.01, seed=2)
    # 0.2 m along the corridor off, and the prediction knows it is that uncertain there
    res = _run(vm, scans, (0.2, 1.0, 0.0), init_cov=np.diag([0.2**2, 0.02**2, 0.01**2]))
    assert res[-1].status is Status.OK
    assert abs(res[-1].pose[0] - poses[-1][0]) < 0.02
    assert math.sqrt(res[-1].cov[0, 0]) < 0.05


def test_bad_scans_keep_the_prediction():
    segs = room_segments(10, 6)
    vm = VectorMap.from_segments(segs)
    loc = Localizer(vm, init_pose=(3, 3, 0))
    bad = [
        Scan(0.0, ANGLES, np.full(361, np.nan), odom_pose=(0, 0, 0)),
        Scan(0.1, ANGLES, np.zeros(361), odom_pose=(0.01, 0, 0)),
        Scan(0.2, ANGLES, np.full(361, np.inf), odom_pose=(0.02, 0, 0)),
        Scan(0.3, ANGLES[:1], np.ones(1), odom_pose=(0.03, 0, 0)),
        Scan(0.4, np.zeros(0), np.zeros(0), odom_pose=(0.04, 0, 0)),
        Scan(0.5, ANGLES, np.random.default_rng(0).uniform(0, 8, 361), odom_pose=(0.05, 0, 0)),
    ]
    for s in bad:
        r = loc.step(s)
        assert r.status in (Status.TOO_FEW_MATCHES, Status.REJECTED)
        np.testing.assert_allclose(r.pose, r.predicted_pose)
    assert loc.pose[0] == pytest.approx(3.05)


def test_prediction_grows_covariance_with_distance_and_turn():
    p = MotionParams()
    cov0 = np.zeros((3, 3))
    _, c1 = predict((0, 0, 0), cov0, (0.1, 0, 0), p)
    _, c2 = predict((0, 0, 0), cov0, (0.2, 0, 0), p)
    _, c3 = predict((0, 0, 0), cov0, (0.0, 0, 0.5), p)
    assert c2[0, 0] > c1[0, 0] > 0 and c2[2, 2] > c1[2, 2] > 0
    assert c3[2, 2] == pytest.approx((p.rot_per_rot * 0.5) ** 2)
    assert np.all(np.linalg.eigvalsh(c2) >= 0)


def test_process_scan_is_pure():
    segs = room_segments(10, 6)
    vm = VectorMap.from_segments(segs)
    s = _drive(segs, [(3, 3, 0.2)], noise=0.01)[0]
    a = process_scan(s, vm, LocalizerParams(), (3.02, 2.99, 0.21), np.eye(3) * 1e-3)
    b = process_scan(s, vm, LocalizerParams(), (3.02, 2.99, 0.21), np.eye(3) * 1e-3)
    np.testing.assert_array_equal(a.pose, b.pose)
    assert a.n_matches == 3 and a.n_scan_vectors == 3
    assert set(a.timings_s) == {"extract", "match", "estimate", "total"}


def test_scans_without_odometry_are_predicted_at_constant_velocity():
    # a bare scanner driving at 0.3 m/s through a room: no odometry at all
    segs = room_segments(10, 6)
    vm = VectorMap.from_segments(segs)
    poses = _line((2, 3), (6, 3), 500)  # 4 m in 500 scans of 26.64 ms: 0.3 m/s
    rng = np.random.default_rng(4)
    scans = [
        Scan(0.02664 * i, ANGLES, cast(p, ANGLES, segs) + rng.normal(0, 0.01, ANGLES.size)) for i, p in enumerate(poses)
    ]
    res = _run(vm, scans, poses[0])
    err = np.array([math.hypot(r.pose[0] - p[0], r.pose[1] - p[1]) for r, p in zip(res, poses)])
    # it starts as if standing still, picks up the speed within a second, then follows
    assert err.max() < 0.15 and err[40:].max() < 0.02
    # the prediction moves with the robot (not standing still): it is within centimetres of the truth
    pred = np.array([math.hypot(r.predicted_pose[0] - p[0], r.predicted_pose[1] - p[1]) for r, p in zip(res, poses)])
    assert np.median(pred[10:]) < 0.003
    # and its uncertainty grows with the time between scans
    assert res[5].predicted_cov[0, 0] > res[5].cov[0, 0]


def test_the_kalman_update_matches_the_textbook_one_with_numpys_pseudo_inverse():
    """:func:`_fuse` (closed-form small inverses) against the plain numpy formulas, with rank-1, 2
    and 3 observations, ill-conditioned and singular covariances."""
    from vecloc.localizer import _fuse

    def reference(pose_pred, cov_pred, est_pose, est_cov, obs):
        xi = est_pose - pose_pred
        xi[2] = math.atan2(math.sin(xi[2]), math.cos(xi[2]))
        y, r = obs @ xi, obs @ est_cov @ obs.T
        s_inv = np.linalg.pinv(obs @ cov_pred @ obs.T + r)
        k = cov_pred @ obs.T @ s_inv
        pose = pose_pred + k @ y
        pose[2] = math.atan2(math.sin(pose[2]), math.cos(pose[2]))
        ikl = np.eye(3) - k @ obs
        cov = ikl @ cov_pred @ ikl.T + k @ r @ k.T
        return pose, 0.5 * (cov + cov.T), math.sqrt(max(float(y @ s_inv @ y), 0.0))

    rng = np.random.default_rng(5)
    for it in range(600):
        a, b = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
        cov_pred = a @ a.T * 10 ** rng.uniform(-7, 0)
        est_cov = b @ b.T * 10 ** rng.uniform(-7, 0)
        if it % 5 == 0:  # singular: nothing known about one direction
            cov_pred[2, :] = cov_pred[:, 2] = 0.0
            est_cov[2, :] = est_cov[:, 2] = 0.0
        k = int(rng.integers(1, 4))
        obs = np.eye(3)[:k].copy() if it % 2 else np.linalg.qr(rng.normal(size=(3, 3)))[0][:k].copy()
        pose_pred = rng.normal(size=3)
        est_pose = pose_pred + 0.1 * rng.normal(size=3)
        want = reference(pose_pred.copy(), cov_pred, est_pose, est_cov, obs)
        got = _fuse(pose_pred.copy(), cov_pred, est_pose, est_cov, obs)
        np.testing.assert_allclose(got[0], want[0], rtol=0, atol=1e-9)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-6, atol=1e-6 * np.abs(want[1]).max() + 1e-300)
        assert got[2] == pytest.approx(want[2], rel=1e-6, abs=1e-9)


def test_the_major_axis_is_numpys_largest_eigenvector():
    from vecloc.localizer import _major_axis, _max_var_xy

    rng = np.random.default_rng(11)
    for _ in range(500):
        a = rng.normal(size=(3, 3))
        cov = a @ a.T * 10 ** rng.uniform(-6, 2)
        lam, vec = np.linalg.eigh(cov[:2, :2])
        u = _major_axis(cov)
        assert abs(abs(float(u @ vec[:, 1])) - 1.0) < 1e-9 or lam[1] - lam[0] < 1e-9 * lam[1]
        assert _max_var_xy(cov) == pytest.approx(lam[1], rel=1e-9, abs=1e-300)


def test_pillars_drawn_as_polygons_are_matched_by_their_points_not_by_chords_across_their_pieces():
    # two round pillars drawn as 24-gons (7.9 cm pieces), nothing else in range: the scan's vectors are
    # chords across several pieces, each pointing another way than the piece it pairs with
    import dataclasses

    a = -np.linspace(0.0, 2.0 * math.pi, 25)  # clockwise: the free space outside on the left
    seg = np.vstack(
        [np.column_stack([cx + 0.3 * np.cos(a[:-1]), cy + 0.3 * np.sin(a[:-1]), cx + 0.3 * np.cos(a[1:]),
                          cy + 0.3 * np.sin(a[1:])]) for cx, cy in ((1.5, 0.6), (2.0, -0.7))]
    )  # fmt: skip
    vm = VectorMap.from_segments(seg)
    angles = np.linspace(-math.pi / 2, math.pi / 2, 361)
    vectors_only = LocalizerParams()
    vectors_only = dataclasses.replace(
        vectors_only, estimation=dataclasses.replace(vectors_only.estimation, point_fallback_pairs=0)
    )
    rng = np.random.default_rng(0)
    err = {"default": [], "vectors": []}
    from_points = 0
    for _ in range(20):
        truth = np.array([0.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)])
        scan = Scan(0.0, angles, cast(tuple(truth), angles, seg) + rng.normal(0.0, 0.01, angles.size))
        pred = truth + np.array([0.02, -0.02, math.radians(1.0)])
        cov = np.diag([0.03**2, 0.03**2, math.radians(1.5) ** 2])
        for name, p in (("default", LocalizerParams()), ("vectors", vectors_only)):
            res = process_scan(scan, vm, p, pred, cov)
            assert res.status is Status.OK
            err[name].append(abs(math.degrees(wrap_angle(res.pose[2] - truth[2]))))
            from_points += name == "default" and res.from_points
    assert from_points >= 16
    assert np.mean(err["default"]) < 0.25 and np.mean(err["default"]) < 0.5 * np.mean(err["vectors"])


def test_the_covariance_floor_is_the_same_whatever_the_map_axes():
    from vecloc.localizer import _floor_cov

    floor = np.diag([0.02**2, 0.02**2, math.radians(0.34) ** 2])
    rng = np.random.default_rng(3)
    for _ in range(50):
        # a covariance long along a corridor (3-6 cm) and short across it (5-15 mm), any direction
        along, across = rng.uniform(0.03, 0.06), rng.uniform(0.005, 0.015)
        a = rng.uniform(-math.pi, math.pi)
        rot = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])
        base = np.diag([along**2, across**2, math.radians(rng.uniform(0.1, 1.0)) ** 2])
        base[0, 2] = base[2, 0] = 0.3 * along * math.sqrt(base[2, 2])
        out = _floor_cov(rot @ base @ rot.T, floor)
        # the floor rotates with the covariance: the corridor's length is kept, its width raised to 2 cm
        assert np.allclose(out, rot @ _floor_cov(base, floor) @ rot.T, rtol=1e-9, atol=1e-15)
        u = rot[:2, 0]
        assert u @ out[:2, :2] @ u == pytest.approx(along**2, rel=1e-9)
        assert np.linalg.eigvalsh(out[:2, :2]).min() == pytest.approx(0.02**2, rel=1e-9)
        assert np.all(np.linalg.eigvalsh(out) > 0)
    # a covariance above the floor everywhere is left as it is
    big = np.diag([0.05**2, 0.03**2, math.radians(1.0) ** 2])
    assert np.allclose(_floor_cov(big, floor), big)
