"""vecloc bench real on a small made-up reference set, and the relation metric on the real logs."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import cast, room_segments

from vecloc.bench import real
from vecloc.errors import LogError, OutputError
from vecloc.evaluation import absolute_errors, evaluate, relation_errors, relative_poses
from vecloc.geometry import compose
from vecloc.io.carmen import CarmenWriter
from vecloc.io.trajectory import Trajectory, odometry_trajectory, read_relations, read_trajectory
from vecloc.logs import read_scans
from vecloc.scan import Scan
from vecloc.vmap import VectorMap, save_map

ANGLES = np.linspace(-np.pi / 2, np.pi / 2, 361)


@pytest.fixture
def data_dir(tmp_path, monkeypatch):
    """A data folder with one reference set 'room': log, relations, map, keyframes, init."""
    d = tmp_path / "data"
    (d / "carmen").mkdir(parents=True)
    (d / "real" / "room").mkdir(parents=True)
    segs = room_segments(10, 6)
    save_map(VectorMap.from_segments(segs), d / "real" / "room" / "map.json")
    rng = np.random.default_rng(1)
    n = 120
    heading = math.atan2(0.005, 0.01)
    truth = np.array([(2.0 + 0.01 * i, 2.0 + 0.005 * i, heading) for i in range(n)])
    times = 50.0 + 0.1 * np.arange(n)
    odom = (5.0, -3.0, 1.0)  # its own frame
    with CarmenWriter(d / "carmen" / "room.clf") as w:
        for i, p in enumerate(truth):
            if i:
                odom = compose(odom, (math.hypot(0.01, 0.005) * 1.1, 0.0, 0.0))  # 10 % over-reading
            w.write(Scan(times[i], ANGLES, cast(p, ANGLES, segs) + rng.normal(0, 0.01, 361), odom_pose=odom))
    pairs = np.array([(k, k + 5) for k in range(0, n - 5, 4)])
    delta = relative_poses(truth[pairs[:, 0]], truth[pairs[:, 1]])
    with open(d / "carmen" / "room.relations", "w") as fh:
        for (i, j), (dx, dy, dth) in zip(pairs, delta):
            fh.write(f"{times[i]:.6f} {times[j]:.6f} {dx:.6f} {dy:.6f} 0 0 0 {dth:.6f}\n")
    kf = np.arange(0, n, 6)
    with open(d / "real" / "room" / "keyframes.csv", "w") as fh:
        fh.write("t,x,y,theta\n")
        for k in kf:
            fh.write(f"{times[k]:.6f},{truth[k, 0]:.5f},{truth[k, 1]:.5f},{truth[k, 2]:.6f}\n")
    (d / "real" / "room" / "init.txt").write_text(f"2.0,2.0,{heading}")
    monkeypatch.setattr(real, "KNOWN_SETS", {"room": ("carmen/room.clf", "carmen/room.relations")})
    return SimpleNamespace(dir=d, n=n, n_rel=len(pairs), n_kf=len(kf), step=math.hypot(0.01, 0.005))


def _ns(out, data, **kw):
    base = {"out": out, "data": data, "no_odometry": False, "sets": None, "force": False, "pin_core": False}
    return SimpleNamespace(**(base | kw))


def test_bench_writes_results_report_and_figures(data_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert real.main(_ns(out, data_dir.dir)) == 0
    res = json.loads((out / "results.json").read_text())
    room = res["sets"]["room"]
    assert room["scans"] == data_dir.n and room["keyframes"] == data_dir.n_kf and room["relations"] == data_dir.n_rel
    assert list(room["runs"]) == ["tracker", "tracker_no_odometry", "raw_odometry"]
    for run, s in room["runs"].items():
        assert s["relations"]["used"] == data_dir.n_rel and s["absolute"]["matched"] == data_dir.n_kf, run
    tr = room["runs"]["tracker"]
    assert sum(tr["status_all_scans"].values()) == data_dir.n
    assert set(tr["time_per_scan"]) == {"median_ms", "p99_ms", "max_ms"}
    assert tr["time_per_scan"]["median_ms"] <= tr["time_per_scan"]["p99_ms"] <= tr["time_per_scan"]["max_ms"]
    for run in ("tracker", "tracker_no_odometry"):  # the whole step holds steps 1-3 and more
        steps, scans = room["runs"][run]["time_per_step"], room["runs"][run]["time_per_scan"]
        assert steps["median_ms"] <= steps["p99_ms"] <= steps["max_ms"]
        assert steps["median_ms"] >= scans["median_ms"] and steps["max_ms"] >= scans["max_ms"], run
    assert tr["absolute"]["lost"] == 0 and tr["absolute"]["position_error_m"]["max"] < 0.05
    # the floor: 10 % over-reading odometry is off by 10 % of each 5-scan relation, in any frame
    odo = room["runs"]["raw_odometry"]
    assert odo["relations"]["trans_error_m"]["mean"] == pytest.approx(0.1 * 5 * data_dir.step, rel=1e-3)
    assert odo["absolute"]["align"] == "first" and "time_per_scan" not in odo and "time_per_step" not in odo
    assert odo["absolute"]["position_error_m"]["max"] == pytest.approx(0.1 * 114 * data_dir.step, rel=1e-2)
    report = (out / "report.md").read_text()
    for heading in ("## Relation error", "## Keyframe error", "## Status counts and per-scan time", "## Where it"):
        assert heading in report
    figs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert figs == ["room-relations.png", "room-tracker-error.png", "room-tracker_no_odometry-error.png"]
    assert all(f"figures/{f}" in report for f in figs)
    summary = capsys.readouterr().out.splitlines()
    assert [ln.split(":")[0] for ln in summary] == ["room tracker", "room tracker_no_odometry", "room raw_odometry"]


def test_bench_never_overwrites_an_earlier_report_unasked(data_dir, tmp_path):
    out = tmp_path / "out"
    real.main(_ns(out, data_dir.dir, no_odometry=True))
    res = json.loads((out / "results.json").read_text())
    assert list(res["sets"]["room"]["runs"]) == ["tracker_no_odometry", "raw_odometry"]
    before = (out / "results.json").stat().st_mtime_ns
    with pytest.raises(OutputError, match="exists; refusing"):
        real.main(_ns(out, data_dir.dir))
    assert (out / "results.json").stat().st_mtime_ns == before
    assert real.main(_ns(out, data_dir.dir, force=True)) == 0
    assert len(json.loads((out / "results.json").read_text())["sets"]["room"]["runs"]) == 3


def test_missing_or_incomplete_data_is_a_log_error(data_dir, tmp_path):
    with pytest.raises(LogError, match="does not exist"):
        real.main(_ns(tmp_path / "o", tmp_path / "nowhere"))
    with pytest.raises(LogError, match="no reference set named"):
        real.main(_ns(tmp_path / "o", data_dir.dir, sets=["atlantis"]))
    (data_dir.dir / "real" / "room" / "init.txt").unlink()
    with pytest.raises(LogError, match=r"incomplete: .*init.txt"):
        real.find_reference_sets(data_dir.dir)
    assert not (tmp_path / "o").exists()


def test_restarted_runs_without_odometry_each_start_from_the_keyframe_truth(data_dir):
    from vecloc.vmap import load_map

    scans, _ = read_scans(data_dir.dir / "carmen" / "room.clf")
    vm = load_map(data_dir.dir / "real" / "room" / "map.json")
    truth = read_trajectory(data_dir.dir / "real" / "room" / "keyframes.csv")
    rr = real.restarted_runs(vm, scans, truth, every_s=3.0, length_s=4.0)
    # starts at 50, 53, 56 and 59 s of a log from 50 to 61.9 s (a run needs half its length left)
    assert rr["runs"] == 4 and [r["start_s"] for r in rr["rows"]] == pytest.approx([50.0, 53.0, 56.0, 59.0])
    assert rr["keyframes"] == sum(r["keyframes"] for r in rr["rows"])
    # each run is scored on the keyframes after its start and within its length (every 0.6 s)
    assert [r["keyframes"] for r in rr["rows"]] == [6, 6, 6, 4]
    assert rr["lost"] == 0 and rr["runs_never_lost"] == 4 and rr["first_lost_after_s_median"] is None
    assert rr["mean_error_m"] < 0.02 and rr["median_error_m"] <= rr["mean_error_m"] * 2
    # started 1 m off the truth (a truth shifted by 1 m), every run is lost at its first keyframes
    off = Trajectory(truth.t_s, truth.poses + np.array([1.0, 0.0, 0.0]))
    bad = real.restarted_runs(vm, scans, off, every_s=3.0, length_s=4.0)
    assert bad["runs_never_lost"] == 0 and bad["lost_share"] == pytest.approx(bad["lost"] / bad["keyframes"])
    assert all(1 <= r["lost"] <= r["keyframes"] and r["first_lost_after_s"] >= 0.6 - 1e-9 for r in bad["rows"])
    assert bad["rows"][0]["first_lost_after_s"] == pytest.approx(0.6) and bad["mean_error_m"] > 0.3


def test_bench_reports_the_restarted_runs_when_asked(data_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert real.main(_ns(out, data_dir.dir, no_odometry=True, restarts=True)) == 0
    rr = json.loads((out / "results.json").read_text())["sets"]["room"]["restarts_no_odometry"]
    # one run from the first keyframe: the log is 12 s, shorter than the runs' 120 s
    assert rr["runs"] == 1 and rr["keyframes"] == data_dir.n_kf - 1 and rr["lost"] == 0
    assert "## Restarted runs without odometry" in (out / "report.md").read_text()
    assert "room restarted runs without odometry: 1 runs of 120 s" in capsys.readouterr().out


def test_struggle_windows_name_errors_and_long_lost_stretches():
    t = np.arange(0.0, 30.0, 0.5)  # 60 scans
    status = np.array(["ok"] * 60, dtype="<U16")
    status[10:20] = "lost"  # 5 s lost
    status[40:42] = "rejected"  # 1 s: too short to count
    traj = Trajectory(t, np.zeros((60, 3)), status=status)
    kf_t = t[::4]
    kf_truth = np.zeros((15, 3))
    kf_truth[12, 0] = 0.3  # t = 24 s: the estimate (at 0, 0) is 0.3 m off there
    ab = absolute_errors(t, np.zeros((60, 3)), kf_t, kf_truth)
    ws = real.struggles(ab, traj)
    assert [(w["start_s"], w["end_s"]) for w in ws] == [(5.0, 9.5), (24.0, 24.0)]
    assert ws[0]["status"] == {"lost": 10} and (ws[0]["keyframes"], ws[0]["keyframes_over_error_m"]) == (2, 0)
    assert ws[1]["keyframes_over_error_m"] == 1 and ws[1]["max_keyframe_error_m"] == pytest.approx(0.3)


# -- real data ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def real_logs():
    from conftest import SHARED_DATA

    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is absent")
    out = {}
    for name, (log, rel) in {
        "aces": ("rosbag/aces.sort.bag", "rosbag/aces.relations"),
        "mit-csail": ("carmen/mit-csail.clf", "carmen/mit-csail.relations"),
    }.items():
        scans, _ = read_scans(SHARED_DATA / log)
        out[name] = (odometry_trajectory(scans), read_relations(SHARED_DATA / rel), SHARED_DATA / "real" / name)
    return out


@pytest.mark.realdata
def test_relations_match_scan_timestamps(real_logs):
    for name, (odo, rel, _) in real_logs.items():
        r = relation_errors(odo.t_s, odo.poses, rel.t1_s, rel.t2_s, rel.delta, max_dt_s=1e-5)
        assert r.n_skipped == 0 and r.n_used == len(rel), name


@pytest.mark.realdata
def test_raw_odometry_of_aces_scores_about_half_a_metre(real_logs):
    odo, rel, _ = real_logs["aces"]
    s = relation_errors(odo.t_s, odo.poses, rel.t1_s, rel.t2_s, rel.delta).summary()
    # issue 11 quotes 0.55 m for ACES's raw odometry
    assert 0.45 < s["trans_error_m"]["mean"] < 0.65
    assert 1.0 < s["rot_error_deg"]["mean"] < 4.0


@pytest.mark.realdata
def test_relations_are_the_pose_at_t2_in_the_frame_of_t1(real_logs):
    # over short relations odometry is nearly right: the convention that fits it is the file's
    for name, (odo, rel, _) in real_logs.items():
        short = (rel.t2_s - rel.t1_s) < 1.0
        i1 = np.searchsorted(odo.t_s, rel.t1_s[short] - 1e-5)
        i2 = np.searchsorted(odo.t_s, rel.t2_s[short] - 1e-5)
        a, b = odo.poses[i1], odo.poses[i2]
        fits = np.hypot(*(relative_poses(a, b) - rel.delta[short])[:, :2].T)
        reverse = np.hypot(*(relative_poses(b, a) - rel.delta[short])[:, :2].T)
        world = np.hypot(*((b - a) - rel.delta[short])[:, :2].T)
        assert np.median(fits) < 0.06, name
        assert np.median(reverse) > 4 * np.median(fits) and np.median(world) > 4 * np.median(fits), name


@pytest.mark.realdata
def test_bench_on_mit_csail_is_consistent_with_the_metric(real_logs, tmp_path):
    from conftest import SHARED_DATA

    out = tmp_path / "bench"
    assert real.main(_ns(out, SHARED_DATA, sets=["mit-csail"])) == 0
    s = json.loads((out / "results.json").read_text())["sets"]["mit-csail"]
    assert s["scans"] == 1988 and s["keyframes"] == 406 and s["relations"] == 1172
    odo, rel, ref = real_logs["mit-csail"]
    truth = read_trajectory(ref / "keyframes.csv")
    ev = evaluate(odo.t_s, odo.poses, relations=(rel.t1_s, rel.t2_s, rel.delta), truth=(truth.t_s, truth.poses))
    floor = s["runs"]["raw_odometry"]
    assert floor["relations"]["trans_error_m"]["mean"] == pytest.approx(ev.relations.summary()["trans_error_m"]["mean"])
    for run in ("tracker", "tracker_no_odometry"):
        r = s["runs"][run]
        assert sum(r["status_all_scans"].values()) == 1988
        assert r["relations"]["used"] + r["relations"]["skipped"] == 1172
        assert r["absolute"]["matched"] + r["absolute"]["unmatched"] == 406
        # every lost keyframe (> 0.5 m) lies in a struggle window (> 0.2 m)
        assert r["absolute"]["lost"] <= sum(w["keyframes_over_error_m"] for w in r["struggles"])
