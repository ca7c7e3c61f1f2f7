"""A ROS bag opened from the browser with its topics chosen (issue 15, "Real logs from the
browser: ... choose topics"), in headless Chromium.

The bag has two LaserScan topics (neither named ``scan``) and one Odometry topic. *Open log* on
it is refused with a notification naming both, and fills the *Scan topic* list with them; the
topic chosen there is the one replayed (its ranges), and *Odometry topic* "(none: laser only)"
replays the laser alone."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore
from test_browser_trial_bugs import _box, _choose, _status, _wait, corridor_dashboard, dashboard_page

from app.measure import CHROMIUM
from app.server import Dashboard, DashboardConfig

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
    pytest.mark.timeout(120),
]

N_BAG = 40
RANGE_M = {"/front_laser": 2.0, "/rear_laser": 3.0}


def _write_bag(path: Path) -> None:
    """A ROS1 bag: /front_laser and /rear_laser (LaserScan, ranges 2 m and 3 m), /odom driving along x."""
    from rosbags.rosbag1 import Writer

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    types = {"/front_laser": "sensor_msgs/msg/LaserScan", "/rear_laser": "sensor_msgs/msg/LaserScan"}
    types["/odom"] = "nav_msgs/msg/Odometry"

    def header(t: float, frame: str):
        sec = int(t)
        stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9))
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)

    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    cov = np.zeros(36)
    with Writer(path) as w:
        conns = {topic: w.add_connection(topic, types[topic], typestore=ts) for topic in types}
        for k in range(N_BAG):
            t = 100.0 + 0.1 * k
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=0.03 * k, y=0.0, z=0.0),
                orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
            )
            odom = T["nav_msgs/msg/Odometry"](
                header=header(t, "odom"),
                child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=V3(x=0.3, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)),
                    covariance=cov,
                ),
            )
            w.write(conns["/odom"], int(t * 1e9), ts.serialize_ros1(odom, types["/odom"]))
            for topic, r in RANGE_M.items():
                scan = T["sensor_msgs/msg/LaserScan"](
                    header=header(t + 0.01, "laser"),
                    angle_min=-math.pi / 2,
                    angle_max=math.pi / 2,
                    angle_increment=math.pi / 180,
                    time_increment=0.0,
                    scan_time=0.0,
                    range_min=0.1,
                    range_max=30.0,
                    ranges=np.full(181, r, dtype=np.float32),
                    intensities=np.zeros(0, dtype=np.float32),
                )
                w.write(conns[topic], int((t + 0.01) * 1e9), ts.serialize_ros1(scan, types[topic]))


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    with corridor_dashboard(ws, lambda d: _write_bag(ws / "two-lasers.bag")) as d:
        d.state.wait_rerun(60)
        yield d


@pytest.fixture(scope="module")
def page(dash, browser):
    with dashboard_page(dash, browser) as p:
        yield p


def _options(page, label: str) -> list[str]:
    """The entries the dropdown ``label`` offers on the page (its list opened, then closed)."""
    _box(page, label).click()
    opts = page.get_by_role("option")
    _wait(f"the {label} list", lambda: opts.count() > 0, 10, page)
    names = [t.strip() for t in opts.all_inner_texts()]
    page.keyboard.press("Escape")
    return names


def test_a_bag_with_two_laser_topics_is_opened_with_the_topic_chosen_in_the_page(dash, page):
    st = dash.state
    panel = dash.panels["sources"]
    page.get_by_role("tab", name="Run").click()
    assert _options(page, "Scan topic") == ["(found by type)"]  # nothing listed before a bag is opened
    _box(page, "Log file").fill("two-lasers.bag")
    _wait("the typed log path", lambda: panel.gui_log_path.value == "two-lasers.bag", 10, page)

    page.get_by_role("button", name="Open log").click()
    refusal = page.get_by_text("several laser scan topics (/front_laser, /rear_laser); choose one")
    _wait("the refusal naming both topics", lambda: refusal.count() > 0, 20, page)
    assert st.replay is None or st.replay.name != "two-lasers.bag"
    assert _options(page, "Scan topic") == ["(found by type)", "/front_laser", "/rear_laser"]
    assert _options(page, "Odometry topic") == ["(found by type)", "/odom", "(none: laser only)"]

    _choose(page, "Scan topic", "/rear_laser")
    _wait("the chosen topic", lambda: panel.gui_scan_topic.value == "/rear_laser", 10, page)
    page.get_by_role("button", name="Open log").click()
    _wait("the bag open", lambda: st.replay is not None and st.replay.name == "two-lasers.bag", 20, page)
    assert len(st.replay.scans) == N_BAG
    ranges = np.concatenate([s.ranges_m for s in st.replay.scans])
    assert np.allclose(ranges, RANGE_M["/rear_laser"], atol=1e-6)  # the rear laser's, not the front's
    # the odometry at each scan's time (10 ms after its pose, at 0.3 m/s)
    odom_x = np.array([s.odom_pose[0] for s in st.replay.scans])
    assert np.allclose(odom_x[:-1], 0.03 * np.arange(N_BAG - 1) + 0.003, atol=1e-6)
    _wait("the status line on the bag", lambda: _status(page)[1] == N_BAG, 20, page)

    _choose(page, "Odometry topic", "(none: laser only)")
    _wait("no odometry chosen", lambda: panel.gui_odom_topic.value == "(none: laser only)", 10, page)
    page.get_by_role("button", name="Open log").click()
    _wait("the bag open without odometry", lambda: st.replay.scans[0].odom_pose is None, 20, page)
    assert all(s.odom_pose is None for s in st.replay.scans) and len(st.replay.scans) == N_BAG
    assert np.allclose(st.replay.scans[5].ranges_m, RANGE_M["/rear_laser"])
    _wait("the notification", lambda: page.get_by_text("odometry left out (laser only)").count() > 0, 20, page)


def test_serve_opens_a_bag_on_the_topic_it_was_given(tmp_path):
    # vecloc serve --log two-lasers.bag --scan-topic /front_laser --odom-topic /odom
    from app.commands import register  # noqa: F401  (the options exist on the command line)

    _write_bag(tmp_path / "two-lasers.bag")
    cfg = DashboardConfig(
        port=0,
        log_path=str(tmp_path / "two-lasers.bag"),
        scan_topic="/front_laser",
        odom_topic="/odom",
        paused=True,
        workspace=str(tmp_path),
    )
    d = Dashboard(cfg).start()
    try:
        _wait("the bag open", lambda: d.state.replay is not None and d.state.replay.name == "two-lasers.bag", 30)
        assert np.allclose(d.state.replay.scans[0].ranges_m, RANGE_M["/front_laser"])
        assert d.panels["sources"].gui_scan_topic.value == "/front_laser"
        assert d.panels["sources"].gui_odom_topic.value == "/odom"
    finally:
        d.stop()
