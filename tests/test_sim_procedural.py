"""Procedural worlds, the turn rate limit, odometry re-read at another noise, kidnapping, bare runs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vecloc.sim import procedural
from vecloc.sim.kidnap import KIDNAP_DISTANCE_M, kidnap, random_kidnaps, without_odometry
from vecloc.sim.procedural import (
    KINDS,
    MAP_CLEARANCE_M,
    MAX_TURN_RATE_RADPS,
    OBSTACLE_CLEARANCE_M,
    PATH_TURN_RADIUS_M,
    generate_world,
    suite_config,
)
from vecloc.sim.simulate import SimConfig, SimError, _smooth_path, simulate_run, with_odometry_noise
from vecloc.sim.worlds import MIN_CLEARANCE_M, World, clean_world, path_clearance_m
from vecloc.vmap import VectorMap

RATIOS = (0.15, 0.70)


@pytest.fixture(scope="module")
def worlds():
    return {(k, r): generate_world(k, 0, obstacle_ratio=r) for k in KINDS for r in RATIOS}


@pytest.fixture(scope="module")
def runs(worlds):
    """Runs at 0.3 m/s with a scan every 0.25 s (as the suite drives, sampled more coarsely)."""
    return {key: simulate_run(w, suite_config(scan_period_s=0.25, seed=4)) for key, w in worlds.items()}


def _winding(points: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Winding number of the directed segments around each point."""
    a = seg[None, :, :2] - points[:, None, :]
    b = seg[None, :, 2:] - points[:, None, :]
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = (a * b).sum(-1)
    return np.arctan2(cross, dot).sum(axis=1) / (2 * np.pi)


def _dist_to_segments(points: np.ndarray, seg: np.ndarray) -> np.ndarray:
    a, e = seg[None, :, :2], seg[None, :, 2:] - seg[None, :, :2]
    d = points[:, None, :] - a
    u = np.clip((d * e).sum(-1) / np.maximum((e * e).sum(-1), 1e-18), 0, 1)
    return np.hypot(*(d - u[..., None] * e).transpose(2, 0, 1)).min(axis=1)


@pytest.mark.parametrize("kind", KINDS)
def test_free_space_lies_left_of_every_map_vector(kind):
    for seed in range(5):
        w = generate_world(kind, seed, obstacle_ratio=0.0)
        seg = w.map.segments
        assert len(w.map.problems()) == 0 and len(w.obstacles_xy) == 0
        u = (seg[:, 2:] - seg[:, :2]) / w.map.lengths_m[:, None]
        mid = 0.5 * (seg[:, :2] + seg[:, 2:])
        left = np.column_stack([-u[:, 1], u[:, 0]])
        # inside the free space the outline winds once (outer walls counter-clockwise, pillars and
        # blocks clockwise); in walls, pillars and outside it does not
        np.testing.assert_allclose(_winding(mid + 0.02 * left, seg), 1.0, atol=1e-6)
        np.testing.assert_allclose(_winding(mid - 0.02 * left, seg), 0.0, atol=1e-6)
        np.testing.assert_allclose(_winding(w.path_xy, seg), 1.0, atol=1e-6)


def test_paths_keep_clear_of_map_and_obstacles(worlds, runs):
    for key, w in worlds.items():
        assert path_clearance_m(w.path_xy, w.map.segments) >= MAP_CLEARANCE_M, key
        assert path_clearance_m(w.path_xy, w.obstacles_xy) >= OBSTACLE_CLEARANCE_M, key
        # and the curve the robot drives (corner arcs, turns in place)
        driven = runs[key].truth_xyt[:, :2]
        assert _dist_to_segments(driven, w.map.segments).min() >= MAP_CLEARANCE_M - 1e-9, key
        assert _dist_to_segments(driven, w.obstacles_xy).min() >= MIN_CLEARANCE_M, key
        assert 30.0 <= w.path_length_m <= 100.0, key


def test_obstacle_ratio_near_target(worlds, runs):
    for (kind, target), w in worlds.items():
        measured = runs[(kind, target)].obstacle_ratio
        assert abs(measured - target) <= 0.05, (kind, target, measured)
        assert len(w.obstacles_xy) > 0
    for kind in KINDS:  # more clutter for the higher ratio, on the same plan and path
        lo, hi = worlds[(kind, 0.15)], worlds[(kind, 0.70)]
        assert len(hi.obstacles_xy) > 2 * len(lo.obstacles_xy)
        np.testing.assert_array_equal(lo.map.segments, hi.map.segments)
        np.testing.assert_array_equal(lo.path_xy, hi.path_xy)


