"""ROS1 / ROS2 bags through rosbags: bags written with rosbags' own writers read back equal; the real ACES bag."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from vecloc.errors import LogError
from vecloc.io.rosbag import RosbagReader
from vecloc.logs import open_log, read_scans, scans_with_odometry
from vecloc.scan import FLAG_NO_RETURN, FLAG_OK, OdomRecord, Scan

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
ACES = DATA / "rosbag" / "aces.sort.bag"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="shared data folder absent")


def _messages(ts, ros1: bool, n: int = 5):
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]

    def header(t: float, frame: str):
        stamp = Time(sec=int(t), nanosec=round((t - int(t)) * 1e9))
        if ros1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    out = []
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    tf = T["tf2_msgs/msg/TFMessage"](
        transforms=[
            T["geometry_msgs/msg/TransformStamped"](
                header=header(10.0, "base_link"),
                child_frame_id="laser",
                transform=T["geometry_msgs/msg/Transform"](
                    translation=V3(x=0.2, y=0.0, z=0.3),
                    rotation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
                ),
            )
        ]
    )
    out.append(("/tf_static", tf, 10.0))
    for k in range(n):
        t = 10.0 + 0.1 * k
        th = 0.1 * k
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=0.5 * k, y=-0.25 * k, z=0.0),
            orientation=Q(x=0.0, y=0.0, z=math.sin(th / 2), w=math.cos(th / 2)),
        )
        cov = np.zeros(36)
        odom = T["nav_msgs/msg/Odometry"](
            header=header(t, "odom"),
            child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=V3(x=0.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=0.0)),
                covariance=cov,
            ),
        )
        ranges = np.linspace(1.0, 5.0, 181).astype(np.float32)
        ranges[3] = np.inf
        ranges[4] = 0.01  # below range_min
        scan = T["sensor_msgs/msg/LaserScan"](
            header=header(t + 0.05, "laser"),
            angle_min=-math.pi / 2,
            angle_max=math.pi / 2,
            angle_increment=math.pi / 180,
            time_increment=0.0,
            scan_time=0.0,
            range_min=0.1,
            range_max=30.0,
            ranges=ranges,
            intensities=np.zeros(0, dtype=np.float32),
        )
        out.append(("/odom", odom, t))
        out.append(("/scan", scan, t + 0.05))
    return out


TYPES = {"/tf_static": "tf2_msgs/msg/TFMessage", "/odom": "nav_msgs/msg/Odometry", "/scan": "sensor_msgs/msg/LaserScan"}


def _write_ros1(path: Path, *, garbage_at: int | None = None) -> None:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import get_types_from_msg

    ts = get_typestore(Stores.ROS1_NOETIC)  # has no tf2_msgs: add it as a ROS1 bag would define it
    ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    with Writer(path) as w:
        conns = {topic: w.add_connection(topic, TYPES[topic], typestore=ts) for topic in TYPES}
        for i, (topic, msg, t) in enumerate(_messages(ts, ros1=True)):
            data = ts.serialize_ros1(msg, TYPES[topic])
            if i == garbage_at:
                data = b"\x01\x02"  # a truncated message
            w.write(conns[topic], int(t * 1e9), data)


def _write_ros2(path: Path) -> None:
    from rosbags.rosbag2 import Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=8) as w:
        conns = {topic: w.add_connection(topic, TYPES[topic], typestore=ts) for topic in TYPES}
        for topic, msg, t in _messages(ts, ros1=False):
            w.write(conns[topic], int(t * 1e9), ts.serialize_cdr(msg, TYPES[topic]))


def _check_records(recs: list) -> None:
    scans = [r for r in recs if isinstance(r, Scan)]
    odom = [r for r in recs if isinstance(r, OdomRecord)]
    assert len(scans) == 5 and len(odom) == 5
    for k, (s, o) in enumerate(zip(scans, odom, strict=True)):
        assert o.t == pytest.approx(10.0 + 0.1 * k, abs=1e-6)
        assert (o.x, o.y, o.theta) == pytest.approx((0.5 * k, -0.25 * k, 0.1 * k), abs=1e-9)
        assert s.t == pytest.approx(10.05 + 0.1 * k, abs=1e-6)
        assert s.n_beams == 181 and s.max_range_m == 30.0
        assert s.angles_rad[0] == pytest.approx(-math.pi / 2) and s.angles_rad[-1] == pytest.approx(math.pi / 2)
        assert s.sensor_offset == pytest.approx((0.2, 0.0, 0.0))
        assert s.flags[3] == FLAG_NO_RETURN and s.flags[4] == FLAG_NO_RETURN and np.isnan(s.ranges_m[3])
        ok = s.flags == FLAG_OK
        np.testing.assert_allclose(s.ranges_m[ok], np.linspace(1.0, 5.0, 181).astype(np.float32)[ok], rtol=1e-6)


def test_ros1_bag_round_trip(tmp_path: Path) -> None:
    bag = tmp_path / "run.bag"
    _write_ros1(bag)
    with open_log(bag) as r:
        assert isinstance(r, RosbagReader)
        recs = list(r.records())
    _check_records(recs)
    assert r.stats.scans == 5 and r.stats.odometry == 5 and r.stats.skipped == 0 and r.stats.other == 1


def test_ros2_bag_round_trip(tmp_path: Path) -> None:
    bag = tmp_path / "run2"
    _write_ros2(bag)
    for p in (bag, next(bag.glob("*.db3"))):  # the folder or its storage file
        with open_log(p) as r:
            recs = list(r.records())
        _check_records(recs)
    scans, _ = read_scans(bag)
    # the scan 50 ms after each odometry record is between it and the next one: interpolated
    assert scans[0].odom_pose == pytest.approx((0.25, -0.125, 0.05), abs=1e-9)


def test_bad_message_is_counted_and_skipped(tmp_path: Path) -> None:
    bag = tmp_path / "bad.bag"
    _write_ros1(bag, garbage_at=2)  # the first scan
    with RosbagReader(bag) as r:
        recs = list(r.records())
    assert r.stats.skipped == 1 and "undecodable" in r.stats.first_problems[0]
    assert sum(isinstance(x, Scan) for x in recs) == 4


def test_topics_by_option_and_errors(tmp_path: Path) -> None:
    bag = tmp_path / "run.bag"
    _write_ros1(bag)
    with RosbagReader(bag, scan_topic="/scan", odom_topic="/odom") as r:
        assert r.topics["/scan"] == "sensor_msgs/msg/LaserScan"
        assert len(list(r.records())) == 10
    with pytest.raises(LogError, match="no topic /base_scan"), RosbagReader(bag, scan_topic="/base_scan"):
        pass
    with pytest.raises(LogError, match="carries nav_msgs"), RosbagReader(bag, scan_topic="/odom"):
        pass
    broken = tmp_path / "broken.bag"
    broken.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 64)
    with pytest.raises(LogError, match="cannot read bag"), open_log(broken):
        pass


@needs_data
@pytest.mark.realdata
def test_aces_bag() -> None:
    with open_log(ACES) as r:
        recs = list(r.records())
    assert r.stats.scans == 7374 and r.stats.odometry == 7375 and r.stats.skipped == 0
    scans = list(scans_with_odometry(recs))
    assert len(scans) == 7374
    s = scans[0]
    assert s.n_beams == 180 and s.max_range_m == 50.0
    assert s.angles_rad[0] == pytest.approx(-math.pi / 2, abs=1e-6) and s.angles_rad[-1] == pytest.approx(
        math.pi / 2, abs=1e-6
    )
    assert all(x.odom_pose is not None for x in scans)
    assert all(b.t >= a.t for a, b in itertools.pairwise(scans))
    # ground-truth relations refer to scan time stamps
    t_rel = [float(line.split()[0]) for line in (DATA / "rosbag" / "aces.relations").read_text().splitlines()[:50]]
    ts = np.array([x.t for x in scans])
    assert max(np.min(np.abs(ts - t)) for t in t_rel) < 1e-5
