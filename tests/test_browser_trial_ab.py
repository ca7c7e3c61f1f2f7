"""A/B tuning in headless Chromium (issue 15): set B is copied from the set in force, one value is
changed in its text box, both sets run over the open replay in a background thread, and the page
shows both trajectories in the scene, both error curves, and a table of the differences; *Keep B*
applies B to the localizer. A refused set B is refused with a notification and runs nothing.

One dashboard for the module: the corridor trial (300 scans, ground truth), paused, its re-run done.
Screenshot docs/img/ab-comparison.png when VECLOC_SCREENSHOTS=1."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import open_dashboard
from test_browser_trial_bugs import _box, _client, _status, _wait
from test_browser_trial_tools import _shot

from app.measure import CHROMIUM
from app.server import Dashboard, DashboardConfig
from app.track import STATUS_NAMES

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
    pytest.mark.timeout(120),
]

N = 300


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    d = Dashboard(DashboardConfig(port=0, trial="corridor", max_scans=N, paused=True, workspace=str(ws)))
    d.start()
    d.state.wait_rerun(60)
    yield d
    d.stop()


@pytest.fixture(scope="module")
def page(dash, browser):
    p, errors = open_dashboard(browser, f"http://127.0.0.1:{dash.server.get_port()}/", height=1000)
    _status(p)
    p.get_by_role("tab", name="Tuning").click()
    p.get_by_text("A/B comparison", exact=True).first.click()  # its folder opens
    yield p
    assert errors == [], errors
    p.close()


def _row(page, label: str) -> list[str]:
    """The cells after ``label`` in the A/B table on the page."""
    cell = page.locator("td", has_text=label).first
    cells = cell.locator("xpath=ancestor::tr[1]/td")
    return [c.strip() for c in cells.all_inner_texts()[1:]]


def test_ab_runs_both_sets_and_keeps_b(dash, page):
    st, ab = dash.state, dash.panels["tuning"].ab
    box = page.locator("textarea").first
    page.get_by_role("button", name="Copy current to B").click()
    _wait("set A copied to B", lambda: '"min_matches": 2' in box.input_value(), 10, page)
    b = json.loads(box.input_value())
    assert b == st.params.to_dict()
    b["estimation"]["min_matches"] = 50  # no scan has 50 pairs: B never corrects, it drifts with odometry
    box.fill(json.dumps(b))
    box.blur()
    _wait("the edited B at the server", lambda: '"min_matches": 50' in ab.gui_ab_text.value, 10, page)
    page.get_by_role("button", name="Run A/B").click()
    _wait("the A/B table", lambda: page.locator("td", has_text="estimation.min_matches").count() > 0, 30, page)
    r = ab.shown
    assert r is not None and r.done and r.error == ""

    # A is the set in force: its run is the dashboard's own re-run, row for row
    np.testing.assert_array_equal(r.a.track.pose[:N], st.track.pose[:N])
    assert r.b.params.estimation.min_matches == 50 and r.a.params == st.params
    truth = st.replay.truth_xyt
    err_b = np.hypot(*(r.b.track.pose[:N, :2] - truth[:, :2]).T)
    err_a = np.hypot(*(r.a.track.pose[:N, :2] - truth[:, :2]).T)
    assert err_b.mean() > 3 * err_a.mean()  # B never corrects: odometry drift, A stays on the walls

    # the table: the one parameter that differs, then the figures of each run as computed here
    assert _row(page, "estimation.min_matches")[:2] == ["2", "50"]
    assert page.locator("td", has_text=re.compile(r"^segmentation\.")).count() == 0
    pos = _row(page, "mean position error [mm]")
    assert [float(v) for v in pos] == pytest.approx(
        [1e3 * err_a.mean(), 1e3 * err_b.mean(), 1e3 * (err_b.mean() - err_a.mean())], abs=0.06
    )
    lost = _row(page, "scans lost")
    assert int(lost[0]) == int(np.sum(r.a.track.status[:N] == STATUS_NAMES.index("lost"))) and int(lost[1]) >= 0
    ms = [float(v) for v in _row(page, "time per scan [ms] (median)")[:2]]
    assert all(0 < v < 50 for v in ms)
    inside = [float(v) for v in _row(page, "inside 3 sigma [%]")[:2]]
    assert all(0 <= v <= 100 for v in inside)

    # the scene: both trajectories, in their own colours, one segment per step of each run
    ha, hb = dash.view._handles["/ab/ab_a"], dash.view._handles["/ab/ab_b"]
    assert ha.visible and hb.visible and ha.points.shape[0] == N - 1 == hb.points.shape[0]
    assert not np.array_equal(ha.colors[0, 0], hb.colors[0, 0])
    np.testing.assert_allclose(hb.points[:, 0, :2], r.b.track.pose[: N - 1, :2], atol=1e-5)
    # both error curves, on the page too
    t, ea, eb = ab.gui_ab_plot.data
    assert ab.gui_ab_plot.visible and len(t) == N
    np.testing.assert_allclose(eb, err_b)
    np.testing.assert_allclose(ea, err_a)
    _wait("the A/B plot on the page", lambda: page.get_by_text("A/B: position error to ground truth [m]").count(), 10)
    if os.environ.get("VECLOC_SCREENSHOTS") == "1":  # the whole run on the whole map, the table beside it
        dash.follow = False
        dash.show(st.seek(N - 1))
        xy = np.vstack([r.a.xy(), r.b.xy()])
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        dash.view.fit_camera(_client(dash), around_xy=0.5 * (lo + hi), span_m=float(max(hi - lo)) + 3.0)
        page.locator("td", has_text="scans lost").first.evaluate("e => e.scrollIntoView({block: 'center'})")
        _shot(page, "ab-comparison")
        dash.follow = True

    page.get_by_role("button", name="Keep B").click()
    _wait("B in force", lambda: st.params.estimation.min_matches == 50, 10, page)
    _wait("the slider showing B", lambda: _box(page, "min_matches [pairs]").input_value() == "50", 10, page)
    _wait("B kept, said on the page", lambda: "B kept" in page.inner_text("body"), 10, page)
    assert st.params == r.b.params


def test_a_refused_set_b_runs_nothing(dash, page):
    ab = dash.panels["tuning"].ab
    before = ab.run
    box = page.locator("textarea").first
    box.fill('{"segmentation": {"max_gap_m": 3}}')  # range 0.01-2.0 m
    box.blur()
    _wait("the edited B at the server", lambda: "max_gap_m" in ab.gui_ab_text.value, 10, page)
    page.get_by_role("button", name="Run A/B").click()
    _wait("a notification", lambda: "max_gap_m" in page.inner_text("body") and "Run A/B" in page.inner_text("body"))
    note = page.locator(".mantine-Notification-root", has_text="max_gap_m")
    _wait("the refusal notification", lambda: note.count() > 0, 10, page)
    assert ab.run is before  # nothing started
