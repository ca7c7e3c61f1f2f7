"""The 2D Pose Estimate dragged on the map as in RViz, and Follow robot while paused (issue 15), in
headless Chromium, asserted on the status line, the Pose and Scan boxes and the camera the
browser reports.

One dashboard for the module: the corridor trial (300 scans), paused."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from test_browser_trial_bugs import _box, _client, _status, _wait, corridor_dashboard, dashboard_page
from test_browser_trial_tools import _pose_line

from app.measure import CHROMIUM

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
    pytest.mark.timeout(120),
]


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    with corridor_dashboard(ws) as d:
        yield d


@pytest.fixture(scope="module")
def page(dash, browser):
    with dashboard_page(dash, browser, script=True) as p:
        yield p


def test_drag_a_2d_pose_estimate(dash, page):
    """2D Pose Estimate: press at the middle of the map view and drag up the screen (north in the
    locked top-down view): the robot starts again where the press was, heading 90 degrees."""
    page.get_by_role("tab", name="Run").click()
    client = _client(dash)
    cam = client.camera
    page.get_by_role("button", name="2D Pose Estimate", exact=True).click()
    _wait("pose mode", lambda: page.evaluate("window.__vecloc.poseMode"), 10, page)
    r = page.locator("canvas").first.bounding_box()
    x0, y0 = r["x"] + 0.5 * r["width"], r["y"] + 0.5 * r["height"]
    centre = np.asarray(cam.look_at[:2], float)  # what the middle of the view shows (straight down)
    n = dash.state.version
    try:
        page.mouse.move(x0, y0)
        page.mouse.down()
        for k in range(1, 6):
            page.mouse.move(x0 + 2, y0 - 24 * k)
        assert page.locator("[data-vecloc=pose-arrow] line").count() == 1  # the arrow shows while dragging
        page.mouse.up()
        # the press sets the position and the release the heading: wait for both
        want = 90.0 - math.degrees(math.atan2(2, 120))
        _wait(
            "the dragged pose",
            lambda: dash.state.version > n and abs(math.degrees(dash.state.frame.result.pose[2]) - want) < 3.0,
            15,
            page,
        )
        pose = dash.state.frame.result.pose
        assert np.hypot(*(pose[:2] - centre)) < 0.3
        assert math.degrees(pose[2]) == pytest.approx(90.0 - math.degrees(math.atan2(2, 120)), abs=3.0)
        assert not page.evaluate("window.__vecloc.poseMode")
        deg = math.degrees(pose[2])
        m = _wait("the pose on the status line", lambda: _pose_line(page, pose[0], deg), 10, page)
        assert float(m[3]) == pytest.approx(deg, abs=0.2)
        box = _box(page, "Pose (x m, y m, heading deg)")
        assert box.input_value().startswith(f"{pose[0]:.3f}, {pose[1]:.3f}")
    finally:  # the robot back on its track for the tests after this one
        dash.show(dash.state.set_pose(dash.state.replay.truth_xyt[dash.state.index]))


def test_follow_robot_while_paused_with_the_step_buttons_and_a_typed_scan(dash, page):
    """Follow robot while paused: the > and < buttons and a scan typed in the Scan box move the
    robot, and the camera stays over it."""
    page.get_by_role("tab", name="Run").click()
    client = _client(dash)
    dash.show(dash.state.seek(40))
    assert dash.panels["run"].gui_follow.value and not dash.state.playing

    def over_robot() -> bool:
        pose = dash.state.frame.result.pose
        return np.hypot(*(np.asarray(client.camera.look_at[:2]) - pose[:2])) < 0.05

    for _ in range(3):
        page.get_by_role("button", name=">", exact=True).click()
    _wait("three steps", lambda: dash.state.index == 43, 10, page)
    _wait("the camera over the robot", over_robot, 10, page)
    page.get_by_role("button", name="<", exact=True).click()
    _wait("one back", lambda: dash.state.index == 42 and _status(page)[0] == 43, 10, page)
    _wait("the camera over the robot", over_robot, 10, page)
    box = _box(page, "Scan")
    _wait("the Scan box at the robot", lambda: box.input_value() == "43", 10, page)
    for attempt in range(3):  # on a loaded machine the box's own update can land between typing and Enter
        box.fill("251")
        box.press("Enter")
        try:
            _wait("scan 251", lambda: dash.state.index == 250, 5, page)
            break
        except AssertionError:
            if attempt == 2:
                raise
    assert not dash.state.playing
    _wait("the status line", lambda: _status(page)[0] == 251, 10, page)
    _wait("the camera over the robot at scan 251", over_robot, 10, page)
    far = dash.state.frame.result.pose[:2]
    assert np.hypot(*(far - dash.state.replay.truth_xyt[42, :2])) > 1.5  # 208 scans on at 0.3 m/s: 1.7 m
