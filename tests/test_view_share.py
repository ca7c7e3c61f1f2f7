"""Scans close together are one view of the map: with odometry, each scan's estimate counts for
the share of an independent view it adds (``estimation.view_distance_m``, ``view_angle_rad``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from vecloc.localizer import Localizer, Status, process_scan, scan_view_share
from vecloc.params import EstimationParams, LocalizerParams
from vecloc.sim.procedural import generate_world, suite_config
from vecloc.sim.simulate import SimConfig, simulate_run, with_odometry_noise
from vecloc.sim.worlds import clean_world


def test_the_share_grows_with_the_distance_and_the_turn_and_is_bounded():
    ep = EstimationParams()
    d, a, lo = ep.view_distance_m, ep.view_angle_rad, ep.view_min_share
    at = (1.0, 2.0, 0.3)
    assert scan_view_share(at, at, ep) == lo  # standing still
    assert scan_view_share(at, (1.0 + 0.5 * d, 2.0, 0.3), ep) == pytest.approx(0.5)
    assert scan_view_share(at, (1.0, 2.0 - 0.25 * d, 0.3 + 0.25 * a), ep) == pytest.approx(0.5)
    assert scan_view_share(at, (1.0 + 2 * d, 2.0, 0.3), ep) == 1.0
    # the turn is measured the short way round
    assert scan_view_share((0, 0, math.pi - 0.01), (0, 0, -math.pi + 0.01), ep) == pytest.approx(max(0.02 / a, lo))
    # off: every scan in full; no previous pose: in full
    assert scan_view_share(at, at, dataclasses.replace(ep, view_distance_m=0.0)) == 1.0
    assert scan_view_share((math.nan, 0, 0), at, ep) == 1.0


def test_the_share_divides_the_estimates_position_covariance_only():
    run = simulate_run(clean_world(), SimConfig(seed=3), max_scans=300)
    p = LocalizerParams()
    loc = Localizer(run.map, p, init_pose=run.truth_xyt[0])
    k, r = [(k, r) for k, r in enumerate(loc.step(s) for s in run.scans) if r.status is Status.OK][-1]
    full = process_scan(run.scans[k], run.map, p, r.predicted_pose, r.predicted_cov)
    quarter = process_scan(run.scans[k], run.map, p, r.predicted_pose, r.predicted_cov, view_share=0.25)
    assert full.status is Status.OK and quarter.status is Status.OK
    assert full.view_share == 1.0 and quarter.view_share == 0.25
    model = np.diag([p.estimation.model_sigma_xy_m**2] * 2 + [p.estimation.model_sigma_theta_rad**2])
    c1, c4 = full.estimate.cov - model, quarter.estimate.cov - model
    np.testing.assert_allclose(c4[:2, :2], 4.0 * c1[:2, :2], rtol=1e-9)
    np.testing.assert_allclose(c4[:2, 2], 2.0 * c1[:2, 2], rtol=1e-9)
    assert c4[2, 2] == pytest.approx(c1[2, 2], rel=1e-12)
    # the same estimate, weighed less against the prediction
    np.testing.assert_allclose(quarter.estimate.pose, full.estimate.pose)
    moved = lambda res: np.linalg.norm(res.pose[:2] - res.predicted_pose[:2])  # noqa: E731
    assert moved(quarter) < moved(full)


def test_the_tracker_passes_the_share_of_its_own_motion_with_odometry_only():
    run = simulate_run(clean_world(), SimConfig(seed=3), max_scans=80)
    loc = Localizer(run.map, None, init_pose=run.truth_xyt[0])
    ep = loc.params.estimation
    shares, expected = [], []
    for s in run.scans:
        prev = None if loc.pose is None else loc.pose.copy()
        r = loc.step(s)
        shares.append(r.view_share)
        expected.append(1.0 if prev is None else scan_view_share(prev, r.predicted_pose, ep))
    np.testing.assert_allclose(shares[1:], expected[1:])
    step_m = run.config.speed_mps * run.config.scan_period_s  # 8 mm a scan: the least share each
    assert step_m / ep.view_distance_m < ep.view_min_share < 1.0
    assert np.median(shares[1:]) == ep.view_min_share
    bare = Localizer(run.map, None, init_pose=run.truth_xyt[0])
    assert all(bare.step(dataclasses.replace(s, odom_pose=None)).view_share == 1.0 for s in run.scans[:20])


def test_a_box_corner_seen_scan_after_scan_does_not_pull_the_pose_off():
    """A hall with few walls in range: for seconds the only map vectors matched are a box's two
    short faces, and each scan's estimate repeats the same few-centimetre error. Fused as news at
    37.5 Hz, the estimates pulled the pose 10 cm off while it reported 2 cm; counted as the views
    they are, it stays near 5 cm and within the reported 3 sigma."""
    world = generate_world("hall", 2, obstacle_ratio=0.15)
    cfg = suite_config(speed_mps=0.3, scan_period_s=1.0 / 37.5, odom_noise_frac=0.1, seed=2)
    run = with_odometry_noise(simulate_run(world, cfg, max_scans=1250), 0.05)

    def errors(params):
        loc = Localizer(run.map, params, init_pose=run.truth_xyt[0])
        res = [loc.step(s) for s in run.scans]
        pose = np.array([r.pose for r in res])
        err = np.hypot(*(pose[:, :2] - run.truth_xyt[:, :2]).T)
        sig = np.array([math.sqrt(max(np.linalg.eigvalsh(r.cov[:2, :2]))) for r in res])
        return err, sig

    err, sig = errors(LocalizerParams())
    err_every, sig_every = errors(LocalizerParams.from_dict({"estimation": {"view_distance_m": 0.0}}))
    stretch = slice(950, 1250)  # the box's corner alone
    assert err_every[stretch].max() > 0.07 and (err_every[stretch] > 3 * sig_every[stretch]).mean() > 0.2
    assert err[stretch].max() < 0.06 and (err[stretch] <= 3 * sig[stretch]).all()


def test_a_consensus_needs_views_not_just_scans():
    """Refused corrections win when consecutive scans agree on them (the prediction was wrong). In
    a hall at 37.5 Hz three scans 8 mm apart agreed on the same wrong fit of a few points and moved
    a pose 2 cm off to 0.36 m off; counted in views, the consensus waits for scans from elsewhere."""
    world = generate_world("hall", 4, obstacle_ratio=0.15)
    cfg = suite_config(speed_mps=0.3, scan_period_s=0.02664, odom_noise_frac=0.1, seed=4)
    run = with_odometry_noise(simulate_run(world, cfg, max_scans=4800), 0.1)
    loc = Localizer(run.map, None, init_pose=run.truth_xyt[0])
    res = [loc.step(s) for s in run.scans]
    pose = np.array([r.pose for r in res])
    err = np.hypot(*(pose[:, :2] - run.truth_xyt[:, :2]).T)
    assert err[4600:].max() < 0.1
    # the wrong fit was offered there, and refused
    assert sum(r.status is Status.REJECTED for r in res[4680:4720]) >= 3
    views = [float(r.reason.split()[2]) for r in res if r.reason.startswith("consensus of ")]
    assert all(v >= loc.params.estimation.consensus_scans - 1e-6 for v in views)
