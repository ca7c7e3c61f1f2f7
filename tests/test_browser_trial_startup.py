"""The first frame does not wait for the whole simulated trial (issue 15, first meaningful frame):
a trial opens with its first scans, and the rest, simulated in the background, is appended
without moving the scan on screen or losing what was computed. No browser needed."""

from __future__ import annotations

import time

import numpy as np
import pytest

from app.server import TRIAL_FIRST_SCANS, Dashboard, DashboardConfig
from app.sources import builtin_trial
from app.state import AppState

pytestmark = pytest.mark.timeout(120)


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_a_prefix_grows_into_the_whole_run_keeping_its_rows():
    full = builtin_trial("clean", max_scans=700)
    prefix = builtin_trial("clean", max_scans=200)
    assert all(
        np.array_equal(a.ranges_m, b.ranges_m, equal_nan=True) and a.odom_pose == b.odom_pose
        for a, b in zip(prefix.scans, full.scans)
    )
    clock = FakeClock()
    st = AppState(prefix.map, clock=clock, auto_rerun=False)
    st.open_replay(prefix, growing=True)
    st.set_speed(100.0)
    for _ in range(40):  # 100x: far past the prefix's 200 scans (5 s of log)
        clock.t += 0.05
        st.tick()
    assert st.index == len(prefix) - 1 and st.playing  # waits at the last scan instead of looping
    rows = st.track.pose[: len(prefix)].copy()
    serial = st.serial
    assert st.extend_replay(prefix, full)
    assert st.n_scans == len(full) and st.frame.n_scans == len(full) and not st.growing
    assert st.index == len(prefix) - 1 and st.serial > serial
    np.testing.assert_array_equal(st.track.pose[: len(prefix)], rows)
    assert st.trajectories()["truth"].shape == (len(full), 2)
    for _ in range(2):  # 4 s of log at 100x: into the rest, short of its end (no wrap to the start)
        clock.t += 0.02
        st.tick()
    assert len(prefix) - 1 < st.index < len(full) - 1  # plays on into the rest
    assert not st.extend_replay(prefix, full)  # no longer on screen: nothing happens


def test_the_dashboard_opens_a_trial_with_its_first_scans_then_the_rest(tmp_path):
    d = Dashboard(DashboardConfig(port=0, trial="clean", paused=True, workspace=str(tmp_path)))
    d._served.set()  # no browser in this test: the rest may start at once
    try:
        t0 = time.monotonic()
        d.start()
        first = d.state.n_scans
        assert first == TRIAL_FIRST_SCANS and d.state.frame is not None and d.state.frame.index == 0
        assert "simulating the rest" in d.panels["status"].gui_status.content
        deadline = t0 + 60
        while d.state.n_scans == first and time.monotonic() < deadline:
            time.sleep(0.05)
        n = len(builtin_trial("clean").scans)
        assert d.state.n_scans == n and d.state.frame.n_scans == n
        deadline = time.monotonic() + 5
        while d.panels["run"].gui_timeline.max != n and time.monotonic() < deadline:
            time.sleep(0.05)
        assert d.panels["run"].gui_timeline.max == n
        assert "simulating the rest" not in d.panels["status"].gui_status.content
    finally:
        d.stop()


def test_a_short_trial_opens_whole(tmp_path):
    d = Dashboard(DashboardConfig(port=0, trial="clean", max_scans=120, paused=True, workspace=str(tmp_path)))
    try:
        d.start()
        assert d.state.n_scans == 120 and not d.state.growing
    finally:
        d.stop()
