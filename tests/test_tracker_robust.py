"""The tracker around the three steps: honest covariance, consensus, lost and relocalization,
tracking without odometry, global start, and the real logs (issues 11, 12 and 17)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from vecloc.cli import main
from vecloc.geometry import compose, relative
from vecloc.localizer import Localizer, Status
from vecloc.params import LocalizerParams
from vecloc.scan import Scan
from vecloc.sim.kidnap import kidnap, without_odometry
from vecloc.sim.raycast import raycast
from vecloc.sim.simulate import SimConfig, simulate_run
from vecloc.sim.worlds import clean_world, cluttered_world

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"


@pytest.fixture(scope="module")
def clean_run():
    return simulate_run(clean_world(), SimConfig(seed=3), max_scans=1500)


def _errors(run, results):
    pose = np.array([r.pose for r in results])
    return np.hypot(*(pose[:, :2] - run.truth_xyt[: len(results), :2]).T)


def test_the_covariance_is_never_below_the_model_error(clean_run):
    p = LocalizerParams()
    loc = Localizer(clean_run.map, p, init_pose=clean_run.truth_xyt[0])
    res = [loc.step(s) for s in clean_run.scans[:400]]
    sig = np.array([np.sqrt(np.diag(r.cov)) for r in res if r.status in (Status.OK, Status.SINGULAR)])
    assert sig[:, :2].min() >= p.estimation.model_sigma_xy_m * 0.999
    assert sig[:, 2].min() >= p.estimation.model_sigma_theta_rad * 0.999
    # and the error stays well inside it on a clean world
    assert _errors(clean_run, res).mean() < 0.01


@pytest.mark.parametrize(("side_m", "turn_deg", "within"), [(0.15, 0.0, 20), (0.0, 8.0, 5)])
def test_a_wrong_prediction_is_overridden_by_the_scans(clean_run, side_m, turn_deg, within):
    """Odometry that jumps sideways (a slip) or turns (a turn in place that slipped): the scans win."""
    scans = list(clean_run.scans[:300])
    jump = 150
    for k in range(jump, len(scans)):
        x, y, th = scans[k].odom_pose
        nx, ny = -math.sin(th), math.cos(th)
        scans[k] = dataclasses.replace(
            scans[k], odom_pose=(x + side_m * nx, y + side_m * ny, th + math.radians(turn_deg))
        )
    loc = Localizer(clean_run.map, None, init_pose=clean_run.truth_xyt[0])
    res = [loc.step(s) for s in scans]
    err = _errors(clean_run, res)
    assert err[jump - 1] < 0.02
    assert err[jump + within :].max() < 0.03  # back on the scans within a few scans, and stays


@pytest.fixture(scope="module")
def long_run():
    # the whole path: the corridor, the corner, the second corridor and the room
    return simulate_run(clean_world(), SimConfig(seed=4), max_scans=3600)


def test_a_kidnapped_robot_is_reported_lost_and_comes_back(long_run):
    # carried 5 m round the corner: the scans no longer fit the odometry's pose at all
    t_lift = float(
        np.interp(17.5, np.cumsum(np.r_[0, np.hypot(*np.diff(long_run.truth_xyt[:, :2], axis=0).T)]), long_run.times_s)
    )
    kr = kidnap(long_run, [(t_lift, 5.0)])
    run, ev = kr.run, kr.kidnaps[0]
    loc = Localizer(run.map, None, init_pose=run.truth_xyt[0])
    res = [loc.step(s) for s in run.scans[: ev.index_put_down + 400]]
    err = _errors(run, res)
    t = run.times_s
    k0 = ev.index_put_down
    assert err[k0 - 1] < 0.05 and err[k0] > 2.0  # tracked before; the odometry did not see the carry
    lost = [k for k in range(k0, len(res)) if res[k].status is Status.LOST]
    assert lost and t[lost[0]] - t[k0] <= 1.0
    back = next(k for k in range(k0, len(res)) if err[k:].max() < 0.3)
    assert t[back] - t[k0] <= 3.0
    assert "relocalized" in " ".join(r.reason for r in res[k0 : back + 1])


def test_a_bare_scanner_is_tracked_from_its_scans(clean_run):
    bare = without_odometry(clean_run)
    loc = Localizer(bare.map, None, init_pose=bare.truth_xyt[0])
    res = [loc.step(s) for s in bare.scans]
    err = _errors(bare, res)
    assert err.mean() < 0.01 and err.max() < 0.1
    # the robot moved: a localizer that kept its start would be metres off
    assert np.hypot(*(bare.truth_xyt[-1, :2] - bare.truth_xyt[0, :2])) > 3.0


def test_odometry_that_stops_mid_run_is_carried_on_by_the_scans(clean_run):
    scans = list(clean_run.scans)
    scans[700:] = [dataclasses.replace(s, odom_pose=None) for s in scans[700:]]
    loc = Localizer(clean_run.map, None, init_pose=clean_run.truth_xyt[0])
    res = [loc.step(s) for s in scans]
    err = _errors(clean_run, res)
    assert err[700:].mean() < 0.01 and err.max() < 0.1


def test_a_cluttered_world_is_not_lost(clean_run):
    run = simulate_run(cluttered_world(), SimConfig(seed=1), max_scans=1500)
    loc = Localizer(run.map, None, init_pose=run.truth_xyt[0])
    err = _errors(run, [loc.step(s) for s in run.scans])
    assert err.mean() < 0.03 and err.max() < 0.25


def test_global_start_reports_global_until_found(long_run):
    start = 3000  # in the second corridor, the room ahead
    loc = Localizer(long_run.map, None, init_pose="global")
    res = [loc.step(s) for s in long_run.scans[start : start + 150]]
    found = next(k for k, r in enumerate(res) if r.status is not Status.GLOBAL)
    assert all(r.status is Status.GLOBAL for r in res[:found])
    pose = np.array([r.pose for r in res[found:]])
    err = np.hypot(*(pose[:, :2] - long_run.truth_xyt[start + found : start + len(res), :2]).T)
    assert err.max() < 0.05


def test_init_accepts_negative_numbers_and_global(tmp_path, clean_run):
    from vecloc.sim.output import write_carmen

    log = tmp_path / "run.clf"
    write_carmen(dataclasses.replace(clean_run, scans=clean_run.scans[:60]), log)
    out = tmp_path / "a.csv"
    _x, y, th = clean_run.truth_xyt[0]
    # a start pose that begins with a minus sign is a value, not an option
    world = str(Path(__file__).resolve().parents[1] / "maps" / "sim-clean.dxf")
    assert main(["localize", "--map", world, "--log", str(log), "--init", f"{-1.0},{y},{th}", "--out", str(out)]) == 0
    assert out.read_text().splitlines()[1].split(",")[1].startswith("-")
    out2 = tmp_path / "g.csv"
    assert main(["localize", "--map", world, "--log", str(log), "--init", "global", "--out", str(out2)]) == 0
    rows = out2.read_text().splitlines()
    # the start of the clean world is a plain corridor: global localization rightly waits
    assert rows[0].startswith("t,x,y,theta") and len(rows) == 61
    assert {r.split(",")[-1] for r in rows[1:]} <= {"global", "ok", "singular"}


@pytest.mark.realdata
@pytest.mark.skipif(not (DATA / "real" / "mit-csail").is_dir(), reason="../shared/data is absent")
def test_real_log_mit_csail_is_never_lost_and_honest():
    from vecloc.evaluation import absolute_errors, relation_errors
    from vecloc.io.trajectory import read_relations
    from vecloc.logs import read_scans
    from vecloc.vmap import load_map

    real = DATA / "real" / "mit-csail"
    vm = load_map(real / "map.dxf")
    scans, _ = read_scans(DATA / "carmen" / "mit-csail.clf")
    init = tuple(float(v) for v in (real / "init.txt").read_text().split(","))
    loc = Localizer(vm, None, init_pose=init)
    res = [loc.step(s) for s in scans]
    t = np.array([r.t for r in res])
    pose = np.array([r.pose for r in res])
    cov = np.array([r.cov for r in res])
    kf = np.genfromtxt(real / "keyframes.csv", delimiter=",", names=True)
    truth = np.column_stack([kf["x"], kf["y"], kf["theta"]])
    ab = absolute_errors(t, pose, kf["t"], truth, est_cov=cov).summary()
    rel = read_relations(DATA / "carmen" / "mit-csail.relations")
    re = relation_errors(t, pose, rel.t1_s, rel.t2_s, rel.delta).summary()
    assert ab["matched"] == len(kf)
    assert ab["lost"] == 0  # never off by more than 0.5 m
    assert ab["position_error_m"]["mean"] <= 0.05
    assert ab["inside_3sigma"]["all"] >= 0.90
    assert re["trans_error_m"]["mean"] <= 0.04 and re["rot_error_deg"]["mean"] <= 1.0


def test_a_kidnapped_bare_scanner_comes_back_and_stays(long_run):
    """Without odometry the relocalized jump must not be taken as a velocity (the pose would fly
    off at tens of m/s after it), and the scans' own motion carries the hypotheses."""
    t_lift = float(
        np.interp(17.5, np.cumsum(np.r_[0, np.hypot(*np.diff(long_run.truth_xyt[:, :2], axis=0).T)]), long_run.times_s)
    )
    kr = kidnap(long_run, [(t_lift, 5.0)])
    run, ev = without_odometry(kr.run), kr.kidnaps[0]
    loc = Localizer(run.map, None, init_pose=run.truth_xyt[0])
    res = [loc.step(s) for s in run.scans[: ev.index_put_down + 600]]
    err = _errors(run, res)
    k0 = ev.index_put_down
    assert err[k0 - 1] < 0.05 and err[k0] > 2.0
    assert any("relocalized" in r.reason for r in res[k0:])
    back = next(k for k in range(k0, len(res)) if err[k:].max() < 0.3)
    assert run.times_s[back] - run.times_s[k0] <= 10.0
    assert err[-100:].max() < 0.05


