import math

import numpy as np
import pytest
from conftest import cast, room_segments
from hypothesis import given, settings
from hypothesis import strategies as st

from vecloc.errors import ScanError
from vecloc.extraction import extract_vectors, fit_line, split_and_merge
from vecloc.params import SegmentationParams
from vecloc.scan import Scan, scan_points_xy

ANGLES = np.linspace(-np.pi / 2, np.pi / 2, 361)


def _scan_points(pose, segs, noise=0.01, seed=0):
    r = cast(pose, ANGLES, segs)
    r = r + np.random.default_rng(seed).normal(0, noise, r.shape)
    return scan_points_xy(Scan(0.0, ANGLES, r), 0.05, 7.9)


def _same_line(th1, rho1, th2, rho2):
    # (theta, rho) and (theta + pi, -rho) are the same line
    d = math.remainder(th1 - th2, 2 * math.pi)
    if abs(d) > math.pi / 2:
        d = math.remainder(d + math.pi, 2 * math.pi)
        rho2 = -rho2
    return abs(d), abs(rho1 - rho2)


@pytest.mark.parametrize("method", [extract_vectors, split_and_merge])
def test_room_walls_found_with_free_space_on_the_left(method):
    segs = room_segments(10, 6)
    pose = (3.0, 3.0, 0.0)
    v = method(_scan_points(pose, segs))
    # facing +x from the middle: the right wall (y=0), the far wall (x=10), the left wall (y=6)
    assert len(v) == 3
    d = v.end_xy - v.start_xy
    # free space (the robot at the origin of the scan frame) is on the left of every vector
    cross = d[:, 0] * (0 - v.start_xy[:, 1]) - d[:, 1] * (0 - v.start_xy[:, 0])
    assert (cross > 0).all()
    # directions follow the scan (counter-clockwise): +x, +y, -x in the robot frame
    np.testing.assert_allclose(np.degrees(v.directions_rad), [0, 90, 180], atol=1.0)
    # the far wall is at x = 7 in the robot frame, 1 cm noise: the fit is within a few mm
    far = np.argmax(np.abs(v.start_xy[:, 0] + v.end_xy[:, 0]))
    assert abs(v.start_xy[far, 0] - 7.0) < 0.005 and abs(v.end_xy[far, 0] - 7.0) < 0.005
    assert (v.sigma_m > 0.005).all() and (v.sigma_m < 0.015).all()
    assert v.n_points.sum() <= 361


def test_sequential_equals_batch_fit():
    pts = _scan_points((3.0, 2.0, 0.3), room_segments(10, 6), seed=4)
    v = extract_vectors(pts)
    assert len(v) >= 3
    for i in range(len(v)):
        run = pts[v.first_index[i] : v.last_index[i] + 1]
        assert run.shape[0] == v.n_points[i]
        th, rho, var = fit_line(run)
        dth, drho = _same_line(v.theta_rad[i], v.rho_m[i], th, rho)
        assert dth < 1e-9 and drho < 1e-9
        assert v.sigma_m[i] ** 2 == pytest.approx(var, rel=1e-6, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    theta=st.floats(-math.pi, math.pi),
    rho=st.floats(0.5, 6.0),
    n=st.integers(3, 200),
    seed=st.integers(0, 10_000),
)
def test_sequential_update_equals_batch_on_random_lines(theta, rho, n, seed):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.005, 0.05, n))
    nrm = np.array([math.cos(theta), math.sin(theta)])
    pts = rho * nrm + t[:, None] * np.array([-nrm[1], nrm[0]]) + rng.normal(0, 0.005, (n, 2))
    p = SegmentationParams(max_gap_m=2.0, max_seed_sigma_m=0.5, max_point_line_m=0.5, min_points=3, min_length_m=0.0)
    v = extract_vectors(pts, p)
    assert len(v) == 1 and v.n_points[0] == n
    th, r, _ = fit_line(pts)
    dth, drho = _same_line(v.theta_rad[0], v.rho_m[0], th, r)
    assert dth < 1e-7 and drho < 1e-7


def test_line_covariance_matches_monte_carlo():
    # a 4 m wall 3 m ahead, 1 cm noise: the spread of (theta, rho) over many fits equals P_Theta
    rng = np.random.default_rng(1)
    y = np.linspace(-2, 2, 150)
    thetas, rhos, covs = [], [], []
    p = SegmentationParams(range_sigma_m=0.0001, max_point_line_m=0.1)
    for _ in range(400):
        pts = np.stack([3.0 + rng.normal(0, 0.01, y.size), y + rng.normal(0, 0.01, y.size)], axis=1)
        v = extract_vectors(pts, p)
        assert len(v) == 1
        th = math.remainder(v.theta_rad[0], 2 * math.pi)
        rho = v.rho_m[0]
        if abs(th) > math.pi / 2:
            th, rho = math.remainder(th + math.pi, 2 * math.pi), -rho
        thetas.append(th)
        rhos.append(rho)
        covs.append(v.line_cov[0])
    emp = np.cov(np.array([thetas, rhos]))
    model = np.mean(covs, axis=0)
    assert np.sqrt(emp[0, 0]) == pytest.approx(np.sqrt(model[0, 0]), rel=0.15)
    assert np.sqrt(emp[1, 1]) == pytest.approx(np.sqrt(model[1, 1]), rel=0.15)
    # the end points are less certain across the line than the centre of mass (Pfister)
    v = extract_vectors(np.stack([3.0 + rng.normal(0, 0.01, y.size), y], axis=1), p)
    across_end = v.end_cov[0][0, 0]
    assert across_end > v.line_cov[0][1, 1]


def test_bad_readings_are_normal_input():
    r = cast((3.0, 3.0, 0.0), ANGLES, room_segments(10, 6))
    r[::7] = np.nan
    r[3::11] = np.inf
    r[5::13] = 0.0
    r[100:120] = 81.91
    pts = scan_points_xy(Scan(0.0, ANGLES, r), 0.05, 7.9)
    assert np.isfinite(pts).all()
    v = extract_vectors(pts)
    assert len(v) >= 3
    # all-invalid and tiny scans give no vectors, not an error
    assert len(extract_vectors(np.full((361, 2), np.nan))) == 0
    assert len(extract_vectors(np.zeros((0, 2)))) == 0
    assert len(split_and_merge(np.zeros((2, 2)))) == 0
    with pytest.raises(ScanError, match="shape"):
        extract_vectors(np.zeros((5, 3)))


def test_more_segments_in_clutter_and_gap_breaks_vectors():
    segs = room_segments(10, 6)
    # boxes in the room, absent from nothing: each face seen becomes a vector
    boxes = []
    for cx, cy in [(6, 1.5), (6, 4.5), (8, 3)]:
        c = [(cx - 0.3, cy - 0.3), (cx + 0.3, cy - 0.3), (cx + 0.3, cy + 0.3), (cx - 0.3, cy + 0.3)]
        boxes += [[*c[i], *c[(i + 1) % 4]] for i in range(4)]
    pts = _scan_points((3.0, 3.0, 0.0), np.vstack([segs, boxes]))
    assert len(extract_vectors(pts)) > len(extract_vectors(_scan_points((3.0, 3.0, 0.0), segs)))
