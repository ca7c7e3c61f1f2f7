"""vecloc eval and the trajectory readers: round trips through vecloc's own writers, bad input, output."""

import json
import logging
import math
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import cast, room_segments

from vecloc.cli import main
from vecloc.commands.localize import CSV_HEADER
from vecloc.errors import LogError
from vecloc.evaluation import evaluate, relative_poses
from vecloc.geometry import compose
from vecloc.io.carmen import CarmenWriter
from vecloc.io.trajectory import (
    COV_COLUMNS,
    odometry_trajectory,
    read_odometry,
    read_relations,
    read_trajectory,
    read_trajectory_csv,
    read_tum,
)
from vecloc.localizer import Localizer
from vecloc.logs import read_scans
from vecloc.scan import Scan
from vecloc.sim.output import write_truth_csv, write_truth_tum
from vecloc.vmap import VectorMap, save_map

ANGLES = np.linspace(-np.pi / 2, np.pi / 2, 361)
STEP = (0.01, 0.005)  # true motion per scan [m]
ODOM_SCALE = 1.05  # the odometry over-reads distance by 5 %
T0, DT = 10.0, 0.02664


@pytest.fixture(scope="module")
def trial(tmp_path_factory):
    """A straight run in a room: map, CARMEN log, truth CSV, relations, and a localize CSV + TUM."""
    d = tmp_path_factory.mktemp("trial")
    segs = room_segments(10, 6)
    save_map(VectorMap.from_segments(segs), d / "room.json")
    rng = np.random.default_rng(0)
    heading = math.atan2(STEP[1], STEP[0])
    truth = np.array([(2.0 + STEP[0] * i, 2.0 + STEP[1] * i, heading) for i in range(150)])
    times = T0 + DT * np.arange(150)
    odom = (0.0, 0.0, 0.0)
    with CarmenWriter(d / "run.clf") as w:
        for i, p in enumerate(truth):
            if i:
                odom = compose(odom, (math.hypot(*STEP) * ODOM_SCALE, 0.0, 0.0))
            w.write(Scan(times[i], ANGLES, cast(p, ANGLES, segs) + rng.normal(0, 0.01, 361), odom_pose=odom))
    write_truth_csv(SimpleNamespace(times_s=times, truth_xyt=truth), d / "truth.csv")
    write_truth_tum(SimpleNamespace(times_s=times, truth_xyt=truth), d / "truth.tum")
    pairs = [(k, k + 10) for k in range(0, 139, 3)]
    delta = relative_poses(truth[[i for i, _ in pairs]], truth[[j for _, j in pairs]])
    with open(d / "run.relations", "w") as fh:
        for (i, j), (dx, dy, dth) in zip(pairs, delta):
            fh.write(f"{times[i]:.6f} {times[j]:.6f} {dx:.6f} {dy:.6f} 0.000000 0.000000 0.000000 {dth:.6f}\n")
    init = f"2.0,2.0,{heading}"
    inputs = ["--map", str(d / "room.json"), "--log", str(d / "run.clf"), f"--init={init}"]
    rc = main(["localize", *inputs, "--out", str(d / "out.csv"), "--tum", str(d / "out.tum")])
    assert rc == 0
    return SimpleNamespace(dir=d, truth=truth, times=times, pairs=pairs, init=(2.0, 2.0, heading))


def _eval(capsys, *args):
    try:
        rc = main(["eval", *map(str, args)])
    except SystemExit as stop:  # usage errors (argparse) exit from inside main
        rc = stop.code
    out = capsys.readouterr()
    return rc, out.out, out.err


# -- readers ------------------------------------------------------------------------------------------------
def test_localize_csv_reads_back_as_the_localizer_produced_it(trial):
    d = trial.dir
    tr = read_trajectory(d / "out.csv")
    assert set(COV_COLUMNS) <= set(CSV_HEADER)
    scans, _ = read_scans(d / "run.clf")
    from vecloc.vmap import load_map

    loc = Localizer(load_map(d / "room.json"), None, init_pose=trial.init)
    results = [loc.step(s) for s in scans]
    assert len(tr) == len(results) == 150
    np.testing.assert_allclose(tr.t_s, [r.t for r in results], atol=1e-6)
    np.testing.assert_allclose(tr.poses, [r.pose for r in results], atol=1e-6)
    np.testing.assert_allclose(tr.cov, [r.cov for r in results], rtol=1e-5, atol=1e-15)
    np.testing.assert_array_equal(tr.cov, np.transpose(tr.cov, (0, 2, 1)))
    assert tr.status.tolist() == [r.status.value for r in results]