def _corridor_scan(x_sensor: float, half_width: float, end_x: float) -> tuple:
    """A corridor along +x (walls y = +-half_width from x = -5 to end_x, an end wall across it at
    end_x), and the scan of a sensor at (x_sensor, 0) facing +x (1 deg beams, 30 m)."""
    from vecloc.scan import Scan
    from vecloc.vmap import VectorMap

    h = half_width
    start = np.array([[-5.0, -h], [end_x, h], [end_x, -h]])
    end = np.array([[end_x, -h], [-5.0, h], [end_x, h]])
    vm = VectorMap(start, end)
    a = np.radians(np.arange(-90.0, 90.5, 1.0))
    best, _ = raycast((x_sensor, 0.0, 0.0), a, np.hstack([start, end]), 30.0)
    ranges = np.where(np.isfinite(best), best, np.nan)
    return vm, Scan(0.0, a, ranges, max_range_m=30.0)


def test_a_far_end_wall_fixes_the_position_along_a_corridor():
    """Five points on an end wall 10 m ahead (too few for a vector of their own) fix the position
    along the corridor that its parallel walls leave open; without them the estimate is singular."""
    from vecloc.localizer import process_scan

    vm, scan = _corridor_scan(2.0, 0.45, 12.0)
    on_end = np.isfinite(scan.ranges_m) & (np.abs(np.degrees(scan.angles_rad)) <= 2.5)
    assert on_end.sum() == 5
    pred = np.array([2.25, 0.03, 0.0])  # 25 cm too far along the corridor, 3 cm across it
    cov = np.diag([0.3**2, 0.05**2, 0.01**2])
    params = LocalizerParams.from_dict({"estimation": {"along_min_points": 4}})  # the default asks for 6
    res = process_scan(scan, vm, params, pred, cov)
    assert res.status is Status.OK
    # fused with the prediction: 25 cm times the fix's share of the variance is left
    p = LocalizerParams().estimation
    r = p.along_sigma_m**2 + p.model_sigma_xy_m**2
    assert abs(res.pose[0] - 2.0) < 0.25 * r / (0.3**2 + r) + 0.005 and abs(res.pose[1]) < 0.01
    assert math.sqrt(res.cov[0, 0]) < 0.15  # the fix is believed (within the wall's own error)
    off = LocalizerParams.from_dict({"estimation": {"along_min_points": 0}})
    res0 = process_scan(scan, vm, off, pred, cov)
    assert res0.status is Status.SINGULAR
    assert abs(res0.pose[0] - 2.25) < 0.01  # along the walls the prediction stays


