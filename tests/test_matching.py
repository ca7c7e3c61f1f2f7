import math

import numpy as np
from conftest import cast, room_segments
from hypothesis import given, settings
from hypothesis import strategies as st

from vecloc.extraction import extract_vectors
from vecloc.matching import candidate_box, match_at, match_full_search, match_vectors, segment_distance2
from vecloc.params import MatchingParams
from vecloc.scan import Scan, scan_points_xy
from vecloc.spatial import build_grid_index
from vecloc.vmap import VectorMap

ANGLES = np.linspace(-np.pi / 2, np.pi / 2, 361)


@settings(max_examples=50, deadline=None)
@given(
    rx=st.floats(-5, 5),
    ry=st.floats(-5, 5),
    x1=st.floats(-5, 5),
    y1=st.floats(-5, 5),
    x2=st.floats(-5, 5),
    y2=st.floats(-5, 5),
)
def test_eq8_distance_is_the_point_to_segment_distance(rx, ry, x1, y1, x2, y2):
    if math.hypot(x2 - x1, y2 - y1) < 1e-3:
        return
    lam = np.linspace(0, 1, 20001)
    pts = np.stack([x1 + lam * (x2 - x1), y1 + lam * (y2 - y1)], axis=1)
    brute = ((pts - [rx, ry]) ** 2).sum(axis=1).min()
    d2 = segment_distance2(np.array([rx, ry]), np.array([x1, y1]), np.array([x2, y2]))
    assert d2 <= brute + 1e-12 and d2 >= brute - 1e-3 * math.hypot(x2 - x1, y2 - y1) * 10


def test_end_points_resolve_collinear_ambiguity():
    # Fig. 8: m1 and m5 on the same line; only the end-point distance tells which is closer
    vm = VectorMap.from_segments([[0, 0, 2, 0], [5, 0, 7, 0]])
    from vecloc.extraction import ScanVectors

    s = ScanVectors(
        np.array([[5.2, 0.05]]),
        np.array([[6.5, 0.05]]),
        np.array([1.3]),
        np.array([0.01]),
        np.array([50]),
        np.zeros(1),
        np.zeros(1),
        np.zeros((1, 2, 2)),
        np.zeros((1, 2, 2)),
        np.zeros((1, 2, 2)),
        np.zeros(1, np.int64),
        np.zeros(1, np.int64),
    )
    m = match_full_search(s, vm, MatchingParams(max_distance_m=3.0))
    assert m.map_index.tolist() == [1]


def _one_vector(start, end):
    from vecloc.extraction import ScanVectors

    z2 = np.zeros((1, 2, 2))
    ln = math.dist(start, end)
    return ScanVectors(
        np.array([start], float), np.array([end], float), np.array([ln]), np.array([0.01]), np.array([30]),
        np.zeros(1), np.zeros(1), z2, z2, z2, np.zeros(1, np.int64), np.zeros(1, np.int64),
    )  # fmt: skip