def test_same_seed_same_world_and_twenty_distinct_plans():
    a = generate_world("openplan", 1, obstacle_ratio=0.15)
    procedural._layout.cache_clear()
    b = generate_world("openplan", 1, obstacle_ratio=0.15)
    assert a.name == b.name == "openplan-1-15"
    for x, y in ((a.map.segments, b.map.segments), (a.obstacles_xy, b.obstacles_xy), (a.path_xy, b.path_xy)):
        np.testing.assert_array_equal(x, y)
    plans = {generate_world(k, s, obstacle_ratio=0.0).map.segments.round(6).tobytes() for k in KINDS for s in range(5)}
    assert len(plans) == 20
    with pytest.raises(Exception, match="unknown world kind"):
        generate_world("castle", 0, obstacle_ratio=0.1)


def test_turn_rate_within_limit_and_a_turn_in_place(worlds, runs):
    for kind in KINDS:
        w = worlds[(kind, 0.15)]
        legs = np.diff(w.path_xy, axis=0)
        heads = np.arctan2(legs[:, 1], legs[:, 0])
        corners = np.degrees(np.abs(np.angle(np.exp(1j * np.diff(heads)))))
        assert corners.max() >= 179.0 and ((corners >= 89.0) & (corners <= 136.0)).any(), kind
        for run in (runs[(kind, 0.15)], simulate_run(w, suite_config(speed_mps=1.0, scan_period_s=1 / 37.5))):
            t, xyt = run.times_s, run.truth_xyt
            dt = np.diff(t)
            dth = np.angle(np.exp(1j * np.diff(xyt[:, 2])))
            step = np.hypot(*np.diff(xyt[:, :2], axis=0).T)
            assert (np.abs(dth) / dt).max() <= MAX_TURN_RATE_RADPS * (1 + 1e-9), kind
            assert (step / dt).max() <= run.config.speed_mps * (1 + 1e-9), kind
            in_place = (step < 1e-9) & (np.abs(dth) > 1e-3)
            assert in_place.any(), kind
        turns = [
            p.turn_rad for p in _smooth_path(w.path_xy, PATH_TURN_RADIUS_M, in_place_turns=True) if p.kind == "turn"
        ]
        assert turns and np.allclose(np.abs(turns), np.pi), kind


def test_turn_in_place_at_a_reversal():
    box = np.array([[-1, -1, 5, -1], [5, -1, 5, 1], [5, 1, -1, 1], [-1, 1, -1, -1]], float)
    w = World(VectorMap.from_segments(box), np.zeros((0, 4)), np.array([(0.0, 0.0), (3.0, 0.0), (0.0, 0.0)]), "box")
    cfg = SimConfig(speed_mps=0.5, scan_period_s=0.05, max_turn_rate_radps=1.0, range_noise_m=0.0)
    run = simulate_run(w, cfg)
    # 3 m out at 0.5 m/s, pi rad at 1 rad/s in place at (3, 0), 3 m back
    assert run.times_s[-1] == pytest.approx(12.0 + np.pi, abs=0.05)
    at_end = np.hypot(run.truth_xyt[:, 0] - 3.0, run.truth_xyt[:, 1]) < 1e-9
    assert at_end.sum() == pytest.approx(np.pi / 0.05, abs=2)
    assert np.cos(run.truth_xyt[-1, 2]) == pytest.approx(-1.0)
    # without a limit the path is driven as before: it turns back half a leg early, at once
    jump = simulate_run(w, SimConfig(speed_mps=0.5, scan_period_s=0.05))
    assert jump.times_s[-1] == pytest.approx(6.0, abs=0.05)
    assert np.abs(np.angle(np.exp(1j * np.diff(jump.truth_xyt[:, 2])))).max() == pytest.approx(np.pi)