def test_a_side_corridor_far_beyond_one_gate_is_found_by_searching_along_the_axis():
    """A bare scanner stood still in a plain corridor while its estimate drifted on 1.5 m (the scans
    could not tell), 0.6 m std-dev along the corridor. When the side corridor comes into view, one
    gate wide enough for 3 std-devs would pair its near wall with the far wall of the map's side
    corridor, 25 cm away; the search along the axis puts it where it is."""
    from vecloc.localizer import process_scan
    from vecloc.vmap import VectorMap

    # free space counter-clockwise: a corridor along y, a side corridor to +x at -0.9 < y < 0.8
    v = np.array([(-1.2, -12.0), (1.6, -12.0), (1.6, -0.9), (8.0, -0.9), (8.0, 0.8), (1.6, 0.8), (1.6, 12.0),
                  (-1.2, 12.0)])  # fmt: skip
    segs = np.hstack([v, np.roll(v, -1, axis=0)])
    vm = VectorMap.from_segments(segs)
    truth = np.array([0.0, -1.9, -0.39])
    a = np.radians(np.linspace(-90.0, 90.0, 361))
    r, _ = raycast(tuple(truth), a, segs, 8.0)
    r = r + np.random.default_rng(3).normal(0.0, 0.01, r.size)
    scan = Scan(0.0, a, np.where(np.isfinite(r), r, np.nan), max_range_m=8.0)
    pred = truth + np.array([0.0, -1.5, 0.0])
    cov = np.diag([0.05**2, 0.6**2, 0.005**2])
    res = process_scan(scan, vm, LocalizerParams(), pred, cov)
    assert res.status is Status.OK
    assert math.hypot(*(res.pose[:2] - truth[:2])) < 0.05
    # one wide gate instead: the wrong walls pair up, and the estimate stays far from the truth
    off = LocalizerParams.from_dict({"matching": {"position_search_cap_m": 0.0}})
    res0 = process_scan(scan, vm, off, pred, cov)
    assert math.hypot(*(res0.pose[:2] - truth[:2])) > 0.2


