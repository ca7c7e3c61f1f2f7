"""The 2D tool's view in headless Chromium (issue 15, "A 2D tool"): the metric grid and the scale
bar agree with the camera the server sees, the wheel zooms to the cursor (the map point under it
stays under it), a drag pans without turning the north-up view, and the 3D orbit comes only when
asked. One dashboard for the module: the corridor trial, paused."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from test_browser_trial_bugs import _client, _wait, corridor_dashboard, dashboard_page

from app.measure import CHROMIUM
from app.panel_run import screen_to_plane_xy

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
    pytest.mark.timeout(180),
]


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    with corridor_dashboard(tmp_path_factory.mktemp("ws")) as d:
        d.follow = False  # the camera stays where the mouse puts it
        yield d


@pytest.fixture(scope="module")
def page(dash, browser):
    with dashboard_page(dash, browser, script=True) as p:
        p.get_by_role("tab", name="Run").click()
        follow = p.get_by_text("Follow robot", exact=True).first
        follow.click()  # off in the GUI too
        _wait("follow off", lambda: not dash.panels["run"].gui_follow.value, 10, p)
        # the tests start from the north-up view the dashboard places once the browser has its scene
        _wait("the top-down view", lambda: _straight_down(_client(dash).camera), 20, p)
        yield p


def _canvas(page) -> dict:
    return page.locator("canvas").first.bounding_box()


def _settled(page, client, what: str) -> None:
    """Wait until the camera the browser reports stops moving (camera-controls eases its moves)."""
    last = {"p": None, "n": 0}

    def still() -> bool:
        p = np.concatenate([client.camera.position, client.camera.look_at])
        same = last["p"] is not None and np.abs(p - last["p"]).max() < 1e-4
        last["p"], last["n"] = p, (last["n"] + 1 if same else 0)
        return last["n"] >= 3

    _wait(what, still, 15, page)


def _under(client, page, x_px: float, y_px: float) -> np.ndarray:
    """The map point under page pixel (x_px, y_px), from the camera the browser reported."""
    r = _canvas(page)
    return screen_to_plane_xy(client.camera, (x_px - r["x"]) / r["width"], (y_px - r["y"]) / r["height"])


def _straight_down(cam) -> bool:
    d = np.asarray(cam.look_at) - np.asarray(cam.position)
    return d[2] < 0 and math.hypot(d[0], d[1]) < 0.05 * abs(d[2])  # (the view is set a hair south: north up)


def test_the_grid_and_the_scale_bar_match_the_camera(dash, page):
    client = _client(dash)
    _settled(page, client, "the first view")
    # the metric grid: 1 m cells in 10 m sections, over the whole map
    grid = dash.view._grid
    assert dash.view.visible["grid"] and grid is not None and grid.visible
    assert (grid.cell_size, grid.section_size) == (1.0, 10.0)
    x0, y0, x1, y1 = dash.view.map_bbox
    gx, gy = grid.position[:2]
    assert gx - grid.width / 2 <= x0 and x1 <= gx + grid.width / 2
    assert gy - grid.height / 2 <= y0 and y1 <= gy + grid.height / 2
    bar = page.locator("[data-vecloc=scalebar]")
    _wait("the scale bar", lambda: bar.count() == 1 and bar.first.is_visible(), 10, page)
    scale = page.evaluate("window.__vecloc.scale")
    # metres per pixel from the server's camera: the view's height over the canvas' height
    cam = client.camera
    dist = float(np.linalg.norm(np.asarray(cam.position) - np.asarray(cam.look_at)))
    m_per_px = 2.0 * dist * math.tan(0.5 * cam.fov) / _canvas(page)["height"]
    assert scale["m_per_px"] == pytest.approx(m_per_px, rel=0.05)
    # a 1-2-5 length drawn its length in pixels long, labelled in m (or cm)
    m = scale["bar_m"]
    mant = m / 10 ** math.floor(math.log10(m) + 1e-9)
    assert min(abs(mant - k) for k in (1, 2, 5, 10)) < 1e-6
    assert scale["bar_px"] == pytest.approx(m / scale["m_per_px"], rel=1e-6) and 40 <= scale["bar_px"] <= 300
    label = bar.first.inner_text().strip()
    assert label == (f"{m:g} m" if m >= 1 else f"{round(m * 100)} cm")
    width = page.locator("[data-vecloc=scalebar] .vl-bar").first.bounding_box()["width"]
    assert width == pytest.approx(scale["bar_px"], abs=5)  # the bar with its borders


def test_the_wheel_zooms_to_the_cursor(dash, page):
    client = _client(dash)
    _settled(page, client, "the view")
    r = _canvas(page)
    x, y = r["x"] + 0.8 * r["width"], r["y"] + 0.3 * r["height"]
    before = _under(client, page, x, y)
    look0 = np.asarray(client.camera.look_at[:2], float).copy()
    dist0 = float(np.linalg.norm(np.asarray(client.camera.position) - np.asarray(client.camera.look_at)))
    page.mouse.move(x, y)
    for _ in range(3):
        page.mouse.wheel(0, -200)  # zoom in
        page.wait_for_timeout(100)
    _wait("the zoom", lambda: np.linalg.norm(client.camera.position - client.camera.look_at) < 0.9 * dist0, 10, page)
    _settled(page, client, "the zoom to settle")
    dist1 = float(np.linalg.norm(np.asarray(client.camera.position) - np.asarray(client.camera.look_at)))
    after = _under(client, page, x, y)
    span = 2.0 * dist1 * math.tan(0.5 * client.camera.fov)
    # the point under the cursor stayed there (within 3 % of the new view), the centre moved toward it
    assert np.hypot(*(after - before)) < 0.03 * span
    look1 = np.asarray(client.camera.look_at[:2], float)
    assert np.dot(look1 - look0, before - look0) > 0 and np.hypot(*(look1 - look0)) > 0.05 * np.hypot(*(before - look0))
    assert _straight_down(client.camera)


def test_a_drag_pans_the_north_up_view_without_turning_it(dash, page):
    client = _client(dash)
    _settled(page, client, "the view")
    r = _canvas(page)
    x0, y0 = r["x"] + 0.5 * r["width"], r["y"] + 0.5 * r["height"]
    grabbed = _under(client, page, x0, y0)
    page.mouse.move(x0, y0)
    page.mouse.down()
    for k in range(1, 11):
        page.mouse.move(x0 - 12 * k, y0 + 6 * k)
    page.mouse.up()
    _settled(page, client, "the pan")
    assert _straight_down(client.camera)
    # what was grabbed is under the mouse where it was let go, within 10 px (a pan, not a turn or a zoom)
    right = _under(client, page, x0 + 100, y0) - _under(client, page, x0, y0)
    m_per_px = np.hypot(*right) / 100.0
    assert np.hypot(*(_under(client, page, x0 - 120, y0 + 60) - grabbed)) < 10 * m_per_px
    # north up: right on the screen is +x on the map, up on the screen is +y
    up = _under(client, page, x0, y0 - 100) - _under(client, page, x0, y0)
    assert right[0] > 0 and abs(right[1]) < 0.02 * right[0]
    assert up[1] > 0 and abs(up[0]) < 0.02 * up[1]


def test_the_3d_orbit_only_when_asked(dash, page):
    client = _client(dash)
    assert page.evaluate("window.__vecloc.view") == "2d" and not dash.state.view_3d
    page.get_by_text("3D orbit view", exact=True).first.click()
    _wait("the orbit view", lambda: page.evaluate("window.__vecloc.view") == "3d" and dash.state.view_3d, 10, page)
    page.get_by_text("3D orbit view", exact=True).first.click()
    _wait("the top-down view again", lambda: page.evaluate("window.__vecloc.view") == "2d", 10, page)
    assert not dash.state.view_3d
    _settled(page, client, "the view back")
    assert _straight_down(client.camera)
