"""*Where am I?* in headless Chromium: the button runs global localization on the scan on screen
of a built-in trial, the hypotheses appear (scene, list, status line), the best is the truth, one
is adopted as the localizer's pose, they are cleared; a replay restarted with global localization
shows its ``global`` status and no pose without an error in the page."""

from __future__ import annotations

import io
import re
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import open_dashboard

from app.measure import CHROMIUM
from app.server import Dashboard, DashboardConfig

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
]

STATUS = re.compile(r"scan (\d+) / (\d+) \| (\d+) vectors")
WHERE = re.compile(r"Where am I\? \(scan (\d+)\): (found|ambiguous|none)(?: with (\d+) hypotheses)?.*?search (\d+) ms")


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    d = Dashboard(DashboardConfig(port=0, trial="corridor", max_scans=200, paused=True, workspace=str(ws)))
    d.notes = []
    notify = d.notify

    def record(title, body, level="info"):
        d.notes.append((title, body, level))
        notify(title, body, level)

    d.notify = record
    d.start()
    yield d
    d.stop()


def _page(browser, url):
    return open_dashboard(browser, url, height=900)


def _wait(page, what: str, cond, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        assert time.monotonic() < deadline, f"timed out waiting for {what}: {page.inner_text('body')[:600]}"
        page.wait_for_timeout(100)


def _canvas(page) -> np.ndarray:
    from PIL import Image

    png = page.locator("canvas").first.screenshot()
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.int32)


def _steady_canvas(page, timeout_s: float = 20.0) -> np.ndarray:
    """The canvas once two screenshots 0.4 s apart agree (the scene and the camera have settled)."""
    deadline = time.monotonic() + timeout_s
    last = _canvas(page)
    while True:
        page.wait_for_timeout(400)
        now = _canvas(page)
        if _changed(now, last) < 20:
            return now
        assert time.monotonic() < deadline, "the scene never settled"
        last = now


def _changed(a: np.ndarray, b: np.ndarray) -> int:
    """Pixels that differ clearly between two screenshots."""
    return int((np.abs(a - b).sum(axis=2) > 60).sum()) if a.shape == b.shape else a.shape[0] * a.shape[1]


def test_where_am_i_draws_the_hypotheses_and_one_is_adopted(dash, browser):
    page, errors = _page(browser, f"http://127.0.0.1:{dash.server.get_port()}/")
    st = dash.state
    _wait(page, "the status line", lambda: STATUS.search(page.inner_text("body")))
    assert dash.state.wait_rerun(60)
    k = st.index
    truth = st.replay.truth_xyt[k]
    before = _steady_canvas(page)

    page.get_by_role("button", name="Where am I?", exact=True).click()
    # (the first search on a machine compiles the numeric kernels of global localization: allow for it)
    m = _wait(page, "the search's line", lambda: WHERE.search(page.inner_text("body")), timeout_s=120)
    gs = st.global_search
    assert gs is not None and gs.scan_index == k
    hyps = gs.result.hypotheses
    # the status line says what was found, with the number of hypotheses and the search time
    assert int(m.group(1)) == k + 1 and m.group(2) == gs.result.status.value
    if m.group(2) == "ambiguous":
        assert int(m.group(3)) == len(hyps)
    assert int(m.group(4)) == round(1e3 * gs.search_s)
    print(f"\nWhere am I? on scan {k + 1}: {m.group(0)}")
    # the best hypothesis is where the robot is
    best = hyps[0]
    err = float(np.hypot(best.pose[0] - truth[0], best.pose[1] - truth[1]))
    assert err < 0.3, err
    # the hypotheses are in the scene: a marker, an ellipse and a label each, the best drawn orange
    assert dash.view.hypotheses_drawn == len(hyps) and len(dash.view._labels) == len(hyps)
    assert dash.view._handles["/global/best"].visible
    _wait(page, "the hypotheses on the canvas", lambda: _changed(_canvas(page), before) > 300)
    drawn = _changed(_steady_canvas(page), before)  # the pixels the hypotheses cover
    # and listed: one option per hypothesis, the table with their scores
    text = page.inner_text("body")
    assert f"| 1 | {best.score:.2f} |" in dash.gui_global_info.content
    assert f"{best.score:.2f}" in text and "explained" in text

    # adopt the best: the localizer starts again there, at the scan searched on
    assert dash.gui_hypothesis.value.startswith("#1:")
    page.get_by_role("button", name="Adopt hypothesis", exact=True).click()
    _wait(page, "the adoption", lambda: any(t == "Adopt hypothesis" for t, _, _ in dash.notes))
    assert st.index == k and k in st._resets
    np.testing.assert_allclose(st._resets[k][0], best.pose)
    pose = st.frame.result.pose
    assert np.hypot(pose[0] - truth[0], pose[1] - truth[1]) < 0.05
    assert not [n for n in dash.notes if n[2] == "error"], dash.notes

    # choose another hypothesis in the list: it is drawn thick too
    if len(hyps) > 1:
        page.get_by_text("Hypothesis", exact=True).first.locator(
            "xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]"
        ).locator("input").first.click()
        page.get_by_role("option", name=dash._hyp_options[1]).click()
        _wait(page, "the second choice", lambda: dash._selected_hypothesis() == 1)

    # clear: nothing drawn, nothing listed, no search line
    with_them = _steady_canvas(page)
    page.get_by_role("button", name="Clear hypotheses", exact=True).click()
    _wait(page, "the clear", lambda: st.global_search is None and dash.view.hypotheses_drawn == 0)
    _wait(page, "the line to go", lambda: not WHERE.search(page.inner_text("body")))
    assert dash._hyp_options == ()
    # and they leave the canvas (about as many pixels change as they covered)
    _wait(page, "the hypotheses to leave the canvas", lambda: _changed(_canvas(page), with_them) > drawn // 2)
    assert errors == []
    page.close()


def test_restart_with_global_localization_shows_no_pose_yet(dash, browser):
    dash.state.auto_rerun = False  # no background re-run of 200 global searches meanwhile
    page, errors = _page(browser, f"http://127.0.0.1:{dash.server.get_port()}/")
    _wait(page, "the status line", lambda: STATUS.search(page.inner_text("body")))
    old, old_frame = dash.state.replay, dash.state.frame
    page.get_by_text("Start with global localization", exact=True).click()
    _wait(page, "the tick", lambda: dash.gui_init_global.value)
    page.get_by_role("button", name="Restart from initial pose", exact=True).click()
    _wait(page, "the restart", lambda: dash.state.replay is not old and dash.state.frame is not old_frame)
    assert dash.state.replay.init_global
    res = dash.state.frame.result
    # the first scan went to global localization: still gathering evidence (a corridor needs a few
    # metres to tell its doors apart), or found at once
    assert dash.state.frame.index == 0 and res.reason.startswith("global localization")
    status = str(res.status)
    text = _wait(page, "the status", lambda: f"status {status}" in page.inner_text("body") and page.inner_text("body"))
    assert "global localization" in text
    if status == "global":
        assert (
            ("pose unknown" in text) if not np.isfinite(res.pose).all() else ("best global hypothesis so far" in text)
        )
    else:
        assert "pose unknown" not in text and re.search(r"error 0\.\d+ m", text)
    # the page keeps drawing: one step forward, still no error
    page.get_by_role("button", name=">", exact=True).click()
    _wait(page, "scan 2", lambda: "scan 2 / 200" in page.inner_text("body"))
    assert errors == []
    page.close()