def _cast(start, end, x_sensor: float, step_deg: float = 0.5, max_range: float = 8.0) -> np.ndarray:
    """Points (robot frame) of a sensor at (x_sensor, 0) facing +x among the segments start -> end."""
    a = np.radians(np.arange(-90.0, 90.0 + step_deg / 2, step_deg))
    r, _ = raycast((x_sensor, 0.0, 0.0), a, np.hstack([start, end]), max_range)
    keep = np.isfinite(r)
    return np.column_stack([r[keep] * np.cos(a[keep]), r[keep] * np.sin(a[keep])])


def _walls(with_jamb: bool):
    """A corridor along +x, 2 m wide, 40 m long; with a door recess (25 cm deep, 1 m wide) at x = 3."""
    start = [[-20.0, -1.0], [20.0, 1.0]]
    end = [[20.0, -1.0], [-20.0, 1.0]]
    if with_jamb:  # the lower wall broken by the recess: wall, jamb, back of the recess, jamb, wall
        start = [[-20.0, -1.0], [3.0, -1.0], [3.0, -1.25], [4.0, -1.25], [20.0, 1.0]]
        end = [[3.0, -1.0], [3.0, -1.25], [4.0, -1.25], [4.0, -1.0], [-20.0, 1.0]]
        start.append([4.0, -1.0])
        end.append([20.0, -1.0])
    return np.array(start), np.array(end)


