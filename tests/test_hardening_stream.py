"""Hardening of the log readers (issue 13, item 12 and the bag reader): logs are read one scan at a
time with the same warnings, a huge line costs no memory, a bag without /tf_static reads, and
rosbags' multi-line errors reach the user as one line."""

from __future__ import annotations

import logging
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from vecloc.cli import main
from vecloc.errors import LogError
from vecloc.io.carmen import MAX_LINE_CHARS, CarmenWriter
from vecloc.io.rosbag import RosbagReader
from vecloc.logs import MAX_PENDING_SCANS, ScanStream, read_scans, scans_with_odometry
from vecloc.scan import OdomRecord, Scan

ANGLES = np.linspace(-np.pi / 2, np.pi / 2, 181)


def _scan(t: float, pose=None, k: int = 0) -> Scan:
    return Scan(t, ANGLES, np.full(ANGLES.size, 2.0 + 0.001 * k), odom_pose=pose)


def _write_log(path: Path, n: int, *, back_at: int | None = None) -> None:
    """``n`` FLASER scans; with ``back_at``, the time of that scan runs back 1 s."""
    with CarmenWriter(path) as w:
        for k in range(n):
            t = 100.0 + 0.1 * k - (1.0 if back_at is not None and k >= back_at else 0.0)
            w.write(_scan(t, (0.01 * k, 0.0, 0.0), k))


# -- item 12: streaming ----------------------------------------------------------------------------
def test_the_stream_yields_what_read_scans_holds(tmp_path: Path) -> None:
    log = tmp_path / "run.clf"
    _write_log(log, 300)
    held, _ = read_scans(log)
    with ScanStream(log) as stream:
        streamed = list(stream)
        assert stream.count == 300 and stream.stats.scans == 300 and stream.expected_scans is None
    assert [s.t for s in streamed] == [s.t for s in held]
    assert [s.odom_pose for s in streamed] == [s.odom_pose for s in held]
    assert all(np.array_equal(a.ranges_m, b.ranges_m) for a, b in zip(streamed, held, strict=True))
    with ScanStream(log) as stream, pytest.raises(LogError, match="being read already"):
        iter(stream)
        iter(stream)


def test_the_stream_does_not_hold_the_log(tmp_path: Path) -> None:
    log = tmp_path / "run.clf"
    _write_log(log, 1500)
    tracemalloc.start()
    try:
        with ScanStream(log) as stream:
            n = sum(1 for _ in stream)
        _, peak_stream = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        scans, _ = read_scans(log)
        _, peak_held = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert n == len(scans) == 1500
    # 1,500 scans of 181 beams are ~ 4 MB held; one at a time is a few of them
    assert peak_held > 3e6 and peak_stream < peak_held / 10


def test_scans_waiting_for_odometry_are_bounded() -> None:
    consumed = 0

    def records():
        nonlocal consumed
        for k in range(3 * MAX_PENDING_SCANS):  # a capture without odometry
            consumed += 1
            yield _scan(0.1 * k)

    it = scans_with_odometry(records())
    first = next(it)
    assert first.t == 0.0 and first.odom_pose is None and consumed == MAX_PENDING_SCANS + 1
    assert sum(1 for _ in it) == 3 * MAX_PENDING_SCANS - 1
    # between odometry records nothing changes: interpolated at the scan's time
    recs = [OdomRecord(0.0, 0.0, 0.0, 0.0), _scan(0.25), _scan(0.5), OdomRecord(1.0, 2.0, 0.0, 0.0)]
    assert [s.odom_pose for s in scans_with_odometry(recs)] == [(0.5, 0.0, 0.0), (1.0, 0.0, 0.0)]


def test_time_backwards_and_bad_records_are_still_reported_once(tmp_path: Path, caplog) -> None:
    log = tmp_path / "run.clf"
    _write_log(log, 50, back_at=30)
    with open(log, "a") as fh:
        fh.write("FLASER 3 1.0 2.0\n")  # a cut line
    with caplog.at_level(logging.WARNING), ScanStream(log) as stream:
        assert sum(1 for _ in stream) == 50
        assert stream.backwards == 1 and stream.stats.skipped == 1
    back = [r.getMessage() for r in caplog.records if "time runs backwards" in r.getMessage()]
    assert back == [
        f"{log}: time runs backwards 1 time(s) (first at scan 30: 102.000000 after 102.900000); "
        "scans are kept in log order"
    ]
    assert sum("1 bad record(s) skipped" in r.getMessage() for r in caplog.records) == 1


def test_a_log_without_scans_is_an_error_at_the_end_of_the_stream(tmp_path: Path) -> None:
    log = tmp_path / "odom.clf"
    with CarmenWriter(log) as w:
        w.write(OdomRecord(1.0, 0.0, 0.0, 0.0))
    with ScanStream(log) as stream, pytest.raises(LogError, match="holds no usable scans"):
        list(stream)


