"""Plots as a way around the run (issue 15): a click on a plot jumps to the scan at that time, in
headless Chromium. The dashboard's script reads the time under the cursor from the chart's own
uPlot instance and fills *Jump to t [s]*; the server shows the nearest scan, and the plots' marker
of the scan on screen moves there.

One dashboard for the module: the corridor trial (300 scans), paused, its re-run done."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_browser_trial_bugs import _box, _status, _wait, corridor_dashboard, dashboard_page

from app.measure import CHROMIUM

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
    pytest.mark.timeout(120),
]


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    with corridor_dashboard(ws) as d:
        d.state.wait_rerun(60)
        yield d


@pytest.fixture(scope="module")
def page(dash, browser):
    with dashboard_page(dash, browser) as p:
        yield p


def _x_scale(page, i: int) -> tuple[float, float]:
    """The x range chart ``i`` of the page shows (its uPlot instance's scale) [s]."""
    return tuple(
        page.evaluate(
            """i => { const over = document.querySelectorAll('.uplot .u-over')[i];
                 for (let e = over.closest('.uplot'); e; e = e.parentElement) {
                   const k = Object.keys(e).find(k => k.startsWith('__reactFiber$')); if (!k) continue;
                   for (let f = e[k], d = 0; f && d < 30; f = f.return, d++)
                     for (let s = f.memoizedState, j = 0; s && j < 30; s = s.next, j++) {
                       const v = s.memoizedState;
                       if (v && v.current && v.current.posToVal) return [v.current.scales.x.min, v.current.scales.x.max];
                     }
                   return null;
                 } }""",
            i,
        )
    )


def test_a_click_on_a_plot_jumps_to_that_scan(dash, page):
    page.get_by_role("tab", name="Plots").click()
    plots = dash.panels["plots"].plots
    _wait("the whole run plotted", lambda: plots.updates > 0 and len(plots.handles["error"].data[0]) == 300, 20, page)
    times = dash.state.replay.times_s - dash.state.replay.times_s[0]
    overs = page.locator(".uplot .u-over")
    _wait("the charts", lambda: overs.count() >= 3, 10, page)
    for i, frac in ((0, 0.25), (2, 0.8)):
        lo, hi = _x_scale(page, i)
        assert lo == pytest.approx(0.0, abs=0.05) and hi == pytest.approx(times[-1], abs=0.05)
        overs.nth(i).scroll_into_view_if_needed()
        box = overs.nth(i).bounding_box()
        page.mouse.click(box["x"] + frac * box["width"], box["y"] + 0.5 * box["height"])
        want = int(np.argmin(np.abs(times - (lo + frac * (hi - lo)))))
        _wait(f"scan {want + 1}", lambda want=want: abs(dash.state.index - want) <= 1, 10, page)
        k = dash.state.index
        _wait("the status line", lambda k=k: _status(page)[0] == k + 1, 10, page)
        assert float(_box(page, "Jump to t [s]").input_value()) == pytest.approx(times[k], abs=0.05)
        _wait("the plots' marker", lambda k=k: np.isfinite(plots.handles["error"].data[-1][k]), 10, page)
        marked = np.flatnonzero(np.isfinite(np.asarray(plots.handles["error"].data[-1])))
        assert marked.tolist() == [k]
    assert not dash.state.playing


def test_a_typed_time_jumps_and_a_bad_one_is_refused(dash, page):
    page.get_by_role("tab", name="Plots").click()
    times = dash.state.replay.times_s - dash.state.replay.times_s[0]
    box = _box(page, "Jump to t [s]")
    box.fill("5")
    box.press("Enter")
    want = int(np.argmin(np.abs(times - 5.0)))
    _wait("the scan at 5 s", lambda: dash.state.index == want, 10, page)
    _wait("the status line", lambda: _status(page)[0] == want + 1, 10, page)
    box.fill("soon")
    box.press("Enter")
    page.get_by_text("expected seconds", exact=False).first.wait_for(timeout=10_000)
    assert dash.state.index == want