def test_scan_to_scan_motion_along_a_corridor_from_a_door_recess():
    """Without odometry, between parallel walls: the motion along them comes from whatever both
    scans see across them (here a door recess the map need not have), and a plain corridor gives
    no answer rather than a biased one (points matched to points would say the sensor stood still)."""
    from vecloc.localizer import _along_shift, _densely_sampled, _in_view, _LastScan, _scan_surfaces

    sp = LocalizerParams().segmentation
    u = np.array([1.0, 0.0])
    gate, radius = 0.3, 0.05

    def shift_of(start, end, moved, predicted):
        first = _cast(start, end, 0.0)  # the last scan, taken at the origin
        last = _LastScan(first, np.zeros(3), sp)
        assert np.array_equal(last.surfaces, _scan_surfaces(first, sp))
        now = _cast(start, end, moved)  # taken at ``moved``, placed at ``predicted``
        now = now[_densely_sampled(now, sp)] + [predicted, 0.0]
        return _along_shift(now[_in_view(now, last, gate + radius)], last.surfaces, u, gate, radius, 6)

    for moved in (0.0, 0.07, -0.04, 0.12):
        got = shift_of(*_walls(with_jamb=True), moved, moved + 0.10)  # predicted 10 cm too far
        assert got is not None
        shift, var, _ = got
        assert abs(shift + 0.10) < 0.01  # the shift that undoes the prediction's error
        assert 0.002 < math.sqrt(var) < 0.1
    assert shift_of(*_walls(with_jamb=False), 0.07, 0.17) is None


def test_the_last_scans_surfaces_do_not_depend_on_where_it_was_placed():
    # the gap rule measures ranges from the sensor: the same scan placed 100 m from the map's
    # origin has the same surfaces, moved (a range from the origin there joined every gap)
    from vecloc.localizer import _scan_surfaces, _to_map

    sp = LocalizerParams().segmentation
    a = np.linspace(-1.2, 1.2, 200)
    r = np.where(np.abs(a) < 0.3, 4.0, 2.5)  # a far stretch behind a near one: two jumps
    pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
    here = _scan_surfaces(pts, sp)
    pose = (100.0, 50.0, 0.3)
    there = _scan_surfaces(pts, sp, pose)
    assert here.shape == there.shape and here.shape[0] >= 3  # the jumps stay unjoined
    moved = np.hstack([_to_map(here[:, :2], pose), _to_map(here[:, 2:], pose)])
    np.testing.assert_allclose(there, moved, atol=1e-9)


def test_the_velocity_median_is_numpys_over_the_window():
    from vecloc.localizer import _Twists

    rng = np.random.default_rng(3)
    tw = _Twists(8)
    assert tw.median_within(0.0, 1.0) is None
    kept = []
    for k in range(20):  # more than it holds: the oldest go
        v = rng.normal(size=3)
        tw.append(0.1 * k, v)
        kept = [*kept, (0.1 * k, v)][-8:]
        for window in (0.05, 0.25, 0.45, 5.0):
            recent = [v for t, v in kept if 0.1 * k - t <= window]
            got = tw.median_within(0.1 * k, window)
            assert np.array_equal(got, np.median(np.asarray(recent), axis=0))
    tw.clear()
    assert len(tw) == 0 and tw.median_within(2.0, 5.0) is None