def test_a_huge_line_is_skipped_as_it_is_read(tmp_path: Path) -> None:
    log = tmp_path / "huge.clf"
    _write_log(log, 3)
    with open(log, "a") as fh:  # a 20 MB line: a damaged log, or one that is not CARMEN at all
        fh.write("FLASER 5 " + "1.000 " * (20_000_000 // 6) + "\n")
        fh.write("ODOM 1.0 2.0 0.5 0 0 0 200.0 host 200.0\n")
    tracemalloc.start()
    try:
        with ScanStream(log) as stream:
            scans = list(stream)
            stats = stream.stats
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(scans) == 3 and stats.odometry == 1 and stats.skipped == 1
    assert f"line longer than {MAX_LINE_CHARS:,} characters" in stats.first_problems[0]
    assert stats.first_problems[0].startswith("huge.clf:6:")  # the line's own number
    assert peak < 6 * MAX_LINE_CHARS  # never the whole 20 MB line (split, it would be ~ 200 MB)


# -- bags -------------------------------------------------------------------------------------------
def _write_bag(path: Path, n: int = 4) -> None:
    """A ROS1 bag with /scan and /odom only (no /tf_static), written with rosbags' own writer."""
    from rosbags.rosbag1 import Writer

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]

    def header(t: float, frame: str):
        stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=round((t - int(t)) * 1e9))
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)

    types = {"/odom": "nav_msgs/msg/Odometry", "/scan": "sensor_msgs/msg/LaserScan"}
    with Writer(path) as w:
        conns = {topic: w.add_connection(topic, types[topic], typestore=ts) for topic in types}
        for k in range(n):
            t = 5.0 + 0.1 * k
            cov = np.zeros(36)
            pose = T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=0.1 * k, y=0.0, z=0.0), orientation=Q(x=0, y=0, z=0, w=1)
            )
            odom = T["nav_msgs/msg/Odometry"](
                header=header(t, "odom"),
                child_frame_id="base_link",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=V3(x=0, y=0, z=0), angular=V3(x=0, y=0, z=0)),
                    covariance=cov,
                ),
            )
            scan = T["sensor_msgs/msg/LaserScan"](
                header=header(t + 0.05, "laser"),
                angle_min=-math.pi / 2,
                angle_max=math.pi / 2,
                angle_increment=math.pi / 180,
                time_increment=0.0,
                scan_time=0.0,
                range_min=0.1,
                range_max=30.0,
                ranges=np.full(181, 3.0, np.float32),
                intensities=np.zeros(0, np.float32),
            )
            w.write(conns["/odom"], int(t * 1e9), ts.serialize_ros1(odom, types["/odom"]))
            w.write(conns["/scan"], int((t + 0.05) * 1e9), ts.serialize_ros1(scan, types["/scan"]))


def test_a_bag_without_static_transforms_reads(tmp_path: Path) -> None:
    bag = tmp_path / "plain.bag"
    _write_bag(bag, 4)
    with RosbagReader(bag) as r:
        assert "/tf_static" not in r.topics and r.expected_scans == 4
        recs = list(r.records())
    scans = [x for x in recs if isinstance(x, Scan)]
    assert len(scans) == 4 and sum(isinstance(x, OdomRecord) for x in recs) == 4
    assert all(s.sensor_offset == (0.0, 0.0, 0.0) for s in scans)  # no transform: no offset
    with ScanStream(bag) as stream:
        assert stream.expected_scans == 4
        poses = [s.odom_pose for s in stream]
    assert [p[0] for p in poses] == pytest.approx([0.05, 0.15, 0.25, 0.3])  # interpolated, held at the end


def test_rosbags_multi_line_errors_are_one_line(tmp_path: Path, capsys) -> None:
    folder = tmp_path / "ros2bag"
    folder.mkdir()
    (folder / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: [\n")  # broken YAML
    with pytest.raises(LogError, match="cannot read bag") as err, RosbagReader(folder):
        pass
    assert "\n" not in str(err.value) and "metadata.yaml" in str(err.value)
    map_json = Path(__file__).resolve().parents[1] / "maps" / "emulator-room.json"
    rc = main(["localize", "--map", str(map_json), "--log", str(folder), "--out", str(tmp_path / "o.csv")])
    out = capsys.readouterr().err
    assert rc == 1 and out.count("\n") == 1 and out.startswith("vecloc: error: cannot read bag")


# -- export of a log: streamed -----------------------------------------------------------------------
def test_an_export_of_a_log_streams_it_and_equals_the_held_one(tmp_path: Path) -> None:
    import json

    from app.export import export_replay
    from app.sources import LogScans, load_replay
    from vecloc.vmap import VectorMap

    log = tmp_path / "run.clf"
    _write_log(log, 60)
    streamed = load_replay(log, stream=True)
    held = load_replay(log)
    assert isinstance(streamed.scans, LogScans) and isinstance(held.scans, list)
    assert len(streamed) == len(held) == 60 and streamed.summary == held.summary
    assert streamed.start_pose == held.start_pose and streamed.duration_s == pytest.approx(held.duration_s)
    part = streamed.scans[:25]
    assert len(part) == 25 and [s.t for s in part] == [s.t for s in held.scans[:25]]
    assert [s.t for s in streamed.scans] == [s.t for s in streamed.scans]  # read again from the file
    with pytest.raises(TypeError, match="read in order"):
        streamed.scans[5]
    box = VectorMap.from_segments([[-3, -3, 3, -3], [3, -3, 3, 3], [3, 3, -3, 3], [-3, 3, -3, -3]])
    a = export_replay(held, box, None, tmp_path / "held.html", every=4, max_scans=50)
    b = export_replay(streamed, box, None, tmp_path / "streamed.html", every=4, max_scans=50)
    assert (a.n_scans, a.n_frames) == (b.n_scans, b.n_frames) == (50, 14)
    assert a.duration_s == b.duration_s == pytest.approx(4.9)
    meta_a, meta_b = (json.loads(r.meta_path.read_text()) for r in (a, b))
    for key in ("scans", "frames", "every", "duration_s", "init", "summary"):
        assert meta_a[key] == meta_b[key]
