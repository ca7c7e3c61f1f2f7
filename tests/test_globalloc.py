"""Global localization: known poses recovered from nothing, look-alike places reported ambiguous,
evidence over scans resolving them, the pair index bounded and cached, and the real logs."""

import dataclasses
import math

import numpy as np
import pytest
from conftest import cast

from vecloc.errors import MapError, ParameterError
from vecloc.globalloc import (
    GlobalParams,
    GlobalStatus,
    GlobalTracker,
    build_pair_index,
    cached_pair_index,
    global_localize,
    load_pair_index,
    score_pose,
)
from vecloc.globalloc.index import cache_path
from vecloc.scan import Scan
from vecloc.sim.worlds import clean_world
from vecloc.vmap import VectorMap

ANGLES = np.linspace(-np.pi / 2, np.pi / 2, 361)


def _scan(segments, pose, rng, *, t=0.0, noise=0.005):
    r = cast(pose, ANGLES, segments, 8.0) + rng.normal(0.0, noise, ANGLES.size)
    return Scan(t, ANGLES, r, max_range_m=8.0)


def _err(pose, truth):
    return math.hypot(pose[0] - truth[0], pose[1] - truth[1]), abs(math.remainder(pose[2] - truth[2], 2 * math.pi))


def _corridor(length=100.0, period=5.0, width=2.4, unique_at=None):
    """A straight corridor along x with a door recess every ``period`` on both walls; with
    ``unique_at``, the south wall's recess there is a wide, deep niche (the one distinct place).
    Counter-clockwise around the free space."""

    def wall(y, sign):
        pts = [(0.0, y)]
        for k in range(int(length // period)):
            c = (k + 0.5) * period
            w, d = (2.0, 1.0) if unique_at is not None and sign < 0 and abs(c - unique_at) < period / 2 else (0.9, 0.3)
            pts += [(c - w / 2, y), (c - w / 2, y + sign * d), (c + w / 2, y + sign * d), (c + w / 2, y)]
        return [*pts, (length, y)]

    v = np.array(wall(-width / 2, -1) + wall(width / 2, 1)[::-1])
    return np.hstack([v, np.roll(v, -1, axis=0)])


@pytest.fixture(scope="module")
def clean():
    w = clean_world()
    return w, build_pair_index(w.map)


# -- one scan -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("pose", [(15.0, 10.5, 0.3), (19.5, 6.0, 1.2), (12.5, 12.0, -0.8), (20.0, 0.0, 2.0)])
def test_known_pose_recovered_from_one_scan_in_simulation(clean, pose):
    world, index = clean
    scan = _scan(world.segments_xy, pose, np.random.default_rng(1))  # map walls and objects absent from it
    res = global_localize(world.map, scan, index=index)
    # the top hypothesis is the truth; found when the scan alone sets it clearly apart, else ambiguous
    assert res.status in (GlobalStatus.FOUND, GlobalStatus.AMBIGUOUS)
    e_m, e_rad = _err(res.best.pose, pose)
    assert e_m < 0.05 and e_rad < math.radians(1.0)
    assert res.best.explained_fraction > 0.6 and res.best.score == max(h.score for h in res.hypotheses)
    assert sum(h.score for h in res.hypotheses) <= 1.0 + 1e-9
    assert (res.status is GlobalStatus.FOUND) == (res.log_ratio >= GlobalParams().found_log_ratio)
    # the covariance is a covariance, and the truth lies well inside it
    assert np.allclose(res.best.cov, res.best.cov.T) and (np.linalg.eigvalsh(res.best.cov) > 0).all()
    d = (res.best.pose - np.array(pose))[:2]
    assert d @ np.linalg.solve(res.best.cov[:2, :2], d) < 25.0


def test_a_distinctive_view_is_found_from_one_scan(clean):
    world, index = clean
    pose = (20.0, 0.0, 2.0)  # the corner of the two corridors: walls, door recesses, the room beyond
    res = global_localize(world.map, _scan(world.segments_xy, pose, np.random.default_rng(1)), index=index)
    assert res.status is GlobalStatus.FOUND
    assert _err(res.best.pose, pose)[0] < 0.05


def test_more_range_noise_moves_the_pose_more(clean):
    world, index = clean
    pose = (20.0, 0.0, 2.0)
    errs = []
    for noise in (0.002, 0.03):
        res = global_localize(
            world.map, _scan(world.segments_xy, pose, np.random.default_rng(2), noise=noise), index=index
        )
        errs.append(_err(res.best.pose, pose)[0])
    assert errs[0] < errs[1] < 0.1


def test_a_scan_that_sees_nothing_reports_none(clean):
    world, index = clean
    scan = Scan(0.0, ANGLES, np.full(ANGLES.size, np.nan), max_range_m=8.0)
    res = global_localize(world.map, scan, index=index)
    assert res.status is GlobalStatus.NONE and res.hypotheses == () and "no vectors" in res.reason


def test_the_map_explains_the_true_pose_better_than_a_shifted_one(clean):
    world, _ = clean
    pose = np.array([15.0, 10.5, 0.3])
    scan = _scan(world.map.segments, pose, np.random.default_rng(3))
    at_truth = score_pose(world.map, scan, pose)
    shifted = score_pose(world.map, scan, pose + np.array([0.3, 0.0, 0.0]))
    assert at_truth.explained_fraction > 0.95 and at_truth.through_fraction == 0.0
    assert at_truth.log_likelihood > shifted.log_likelihood + 5.0
    assert shifted.explained_fraction < at_truth.explained_fraction and shifted.through_fraction > 0.0


def test_a_symmetric_corridor_is_ambiguous_never_a_single_wrong_pose():
    segs = _corridor()
    vm = VectorMap.from_segments(segs)
    index = build_pair_index(vm)
    truth = (50.0, 0.1, 0.0)
    scan = _scan(segs, truth, np.random.default_rng(4))
    res = global_localize(vm, scan, index=index)
    assert res.status is GlobalStatus.AMBIGUOUS
    assert len(res.hypotheses) >= 3 and res.log_ratio < GlobalParams().found_log_ratio
    # the look-alike places are one door period apart (or the same turned round)
    xs = np.array([h.pose[0] for h in res.hypotheses])
    assert np.allclose((xs - truth[0] + 0.5) % 2.5, 0.5, atol=0.1)
    # about 40 of them (20 doors, both ways round) tie: with room for every one, the truth is among them
    wide = global_localize(vm, scan, index=index, top_k=60)
    assert wide.status is GlobalStatus.AMBIGUOUS and len(wide.hypotheses) >= 30
    assert any(max(_err(h.pose, truth)[0], 0.0) < 0.1 for h in wide.hypotheses)


def test_driving_with_odometry_resolves_the_corridor_at_its_one_distinct_place():
    segs = _corridor(unique_at=62.5)
    vm = VectorMap.from_segments(segs)
    tracker = GlobalTracker(vm, index=build_pair_index(vm))
    rng = np.random.default_rng(5)
    statuses = []
    for k, x in enumerate(np.arange(52.0, 60.0, 0.4)):
        res = tracker.update(_scan(segs, (x, 0.1, 0.0), rng, t=k * 0.2), None if k == 0 else (0.4, 0.0, 0.0))
        statuses.append(res.status)
        if res.status is GlobalStatus.FOUND:
            break
    # ambiguous while only look-alike doors are in range, found once the niche (61.5-63.5 m) is seen
    assert statuses[0] is GlobalStatus.AMBIGUOUS and statuses[-1] is GlobalStatus.FOUND
    assert GlobalStatus.FOUND not in statuses[:-1] and 61.5 - x < 8.0
    e_m, e_rad = _err(res.best.pose, (x, 0.1, 0.0))
    assert e_m < 0.05 and e_rad < math.radians(1.0)
    assert tracker.start_poses[0] is not None and _err(tracker.start_poses[0], (52.0, 0.1, 0.0))[0] < 0.1


def test_a_place_once_fixed_stays_found_down_a_plain_corridor():
    # a plain corridor (no doors) with one niche: seen at the start, left behind after 8 m
    length, half = 100.0, 1.2
    south = [(0.0, -half), (29.0, -half), (29.0, -half - 1.0), (31.0, -half - 1.0), (31.0, -half), (length, -half)]
    north = [(length, half), (0.0, half)]
    v = np.array(south + north)
    segs = np.hstack([v, np.roll(v, -1, axis=0)])
    vm = VectorMap.from_segments(segs)
    tracker = GlobalTracker(vm, index=build_pair_index(vm))
    rng = np.random.default_rng(8)
    xs = np.arange(24.0, 38.0, 0.4)  # within the 30 scans the tracker keeps
    statuses, singular = [], []
    for k, x in enumerate(xs):
        res = tracker.update(_scan(segs, (x, 0.1, 0.0), rng, t=k * 0.2), None if k == 0 else (0.4, 0.0, 0.0))
        statuses.append(res.status)
        singular.append(res.best.singular)
    # the last scans see the two parallel walls only, yet the place the niche fixed is carried by
    # the odometry and stays found (a look-alike further on would have been scored on the niche too)
    assert all(singular[-10:]) and not any(singular[:5])
    assert all(s is GlobalStatus.FOUND for s in statuses[-10:])
    e_m, e_rad = _err(res.best.pose, (xs[-1], 0.1, 0.0))
    assert e_m < 0.1 and e_rad < math.radians(1.0)


def test_a_bare_scanner_is_followed_by_matching_alone(clean):
    world, index = clean
    tracker = GlobalTracker(world.map, index=index)
    rng = np.random.default_rng(6)
    poses = [(14.0 + 0.1 * k, 10.0 + 0.05 * k, 0.2 + 0.02 * k) for k in range(6)]
    for k, p in enumerate(poses):
        res = tracker.update(_scan(world.segments_xy, p, rng, t=0.1 * k))  # no odometry at all
    assert res.status is GlobalStatus.FOUND and res.best.n_scans == len(poses)
    e_m, e_rad = _err(res.best.pose, poses[-1])
    assert e_m < 0.05 and e_rad < math.radians(1.0)


def test_tracker_rejects_a_malformed_odometry_increment(clean):
    world, index = clean
    tracker = GlobalTracker(world.map, index=index)
    scan = _scan(world.segments_xy, (15.0, 10.5, 0.3), np.random.default_rng(7))
    with pytest.raises(Exception, match="odom_delta"):
        tracker.update(scan, (0.1, float("nan"), 0.0))


# -- the pair index -----------------------------------------------------------------------------------
def _rooms(n_side, seed=0):
    """Rectangular rooms of random size on a grid, 12 m apart: 4 n_side^2 vectors."""
    rng = np.random.default_rng(seed)
    segs = []
    for i in range(n_side):
        for j in range(n_side):
            w, h = rng.uniform(3, 10, 2)
            x0, y0 = 12.0 * i, 12.0 * j
            c = [(x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h)]
            segs += [[*c[k], *c[(k + 1) % 4]] for k in range(4)]
    return VectorMap.from_segments(np.array(segs))


def _point_seg(p, a, b):
    d = b - a
    lam = np.clip((p - a) @ d / (d @ d), 0.0, 1.0)
    return float(np.hypot(*(a + lam * d - p)))


def _seg_seg(s1, s2):
    """Distance between two segments that do not cross (those of the rooms below never do)."""
    a, b, c, d = s1[:2], s1[2:], s2[:2], s2[2:]
    return min(_point_seg(a, c, d), _point_seg(b, c, d), _point_seg(c, a, b), _point_seg(d, a, b))


def test_index_pairs_are_exactly_the_near_non_parallel_ones():
    vm = _rooms(4)
    gp = GlobalParams(max_pair_distance_m=5.0)
    index = build_pair_index(vm, gp)
    got = {(int(a), int(b)) for a, b in zip(index.first, index.second, strict=True)}
    # brute force: ordered so that the second turns counter-clockwise from the first
    seg = vm.segments
    u = vm.unit_directions
    want = set()
    for i in range(len(vm)):
        for j in range(len(vm)):
            cr = u[i, 0] * u[j, 1] - u[i, 1] * u[j, 0]
            if cr > math.sin(gp.min_pair_angle_rad) and _seg_seg(seg[i], seg[j]) <= gp.max_pair_distance_m:
                want.add((i, j))
    assert got == want
    assert np.all(np.diff(index.alpha_rad) >= 0) and np.all((index.alpha_rad > 0) & (index.alpha_rad < np.pi))
    # extents are measured from the lines' crossing: for two sides of one room that is their shared corner
    same_room = index.first // 4 == index.second // 4
    ext = index.extents_m[same_room]
    assert np.allclose(np.minimum(np.abs(ext[:, :2]).min(axis=1), np.abs(ext[:, 2:]).min(axis=1)), 0.0, atol=1e-4)


def test_index_memory_is_bounded_by_the_partners_kept_per_vector():
    vm = _rooms(25)  # 2,500 vectors
    gp = GlobalParams(max_pair_distance_m=30.0, max_pairs_per_vector=8)
    index = build_pair_index(vm, gp)
    m = len(vm.matching_view.merged)
    assert len(index) <= m * gp.max_pairs_per_vector
    assert index.nbytes == len(index) * 28 and index.build_time_s > 0.0
    # every vector keeps its nearest partners: the corners of its own room are among them
    ids = np.concatenate([index.first, index.second])
    assert np.unique(ids).size == m


def test_index_cache_beside_the_map_is_reused_and_never_replaces_a_foreign_file(tmp_path, clean):
    world, _ = clean
    map_path = tmp_path / "map.json"
    map_path.write_text("{}")  # stands for the map file; only its name and folder matter here
    gp = GlobalParams()
    first = cached_pair_index(world.map, gp, map_path)
    path = cache_path(map_path, world.map, gp)
    assert path.is_file() and path.parent == tmp_path
    again = cached_pair_index(world.map, gp, map_path)
    assert np.array_equal(again.first, first.first) and np.array_equal(again.extents_m, first.extents_m)
    assert load_pair_index(path).fits(world.map, gp)
    # another map's index (or any file) under that name stays as it is; this map's index is built in memory
    other = VectorMap.from_segments(world.map.segments[:-3])
    path.write_bytes(b"not an index")
    idx = cached_pair_index(world.map, gp, map_path)
    assert path.read_bytes() == b"not an index" and idx.fits(world.map, gp) and not idx.fits(other, gp)
    with pytest.raises(MapError):
        load_pair_index(path)


def test_an_index_of_another_map_is_refused(clean):
    world, index = clean
    other = VectorMap.from_segments(world.map.segments[:-3])
    scan = _scan(world.segments_xy, (15.0, 10.5, 0.3), np.random.default_rng(8))
    with pytest.raises(MapError, match="another map"):
        global_localize(other, scan, index=index)


def test_parameters_are_validated_not_clamped():
    with pytest.raises(ParameterError, match="max_range_m"):
        GlobalParams(max_range_m=0.1)
    with pytest.raises(ParameterError, match="max_pairs_per_vector"):
        GlobalParams(max_pairs_per_vector=2.5)
    assert dataclasses.replace(GlobalParams(), found_log_ratio=12.0).found_log_ratio == 12.0
    # a runner-up dropped below the margin must not let a smaller margin pass as found
    with pytest.raises(ParameterError, match="prune_log_ratio"):
        GlobalParams(found_log_ratio=30.0, prune_log_ratio=20.0)


# -- real logs ------------------------------------------------------------------------------------------
@pytest.mark.realdata
@pytest.mark.parametrize("name", ["aces", "mit-csail"])
def test_real_keyframes_found_or_honestly_not(shared_data, name):
    from vecloc.bench.globalloc import real_trial

    trial = real_trial(name, 12)  # 12 keyframes spread over the log, their scans alone
    index = build_pair_index(trial.map)
    outcomes, top_right = [], 0
    for k in trial.start_scans.tolist():
        truth = trial.truth_xyt[int(np.flatnonzero(trial.truth_scan == k)[0])]
        res = global_localize(trial.map, trial.scans[k], index=index)
        right = [
            max(_err(h.pose, truth)[0] / 0.3, _err(h.pose, truth)[1] / math.radians(5)) <= 1 for h in res.hypotheses
        ]
        top_right += bool(right and right[0])
        if res.status is GlobalStatus.FOUND:
            outcomes.append("correct" if right[0] else "wrong")
        else:
            outcomes.append(res.status.value)
    # never a wrong pose declared; MIT CSAIL is found from most single scans, and ranked first from
    # nearly all, while ACES (a building symmetric by quarter turns, its map with few cross walls)
    # is mostly left ambiguous or none from one scan: it needs the robot to drive
    assert outcomes.count("wrong") == 0
    if name == "mit-csail":
        assert outcomes.count("correct") >= 6 and top_right >= 10
    else:
        assert top_right >= 2 and outcomes.count("ambiguous") + outcomes.count("none") >= 6