def _blind_stretch(run, a: int, b: int, clear_m: float):
    """The run's map without the vectors within ``clear_m`` of the path between scans a and b (a
    stretch the map lacks), and its odometry over that stretch scaled by 1.1 and turning 3 deg per
    metre (wheels that slip): only the scans can tell."""
    path = run.truth_xyt[a:b, :2]
    seg = run.map.segments
    mid = 0.5 * (seg[:, :2] + seg[:, 2:])
    d = np.min(np.hypot(mid[:, None, 0] - path[None, ::10, 0], mid[:, None, 1] - path[None, ::10, 1]), axis=1)
    blind = run.map.subset(d > clear_m)
    scans = list(run.scans)
    odom = np.array([s.odom_pose for s in scans], np.float64)
    drift = odom.copy()
    for k in range(a + 1, len(scans)):
        inc = relative(odom[k - 1], odom[k])
        dist = math.hypot(inc[0], inc[1])
        if k <= b:
            inc = (1.1 * inc[0], 1.1 * inc[1], inc[2] + math.radians(3.0) * dist)
        drift[k] = compose(drift[k - 1], inc)
    scans = [dataclasses.replace(s, odom_pose=tuple(float(v) for v in drift[k])) for k, s in enumerate(scans)]
    return blind, scans


def test_where_the_map_says_nothing_the_scans_refine_the_odometry(clean_run):
    """Laser odometry (``motion.scan_match_when_unmatched``): through a stretch the map lacks, the
    odometry's drift is corrected scan to scan; without it the drift adds up."""
    a, b = 500, 900
    blind, scans = _blind_stretch(clean_run, a, b, 9.0)
    errs = {}
    for on in (True, False):
        p = LocalizerParams().replace("motion", scan_match_when_unmatched=on).replace("tracking", relocalize=False)
        loc = Localizer(blind, p, init_pose=clean_run.truth_xyt[0])
        res = [loc.step(s) for s in scans[: b + 1]]
        err = _errors(clean_run, res)
        unmatched = sum(r.status not in (Status.OK, Status.SINGULAR) for r in res[a:b])
        errs[on] = err[b]
        assert unmatched > 0.8 * (b - a)  # the map really says nothing there
    drifted = np.hypot(*(np.asarray(scans[b].odom_pose[:2]) - np.asarray(scans[a].odom_pose[:2])))
    assert errs[False] > 0.05 * drifted  # the odometry alone drifts by several centimetres
    assert errs[True] < 0.25 * errs[False]


def test_the_best_pose_near_a_wrong_one_is_the_true_one(clean_run):
    """``GlobalTracker.refine_near``: from a pose 0.8 m and 1 deg off, the grid of seeds around it
    finds the true pose on one scan."""
    from vecloc.globalloc import GlobalTracker

    tracker = GlobalTracker(clean_run.map)
    k = 300
    truth = clean_run.truth_xyt[k]
    off = truth + np.array([0.7, -0.4, math.radians(1.0)])
    near = tracker.refine_near(clean_run.scans[k], off, 1.5, 0.5)
    assert near is not None
    assert math.hypot(*(near.pose[:2] - truth[:2])) < 0.03
    assert abs(math.remainder(near.pose[2] - truth[2], math.tau)) < math.radians(0.5)
    assert tracker.n_updates == 0  # the tracker's own state is untouched


def test_a_robot_lost_in_clutter_does_not_jump_to_a_look_alike_far_away():
    """A 70 % clutter hall (`vecloc bench robustness`: hall-0-70/odom5): lost for a minute among
    objects the map lacks, the tracked pose drifts by about a metre. A global hypothesis 26 m away
    explained the scans better than the tracked pose and was taken; it must also beat the poses
    near the tracked one (``tracking.relocalize_local_m``), and does not."""
    from vecloc.bench.robustness import ODOM_PERIOD_S, ODOM_SPEED_MPS, Group, _world
    from vecloc.sim.procedural import suite_config
    from vecloc.sim.simulate import with_odometry_noise

    g = Group("hall", 0, 0.7, ("odom",))
    world = _world("hall", 0, 0.7, None)
    cfg = suite_config(speed_mps=ODOM_SPEED_MPS, scan_period_s=ODOM_PERIOD_S, odom_noise_frac=0.1, seed=g.sim_seed)
    run = with_odometry_noise(simulate_run(world, cfg, max_scans=3600), 0.05)
    loc = Localizer(run.map, None, init_pose=run.truth_xyt[0])
    res = [loc.step(s) for s in run.scans]
    err = _errors(run, res)
    assert sum(r.status is Status.LOST for r in res) > 500  # it was lost for long
    assert err.max() < 2.0


