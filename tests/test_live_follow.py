"""Issue 17's live target: the dashboard, connected to ``vecloc emulate-lms200 --truth T.csv``
(the default floor scene: a bare LMS200, no odometry) through its live LMS200 source, follows the
path the emulator drove. The estimated poses are read from the dashboard's own track (server side)
and compared with the truth file by time; the run covers the room and the sensor entering the
plain corridor C1 (4.8 m where the scanner sees only two parallel walls).
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app.server import Dashboard, DashboardConfig
from app.state import STATUS_NAMES

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]
START = (5.5, 2.0, 0.0)  # the floor scene's start pose (docs/lms200.md)
RUN_S = 26.0  # of scans: the room (8.3 s), then the corridor's blind 4.8 m and its far end coming into range
ROOM_EAST_X = 8.0  # the room's east wall, where corridor C1 begins
TARGET_MEAN_M = 0.02  # issue 17: "the live dashboard on the emulator follows the same path within 2 cm"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """The emulator as a process, the dashboard (no browser) on its pty at 500 kBd for RUN_S
    seconds of scans; returns the dashboard's rows (t, x, y, theta, status), the truth rows and
    the live counters."""
    tmp = tmp_path_factory.mktemp("live")
    link, truth_path = tmp / "ttyLMS", tmp / "truth.csv"
    emu = subprocess.Popen(
        [
            *(sys.executable, "-m", "vecloc.cli", "emulate-lms200", "--link", str(link)),
            *("--truth", str(truth_path), "--duration", "90"),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    dash = None
    try:
        assert emu.stdout is not None and emu.stdout.readline().startswith("LMS200 emulator on ")
        cfg = DashboardConfig(
            port=0,
            map_path=str(ROOT / "maps" / "emulator-floor.json"),
            lms200_port=str(link),
            baud=500000,
            init_pose=START,
            workspace=str(tmp),
        )
        dash = Dashboard(cfg).start()
        st = dash.state
        deadline = time.monotonic() + 30
        while st.track.n == 0:  # the driver's set-up (9600 Bd, then 500 kBd)
            live = st.live
            assert live is not None and live.error is None, live.error if live else "no live source"
            assert time.monotonic() < deadline, "no scan from the emulator"
            time.sleep(0.05)
        t_end = time.monotonic() + RUN_S
        while time.monotonic() < t_end:
            assert st.live is not None and st.live.error is None, st.live.error if st.live else "stopped"
            time.sleep(0.1)
        with st._lock:
            tr, n = st.track, st.track.n
            rows = (tr.t[:n].copy(), tr.pose[:n].copy(), tr.status[:n].copy(), tr.version[:n].copy())
            counts = (st.live.received, st.live_processed, st.live.slot.dropped)
    finally:
        if dash is not None:
            dash.stop()
        emu.terminate()
        try:
            emu.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            emu.kill()
            emu.communicate()
    truth = np.loadtxt(truth_path, delimiter=",", skiprows=1)
    return rows, truth, counts


def _errors(rows, truth):
    """Position error of each dashboard row against the truth at the row's time [m], the truth x."""
    t, pose, _, _ = rows
    tx = np.interp(t, truth[:, 0], truth[:, 1])
    ty = np.interp(t, truth[:, 0], truth[:, 2])
    return np.hypot(pose[:, 0] - tx, pose[:, 1] - ty), tx


def test_the_dashboard_keeps_up_with_the_live_scanner(run):
    (t, pose, status, version), truth, (received, processed, dropped) = run
    assert len(t) == processed and (version >= 0).all()
    # 37.5 scans/s: the dashboard took most of them (the newest always; stale ones are dropped, not queued)
    assert received >= 0.8 * 37.5 * RUN_S, received  # the emulator is a process of its own: a loaded machine slows it
    assert processed >= 0.7 * received and processed + dropped <= received + 1, (received, processed, dropped)
    # the rows are in time order, within the truth's time span, and every one has a pose
    assert (np.diff(t) > 0).all() and truth[0, 0] <= t[0] and t[-1] <= truth[-1, 0] + 0.1
    assert np.isfinite(pose).all() and "global" not in {STATUS_NAMES[s] for s in status}
    # the run went into the corridor (the part where the map says nothing along it)
    _, tx = _errors(run[0], truth)
    assert tx[0] == pytest.approx(START[0], abs=0.05) and tx[-1] > ROOM_EAST_X + 3.0


def test_in_the_room_the_dashboard_follows_the_path_within_2_cm(run):
    e, tx = _errors(run[0], run[1])
    room = tx < ROOM_EAST_X
    assert room.sum() > 200
    print(f"\nroom ({room.sum()} scans): mean {1e3 * e[room].mean():.1f} mm, max {1e3 * e[room].max():.1f} mm")
    assert e[room].mean() <= TARGET_MEAN_M and e[room].max() <= 0.05, (e[room].mean(), e[room].max())


@pytest.mark.xfail(
    reason="issue 17 open: in corridor C1 the core's tracking without odometry falls behind the sensor "
    "(measured on 4 runs: mean 43-125 mm, max 0.13-0.39 m over 26 s of scans, 43 mm / 0.13 m with the core of "
    "7fa16c3; the core on every scan of such a run, as vecloc localize does it: mean 61 mm, max 0.18 m); "
    "the room alone: mean under 2 mm",
    strict=False,  # the corridor error varies from run to run with the scans the dashboard drops
)
def test_the_whole_route_is_followed_within_2_cm(run):
    e, tx = _errors(run[0], run[1])
    corridor = tx >= ROOM_EAST_X
    print(
        f"\nwhole route ({len(e)} scans): mean {1e3 * e.mean():.1f} mm, max {1e3 * e.max():.1f} mm; "
        f"corridor ({corridor.sum()} scans): mean {1e3 * e[corridor].mean():.1f} mm, max {1e3 * e[corridor].max():.1f} mm"
    )
    assert e.mean() <= TARGET_MEAN_M, f"mean {e.mean():.3f} m, max {e.max():.3f} m"
    assert math.isfinite(e.max())
