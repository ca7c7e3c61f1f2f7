"""WLS and IDC baselines: their building blocks recover known poses; both track the clean world."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vecloc.baselines.common import BaselineRun, run_proposed
from vecloc.baselines.idc import IDCParams, _rigid_ls, idc_match, run_idc, virtual_scan
from vecloc.baselines.wls import WLSParams, map_features, run_wls, scan_features, wls_estimate
from vecloc.scan import Scan
from vecloc.sim.raycast import raycast
from vecloc.sim.simulate import SimConfig, simulate_run
from vecloc.sim.worlds import clean_world
from vecloc.vmap import VectorMap

ANGLES = -np.pi / 2 + np.pi / 360 * np.arange(361)


def _room() -> VectorMap:
    # an L-shaped room, counter-clockwise (free space on the left)
    v = np.array([(-2, -2), (5, -2), (5, 1), (2, 1), (2, 4), (-2, 4)], float)
    return VectorMap.from_segments(np.hstack([v, np.roll(v, -1, axis=0)]))


def _scan_at(vm: VectorMap, pose, noise=0.0, seed=0) -> np.ndarray:
    r, _ = raycast(pose, ANGLES, vm.segments, 8.0)
    r = r + noise * np.random.default_rng(seed).standard_normal(r.shape)
    ok = np.isfinite(r)
    return np.column_stack([r[ok] * np.cos(ANGLES[ok]), r[ok] * np.sin(ANGLES[ok])])


def test_rigid_least_squares_exact():
    rng = np.random.default_rng(1)
    p = rng.uniform(-3, 3, (40, 2))
    om, t = 0.2, np.array([0.3, -0.1])
    c, s = math.cos(om), math.sin(om)
    q = p @ np.array([[c, -s], [s, c]]).T + t
    w, mpx, mpy, mqx, mqy = _rigid_ls(p[:, 0], p[:, 1], q[:, 0], q[:, 1])
    assert w == pytest.approx(om, abs=1e-12)
    np.testing.assert_allclose([mqx - (c * mpx - s * mpy), mqy - (s * mpx + c * mpy)], t, atol=1e-12)


def test_idc_recovers_a_small_offset():
    vm = _room()
    ref_pose = (0.0, 0.0, 0.1)
    ref_a, ref_r, ref_id = virtual_scan(vm, ref_pose, -np.pi / 2 - 0.3, np.pi / 2 + 0.3, np.pi / 1440, 8.5)
    # the new scan is taken 4 cm / 0.6 deg away from the reference pose
    dx, dy, dth = 0.03, -0.025, 0.01
    c, s = math.cos(ref_pose[2]), math.sin(ref_pose[2])
    true = (ref_pose[0] + c * dx - s * dy, ref_pose[1] + s * dx + c * dy, ref_pose[2] + dth)
    pts = _scan_at(vm, true)
    res = idc_match(pts, ref_a, ref_r, ref_id, IDCParams())
    # the registration moves new-scan points into the reference frame: it is the offset itself
    assert res.omega == pytest.approx(dth, abs=2e-4)
    np.testing.assert_allclose(res.t_xy, [dx, dy], atol=2e-3)
    assert res.n_pairs > 200
    assert np.all(np.linalg.eigvalsh(res.cov) > 0)


def test_wls_map_and_scan_features():
    vm = _room()
    mf = map_features(vm)
    assert mf.lines.shape == (6, 2) and (mf.lines[:, 1] >= 0).all()
    assert mf.points.shape == (6, 2)  # every vertex of the L is a 90 deg corner (one concave)
    pose = (0.5, 0.0, 0.0)
    feats = scan_features(_scan_at(vm, pose), WLSParams())
    assert feats.lines.shape[0] >= 4
    # the corners seen are map vertices, in the robot frame
    world = feats.points + np.array(pose[:2])
    d = np.min(np.hypot(*(world[:, None, :] - mf.points[None]).transpose(2, 0, 1)), axis=1)
    assert feats.points.shape[0] >= 2 and d.max() < 0.01


@pytest.mark.parametrize("use_prior", [True, False])
def test_wls_recovers_pose_from_offset_prediction(use_prior):
    vm = _room()
    true = np.array([0.5, 0.3, 0.2])
    feats = scan_features(_scan_at(vm, true, noise=0.005), WLSParams())
    pred = true + np.array([0.04, -0.03, 0.02])
    cov = np.diag([0.05**2, 0.05**2, 0.03**2])
    pose, pcov, n, status = wls_estimate(feats, map_features(vm), pred, cov, WLSParams(use_prior=use_prior), 8.0)
    assert status == "ok" and n >= 4
    assert np.hypot(*(pose[:2] - true[:2])) < 0.005
    assert abs(pose[2] - true[2]) < math.radians(0.2)
    assert np.all(np.diag(pcov) < np.diag(cov))


def _scans(n: int):
    w = clean_world()
    return simulate_run(w, SimConfig(seed=5), max_scans=n)


@pytest.fixture(scope="module")
def clean_run():
    return _scans(400)


@pytest.mark.parametrize("runner", [run_wls, run_idc, run_proposed])
def test_methods_track_the_clean_world(clean_run, runner):
    run = clean_run
    out = runner(run.map, run.scans, None, tuple(run.truth_xyt[0]))
    assert isinstance(out, BaselineRun)
    assert out.poses.shape == (len(run.scans), 3) and out.covs.shape == (len(run.scans), 3, 3)
    assert len(out.status) == len(run.scans) and out.times_s.shape == (len(run.scans),)
    err = np.hypot(*(out.poses[:, :2] - run.truth_xyt[:, :2]).T)
    odo = np.hypot(*(run.odom_xyt[:, :2] - run.truth_xyt[:, :2]).T)
    assert err.mean() < 0.01 and err.max() < 0.05
    assert err.mean() < odo.mean()


def test_methods_keep_prediction_without_returns():
    vm = _room()
    scans = [Scan(0.026 * k, ANGLES, np.full(361, np.nan), odom_pose=(0.5 + 0.01 * k, 0.0, 0.0)) for k in range(5)]
    for runner in (run_wls, run_idc):
        out = runner(vm, scans, None, (0.5, 0.0, 0.0))
        np.testing.assert_allclose(out.poses[:, 0], 0.5 + 0.01 * np.arange(5), atol=1e-9)
        assert set(out.status) == {"too_few_matches"}