def test_tum_output_reads_back_with_the_csv_heading(trial):
    csv_tr = read_trajectory(trial.dir / "out.csv")
    tum = read_trajectory(trial.dir / "out.tum")
    assert tum.cov is None and tum.status is None
    np.testing.assert_allclose(tum.t_s, csv_tr.t_s, atol=1e-9)
    np.testing.assert_allclose(tum.poses[:, :2], csv_tr.poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(tum.poses[:, 2], csv_tr.poses[:, 2], atol=1e-5)  # quaternion to 6 digits


def test_simulator_truth_csv_and_tum_read_back(trial):
    for name in ("truth.csv", "truth.tum"):
        tr = read_trajectory(trial.dir / name)
        np.testing.assert_allclose(tr.t_s, trial.times, atol=1e-6)
        np.testing.assert_allclose(tr.poses, trial.truth, atol=1e-6)


def test_relations_read_back(trial):
    r = read_relations(trial.dir / "run.relations")
    assert len(r) == len(trial.pairs)
    np.testing.assert_allclose(r.t1_s, trial.times[[i for i, _ in trial.pairs]], atol=1e-6)
    np.testing.assert_allclose(r.delta[:, 0], 10 * math.hypot(*STEP), atol=1e-6)
    np.testing.assert_allclose(r.delta[:, 1:], 0.0, atol=1e-6)


def test_bad_lines_are_counted_and_skipped_with_one_warning(tmp_path, caplog):
    p = tmp_path / "t.csv"
    p.write_text("t,x,y,theta,status\n1,0,0,0,ok\n2,0,zero,0,ok\n3,1,1\n4,1,1,0.5,lost\n5,nan,0,0,ok\n")
    with caplog.at_level(logging.WARNING):
        tr = read_trajectory_csv(p)
    assert tr.t_s.tolist() == [1.0, 4.0] and tr.status.tolist() == ["ok", "lost"] and tr.cov is None
    msgs = [r.getMessage() for r in caplog.records if "bad line" in r.getMessage()]
    assert len(msgs) == 1 and "3 bad line(s)" in msgs[0] and "line 3" in msgs[0]
    tum = tmp_path / "t.tum"
    tum.write_text("# comment\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0.7071068 0.7071068\nbad\n3 0 0 0 0 0 2 2\n")
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        tr = read_tum(tum)
    assert tr.poses[:, 2] == pytest.approx([0.0, math.pi / 2])
    assert any("2 bad line(s)" in r.getMessage() for r in caplog.records)
    rel = tmp_path / "r.relations"
    rel.write_text("1 2 0.1 0 0 0 0 0.01\n1 2 x 0 0 0 0 0\n1 2 3\n")
    r = read_relations(rel)
    assert len(r) == 1 and r.delta.tolist() == [[0.1, 0.0, 0.01]]


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("", "is empty|no usable"),
        ("a,b,c\n1,2,3\n", "not a trajectory header"),
        ("t,x,y,theta\nq,w,e,r\n", "no usable rows"),
        (b"\x00\x01\x02PK", "not a text file"),
    ],
)
def test_unusable_files_raise_log_error(tmp_path, content, match):
    p = tmp_path / "bad.csv"
    (p.write_bytes if isinstance(content, bytes) else p.write_text)(content)
    with pytest.raises(LogError, match=match):
        read_trajectory(p)
    with pytest.raises(LogError, match="does not exist"):
        read_trajectory(tmp_path / "nope.csv")
    with pytest.raises(LogError, match=r"no usable relations|not a text file"):
        read_relations(p)


def test_odometry_trajectory_of_a_log(trial):
    o = read_odometry(trial.dir / "run.clf")
    assert len(o) == 150 and o.cov is None
    np.testing.assert_allclose(o.poses[-1, 0], 149 * math.hypot(*STEP) * ODOM_SCALE, atol=1e-5)
    with pytest.raises(LogError, match="no odometry"):
        odometry_trajectory([Scan(0.0, ANGLES, np.ones(361))])