def test_the_heading_widens_the_distance_gate_only_where_a_turn_moves_the_end_points_off_the_wall():
    # the robot at the origin facing +x, its heading uncertain by 1 deg, its position by 2.5 cm
    cov_xy, var_theta = np.diag([0.025**2, 0.025**2]), math.radians(1.0) ** 2
    kw = dict(cov_xy=cov_xy, gate_sigma=3.0, var_theta=var_theta, max_gate_m=1.0)
    # a wall seen head-on 7.5 m ahead (free space towards the robot), and a side wall seen at a grazing angle
    vm = VectorMap.from_segments([[7.5, -3.0, 7.5, 3.0], [10.0, 1.5, 0.0, 1.5]])
    cand = np.arange(len(vm), dtype=np.int64)
    # a cabinet's face 35 cm in front of the head-on wall: a turn moves it along the wall, not onto it
    cabinet = _one_vector((7.15, -0.3), (7.15, 0.3))
    assert len(match_at(cabinet, (0.0, 0.0, 0.0), vm, cand, 0.2, 0.2, **kw)) == 0
    # the side wall 6-7 m away seen from a heading 2 deg off (2 sigma): its end points are 21-24 cm off
    # the wall, beyond the fixed gate, and a turn moves them across it by 6-7 m times dtheta
    c, s = math.cos(math.radians(-2.0)), math.sin(math.radians(-2.0))
    side = _one_vector((c * 7.0 - s * 1.5, s * 7.0 + c * 1.5), (c * 6.0 - s * 1.5, s * 6.0 + c * 1.5))
    assert len(match_at(side, (0.0, 0.0, 0.0), vm, cand, 0.2, 0.2, cov_xy=cov_xy)) == 0  # no heading term
    m = match_at(side, (0.0, 0.0, 0.0), vm, cand, 0.2, 0.2, **kw)
    assert m.map_index.tolist() == [1]
    # an end point beyond an end of a map vector moves off it by the whole dtheta |q|: a 0.5 m piece of
    # the head-on wall, and the wall 0.7 m long seen from 2 deg off, its start 21 cm beyond the piece
    piece = VectorMap.from_segments([[7.5, -0.25, 7.5, 0.25]])
    wall = _one_vector((c * 7.5 + s * 0.2, s * 7.5 - c * 0.2), (c * 7.5 - s * 0.5, s * 7.5 + c * 0.5))
    m = match_at(wall, (0.0, 0.0, 0.0), piece, np.zeros(1, np.int64), 0.2, 0.2, **kw)
    assert m.map_index.tolist() == [0] and math.sqrt(m.distance2_m2[0]) > 0.2


def test_direction_gate_separates_the_two_sides_of_a_wall():
    # a thin wall drawn as two opposite vectors: a scan vector matches the side facing it
    vm = VectorMap.from_segments([[4, 1, 0, 1], [0, 1.1, 4, 1.1]])
    segs = vm.segments
    pts = scan_points_xy(Scan(0.0, ANGLES, cast((2.0, -1.0, math.pi / 2), ANGLES, segs)), 0.05, 7.9)
    v = extract_vectors(pts).transformed((2.0, -1.0, math.pi / 2))
    m = match_full_search(v, vm, MatchingParams())
    assert len(m) >= 1 and set(m.map_index.tolist()) == {0}


def test_candidate_region_gives_the_same_matches_as_full_search():
    rng = np.random.default_rng(0)
    # many rooms on a grid: the candidate region keeps the matches and drops far vectors
    segs = np.vstack([room_segments(8, 6, x0=10 * i, y0=8 * j) for i in range(12) for j in range(12)])
    vm = VectorMap.from_segments(segs)
    p = MatchingParams()
    for _ in range(20):
        i, j = rng.integers(0, 12, 2)
        pose = (10 * i + rng.uniform(2, 6), 8 * j + rng.uniform(2, 4), rng.uniform(-np.pi, np.pi))
        r = cast(pose, ANGLES, segs)
        v = extract_vectors(scan_points_xy(Scan(0.0, ANGLES, r), 0.05, 7.9))
        noisy = (pose[0] + 0.05, pose[1] - 0.05, pose[2] + 0.01)
        vmap = v.transformed(noisy)
        box = candidate_box(noisy, p, max_range_m=7.9)
        a = match_vectors(vmap, vm, box, p)
        b = match_full_search(vmap, vm, p)
        assert a.map_index.tolist() == b.map_index.tolist()
        assert len(a) >= 2
        assert a.n_candidates < len(vm) / 10


def test_candidate_box_contains_the_sensing_area_under_odometry_error():
    p = MatchingParams(odom_error_x_m=0.2, odom_error_y_m=0.3, odom_error_phi_rad=0.1)
    pose = (3.0, -2.0, 0.7)
    box = candidate_box(pose, p, max_range_m=8.0)
    rng = np.random.default_rng(2)
    for _ in range(2000):
        a = rng.uniform(-np.pi / 2, np.pi / 2)
        r = rng.uniform(0, 8)
        dx, dy, dphi = rng.uniform(-0.2, 0.2), rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1)
        th = pose[2] + dphi
        c, s = math.cos(th), math.sin(th)
        lx, ly = r * math.cos(a) + dx, r * math.sin(a) + dy
        gx, gy = pose[0] + c * lx - s * ly, pose[1] + s * lx + c * ly
        assert box[0] <= gx <= box[2] and box[1] <= gy <= box[3]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.integers(1, 400))