def test_odometry_reread_at_another_noise_equals_a_fresh_run():
    w = clean_world()
    a = simulate_run(w, SimConfig(seed=9, odom_noise_frac=0.05), max_scans=400)
    b = simulate_run(w, SimConfig(seed=9, odom_noise_frac=0.2), max_scans=400)
    c = with_odometry_noise(a, 0.2)
    np.testing.assert_array_equal(c.odom_xyt, b.odom_xyt)
    np.testing.assert_array_equal(c.wheel_read_m, b.wheel_read_m)
    assert c.config == b.config
    for sa, sc in zip(a.scans, c.scans, strict=True):
        np.testing.assert_array_equal(sa.ranges_m, sc.ranges_m)
    assert np.abs(c.odom_xyt - a.odom_xyt).max() > 0.01  # it is another odometry


@pytest.fixture(scope="module")
def straight_run():
    return simulate_run(clean_world(), SimConfig(seed=2), max_scans=2000)  # 16 m east, then the corner


def _rel(p, q):
    c, s = math.cos(p[2]), math.sin(p[2])
    dx, dy = q[0] - p[0], q[1] - p[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, math.atan2(math.sin(q[2] - p[2]), math.cos(q[2] - p[2]))])


def test_kidnap_freezes_odometry_while_the_truth_moves(straight_run):
    run = straight_run
    kr = kidnap(run, [(10.0, 4.0)], carry_speed_mps=1.0)
    (k,) = kr.kidnaps
    out = kr.run
    i, j = k.index_lift, k.index_put_down
    assert j == i + 1 and out.times_s[i] <= 10.0
    # the truth moved 4-10 m in the carry; the odometry reads the same before and after
    moved = np.hypot(*(out.truth_xyt[j, :2] - out.truth_xyt[i, :2]))
    assert moved == pytest.approx(k.distance_m)
    assert KIDNAP_DISTANCE_M[0] <= moved <= KIDNAP_DISTANCE_M[1]
    assert 4.0 <= moved < 4.02
    np.testing.assert_allclose(out.scans[j].odom_pose, out.scans[i].odom_pose, atol=1e-12)
    np.testing.assert_array_equal(out.wheel_read_m[i], [0.0, 0.0])
    assert k.t_put_down_s - k.t_lift_s == pytest.approx(moved / 1.0)
    assert k.pose_put_down == tuple(out.truth_xyt[j])
    # before: the original run; after: the original run's scans and odometry increments
    j0 = int(np.flatnonzero(np.all(run.truth_xyt == out.truth_xyt[j], axis=1))[0])
    assert len(out.scans) == len(run.scans) - (j0 - i - 1)
    np.testing.assert_array_equal(out.odom_xyt[: i + 1], run.odom_xyt[: i + 1])
    for k_new, k_old in ((j + 5, j0 + 5), (j + 400, j0 + 400)):
        np.testing.assert_allclose(
            _rel(out.odom_xyt[j], out.odom_xyt[k_new]), _rel(run.odom_xyt[j0], run.odom_xyt[k_old]), atol=1e-9
        )
        np.testing.assert_array_equal(out.scans[k_new].ranges_m, run.scans[k_old].ranges_m)
        assert out.times_s[k_new] - out.times_s[j] == pytest.approx(run.times_s[k_old] - run.times_s[j0])
    assert 0.0 < out.obstacle_ratio < 1.0


def test_kidnap_refuses_bad_events(straight_run):
    with pytest.raises(SimError, match="2-10 m"):
        kidnap(straight_run, [(10.0, 12.0)])
    with pytest.raises(SimError, match="within the previous carry"):
        kidnap(straight_run, [(10.0, 5.0), (12.0, 3.0)])
    with pytest.raises(SimError, match="odometry"):
        kidnap(without_odometry(straight_run), [(10.0, 3.0)])


def test_random_kidnaps_leave_room_before_and_after(straight_run):
    events = random_kidnaps(straight_run, 3, count=2, margin_before_s=5.0, margin_after_s=8.0)
    assert len(events) >= 1
    kr = kidnap(straight_run, events)
    for k in kr.kidnaps:
        assert KIDNAP_DISTANCE_M[0] <= k.distance_m <= KIDNAP_DISTANCE_M[1]
        assert k.t_lift_s >= 5.0
        assert kr.run.times_s[-1] - k.t_put_down_s >= 8.0


def test_bare_runs_have_no_odometry(runs):
    run = runs[("corridor", 0.15)]
    bare = without_odometry(run)
    assert all(s.odom_pose is None for s in bare.scans)
    assert all(s.odom_pose is not None for s in run.scans)
    np.testing.assert_array_equal(bare.truth_xyt, run.truth_xyt)
    assert [s.t for s in bare.scans] == [s.t for s in run.scans]
