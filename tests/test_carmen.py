import gzip
import math

import numpy as np
import pytest

from vecloc.errors import LogError
from vecloc.io.carmen import CarmenReader, CarmenWriter
from vecloc.logs import open_log, read_scans
from vecloc.scan import OdomRecord, Scan


def _scans(n=5):
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        r = rng.uniform(0.5, 7.5, 361)
        r[::17] = np.nan  # no return
        out.append(Scan.uniform(100.0 + 0.02664 * i, r, max_range_m=8.0, odom_pose=(0.1 * i, -0.05 * i, 0.01 * i)))
    return out


def _roundtrip_equal(a: Scan, b: Scan):
    assert b.t == pytest.approx(a.t, abs=1e-6)
    np.testing.assert_allclose(b.angles_rad, a.angles_rad, atol=1e-6)
    fin = np.isfinite(a.ranges_m) & (a.ranges_m < a.max_range_m)
    np.testing.assert_allclose(b.ranges_m[fin], a.ranges_m[fin], atol=5e-4)
    assert (b.ranges_m[~fin] >= b.max_range_m - 1).all() or (~np.isfinite(b.ranges_m[~fin])).all()
    np.testing.assert_allclose(b.odom_pose, a.odom_pose, atol=1e-6)


def test_flaser_roundtrip(tmp_path):
    scans = _scans()
    path = tmp_path / "run.clf"
    with CarmenWriter(path) as w:
        for s in scans:
            w.write(s)
        w.write(OdomRecord(200.0, 1.0, 2.0, 0.5))
    with CarmenReader(path) as r:
        recs = list(r.records())
    assert r.stats.scans == 5 and r.stats.odometry == 1 and r.stats.skipped == 0
    for a, b in zip(scans, recs[:5]):
        _roundtrip_equal(a, b)
    assert recs[5] == OdomRecord(200.0, 1.0, 2.0, 0.5)


def test_robotlaser_roundtrip_for_other_fields_of_view(tmp_path):
    a = Scan(
        5.0,
        np.linspace(-2.0, 2.0, 181),
        np.linspace(1, 3, 181),
        max_range_m=30.0,
        odom_pose=(1, 2, 3),
        sensor_offset=(0.2, 0.0, 0.0),
    )
    path = tmp_path / "r.log"
    with CarmenWriter(path) as w:
        w.write(a)
    assert path.read_text().splitlines()[-1].startswith("ROBOTLASER1 ")
    (b,), _ = read_scans(path)
    _roundtrip_equal(a, b)
    assert b.sensor_offset == pytest.approx((0.2, 0.0, 0.0), abs=1e-6)


def test_gzip_is_detected_by_content(tmp_path):
    plain = tmp_path / "run.clf"
    with CarmenWriter(plain) as w:
        for s in _scans(3):
            w.write(s)
    packed = tmp_path / "run.data"  # no telling suffix
    packed.write_bytes(gzip.compress(plain.read_bytes()))
    scans, stats = read_scans(packed)
    assert len(scans) == 3 and stats.skipped == 0


def test_malformed_lines_are_counted_and_named(tmp_path, caplog):
    path = tmp_path / "bad.clf"
    with CarmenWriter(path) as w:
        for s in _scans(4):
            w.write(s)
    lines = path.read_text().splitlines()
    lines.insert(3, "FLASER 361 1.0 2.0")  # announces 361 readings, has 2
    lines.insert(4, "ODOM x y z 0 0 0 1.0 host 1.0")  # not numbers
    lines.insert(5, "FLASER 5 1 2 3 4 5 0 0 0 0 nan 0 1.0 host 1.0")  # non-finite odometry
    lines.append(lines[-1][: len(lines[-1]) // 2])  # truncated last line (a killed recording)
    lines.append("PARAM robot_width 0.5")  # other messages are ignored, not malformed
    path.write_text("\n".join(lines) + "\n")
    with caplog.at_level("WARNING"):
        scans, stats = read_scans(path)
    assert len(scans) == 4
    assert stats.skipped == 4 and stats.other == 1
    assert "bad.clf:4" in stats.first_problems[0]
    assert "4 bad record(s)" in caplog.text


def test_truncated_gzip_keeps_what_was_read(tmp_path):
    plain = tmp_path / "run.clf"
    with CarmenWriter(plain) as w:
        for s in _scans(20):
            w.write(s)
    data = gzip.compress(plain.read_bytes())
    cut = tmp_path / "cut.clf.gz"
    cut.write_bytes(data[: len(data) * 2 // 3])
    scans, stats = read_scans(cut)
    assert 0 < len(scans) < 20 and stats.skipped >= 1


def test_missing_empty_and_foreign_files_raise_one_line_errors(tmp_path):
    with pytest.raises(LogError, match="does not exist"):
        open_log(tmp_path / "nope.clf")
    (tmp_path / "empty.clf").write_bytes(b"")
    with pytest.raises(LogError, match="empty"):
        open_log(tmp_path / "empty.clf")
    (tmp_path / "junk.clf").write_text("hello world\n")
    with pytest.raises(LogError, match="no usable scans"):
        read_scans(tmp_path / "junk.clf")


def test_writer_refuses_to_overwrite(tmp_path):
    p = tmp_path / "a.clf"
    p.write_text("keep me\n")
    with pytest.raises(LogError, match="exists"):
        CarmenWriter(p)
    assert p.read_text() == "keep me\n"


def test_real_logs_read_completely(shared_data):
    scans, stats = read_scans(shared_data / "carmen" / "mit-csail.clf")
    assert len(scans) == 1988 and stats.skipped == 0
    assert all(s.n_beams == 361 for s in scans)
    assert scans[0].angles_rad[1] - scans[0].angles_rad[0] == pytest.approx(math.radians(0.5))
    scans, stats = read_scans(shared_data / "carmen" / "csail.log")
    assert len(scans) == 686 and stats.skipped == 0
    assert scans[0].max_range_m == 80.0 and scans[0].angles_rad[0] == pytest.approx(-1.5708, abs=1e-4)
