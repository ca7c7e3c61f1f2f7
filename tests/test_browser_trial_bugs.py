"""The dashboard tried as a newcomer would (issue 15), in headless Chromium: each test is one bug
a trial user hit, asserted on what the page (and the scene it was sent) shows.

One dashboard for the module: the corridor trial (144 map vectors), paused, in a workspace with an
inch plan drawn as if in millimetres. Screenshots go to docs/img/ when VECLOC_SCREENSHOTS=1."""

from __future__ import annotations

import math
import os
import re
import time
from contextlib import contextmanager
from pathlib import Path

import ezdxf
import numpy as np
import pytest
from conftest import open_dashboard

from app.measure import CHROMIUM
from app.scene_geometry import pixel_size_m
from app.scene_style import POINT_PX
from app.server import Dashboard, DashboardConfig

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
    pytest.mark.timeout(180),
]

STATUS = re.compile(r"scan (\d+) / (\d+) \| (\d+) vectors")
IMG = Path(__file__).resolve().parents[1] / "docs" / "img"


def shot(page, name: str) -> None:
    """A screenshot for docs/dashboard.md, only when asked (CI leaves the tree alone)."""
    if os.environ.get("VECLOC_SCREENSHOTS") == "1":
        IMG.mkdir(exist_ok=True)
        page.wait_for_timeout(2500)  # viser fades a new scene in
        # headless Chromium renders WebGL in software, and viser says so in a notification: not
        # what a user with a GPU sees
        page.evaluate(
            """() => { for (const n of document.querySelectorAll('[class*="Notification-root"]'))
                 if (n.textContent.includes('Software WebGL')) { const b = n.querySelector('button'); if (b) b.click(); } }"""
        )
        page.wait_for_timeout(500)
        page.screenshot(path=str(IMG / f"{name}.png"))


def inch_plan(path: Path, units: int = 4) -> None:
    """A 900 x 600 room (inches: 22.86 x 15.24 m) whose header says ``units`` (4: mm)."""
    doc = ezdxf.new()
    doc.header["$INSUNITS"] = units
    msp = doc.modelspace()
    c = [(0, 0), (900, 0), (900, 600), (0, 600)]
    for i in range(4):
        msp.add_line(c[i], c[(i + 1) % 4], dxfattribs={"layer": "WALLS"})
    msp.add_line((300, 0), (300, 400), dxfattribs={"layer": "WALLS"})
    doc.saveas(path)


@contextmanager
def corridor_dashboard(ws: Path, prepare=None):
    """The dashboard the trial tests share: the corridor trial's first 300 scans, paused, on the
    workspace ``ws``; ``prepare(dash)`` runs before it starts."""
    d = Dashboard(DashboardConfig(port=0, trial="corridor", max_scans=300, paused=True, workspace=str(ws)))
    if prepare is not None:
        prepare(d)
    d.start()
    try:
        yield d
    finally:
        d.stop()


@contextmanager
def dashboard_page(dash, browser, *, script: bool = False):
    """A 900 px high page on ``dash``, once its status line shows (and, with ``script``, once the
    dashboard's page script is in); no page errors by the end."""
    p, errors = open_dashboard(browser, f"http://127.0.0.1:{dash.server.get_port()}/", height=900)
    _status(p)
    if script:
        _wait("the dashboard's script", lambda: p.evaluate("!!(window.__vecloc && window.__vecloc.applied)"), 15, p)
    yield p
    assert errors == [], errors
    p.close()


def _record_notes(d) -> None:
    d.notes = []
    notify = d.notify

    def record(title, body, level="info"):
        d.notes.append((title, body, level))
        notify(title, body, level)

    d.notify = record


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    inch_plan(ws / "inch.dxf")
    with corridor_dashboard(ws, _record_notes) as d:
        yield d


@pytest.fixture(scope="module")
def page(dash, browser):
    with dashboard_page(dash, browser) as p:
        yield p


def _wait(what: str, cond, timeout_s: float = 20.0, page=None):
    deadline = time.monotonic() + timeout_s
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        if page is not None:
            page.wait_for_timeout(100)
        else:
            time.sleep(0.1)


