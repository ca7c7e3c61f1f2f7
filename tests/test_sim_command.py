"""``vecloc simulate``: a CARMEN log and ground truth that the project's own readers take back."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vecloc.cli import main
from vecloc.io.carmen import CarmenReader
from vecloc.scan import OdomRecord, Scan

MAPS = Path(__file__).resolve().parent.parent / "maps"


def test_simulate_writes_log_and_truth(tmp_path):
    out, truth = tmp_path / "run.clf", tmp_path / "truth.csv"
    rc = main(
        [
            "simulate",
            "--world",
            str(MAPS / "sim-clean.dxf"),
            "--out",
            str(out),
            "--truth",
            str(truth),
            "--max-scans",
            "40",
            "--seed",
            "2",
        ]
    )
    assert rc == 0
    with CarmenReader(out) as log:
        recs = list(log.records())
        assert log.stats.skipped == 0
    scans = [r for r in recs if isinstance(r, Scan)]
    odom = [r for r in recs if isinstance(r, OdomRecord)]
    assert len(scans) == len(odom) == 40
    assert scans[0].n_beams == 361
    data = np.loadtxt(truth, delimiter=",", skiprows=1)
    assert truth.read_text().splitlines()[0] == "t,x,y,theta"
    assert data.shape == (40, 4)
    np.testing.assert_allclose([s.t for s in scans], data[:, 0], atol=1e-6)
    # first odometry pose = true start pose
    np.testing.assert_allclose(scans[0].odom_pose, data[0, 1:], atol=1e-6)
    tum = np.loadtxt(tmp_path / "truth.tum")
    assert tum.shape == (40, 8)
    np.testing.assert_allclose(tum[:, 1:3], data[:, 1:3], atol=1e-6)
    np.testing.assert_allclose(2 * np.arctan2(tum[:, 6], tum[:, 7]), data[:, 3], atol=1e-6)
    # no-return beams are written as CARMEN's no-return value and read back as invalid
    r = np.concatenate([s.ranges_m for s in scans])
    assert np.all((r < 8.0) | (r > 81.0))


def test_simulate_custom_path_and_lms200_mode(tmp_path):
    out, truth = tmp_path / "a.clf", tmp_path / "a.csv"
    rc = main(
        [
            "simulate",
            "--world",
            "cluttered",
            "--path",
            "1,0;6,0",
            "--out",
            str(out),
            "--truth",
            str(truth),
            "--angular-res",
            "1",
            "--max-scans",
            "10",
        ]
    )
    assert rc == 0
    with CarmenReader(out) as log:
        scans = [r for r in log.records() if isinstance(r, Scan)]
    assert scans[0].n_beams == 181
    data = np.loadtxt(truth, delimiter=",", skiprows=1)
    assert data[0, 1] == pytest.approx(1.0) and np.allclose(data[:, 2], 0.0)
    assert data[1, 0] == pytest.approx(0.01332)  # LMS200 period at 1 deg


def test_simulate_refuses_to_overwrite_and_bad_input(tmp_path, capsys):
    out, truth = tmp_path / "run.clf", tmp_path / "truth.csv"
    args = ["simulate", "--world", "clean", "--out", str(out), "--truth", str(truth), "--max-scans", "3"]
    assert main(args) == 0
    before = out.read_bytes()
    assert main(args) == 1
    assert "exists" in capsys.readouterr().err
    assert out.read_bytes() == before
    assert main([*args, "--force"]) == 0
    assert (
        main(
            [
                "simulate",
                "--world",
                str(tmp_path / "none.dxf"),
                "--out",
                str(tmp_path / "x.clf"),
                "--truth",
                str(tmp_path / "x.csv"),
            ]
        )
        == 1
    )
    assert (
        main(
            [
                "simulate",
                "--world",
                "clean",
                "--path",
                "1,2",
                "--out",
                str(tmp_path / "y.clf"),
                "--truth",
                str(tmp_path / "y.csv"),
            ]
        )
        == 1
    )
    assert not (tmp_path / "x.clf").exists() and not (tmp_path / "y.clf").exists()
    assert not list(tmp_path.glob(".*.tmp"))