# -- the command --------------------------------------------------------------------------------------------
def test_json_output_has_the_figures_of_each_trajectory(trial, capsys):
    d = trial.dir
    rc, out, err = _eval(
        capsys,
        *("--est", d / "out.csv", "--odometry", d / "run.clf"),
        *("--relations", d / "run.relations", "--truth", d / "truth.csv", "--json"),
    )
    assert rc == 0, err
    res = json.loads(out)
    assert set(res) == {"relations_file", "truth_file", "trajectories", "figures"}
    est, odo = res["trajectories"]
    assert (est["kind"], odo["kind"]) == ("estimate", "odometry")
    for tr in (est, odo):
        assert set(tr) >= {"name", "source", "poses", "relations", "absolute"}
        assert set(tr["relations"]) >= {"used", "skipped", "trans_error_m", "trans_error_sq_m2", "rot_error_deg"}
        assert set(tr["absolute"]) >= {"position_error_m", "heading_error_deg", "lost", "matched", "align"}
        assert tr["relations"]["used"] == len(trial.pairs) and tr["absolute"]["matched"] == 150
    assert (est["absolute"]["align"], odo["absolute"]["align"]) == ("none", "first")
    assert set(est["absolute"]["inside_3sigma"]) == {"x", "y", "theta", "all"}
    assert "inside_3sigma" not in odo["absolute"]
    # the numbers are those of the metric on the files' arrays
    e = read_trajectory(d / "out.csv")
    truth = read_trajectory(d / "truth.csv")
    ev = evaluate(e.t_s, e.poses, est_cov=e.cov, status=e.status, truth=(truth.t_s, truth.poses))
    assert est["absolute"]["position_error_m"]["mean"] == pytest.approx(
        ev.absolute.summary()["position_error_m"]["mean"]
    )
    assert est["absolute"]["position_error_m"]["max"] < 0.03
    # odometry over-reads by 5 %: each 10-scan relation is off by 5 % of its length, no alignment needed
    want = (ODOM_SCALE - 1.0) * 10 * math.hypot(*STEP)
    assert odo["relations"]["trans_error_m"]["mean"] == pytest.approx(want, rel=1e-3)
    assert odo["relations"]["rot_error_deg"]["mean"] == pytest.approx(0.0, abs=1e-3)
    # aligned on its first pose, the odometry's final error is 5 % of the distance driven
    assert odo["absolute"]["position_error_m"]["max"] == pytest.approx(0.05 * 149 * math.hypot(*STEP), rel=1e-3)


def test_table_output(trial, capsys):
    d = trial.dir
    rc, out, _ = _eval(capsys, "--est", d / "out.tum", "--relations", d / "run.relations", "--truth", d / "truth.tum")
    assert rc == 0
    lines = out.splitlines()
    assert "out.tum" in lines[0]
    labels = [ln.split("  ")[0] for ln in lines[1:]]
    assert "relation trans. error [m] mean (std)" in labels and "position error mean / median [m]" in labels
    row = next(ln for ln in lines if ln.startswith("inside 3 sigma"))
    assert row.rstrip().endswith("n/a")  # a TUM file has no covariance


def test_plots_are_written_and_never_overwritten_unasked(trial, capsys, tmp_path):
    d = trial.dir
    args = ["--est", d / "out.csv", "--relations", d / "run.relations", "--truth", d / "truth.csv"]
    rc, _, err = _eval(capsys, *args, "--plot", tmp_path / "figs")
    assert rc == 0, err
    pngs = sorted(p.name for p in (tmp_path / "figs").glob("*.png"))
    assert pngs == ["error_over_time.png", "relation_error_histogram.png", "relation_error_over_time.png"]
    assert all((tmp_path / "figs" / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in pngs)
    before = {n: (tmp_path / "figs" / n).stat().st_mtime_ns for n in pngs}
    rc, out, err = _eval(capsys, *args, "--plot", tmp_path / "figs")
    assert rc == 1 and out == "" and err.count("\n") == 1 and "exists" in err and "--force" in err
    assert before == {n: (tmp_path / "figs" / n).stat().st_mtime_ns for n in pngs}
    rc, _, _ = _eval(capsys, *args, "--plot", tmp_path / "figs", "--force")
    assert rc == 0
    assert not list((tmp_path / "figs").glob(".*part"))


def test_bad_input_is_one_line_and_exit_1(trial, capsys, tmp_path):
    d = trial.dir
    bad = tmp_path / "bad.csv"
    bad.write_text("hello,world\n")
    cases = [
        ["--est", bad, "--truth", d / "truth.csv"],
        ["--est", tmp_path / "missing.csv", "--truth", d / "truth.csv"],
        ["--est", d / "out.csv", "--relations", bad],
        ["--est", d / "out.csv"],  # nothing to score against
        ["--truth", d / "truth.csv"],  # nothing to score
        ["--est", d / "out.csv", "--truth", d / "truth.csv", "--max-dt", "-1"],
        ["--est", d / "out.csv", "--truth", d / "truth.csv", "--plot", d / "truth.csv"],
    ]
    for args in cases:
        rc, out, err = _eval(capsys, *args)
        assert rc == 1, args
        assert out == ""
        assert err.count("\n") == 1 and err.startswith(("vecloc: error:", "vecloc eval: error:")), err


def test_no_truth_time_near_the_estimate_is_reported_not_hidden(trial, capsys, tmp_path):
    shifted = tmp_path / "late.csv"
    shifted.write_text("t,x,y,theta\n" + "".join(f"{t + 1000:.6f},0,0,0\n" for t in trial.times))
    rc, out, _ = _eval(capsys, "--est", shifted, "--truth", trial.dir / "truth.csv", "--json")
    assert rc == 0
    a = json.loads(out)["trajectories"][0]["absolute"]
    assert a["matched"] == 0 and a["unmatched"] == 150 and a["position_error_m"]["mean"] is None
