"""vecloc calibrate: a simulated laser mounted 2 deg off, 5 cm from the centre, odometry 80 ms late."""

import math

import numpy as np
import pytest

from vecloc.calibrate import CalibrateParams, apply_sensor_params, calibrate, hand_eye
from vecloc.geometry import compose, interpolate_pose
from vecloc.params import LocalizerParams
from vecloc.scan import Scan
from vecloc.sim.raycast import raycast
from vecloc.sim.simulate import SimConfig, simulate_run
from vecloc.sim.worlds import World, rect_xy
from vecloc.vmap import VectorMap

MOUNT = (0.04, 0.03, math.radians(2.0))  # 5 cm from the robot's centre, turned 2 deg
LAG_S = 0.08


def _mounted_run(n=1400, *, header_step=None, true_step=math.pi / 360, n_beams=361):
    """Scans from a laser at MOUNT on the robot; each scan carries the odometry of LAG_S earlier."""
    room = np.array([(0, 0), (6, 0), (6, 4), (3.5, 4), (3.5, 5), (2.5, 5), (2.5, 4), (0, 4)], float)
    walls = np.hstack([room, np.roll(room, -1, axis=0)])
    box = rect_xy(2.5, 2.0, 0.6, 0.4)[:, [2, 3, 0, 1]]
    vm = VectorMap.from_segments(np.vstack([walls, box]))
    path = np.array([[1.0, 1.0], [4.5, 1.0], [4.5, 3.0], [1.0, 3.0], [1.0, 1.2]])
    world = World(vm, np.zeros((0, 4)), path, "room")
    run = simulate_run(world, SimConfig(seed=5, odom_noise_frac=0.0), max_scans=n)
    rng = np.random.default_rng(0)
    true_angles = -math.pi / 2 + true_step * np.arange(n_beams)
    logged = true_angles if header_step is None else -math.pi / 2 + header_step * np.arange(n_beams)
    t, truth = run.times_s, run.truth_xyt
    scans = []
    for k in range(len(t)):
        sensor = compose(truth[k], MOUNT)
        r, _ = raycast(sensor, true_angles, world.segments_xy, 8.0)
        r = np.where(np.isfinite(r), r + 0.01 * rng.standard_normal(r.shape), np.nan)
        j = np.searchsorted(t, t[k] - LAG_S)
        j = int(np.clip(j, 1, len(t) - 1))
        odom = interpolate_pose(t[j - 1], truth[j - 1], t[j], truth[j], t[k] - LAG_S)
        scans.append(Scan(float(t[k]), logged, r, max_range_m=8.0, odom_pose=odom))
    return world, run, scans


@pytest.fixture(scope="module")
def mounted():
    return _mounted_run()


def test_mount_and_time_offset_are_recovered(mounted):
    world, run, scans = mounted
    init = compose(run.truth_xyt[0], MOUNT)
    cal = calibrate(world.map, lambda: iter(scans[::2]), init, CalibrateParams(beam_step_search=0.0))
    assert abs(math.degrees(cal.mount_yaw_rad - MOUNT[2])) <= 0.2
    assert math.hypot(cal.mount_x_m - MOUNT[0], cal.mount_y_m - MOUNT[1]) <= 0.01
    assert abs(cal.odom_time_offset_s - LAG_S) <= 0.01
    assert cal.icp_rms_m < 0.02


def test_the_parameter_file_puts_the_laser_back_where_it_is(mounted, tmp_path):
    world, run, scans = mounted
    init = compose(run.truth_xyt[0], MOUNT)
    cal = calibrate(world.map, lambda: iter(scans[::4]), init, CalibrateParams(beam_step_search=0.0))
    params = LocalizerParams.from_dict(cal.params_dict())
    assert params.motion.odom_time_offset_s == pytest.approx(cal.odom_time_offset_s, abs=1e-4)
    # the scan with the calibrated mount, placed at the robot's true pose, lands on the world's walls
    k = 300
    s = apply_sensor_params(scans[k], params.segmentation)
    sensor = compose(run.truth_xyt[k], s.sensor_offset)
    r, _ = raycast(sensor, s.angles_rad, world.segments_xy, 8.0)
    ok = np.isfinite(r) & np.isfinite(s.ranges_m)
    assert np.median(np.abs(r[ok] - s.ranges_m[ok])) < 0.02


def test_beam_step_of_a_wrong_header_is_found():
    # 181 beams really at 1 deg steps from -90 deg; the header says pi/180 * 180/180 ... i.e. 181 over 180 deg
    world, run, scans = _mounted_run(500, header_step=math.pi / 179, true_step=math.radians(1.0), n_beams=180)
    init = compose(run.truth_xyt[0], MOUNT)
    cal = calibrate(world.map, lambda: iter(scans[::3]), init, CalibrateParams(beam_scans=30))
    assert abs(cal.beam_step_rad - math.radians(1.0)) < 0.1 * abs(math.pi / 179 - math.radians(1.0))
    assert cal.beam_step_logged_rad == pytest.approx(math.pi / 179)


def test_hand_eye_is_exact_on_exact_motions():
    rng = np.random.default_rng(1)
    mount = (0.1, -0.05, 0.3)
    o_rel, s_rel = [], []
    for _ in range(50):
        o = (rng.uniform(-1, 1), rng.uniform(-0.2, 0.2), rng.uniform(-1, 1))
        m_inv = (
            -math.cos(mount[2]) * mount[0] - math.sin(mount[2]) * mount[1],
            math.sin(mount[2]) * mount[0] - math.cos(mount[2]) * mount[1],
            -mount[2],
        )
        s_rel.append(compose(compose(m_inv, o), mount))
        o_rel.append(o)
    x, y, yaw, rms = hand_eye(np.asarray(s_rel), np.asarray(o_rel))
    assert (x, y, yaw) == pytest.approx(mount, abs=1e-9) and rms < 1e-9
