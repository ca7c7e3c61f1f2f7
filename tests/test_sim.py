"""The simulator: ray casting, worlds, odometry noise model, obstacle ratios, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vecloc.errors import MapError
from vecloc.sim.raycast import raycast
from vecloc.sim.simulate import SimConfig, SimError, simulate_run
from vecloc.sim.worlds import (
    MIN_CLEARANCE_M,
    clean_world,
    cluttered_world,
    load_world,
    path_clearance_m,
    rect_xy,
    save_world_dxf,
)

PAPER_RATIO = {"clean": 0.1567, "cluttered": 0.6911}


@pytest.fixture(scope="module")
def runs():
    return {w.name: (w, simulate_run(w, SimConfig(seed=3))) for w in (clean_world(), cluttered_world())}


def _box() -> np.ndarray:
    # x in [-2, 3], y in [-1, 4], counter-clockwise
    return np.array([[-2, -1, 3, -1], [3, -1, 3, 4], [3, 4, -2, 4], [-2, 4, -2, -1]], float)


def test_raycast_box_exact_ranges():
    angles = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2, np.pi / 4, math.atan2(4, 3)])
    r, ids = raycast((0.0, 0.0, 0.0), angles, _box(), 80.0)
    np.testing.assert_allclose(r, [3.0, 4.0, 2.0, 1.0, 3 * math.sqrt(2), 5.0], rtol=0, atol=1e-12)
    assert ids[:4].tolist() == [1, 2, 3, 0]


def test_raycast_pose_rotation_and_offset():
    # the same beams from a rotated, shifted sensor: world heading theta + angle
    r, ids = raycast((1.0, 2.0, np.pi / 2), np.array([0.0, -np.pi / 2, np.pi / 2]), _box(), 80.0)
    np.testing.assert_allclose(r, [2.0, 2.0, 3.0], atol=1e-12)
    assert ids.tolist() == [2, 1, 3]


def test_raycast_max_range_and_misses():
    r, ids = raycast((0.0, 0.0, 0.0), np.array([0.0, np.pi / 2]), _box(), 3.5)
    assert r[0] == pytest.approx(3.0) and ids[0] == 1
    assert np.isinf(r[1]) and ids[1] == -1
    r, ids = raycast((10.0, 0.0, 0.0), np.array([0.0]), _box(), 80.0)  # outside, looking away
    assert np.isinf(r[0]) and ids[0] == -1
    r, ids = raycast((0.0, 0.0, 0.0), np.array([0.0]), np.zeros((0, 4)), 8.0)
    assert np.isinf(r[0]) and ids[0] == -1


def test_raycast_nearest_of_nested_boxes():
    seg = np.vstack([_box(), rect_xy(1.0, 0.0, 0.5, 0.5)])
    r, ids = raycast((0.0, 0.0, 0.0), np.array([0.0]), seg, 8.0)
    assert r[0] == pytest.approx(0.75) and ids[0] >= 4


def test_worlds_geometry():
    for w in (clean_world(), cluttered_world()):
        seg = w.map.segments
        # counter-clockwise outline: free space on each vector's left, positive area
        area = 0.5 * np.sum(seg[:, 0] * seg[:, 3] - seg[:, 2] * seg[:, 1])
        assert area > 50.0
        assert path_clearance_m(w.path_xy, w.obstacles_xy) >= MIN_CLEARANCE_M
        assert path_clearance_m(w.path_xy, seg) >= 1.0
        assert 20.0 <= w.path_length_m <= 40.0
        assert len(w.map.problems()) == 0
    assert len(cluttered_world().obstacles_xy) > 4 * len(clean_world().obstacles_xy)


def test_scan_format_and_start_pose(runs):
    _, run = runs["clean"]
    assert len(run.scans) == run.truth_xyt.shape[0] == run.times_s.shape[0]
    s = run.scans[0]
    assert s.n_beams == 361
    assert s.angles_rad[0] == pytest.approx(-np.pi / 2) and s.angles_rad[-1] == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(s.odom_pose, run.truth_xyt[0], atol=1e-12)
    np.testing.assert_allclose(np.diff(run.times_s), 0.02664, atol=1e-12)
    step = np.hypot(*np.diff(run.truth_xyt[:, :2], axis=0).T)
    np.testing.assert_allclose(step, 0.3 * 0.02664, atol=1e-4)  # constant speed, on arcs too
    r = np.concatenate([x.ranges_m for x in run.scans[:200]])
    ok = np.isfinite(r)
    assert 0.5 < ok.mean() < 1.0 and (r[ok] < 8.0).all()
    np.testing.assert_allclose(r[ok] * 1000, np.round(r[ok] * 1000), atol=1e-6)  # mm resolution


def test_scan_points_lie_on_world_segments():
    w = clean_world()
    run = simulate_run(w, SimConfig(range_noise_m=0.0, range_resolution_m=1e-9, dropout_prob=0.0), max_scans=50)
    seg = w.segments_xy
    for k in (0, 25, 49):
        x, y, th = run.truth_xyt[k]
        sc = run.scans[k]
        ok = np.isfinite(sc.ranges_m)
        px = x + sc.ranges_m[ok] * np.cos(th + sc.angles_rad[ok])
        py = y + sc.ranges_m[ok] * np.sin(th + sc.angles_rad[ok])
        hit = seg[run.hit_ids[k][ok]]
        # point-to-line distance to the segment each beam hit
        e = hit[:, 2:] - hit[:, :2]
        d = np.abs(e[:, 0] * (py - hit[:, 1]) - e[:, 1] * (px - hit[:, 0])) / np.hypot(e[:, 0], e[:, 1])
        assert d.max() < 1e-6


def test_range_noise_std():
    w = clean_world()
    exact = simulate_run(w, SimConfig(range_noise_m=0.0, range_resolution_m=1e-9, dropout_prob=0.0), max_scans=100)
    noisy = simulate_run(w, SimConfig(range_noise_m=0.01, dropout_prob=0.0), max_scans=100)
    a = np.concatenate([s.ranges_m for s in exact.scans])
    b = np.concatenate([s.ranges_m for s in noisy.scans])
    ok = np.isfinite(a) & np.isfinite(b)
    assert np.std(b[ok] - a[ok]) == pytest.approx(0.01, rel=0.05)


def test_odometry_wheel_noise_is_ten_percent(runs):
    _, run = runs["clean"]
    t, m = run.wheel_true_m, run.wheel_read_m
    moving = np.abs(t) > 1e-6
    rel = (m[moving] - t[moving]) / np.abs(t[moving])
    assert abs(rel.mean()) < 0.01
    assert rel.std() == pytest.approx(0.10, rel=0.05)
    # the odometry poses integrate exactly these wheel readings (inverse of the arc model)
    od = run.odom_xyt
    dth = np.arctan2(np.sin(np.diff(od[:, 2])), np.cos(np.diff(od[:, 2])))
    chord = np.hypot(*np.diff(od[:, :2], axis=0).T)
    half = dth / 2
    ds = chord * np.where(np.abs(half) > 1e-12, half / np.sin(np.where(half == 0, 1, half)), 1.0)
    b = run.config.wheel_base_m
    np.testing.assert_allclose(np.column_stack([ds + dth * b / 2, ds - dth * b / 2]), m, atol=1e-9)


def test_noise_free_odometry_is_the_truth():
    run = simulate_run(clean_world(), SimConfig(odom_noise_frac=0.0), max_scans=1500)  # 12 m of straight line
    np.testing.assert_allclose(run.odom_xyt, run.truth_xyt, atol=1e-6)
    full = simulate_run(clean_world(), SimConfig(odom_noise_frac=0.0))
    err = np.hypot(*(full.odom_xyt[:, :2] - full.truth_xyt[:, :2]).T)
    assert err.max() < 1e-3  # only the line/arc junction steps are not single arcs


def test_noisy_odometry_drifts(runs):
    _, run = runs["cluttered"]
    err = np.hypot(*(run.odom_xyt[:, :2] - run.truth_xyt[:, :2]).T)
    assert err[0] == 0.0 and err[-1] > 0.05


@pytest.mark.parametrize("name", ["clean", "cluttered"])
def test_obstacle_ratio_near_paper(runs, name):
    w, run = runs[name]
    assert abs(run.obstacle_ratio - PAPER_RATIO[name]) <= 0.03
    # recomputed from the hit ids: share of valid returns on non-map segments
    h = run.hit_ids
    assert run.obstacle_ratio == pytest.approx((h >= w.n_map).sum() / (h >= 0).sum())


def test_deterministic_for_a_seed():
    w = cluttered_world()
    a = simulate_run(w, SimConfig(seed=7), max_scans=60)
    b = simulate_run(w, SimConfig(seed=7), max_scans=60)
    c = simulate_run(w, SimConfig(seed=8), max_scans=60)
    long = simulate_run(w, SimConfig(seed=7), max_scans=120)
    for x, y, z in zip(a.scans, b.scans, long.scans[:60]):
        np.testing.assert_array_equal(x.ranges_m, y.ranges_m)
        np.testing.assert_array_equal(x.ranges_m, z.ranges_m)
        assert x.odom_pose == y.odom_pose == z.odom_pose
    assert not np.array_equal(np.nan_to_num(a.scans[-1].ranges_m), np.nan_to_num(c.scans[-1].ranges_m))
    assert cluttered_world().obstacles_xy.tobytes() == w.obstacles_xy.tobytes()


def test_lms200_modes():
    w = clean_world()
    for res, n in ((0.25, 721), (0.5, 361), (1.0, 181)):
        run = simulate_run(w, SimConfig(angular_res_deg=res), max_scans=2)
        assert run.scans[0].n_beams == n
    far = simulate_run(w, SimConfig(range_mode_m=32.0), max_scans=1)
    near = simulate_run(w, SimConfig(range_mode_m=8.0), max_scans=1)
    assert np.isfinite(far.scans[0].ranges_m).sum() > np.isfinite(near.scans[0].ranges_m).sum()
    with pytest.raises(SimError, match=r"0\.25, 0\.5 or 1"):
        SimConfig(angular_res_deg=0.3)
    with pytest.raises(SimError, match="8, 32 and 80"):
        SimConfig(range_mode_m=16.0)


def test_tilted_scanner_hits_the_floor():
    w = clean_world()
    run = simulate_run(w, SimConfig(tilt_deg=25.0, range_mode_m=32.0, dropout_prob=0.0), max_scans=5)
    s = run.scans[0]
    floor = run.hit_ids[0] == -2
    assert floor.any()
    # floor points all lie at the forward distance h / tan(tilt) after the paper's correction
    a, r = s.angles_rad[floor], s.ranges_m[floor]
    fwd = r * np.cos(a) * math.cos(math.radians(25.0))
    np.testing.assert_allclose(fwd, 1.69 / math.tan(math.radians(25.0)), atol=0.05)


def test_dxf_round_trip(tmp_path):
    w = cluttered_world()
    p = tmp_path / "w.dxf"
    save_world_dxf(w, p)
    first = p.read_bytes()
    save_world_dxf(w, p)
    assert p.read_bytes() == first
    back = load_world(p)
    np.testing.assert_allclose(back.map.segments, w.map.segments, atol=1e-9)
    np.testing.assert_allclose(back.obstacles_xy, w.obstacles_xy, atol=1e-9)
    np.testing.assert_allclose(back.path_xy, w.path_xy, atol=1e-9)


def test_load_world_with_map_layers_and_given_path():
    from pathlib import Path

    dxf = Path(__file__).resolve().parent.parent / "maps" / "corridor.dxf"
    if not dxf.is_file():
        pytest.skip("maps/corridor.dxf is not in this checkout")
    path = np.array([(0.0, 0.0), (60.0, 0.0), (60.0, 30.0), (15.0, 30.0)])
    w = load_world(dxf, path_xy=path, map_layers=("WALLS", "DOORS", "GLASS"))
    walls_only = load_world(dxf, path_xy=path)
    assert len(walls_only.map) < len(w.map)
    assert w.path_length_m == pytest.approx(135.0)
    assert len(w.obstacles_xy) == 0
    run = simulate_run(w, SimConfig(dropout_prob=0.0), max_scans=5)
    assert run.obstacle_ratio == 0.0 and np.isfinite(run.scans[0].ranges_m).sum() > 300
    with pytest.raises(MapError, match="no path"):
        load_world(dxf)
