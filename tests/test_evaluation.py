"""The metrics of vecloc.evaluation on synthetic trajectories whose answers are known."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vecloc.evaluation import (
    EvaluationError,
    absolute_errors,
    align_first_pose,
    align_se2,
    associate,
    bad_windows,
    evaluate,
    json_clean,
    merge_windows,
    relation_errors,
    relative_poses,
    transform_covariances,
    transform_poses,
)
from vecloc.geometry import compose, relative


def _path(n=200, seed=0):
    """A wandering trajectory (N, 3) at 10 Hz: times, poses."""
    rng = np.random.default_rng(seed)
    t = 100.0 + 0.1 * np.arange(n)
    pose = (1.0, -2.0, 0.3)
    out = [pose]
    for _ in range(n - 1):
        pose = compose(pose, (0.05 + 0.02 * rng.random(), 0.005 * rng.standard_normal(), 0.05 * rng.standard_normal()))
        out.append(pose)
    return t, np.array(out)


def _relations(t, poses, pairs):
    i, j = np.array(pairs).T
    return t[i], t[j], relative_poses(poses[i], poses[j])


def test_relative_poses_agrees_with_geometry_relative():
    _, p = _path(20)
    got = relative_poses(p[:-1], p[1:])
    want = np.array([relative(a, b) for a, b in itertools.pairwise(p)])
    np.testing.assert_allclose(got, want, atol=1e-12)


def test_relation_errors_are_zero_for_the_true_trajectory():
    t, p = _path()
    pairs = [(k, k + 3) for k in range(0, 190, 5)] + [(0, 199), (10, 150)]
    r = relation_errors(t, p, *_relations(t, p, pairs))
    assert r.n_used == len(pairs) and r.n_skipped == 0
    np.testing.assert_allclose(r.trans_error_m, 0.0, atol=1e-12)
    np.testing.assert_allclose(r.rot_error_deg, 0.0, atol=1e-10)
    s = r.summary()
    assert s["trans_error_m"]["mean"] == pytest.approx(0.0, abs=1e-12)
    assert s["rot_error_sq_deg2"]["mean"] == pytest.approx(0.0, abs=1e-18)


def test_a_known_offset_in_one_relation_gives_exactly_that_error():
    t, p = _path()
    pairs = [(k, k + 4) for k in range(0, 180, 6)]
    t1, t2, delta = _relations(t, p, pairs)
    eps = (0.03, -0.04, math.radians(2.0))  # |eps_xy| = 0.05 m, 2 deg
    k = 7
    delta = delta.copy()
    delta[k] = compose(delta[k], eps)  # true = est (+) eps
    r = relation_errors(t, p, t1, t2, delta)
    assert r.trans_error_m[k] == pytest.approx(0.05, abs=1e-12)
    assert r.rot_error_deg[k] == pytest.approx(2.0, abs=1e-9)
    np.testing.assert_allclose(np.delete(r.trans_error_m, k), 0.0, atol=1e-12)
    np.testing.assert_allclose(r.errors[k], eps, atol=1e-12)
    m = len(pairs)
    s = r.summary()
    assert s["trans_error_m"]["mean"] == pytest.approx(0.05 / m)
    assert s["trans_error_m"]["std"] == pytest.approx(np.std([0.05] + [0.0] * (m - 1)))
    assert s["trans_error_sq_m2"]["mean"] == pytest.approx(0.05**2 / m)
    assert s["rot_error_deg"]["mean"] == pytest.approx(2.0 / m)
    assert s["rot_error_sq_deg2"]["mean"] == pytest.approx(4.0 / m)


def test_translational_error_is_the_plain_distance_of_the_relative_translations():
    # |e_xy| of delta_est^-1 (+) delta_true does not depend on the rotation of delta_est
    t, p = _path(60, seed=3)
    t1, t2, delta = _relations(t, p, [(0, 30), (5, 59), (20, 21)])
    noisy = delta + np.array([[0.1, 0.0, 0.2], [0.0, -0.2, -0.3], [0.01, 0.01, 0.0]])
    r = relation_errors(t, p, t1, t2, noisy)
    np.testing.assert_allclose(r.trans_error_m, np.hypot(*(noisy - delta)[:, :2].T), atol=1e-12)
    np.testing.assert_allclose(r.rot_error_deg, [math.degrees(0.2), math.degrees(0.3), 0.0], atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(
    x=st.floats(-50, 50),
    y=st.floats(-50, 50),
    th=st.floats(-math.pi, math.pi),
    seed=st.integers(0, 5),
)
def test_relation_errors_do_not_depend_on_the_frame_of_the_estimate(x, y, th, seed):
    t, p = _path(80, seed=seed)
    truth_t, _ = t, p
    rng = np.random.default_rng(seed)
    est = p + rng.normal(0, [0.02, 0.02, 0.01], p.shape)
    rel = _relations(truth_t, p, [(k, k + 7) for k in range(0, 70, 3)])
    a = relation_errors(t, est, *rel)
    b = relation_errors(t, transform_poses((x, y, th), est), *rel)
    np.testing.assert_allclose(a.trans_error_m, b.trans_error_m, atol=1e-9)
    np.testing.assert_allclose(a.rot_error_deg, b.rot_error_deg, atol=1e-7)


def test_relations_whose_times_have_no_pose_are_skipped_and_counted():
    t, p = _path(50)
    t1, t2, delta = _relations(t, p, [(0, 5), (10, 20), (30, 40)])
    t2 = t2.copy()
    t2[1] += 0.05  # half-way between two poses at 10 Hz: no pose within 10 ms
    r = relation_errors(t, p, t1, t2, delta, max_dt_s=0.01)
    assert (r.n_used, r.n_skipped, r.n_relations) == (2, 1, 3)
    assert r.index.tolist() == [0, 2]
    wide = relation_errors(t, p, t1, t2, delta, max_dt_s=0.06)
    assert wide.n_skipped == 0


def test_associate_takes_the_nearest_time_within_the_tolerance_in_any_order():
    est = np.array([3.0, 1.0, 2.0, 5.0])  # unsorted, as a log whose clock ran backwards
    ref = np.array([0.995, 2.004, 2.5, 4.0, 5.02, 100.0])
    idx = associate(est, ref, max_dt_s=0.01)
    assert idx.tolist() == [1, 2, -1, -1, -1, -1]
    assert associate(est, ref, max_dt_s=0.6).tolist() == [1, 2, 2, -1, 3, -1]
    assert associate(np.zeros(0), ref).tolist() == [-1] * 6


def test_absolute_errors_are_zero_for_the_truth_and_exact_for_a_constant_offset():
    t, p = _path(100)
    z = absolute_errors(t, p, t, p)
    assert z.n_matched == 100 and z.n_unmatched == 0
    assert z.summary()["position_error_m"]["max"] == 0.0 and z.summary()["lost"] == 0
    est = p + np.array([0.24, 0.32, math.radians(1.5)])
    a = absolute_errors(t, est, t, p)
    np.testing.assert_allclose(a.position_error_m, 0.4, atol=1e-12)
    np.testing.assert_allclose(a.heading_error_deg, 1.5, atol=1e-9)
    s = a.summary()
    for k in ("mean", "median", "p95", "max"):
        assert s["position_error_m"][k] == pytest.approx(0.4)
    assert s["lost"] == 0  # lost is beyond 0.5 m
    lost = absolute_errors(t, est, t, p, lost_m=0.35).summary()
    assert lost["lost"] == 100 and lost["lost_share"] == 1.0 and lost["first_lost_t_s"] == pytest.approx(t[0])


def test_absolute_statistics_and_lost_count_on_known_errors():
    t = np.arange(20, dtype=float)
    truth = np.zeros((20, 3))
    err = np.linspace(0.0, 0.95, 20)  # 0, 0.05, ..., 0.95 m along x
    est = truth.copy()
    est[:, 0] = err
    s = absolute_errors(t, est, t, truth).summary()
    assert s["position_error_m"]["mean"] == pytest.approx(err.mean())
    assert s["position_error_m"]["median"] == pytest.approx(np.median(err))
    assert s["position_error_m"]["p95"] == pytest.approx(np.percentile(err, 95))
    assert s["position_error_m"]["max"] == pytest.approx(0.95)
    assert s["lost"] == int((err > 0.5).sum()) == 9
    assert s["first_lost_t_s"] == pytest.approx(t[err > 0.5][0])


def test_heading_error_wraps_across_pi():
    t = np.array([0.0])
    a = absolute_errors(t, [[0, 0, math.pi - 0.01]], t, [[0, 0, -math.pi + 0.01]])
    assert a.heading_error_deg[0] == pytest.approx(math.degrees(0.02))


def test_share_inside_3_sigma_with_known_covariances():
    n = 10
    t = np.arange(n, dtype=float)
    truth = np.zeros((n, 3))
    est = np.tile([0.1, -0.03, 0.01], (n, 1))
    cov = np.zeros((n, 3, 3))
    sx = np.where(np.arange(n) < 4, 0.05, 0.02)  # 3 sigma 0.15 m (inside) for 4, 0.06 m (outside) for 6
    cov[:, 0, 0] = sx**2
    cov[:, 1, 1] = 0.02**2  # 3 sigma 0.06 > 0.03: all inside
    cov[:, 2, 2] = np.where(np.arange(n) % 2 == 0, 0.001, 0.01) ** 2  # 0.003 rad (outside) / 0.03 (inside)
    s = absolute_errors(t, est, t, truth, cov).summary()["inside_3sigma"]
    assert s["x"] == pytest.approx(0.4)
    assert s["y"] == pytest.approx(1.0)
    assert s["theta"] == pytest.approx(0.5)
    # all three at once: x inside (k < 4) and theta inside (k odd): k = 1, 3
    assert s["all"] == pytest.approx(0.2)


def test_unmatched_truth_samples_and_status_are_reported():
    t, p = _path(30)
    truth_t = np.concatenate([t[::3], [t[-1] + 5.0]])  # one truth time after the run ended
    truth = np.vstack([p[::3], p[-1]])
    status = np.array(["ok", "singular", "rejected"] * 10)
    a = absolute_errors(t, p, truth_t, truth, status=status)
    assert a.n_matched == 10 and a.n_unmatched == 1
    assert a.summary()["status"] == {"ok": 10}  # every third scan, starting at 0, is "ok"


def test_bad_shapes_raise_evaluation_error():
    t, p = _path(10)
    with pytest.raises(EvaluationError, match=r"est_poses must be \(10, 3\)"):
        absolute_errors(t, p[:, :2], t, p)
    with pytest.raises(EvaluationError, match="est_cov must be"):
        absolute_errors(t, p, t, p, est_cov=np.zeros((10, 2, 2)))
    with pytest.raises(EvaluationError, match="non-finite"):
        relation_errors(t, p * np.nan, t[:2], t[1:3], np.zeros((2, 3)))
    with pytest.raises(EvaluationError, match="align must be"):
        evaluate(t, p, truth=(t, p), align="umeyama")


def test_first_pose_alignment_recovers_a_rigid_change_of_frame():
    t, truth = _path(120)
    frame = (12.0, -7.0, 2.0)  # odometry frame = truth frame moved by this
    odo = transform_poses(frame, truth)
    tr = align_first_pose(t, odo, t[5:], truth[5:])
    np.testing.assert_allclose(transform_poses(tr, odo), truth, atol=1e-9)
    a = evaluate(t, odo, truth=(t, truth), align="first")
    assert a.absolute.position_error_m.max() < 1e-9
    assert a.absolute.position_error_m[0] < 1e-12


def test_first_pose_alignment_is_exact_at_the_first_pose_with_drift():
    t, truth = _path(150)
    # odometry whose heading drifts 2 mrad per step: not rigidly the truth
    steps = relative_poses(truth[:-1], truth[1:]) + np.array([0.0, 0.0, 0.002])
    drift = [tuple(truth[0])]
    for d in steps:
        drift.append(compose(drift[-1], d))
    odo = transform_poses((3.0, 4.0, -1.0), np.array(drift))
    ev = evaluate(t, odo, truth=(t, truth), align="first")
    assert ev.absolute.position_error_m[0] == pytest.approx(0.0, abs=1e-9)
    assert ev.absolute.heading_error_deg[0] == pytest.approx(0.0, abs=1e-7)
    assert ev.absolute.position_error_m[-1] > 0.1


def test_se2_alignment_is_the_least_squares_fit():
    t, truth = _path(200, seed=5)
    frame = (-4.0, 9.0, -2.5)
    rng = np.random.default_rng(1)
    odo = transform_poses(frame, truth)
    tr = align_se2(t, odo, t, truth)
    np.testing.assert_allclose(transform_poses(tr, odo), truth, atol=1e-9)
    noisy = odo + rng.normal(0, [0.05, 0.05, 0.0], odo.shape)
    tr = align_se2(t, noisy, t, truth)
    fitted = transform_poses(tr, noisy)
    rms = np.sqrt(np.mean(np.sum((fitted[:, :2] - truth[:, :2]) ** 2, axis=1)))
    # any other transform does worse: perturb the fit in each parameter
    for d in np.eye(3) * 1e-3:
        other = transform_poses(tr + d, noisy)
        assert np.sqrt(np.mean(np.sum((other[:, :2] - truth[:, :2]) ** 2, axis=1))) > rms
    # and it beats aligning on the first pose
    first = transform_poses(align_first_pose(t, noisy, t, truth), noisy)
    assert rms < np.sqrt(np.mean(np.sum((first[:, :2] - truth[:, :2]) ** 2, axis=1)))


def test_se2_alignment_refuses_degenerate_input():
    t = np.arange(5, dtype=float)
    same = np.tile([1.0, 2.0, 0.0], (5, 1))
    with pytest.raises(EvaluationError, match="degenerate"):
        align_se2(t, same, t, same)
    with pytest.raises(EvaluationError, match="at least 2"):
        align_se2(t[:1], same[:1], t[:1], same[:1])
    with pytest.raises(EvaluationError, match="nothing to align on"):
        align_first_pose(t, same, t + 100.0, same)


def test_aligned_covariance_is_rotated_with_the_poses():
    cov = np.diag([0.04, 0.0001, 0.01])[None]
    rot = transform_covariances((5.0, 5.0, math.pi / 2), cov)[0]
    np.testing.assert_allclose(np.diag(rot), [0.0001, 0.04, 0.01], atol=1e-15)


def test_windows_from_runs_of_bad_samples():
    t = np.arange(10, dtype=float)
    bad = np.array([0, 1, 1, 0, 0, 1, 1, 1, 1, 0], bool)
    np.testing.assert_array_equal(bad_windows(t, bad), [[1, 2], [5, 8]])
    np.testing.assert_array_equal(bad_windows(t, bad, min_duration_s=2.0), [[5, 8]])
    assert bad_windows(t, np.zeros(10, bool)).shape == (0, 2)
    np.testing.assert_array_equal(merge_windows([[1, 2], [5, 8]], [[2.5, 3]], gap_s=0.6), [[1, 3], [5, 8]])
    np.testing.assert_array_equal(merge_windows([[5, 8]], [[0, 1]], [[6, 9]]), [[0, 1], [5, 9]])


def test_summaries_are_json_ready():
    ev = evaluate(np.array([0.0]), np.zeros((1, 3)), relations=(np.array([5.0]), np.array([6.0]), np.zeros((1, 3))))
    s = json_clean(ev.summary())
    assert s["relations"]["used"] == 0 and s["relations"]["trans_error_m"]["mean"] is None


def test_relation_errors_split_by_duration():
    t, p = _path(100)
    t1, t2, delta = _relations(t, p, [(0, 2), (10, 12), (0, 99)])  # 0.2 s, 0.2 s, 9.9 s
    delta = delta.copy()
    delta[2] = compose(delta[2], (0.5, 0.0, 0.0))
    split = relation_errors(t, p, t1, t2, delta).by_duration(5.0)
    short, long_ = split["shorter_than_5s"], split["5s_or_longer"]
    assert (short["relations"], long_["relations"]) == (2, 1)
    assert short["trans_error_m_mean"] == pytest.approx(0.0, abs=1e-12)
    assert long_["trans_error_m_mean"] == pytest.approx(0.5)