def _status(page) -> tuple[int, int, int]:
    m = _wait("the status line", lambda: STATUS.search(page.inner_text("body")), 40, page)
    return tuple(int(v) for v in m.groups())


def _box(page, label: str):
    """The input of the viser control labelled ``label``."""
    return (
        page.get_by_text(label, exact=True)
        .first.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")
        .locator("input:not([type=hidden])")
        .first
    )


def _choose(page, label: str, option: str) -> None:
    _box(page, label).click()
    page.get_by_role("option", name=option, exact=True).click()


def _client(dash):
    return _wait("a browser", lambda: list(dash.server.get_clients().values()))[-1]


def _span_m(cam) -> float:
    """The width of the view at the look-at point [m]."""
    dist = float(np.linalg.norm(np.asarray(cam.position) - np.asarray(cam.look_at)))
    return 2.0 * dist * math.tan(0.5 * cam.fov) * cam.aspect


def test_first_view_scan_box_follow_while_paused_and_keys(dash, page, browser):
    """Bugs 5, 6 and 9 (the Scan box): the first view is 16 m across, north up, looking straight
    down; scan points are a few pixels; the Scan box counts as the status line does; arrows step
    and the camera follows the paused robot; a new tab opens over the robot."""
    client = _client(dash)
    cam = _wait("the first camera", lambda: client.camera if client.camera.image_height > 0 else None)
    _wait("the view to settle", lambda: abs(_span_m(client.camera) - 16.0) < 2.0, 10, page)
    d = np.asarray(cam.look_at) - np.asarray(cam.position)
    assert d[2] < 0 and math.hypot(d[0], d[1]) < 0.05 * abs(d[2])  # straight down
    assert abs(_span_m(client.camera) - 16.0) < 2.0
    px = pixel_size_m(client.camera)
    _wait("pixel-sized points", lambda: abs(dash.view._handles["/scan/points"].point_size / px - POINT_PX) < 1.5)
    shot(page, "default-view")

    index, n, _ = _status(page)
    assert _box(page, "Scan").input_value() == str(index) and n == 300
    page.evaluate("document.activeElement && document.activeElement.blur()")  # keys to the page, not a box
    _wait("the dashboard's script", lambda: page.evaluate("!!(window.__vecloc && window.__vecloc.applied)"), 10, page)
    for k in range(1, 4):
        page.keyboard.press("ArrowRight")
        _wait(f"step {k}", lambda k=k: dash.state.index == index - 1 + k, 5, page)
    _wait("three steps on the status line", lambda: _status(page)[0] == index + 3, 10, page)
    assert dash.state.index == index + 2 and not dash.state.playing
    _wait("the Scan box", lambda: _box(page, "Scan").input_value() == str(index + 3), 10, page)
    pose = dash.state.frame.result.pose
    _wait("the camera over the robot", lambda: np.hypot(*(client.camera.look_at[:2] - pose[:2])) < 0.05, 10, page)

    page.keyboard.press("Space")  # plays
    _wait("playing", lambda: dash.state.playing, 10, page)
    page.keyboard.press("Space")
    _wait("paused", lambda: not dash.state.playing, 10, page)
    dash.show(dash.state.seek(200))
    pose = dash.state.frame.result.pose
    n_before = len(dash.server.get_clients())
    page2, errors2 = open_dashboard(browser, f"http://127.0.0.1:{dash.server.get_port()}/")
    try:
        c2 = _wait("the new tab", lambda: len(dash.server.get_clients()) > n_before and _client(dash))
        _status(page2)
        _wait(
            "the new tab over the robot",
            lambda: c2.camera.image_height > 0 and np.hypot(*(c2.camera.look_at[:2] - pose[:2])) < 0.1,
            15,
            page2,
        )
        assert errors2 == []
    finally:
        page2.close()