def test_grid_index_equals_brute_force(seed, m):
    rng = np.random.default_rng(seed)
    start = rng.uniform(-50, 50, (m, 2))
    end = start + rng.normal(0, 3, (m, 2))
    idx = build_grid_index(start, end)
    for _ in range(5):
        c = rng.uniform(-60, 60, 2)
        h = rng.uniform(0.1, 20, 2)
        box = np.array([c[0] - h[0], c[1] - h[1], c[0] + h[0], c[1] + h[1]])
        lo = np.minimum(start, end)
        hi = np.maximum(start, end)
        brute = np.flatnonzero(
            (hi[:, 0] >= box[0]) & (lo[:, 0] <= box[2]) & (hi[:, 1] >= box[1]) & (lo[:, 1] <= box[3])
        )
        assert idx.query_box(box).tolist() == brute.tolist()


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.integers(1, 300), d=st.floats(0.01, 3.0))
def test_explained_share_through_the_grid_equals_the_candidate_scan(seed, m, d):
    # the tracker's fast path (grid cells within d of each point, filtered by the candidate
    # region) counts exactly the points the plain loop over the region's candidates counts
    from vecloc.matching import explained_fraction, explained_fraction_in

    rng = np.random.default_rng(seed)
    start = rng.uniform(-30, 30, (m, 2))
    end = start + rng.normal(0, 4, (m, 2))
    vm = VectorMap.from_segments(np.hstack([start, end]))
    for _ in range(4):
        pose = np.array([*rng.uniform(-35, 35, 2), rng.uniform(-np.pi, np.pi)])
        # points near the walls, far from them and outside the map's extent
        t = rng.uniform(0, 1, (40, 1))
        k = rng.integers(0, m, 40)
        near = start[k] + t * (end[k] - start[k]) + rng.normal(0, d, (40, 2))
        far = rng.uniform(-45, 45, (40, 2))
        c, s = math.cos(pose[2]), math.sin(pose[2])
        world = np.vstack([near, far]) - pose[:2]
        pts = np.column_stack([c * world[:, 0] + s * world[:, 1], -s * world[:, 0] + c * world[:, 1]])
        h = rng.uniform(1, 30, 2)
        box = np.array([pose[0] - h[0], pose[1] - h[1], pose[0] + h[0], pose[1] + h[1]])
        slow = explained_fraction(pts, pose, vm, vm.index.query_box(box), d)
        fast = explained_fraction_in(pts, pose, vm, box, d)
        assert fast == slow
        assert 0.0 <= fast <= 1.0


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.05, 6.0))
def test_points_through_the_grid_pair_as_every_candidate_does(seed, gate_m):
    # the point fallback tests only the grid cells within its gate; it gives the same pairs and
    # distances as testing every candidate, ties (a point nearest a shared corner) included
    from vecloc.matching import match_points, match_points_all
    from vecloc.vmap import VectorMap

    rng = np.random.default_rng(seed)
    corners = rng.uniform(-10.0, 10.0, (30, 2)).round(1)  # shared end points: exact ties
    a, b = rng.integers(0, 30, (2, 120))
    keep = a != b
    vm = VectorMap(corners[a[keep]], corners[b[keep]])
    pts = np.vstack([rng.uniform(-12.0, 12.0, (150, 2)), corners[:10] + 0.0])
    pose = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-np.pi, np.pi))
    cand = np.sort(rng.choice(len(vm), size=rng.integers(1, len(vm) + 1), replace=False)).astype(np.int64)
    got = match_points(pts, pose, vm, cand, gate_m)
    ref = match_points_all(pts, pose, vm, cand, gate_m)
    assert np.array_equal(got.scan_index, ref.scan_index)
    assert np.array_equal(got.map_index, ref.map_index)
    assert np.array_equal(got.distance2_m2, ref.distance2_m2)
    assert got.n_candidates == ref.n_candidates == len(cand)
