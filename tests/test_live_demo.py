"""The live demo without hardware: the emulator's scene, its map, and a bare LMS200 (no odometry)."""

import math
import threading

import numpy as np

from app.sources import LiveSource
from app.state import AppState
from vecloc.lms200.emulator import SceneSource
from vecloc.scan import Scan
from vecloc.vmap import load_map


def test_emulator_room_map_is_the_scene_and_faces_the_free_space():
    vm = load_map("maps/emulator-room.json")
    np.testing.assert_array_equal(vm.segments, SceneSource.vector_map().segments)
    assert vm.problems() == []
    # the sensor's path (y = 2 m, x 1.5 - 8.5 m) sees the left side of the room walls
    d = vm.end_xy[:5] - vm.start_xy[:5]
    to_robot = np.array([5.0, 2.0]) - vm.start_xy[:5]
    assert (d[:, 0] * to_robot[:, 1] - d[:, 1] * to_robot[:, 0] > 0).all()


def test_bare_lms200_is_tracked_with_a_constant_velocity_prediction():
    """No odometry at all: the dashboard's live path must still follow a robot driving at 0.3 m/s."""
    scene = SceneSource(speed_mps=0.3)
    vm = SceneSource.vector_map()
    angles = np.linspace(-math.pi / 2, math.pi / 2, 361)
    scans = []
    for k in range(400):  # 10.7 s: from x = 1.5 m to x = 4.7 m
        t = k * 0.02664
        r = scene.ranges(k, t, angles)
        scans.append(Scan(t, angles, np.where(np.isfinite(r), r, np.nan), max_range_m=8.0))
    taken = threading.Semaphore(0)

    def paced():
        for s in scans:
            yield s
            taken.acquire(timeout=5.0)

    st = AppState(vm, auto_rerun=False)
    src = LiveSource("scene", paced)
    st.open_live(src, init_pose=SceneSource.START_POSE)
    errors = []
    for k in range(len(scans)):
        assert st.tick(wait_s=5.0)
        taken.release()
        true = scene.pose(scans[k].t)
        est = st.frame.result.pose
        errors.append(math.hypot(est[0] - true[0], est[1] - true[1]))
    st.close()
    errors = np.array(errors)
    # once the far wall is in range (x > 2 m) the estimate follows the robot to within centimetres
    assert errors[100:].max() < 0.05, errors[100:].max()