def test_a_refused_value_leaves_the_box(dash, page):
    """Bug 1: 3 in max_gap_m (range 0.01-2.0) is refused and the box shows the value in force again."""
    page.get_by_role("tab", name="Tuning").click()
    before = dash.state.params.segmentation.max_gap_m
    box = _box(page, "max_gap_m [m]")
    n = len(dash.notes)
    box.fill("3")
    box.press("Enter")
    _wait("the refusal", lambda: any("max_gap_m" in t for t, _, lv in dash.notes[n:] if lv == "error"), 10, page)
    assert dash.state.params.segmentation.max_gap_m == before
    _wait("the box back to the value in force", lambda: float(box.input_value() or "nan") == before, 10, page)
    assert dash.panels["tuning"]._param_inputs[("segmentation", "max_gap_m")].value == before


def test_a_typed_map_path_and_its_units(dash, page):
    """Bugs 4 and 8: Run > Map loads a typed path with the built-in list left alone, warns about an
    inch plan read as mm (0.9 x 0.6 m) and reads it right with Units in."""
    page.get_by_role("tab", name="Run").click()
    n = len(dash.notes)
    box = _box(page, "Map file")
    box.fill("inch.dxf")
    box.press("Tab")
    _wait("the path on the server", lambda: dash.panels["sources"].gui_map_path.value == "inch.dxf", 10, page)
    page.get_by_role("button", name="Load map", exact=True).click()
    _wait("the inch plan", lambda: "inch.dxf" in str(dash.state.map.meta.get("source", "")), 15, page)
    x0, y0, x1, y1 = dash.state.map.bbox_m
    assert (x1 - x0, y1 - y0) == pytest.approx((0.9, 0.6))
    _wait("the units warning", lambda: any("units" in b and lv == "warning" for _, b, lv in dash.notes[n:]))
    page.get_by_text("are its units right?").first.wait_for(timeout=10_000)
    _choose(page, "Units", "in")
    _wait("units on the server", lambda: dash.panels["sources"].gui_map_units.value == "in", 10, page)
    page.get_by_role("button", name="Load map", exact=True).click()
    _wait("the plan in inches", lambda: dash.state.map.bbox_m[2] - dash.state.map.bbox_m[0] > 20, 15, page)
    x0, y0, x1, y1 = dash.state.map.bbox_m
    assert (x1 - x0, y1 - y0) == pytest.approx((22.86, 15.24))
    page.get_by_text("22.86 x 15.24 m").first.wait_for(timeout=10_000)


def test_editor_read_path_apply_and_a_new_trial(dash, page):
    """Bugs 2 and 3: after Read path > Apply the box says it was applied; after Run trial of
    another world the editor's summary (and its Save) is that world's map."""
    page.get_by_role("tab", name="Map editor").click()
    page.get_by_text("Open map", exact=True).first.click()
    box = _box(page, "Path")
    box.fill("inch.dxf")
    box.press("Tab")
    ed = dash.map_editor
    _wait("the path on the server", lambda: ed.gui_path.value == "inch.dxf", 10, page)
    page.get_by_role("button", name="Read path", exact=True).click()
    _wait("the preview", lambda: ed.preview is not None, 15, page)
    page.get_by_role("button", name="Apply", exact=True).click()
    _wait("applied", lambda: "applied" in ed.gui_import_info.content, 10, page)
    text = page.get_by_text("applied:").first.inner_text(timeout=10_000)
    assert "not read" not in ed.gui_import_info.content and "5 vectors" in text

    page.get_by_role("tab", name="Run").click()
    _choose(page, "World", "cluttered")
    _wait("cluttered chosen", lambda: dash.panels["sources"].gui_trial.value == "cluttered", 10, page)
    page.get_by_role("button", name="Run trial", exact=True).click()
    _wait("the cluttered trial", lambda: dash.state.replay is not None and "cluttered" in dash.state.replay.name, 60)
    n_map = len(dash.state.map)
    assert n_map != 5
    page.get_by_role("tab", name="Map editor").click()
    _wait("the editor's summary", lambda: f"{n_map} vectors" in ed.gui_status.content, 10, page)
    page.get_by_text(f"{n_map} vectors", exact=False).filter(visible=True).first.wait_for(timeout=10_000)
    assert len(ed.editor.map) == n_map


