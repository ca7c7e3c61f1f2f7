"""The emulator's floor scene and the path it drove (``emulate-lms200 --truth``): the route's speed,
turns and corridor, its map file, and a truth file that matches ``vecloc record``'s scans by time
and by content, over a real pseudo-terminal with the real driver."""

from __future__ import annotations

import argparse
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import cast

from vecloc.cli import main as cli_main
from vecloc.commands import emulate
from vecloc.errors import ParameterError
from vecloc.lms200 import protocol as P
from vecloc.lms200.driver import LMS200, DriverParams
from vecloc.lms200.emulator import FloorSource, LMS200Emulator, RouteParams, SceneSource, SentScan
from vecloc.logs import read_scans
from vecloc.sim.raycast import raycast
from vecloc.vmap import load_map

pytestmark = pytest.mark.timeout(90)

ROOT = Path(__file__).resolve().parents[1]
ANGLES = np.deg2rad(np.arange(-90.0, 90.25, 0.5))
SEGS = np.array(FloorSource.MAP_SEGMENTS, float)
C1_WALLS = {2, 17}  # rows of MAP_SEGMENTS: corridor C1's south wall and north wall


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def _route(src: FloorSource, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One loop sampled about every ``dt`` [s], first and last sample at the start pose."""
    t = np.linspace(0.0, src.loop_s, round(src.loop_s / dt) + 1)
    return t, np.array([src.pose(x) for x in t])


def _point_segment_distance(p: np.ndarray, seg: np.ndarray) -> np.ndarray:
    a, b = seg[:, :2], seg[:, 2:]
    e = b - a
    u = np.clip(((p[:, None, :] - a) * e).sum(-1) / (e * e).sum(-1), 0.0, 1.0)
    return np.hypot(*(a + u[..., None] * e - p[:, None, :]).transpose(2, 0, 1)).min(axis=1)


def test_floor_map_file_is_the_scene_and_every_wall_is_seen_from_its_free_side() -> None:
    vm = load_map(ROOT / "maps" / "emulator-floor.json")
    np.testing.assert_array_equal(vm.segments, FloorSource.vector_map().segments)
    assert vm.problems() == []
    src = FloorSource(RouteParams(range_noise_m=0.0, dropout_prob=0.0))
    _, poses = _route(src, 0.5)
    seen = set()
    a, b = SEGS[:, :2], SEGS[:, 2:]
    for pose in poses:
        r, ids = raycast(pose, ANGLES, SEGS, 8.18)
        hit = ids >= 0
        ids, beam = ids[hit], ANGLES[hit] + pose[2]
        seen.update(ids.tolist())
        # the sensor is on the left of every wall it sees: the free space faces it (a hit on a
        # wall's end point, e.g. by a beam running along the next wall from a pose on its line, is no side)
        xy = pose[:2] + r[hit, None] * np.column_stack([np.cos(beam), np.sin(beam)])
        inner = np.minimum(np.hypot(*(xy - a[ids]).T), np.hypot(*(xy - b[ids]).T)) > 1e-6
        e, w = b[ids] - a[ids], pose[:2] - a[ids]
        assert (e[inner, 0] * w[inner, 1] - e[inner, 1] * w[inner, 0] > 0).all()
    # the loop runs one way: it sees every wall but three that face the way it came (the door
    # recess's east jamb, the 1 m stub of the room's north wall, the pillar's east face)
    assert set(range(len(SEGS))) - seen == {5, 10, 20}


@pytest.mark.parametrize(("speed", "rate_deg_s"), [(0.3, 45.0), (1.0, 90.0), (1.5, 60.0)])
def test_route_keeps_its_speed_turn_rate_and_clearance(speed: float, rate_deg_s: float) -> None:
    src = FloorSource(RouteParams(speed_mps=speed, turn_rate_deg_s=rate_deg_s))
    t, poses = _route(src, 0.02)
    dt = t[1] - t[0]
    np.testing.assert_allclose(poses[-1], FloorSource.START_POSE, atol=1e-9)  # a closed loop
    assert src.pose(-dt) == pytest.approx(src.pose(src.loop_s - dt))  # looping both ways
    step = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    np.testing.assert_allclose(step / dt, speed, rtol=1e-4)
    rate = np.degrees(_wrap(np.diff(poses[:, 2]))) / dt
    assert rate.max() == pytest.approx(rate_deg_s, rel=1e-6) and rate.min() > -1e-9  # left turns only
    assert np.degrees(_wrap(np.diff(poses[:, 2]))).sum() == pytest.approx(360.0)  # four 90 deg corners
    # time in the corners: 4 x 90 deg at the turn rate (steps that straddle an arc's end count partly)
    turning = np.count_nonzero(rate > 1e-6) * dt
    assert 360.0 / rate_deg_s <= turning <= 360.0 / rate_deg_s + 8 * dt
    # the path keeps 0.45 m (half a robot and a margin) from every wall
    assert _point_segment_distance(poses[:, :2], SEGS).min() >= 0.45
    assert src.route_length_m == pytest.approx(step.sum(), rel=1e-3)
    assert src.corner_radius_m == pytest.approx(speed / math.radians(rate_deg_s))


def test_corridor_shows_only_its_two_parallel_walls_for_metres() -> None:
    src = FloorSource(RouteParams(speed_mps=0.3, range_noise_m=0.0, dropout_prob=0.0))
    _, poses = _route(src, 0.1)
    plain = np.array([set(raycast(pose, ANGLES, SEGS, 8.18)[1].tolist()) - {-1} <= C1_WALLS for pose in poses])
    xs = poses[plain, 0]
    assert np.allclose(poses[plain, 1], 2.0) and np.allclose(poses[plain, 2], 0.0)  # down C1, facing east
    assert xs.min() == pytest.approx(8.0, abs=0.1) and xs.max() == pytest.approx(12.8, abs=0.1)
    assert np.all(np.diff(np.flatnonzero(plain)) == 1)  # one stretch
    assert xs.max() - xs.min() > 4.5  # metres with nothing but the corridor's walls in view


def test_route_refuses_corners_wider_than_it_takes() -> None:
    with pytest.raises(ParameterError, match="at least 66 deg/s"):
        FloorSource(RouteParams(speed_mps=2.0, turn_rate_deg_s=45.0))
    with pytest.raises(ParameterError, match="turn_rate_deg_s"):
        RouteParams(turn_rate_deg_s=0.0)
    assert FloorSource(RouteParams(speed_mps=0.0)).pose(12.3) == FloorSource.START_POSE


def test_noise_is_the_configured_one() -> None:
    src = FloorSource(RouteParams(range_noise_m=0.02, dropout_prob=0.05, seed=4))
    res, drops = [], []
    for k in range(40):
        t = 0.5 * k
        exact = cast(src.pose(t), ANGLES, SEGS, max_range=80.0)
        got = src.ranges(k, t, ANGLES)
        ok = np.isfinite(exact)
        res.append(got[ok] - exact[ok])
    res = np.concatenate(res)
    drops = np.isnan(res)
    assert drops.mean() == pytest.approx(0.05, abs=0.01)
    assert np.std(res[~drops]) == pytest.approx(0.02, rel=0.05) and abs(np.mean(res[~drops])) < 1e-3


def test_scene_clock_starts_at_the_first_scan(tmp_path: Path) -> None:
    """The sensor waits at its start pose until a host streams: --init START_POSE fits any recording."""
    sent: list[SentScan] = []
    src = FloorSource(RouteParams(speed_mps=1.0, turn_rate_deg_s=90.0))
    params = DriverParams(probe_timeout_s=0.2, give_up_s=10.0)
    with LMS200Emulator(src, on_scan=sent.append) as emu:
        time.sleep(0.4)  # the emulator runs; nobody streams yet
        with LMS200(emu.device_path, params) as drv:
            got = [s for _, s in zip(range(30), drv.scans(), strict=False)]
    assert len(got) == 30 and len(sent) >= 30
    assert sent[0].t_scene_s == 0.0 and sent[0].pose_xyt == FloorSource.START_POSE
    assert [s.k for s in sent] == list(range(len(sent)))
    period = P.scan_period_s(0.5)
    wire = P.wire_time_s(732, 500000)
    # the scene clock and the host clock run together, one mirror period a scan (or whole periods when skipped)
    d_scene = np.diff([s.t_scene_s for s in sent])
    d_wall = np.diff([s.t_wall_s for s in sent])
    np.testing.assert_allclose(d_scene, d_wall, atol=5e-4)
    assert np.median(d_scene) == pytest.approx(period, rel=0.02)
    assert all(s.intact for s in sent)
    # each pose is the route's at the scan's scene time; the time is the send time less the wire time
    for s in sent[:5]:
        assert s.pose_xyt == src.pose(s.t_scene_s)
    assert wire == pytest.approx(0.01464)


def _match(ts: np.ndarray, truth_t: np.ndarray) -> tuple[int, np.ndarray]:
    """Truth row of each scan, by order from the best offset, and the time differences [s]."""
    j = np.clip(np.searchsorted(truth_t, ts), 1, len(truth_t) - 1)
    j = np.where(np.abs(truth_t[j - 1] - ts) < np.abs(truth_t[j] - ts), j - 1, j)
    offset = int(np.median(j - np.arange(len(ts))))
    return offset, ts - truth_t[offset + np.arange(len(ts))]


def test_truth_file_matches_the_recording_in_time_motion_and_content(tmp_path: Path) -> None:
    link, truth_path, rec = tmp_path / "ttyLMS", tmp_path / "truth.csv", tmp_path / "rec.clf"
    speed, rate = 1.5, 90.0  # through the first corner within 11 s
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "vecloc.cli", "emulate-lms200", "--link", str(link), "--truth", str(truth_path)),
            *("--speed", str(speed), "--turn-rate", str(rate), "--seed", "3", "--duration", "60"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().startswith("LMS200 emulator on ")
        n = 400  # 10.7 s at 37.5 Hz
        assert cli_main(["record", "--lms200", str(link), "--scans", str(n), "--out", str(rec)]) == 0
        time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "start pose --init 5.5,2,0" in err and "truth poses written" in err
    assert truth_path.read_text().splitlines()[0] == "t,x,y,theta"
    truth = np.loadtxt(truth_path, delimiter=",", skiprows=1)
    scans, _ = read_scans(rec)
    ts = np.array([s.t for s in scans])
    assert len(scans) == n

    # time: one truth row per recorded scan, in order, stamped within a few ms of the scan
    offset, dt = _match(ts, truth[:, 0])
    inside = (truth[:, 0] > ts[0] - 0.013) & (truth[:, 0] < ts[-1] + 0.013)
    assert np.count_nonzero(inside) == n and np.flatnonzero(inside)[0] == offset
    # the scan's wire time (14.6 ms) is accounted for on both sides: no offset, sub-ms latency; a host
    # that reads late gets several scans at once and the driver spaces them by their wire time only
    assert abs(np.median(dt)) < 0.0015 and np.median(np.abs(dt)) < 0.002, np.percentile(np.abs(dt), [50, 90])
    assert np.mean(np.abs(dt) < 0.01) > 0.9, np.percentile(np.abs(dt), [50, 90, 99])
    assert offset <= 3  # streamed from the start pose on: the recording starts at it
    np.testing.assert_allclose(truth[0, 1:], FloorSource.START_POSE, atol=1e-9)

    # motion: the configured speed throughout, the configured turn rate through the corner
    d_t = np.diff(truth[:, 0])
    v = np.hypot(*np.diff(truth[:, 1:3], axis=0).T) / d_t
    np.testing.assert_allclose(v, speed, rtol=0.01)
    w = np.degrees(_wrap(np.diff(truth[:, 3]))) / d_t
    assert w.max() == pytest.approx(rate, rel=0.01) and w.min() > -0.5
    assert np.degrees(_wrap(truth[-1, 3] - truth[0, 3])) == pytest.approx(90.0, abs=0.01)  # into C2, facing north
    assert np.sum(d_t[w > 1.0]) == pytest.approx(90.0 / rate, abs=0.06)

    # content: a ray cast from the truth pose reproduces the recorded ranges to within the range noise
    def residuals(shift: int) -> np.ndarray:
        out = []
        for i in range(0, n, 20):
            s = scans[i]
            exact = cast(truth[offset + i + shift, 1:], s.angles_rad, SEGS, max_range=s.max_range_m)
            ok = np.isfinite(exact) & (s.ranges_m < s.max_range_m)
            out.append(s.ranges_m[ok] - exact[ok])
        return np.concatenate(out)

    res = residuals(0)
    robust_std = 1.4826 * np.median(np.abs(res - np.median(res)))
    assert robust_std == pytest.approx(0.01, rel=0.15) and abs(np.median(res)) < 0.0015
    assert np.mean(np.abs(res) > 0.05) < 0.01  # beams grazing a corner only
    for shift in (-1, 1):  # one scan off (4 cm at 1.5 m/s): clearly worse
        r = residuals(shift)
        assert 1.4826 * np.median(np.abs(r - np.median(r))) > 1.3 * robust_std


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    emulate.register(parser.add_subparsers())
    return parser.parse_args(["emulate-lms200", *argv])


def test_scene_choice_and_what_it_refuses(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src, what = emulate._source(_args())
    assert isinstance(src, FloorSource) and "--init 5.5,2,0" in what and "maps/emulator-floor.json" in what
    src, what = emulate._source(_args("--scene", "room", "--speed", "0.5"))
    assert isinstance(src, SceneSource) and src.speed_mps == 0.5 and "--init 1.5,2,0" in what
    src, _ = emulate._source(_args("--turn-rate", "60", "--range-noise", "0", "--dropout-rate", "0.1", "--seed", "7"))
    assert src.params == RouteParams(turn_rate_deg_s=60.0, range_noise_m=0.0, dropout_prob=0.1, seed=7)

    old = tmp_path / "truth.csv"
    old.write_text("keep me\n")
    log = tmp_path / "in.clf"
    log.write_text("")
    cases = [
        (["--truth", str(old)], "exists; pass --force"),
        (["--log", str(log), "--truth", str(tmp_path / "t.csv")], "needs a built-in scene"),
        (["--log", str(log), "--scene", "room"], "contradict"),
        (["--scene", "room", "--turn-rate", "30"], "--turn-rate applies to --scene floor"),
        (["--truth", str(tmp_path / "same"), "--link", str(tmp_path / "same")], "same path"),
        (["--truth", str(tmp_path / "no" / "t.csv")], "does not exist"),
        (["--truth", str(tmp_path)], "not a regular file"),
        (["--speed", "2", "--turn-rate", "45"], "at least 66 deg/s"),
    ]
    for argv, message in cases:
        assert cli_main(["emulate-lms200", "--duration", "0.2", *argv]) == 1, argv
        assert message in capsys.readouterr().err, argv
    if "--truth" in cases[0][0]:
        assert old.read_text() == "keep me\n"  # never over an existing file without --force
    assert not (tmp_path / "t.csv").exists()


def test_truth_without_a_host_leaves_no_file_and_force_replaces(tmp_path: Path) -> None:
    out = tmp_path / "t.csv"
    assert cli_main(["emulate-lms200", "--truth", str(out), "--duration", "0.3"]) == 0
    assert not out.exists()  # nothing streamed: no header-only file
    out.write_text("old\n")
    assert cli_main(["emulate-lms200", "--truth", str(out), "--duration", "0.3", "--force"]) == 0
    assert out.read_text() == "t,x,y,theta\n"