def test_a_far_jump_must_explain_the_way_there_unless_the_scans_paused(clean_run):
    """``Localizer._explains_the_way_there``: the scans the tracker was healthy on over the last
    ``tracking.relocalize_past_m`` of the path, carried back along the odometry from a candidate
    pose, must be explained at least ``lost_min_health`` times as well as the tracker did. The
    true pose passes; poses 4 m across the corridor or turned by 0.6 rad do not (4 m along it the
    walls explain the path as well: that the other checks must judge); after a pause
    in the scans (a robot carried away), or with odometry that has not moved since the last of those
    scans (carried while the scans went on), the path before it is not asked."""
    loc = Localizer(clean_run.map, None, init_pose=clean_run.truth_xyt[0])
    k = 700
    res = [loc.step(s) for s in clean_run.scans[: k + 1]]
    assert _errors(clean_run, res)[k] < 0.02
    assert len(loc._anchors) > 10  # one per 0.1 m of odometry
    # as when lost: no healthy scan over the last 0.3 m
    o = loc._odom_now
    while math.hypot(o[0] - loc._anchors[-1].odom[0], o[1] - loc._anchors[-1].odom[1]) < 0.3:
        loc._anchors.pop()
    true = clean_run.truth_xyt[k]
    assert loc._explains_the_way_there(true)
    for off in ((0.0, 4.0, 0.0), (0.0, -4.0, 0.5), (0.0, 0.0, 0.6)):
        assert not loc._explains_the_way_there(true + np.array(off))
    odom_now = loc._odom_now
    loc._odom_now = loc._anchors[-1].odom  # the odometry stood still since the last healthy scan: carried?
    assert loc._explains_the_way_there(true + np.array((0.0, 4.0, 0.0)))
    loc._odom_now = odom_now
    loc._pause_t = clean_run.scans[k].t  # the scans paused just before this one
    assert loc._explains_the_way_there(true + np.array((0.0, 4.0, 0.0)))
    off = LocalizerParams().replace("tracking", relocalize_past_m=0.0)
    loc.set_params(off)
    loc._pause_t = None
    assert loc._explains_the_way_there(true + np.array((0.0, 4.0, 0.0)))  # 0: not checked


def test_a_bare_scanner_that_starts_in_a_plain_corridor_keeps_its_error_inside_3_sigma():
    """A bare scanner that starts moving at 0.3 m/s down a plain corridor (nothing across it in
    view): the scans cannot tell it moves, and the estimate stands still. The error along grows
    with time, one unknown velocity's worth per second, so the reported std-dev along must grow as
    fast: with a random walk (scan by scan independent errors) it grows with the square root of the
    time and the truth leaves 3 sigma after 2.5 s; here it stays inside for all of 4 s."""
    from vecloc.vmap import VectorMap

    segs = np.array([[-100.0, -1.0, 100.0, -1.0], [100.0, 1.0, -100.0, 1.0]])  # free side between
    vm = VectorMap.from_segments(segs)
    a = np.radians(np.linspace(-90.0, 90.0, 361))
    rng = np.random.default_rng(5)
    loc = Localizer(vm, LocalizerParams(), init_pose=(0.0, 0.0, 0.0))
    inside = []
    for k in range(41):
        t = 0.1 * k
        truth = (0.3 * t, 0.0, 0.0)
        r, _ = raycast(truth, a, segs, 8.0)
        r = r + rng.normal(0.0, 0.01, r.size)
        res = loc.step(Scan(t, a, np.where(np.isfinite(r), r, np.nan), max_range_m=8.0))
        err = res.pose[0] - truth[0]
        inside.append(abs(err) <= 3.0 * math.sqrt(res.cov[0, 0]))
        assert abs(res.pose[1]) < 0.02  # across the walls it is fixed
    assert abs(err) > 0.8  # the scans could not tell it moved
    assert all(inside)