def test_plots_one_unit_per_axis_and_waits_clipped(dash, page):
    """Bug 7: position and heading errors on their own axes; the time per step axis is not
    scaled by waits."""
    page.get_by_role("tab", name="Plots").click()
    dash.state.wait_rerun(60)
    plots = dash.panels["plots"].plots
    _wait("the plots", lambda: plots.updates > 0 and "clipped" in plots.handles["timings"].title, 20, page)
    page.get_by_text("heading [deg] right axis", exact=False).first.wait_for(timeout=10_000)
    err = plots.handles["error"]
    assert {s.get("scale") for s in err.series[1:3]} == {"m", "deg"}
    assert [a.get("scale") for a in err.axes[1:]] == ["m", "deg"]
    tim = plots.handles["timings"]
    top = tim.scales["y"]["range"][1]
    total = np.asarray(tim.data[4])
    assert top < np.nanmax(total) or np.nanmax(total) <= top  # clipped only when there are spikes
    assert top <= 3.0 * np.nanpercentile(total, 95) + 1e-9


def test_cold_start_says_what_it_is_doing(browser, monkeypatch, tmp_path):
    """Bug 10: while the first source opens (kernels compile), the page says so, and the bar is
    not a full one that looks done; then the scan shows."""
    import threading

    from app import sources

    real = sources.builtin_trial
    seen = threading.Event()

    def slow(*args, **kwargs):
        seen.wait(30.0)  # as long as a cold numba cache takes: until the test saw the page say so
        return real(*args, **kwargs)

    monkeypatch.setattr(sources, "builtin_trial", slow)
    d = Dashboard(DashboardConfig(port=0, trial="clean", max_scans=50, paused=True, workspace=str(tmp_path)))
    try:
        t0 = time.monotonic()
        d.start(wait=False)
        assert time.monotonic() - t0 < 1.0  # the page is up at once
        page, errors = open_dashboard(browser, f"http://127.0.0.1:{d.server.get_port()}/")
        page.get_by_text("compiling the numeric kernels", exact=False).first.wait_for(timeout=10_000)
        assert d.state.frame is None and d.panels["status"].gui_progress.animated
        shot(page, "loading")
        seen.set()
        _status(page)
        assert "compiling" not in page.inner_text("body")
        assert errors == []
        page.close()
    finally:
        d.stop()


def test_a_browser_that_comes_before_the_dashboard_is_built(tmp_path, browser):
    """`vecloc serve` opens its server first (the page loads while the kernels load): a browser
    connected before the panels exist gets them, the first frame over the robot and the page's
    keys, exactly once; the server's port is guarded by its access policy from the start."""
    import urllib.request

    from app.server_open import open_server

    cfg = DashboardConfig(port=0, trial="clean", max_scans=50, paused=True, workspace=str(tmp_path))
    opened = open_server(cfg)
    url = f"http://127.0.0.1:{opened.server.get_port()}/"
    foreign = urllib.request.Request(url, headers={"Origin": "http://evil.example"})
    with pytest.raises(urllib.error.HTTPError) as refused:
        urllib.request.urlopen(foreign, timeout=5)
    assert refused.value.code == 403
    page, errors = open_dashboard(browser, url)
    _wait("the early browser", lambda: len(opened.server.get_clients()) == 1, 20, page)
    d = Dashboard(cfg, opened)
    try:
        d.start(wait=False)
        client = _client(d)
        assert d._connected == {client.client_id}
        index, n, _ = _status(page)
        assert n == 50 and "Transport" in page.inner_text("body")
        pose = _wait("the first frame", lambda: d.state.frame).result.pose
        _wait("the camera over the robot", lambda: np.hypot(*(client.camera.look_at[:2] - pose[:2])) < 0.05, 15, page)
        _wait(
            "the dashboard's script", lambda: page.evaluate("!!(window.__vecloc && window.__vecloc.applied)"), 15, page
        )
        page.evaluate("document.activeElement && document.activeElement.blur()")
        page.keyboard.press("ArrowRight")
        _wait("a step by key", lambda: d.state.index == index, 10, page)
        d._on_connect(client)  # a second call (the connect callback racing the loop) changes nothing
        assert d._connected == {client.client_id}
        assert errors == []
        page.close()
    finally:
        d.stop()
