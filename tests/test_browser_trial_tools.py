"""The trial user's tools (issue 15) in headless Chromium, asserted on what the page shows (the
health badge, the banner, the status line, the legend) and on the scene it was sent: health at a
glance and the lost banner after a 2D Pose Estimate typed in degrees, and the legend (the dragged
pose and Follow robot: test_browser_trial_pose.py; the editor's keys: test_browser_trial_editor.py).

One dashboard for the module: the corridor trial (300 scans), paused. Screenshots go to docs/img/
when VECLOC_SCREENSHOTS=1."""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
from test_browser_trial_bugs import IMG, _box, _status, _wait, corridor_dashboard, dashboard_page, shot

from app.measure import CHROMIUM
from app.scene_style import COLORS
from app.track import STATUS_COLORS

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
    pytest.mark.timeout(180),
]

POSE = re.compile(r"pose (-?\d+\.\d+) m, (-?\d+\.\d+) m, (-?\d+\.\d+) deg")


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    with corridor_dashboard(ws) as d:
        yield d


@pytest.fixture(scope="module")
def page(dash, browser):
    with dashboard_page(dash, browser, script=True) as p:
        yield p


def _badge(page) -> tuple[str, str, str]:
    """The health badge as the page shows it: (text, data-status, background colour)."""
    b = page.locator("[data-vecloc=badge]").first
    b.wait_for(timeout=10_000)
    return (
        b.inner_text().strip(),
        b.get_attribute("data-status"),
        b.evaluate("e => getComputedStyle(e).backgroundColor"),
    )


def _rgb(c) -> str:
    return f"rgb({c[0]}, {c[1]}, {c[2]})"


def _robot_xy(dash, color) -> np.ndarray:
    """The middle of the robot symbols drawn in ``color`` (the scene as sent)."""
    h = dash.view._handles["/robot"]
    cols = np.asarray(h.colors)[:, 0, :]
    pts = np.asarray(h.points)[np.all(cols == np.asarray(color, np.uint8), axis=1)]
    assert pts.size, f"no robot drawn in {color}"
    return pts[:, :, :2].reshape(-1, 2).mean(axis=0)


def _pose_line(page, x: float, deg: float):
    """The status line's pose once it shows x [m] (within 5 cm) and the heading [deg] (within 1 deg)."""
    m = POSE.search(page.inner_text("body"))
    return m if m and abs(float(m[1]) - x) < 0.05 and abs(float(m[3]) - deg) < 1.0 else None


def _shot(page, name: str, element=None) -> None:
    """A screenshot for docs/dashboard.md (VECLOC_SCREENSHOTS=1), the notifications closed first;
    of ``element`` alone when given."""
    if os.environ.get("VECLOC_SCREENSHOTS") != "1":
        return
    close = page.locator(".mantine-Notification-closeButton")
    for _ in range(close.count()):
        close.first.click()
    page.wait_for_timeout(500)
    if element is None:
        shot(page, name)
    else:
        IMG.mkdir(exist_ok=True)
        element.screenshot(path=str(IMG / f"{name}.png"))


def _blur(page) -> None:
    page.evaluate("document.activeElement && document.activeElement.blur()")


def _set_pose_typed(page, text: str) -> None:
    box = _box(page, "Pose (x m, y m, heading deg)")
    box.fill(text)
    box.press("Tab")
    page.get_by_role("button", name="Set pose", exact=True).click()


def test_health_badge_lost_banner_and_a_typed_pose_in_degrees(dash, page):
    """Health at a glance: the badge reads OK in the ok colour, no banner; a pose typed 5 m off
    in degrees moves the robot there and (with the lost threshold at its tightest) turns the badge
    red LOST with the banner; the true pose typed back brings OK and removes the banner."""
    page.get_by_role("tab", name="Run").click()
    dash.show(dash.state.seek(120))
    _wait("scan 121", lambda: _status(page)[0] == 121, 10, page)
    text, status, bg = _badge(page)
    assert (text, status, bg) == ("OK", "ok", _rgb(STATUS_COLORS["ok"]))
    assert page.locator("[data-vecloc=banner]").count() == 0
    assert "health" in page.locator("[data-vecloc=health]").inner_text()
    truth = dash.state.replay.truth_xyt[120]

    # lost as soon as the pose is uncertain by more than 1 cm and nothing matches
    page.get_by_role("tab", name="Tuning").click()
    page.get_by_text("tracking", exact=True).first.click()  # its folder opens
    box = _box(page, "lost_sigma_xy_m [m]")
    box.fill("0.01")
    box.press("Enter")
    _wait("the threshold", lambda: dash.state.params.tracking.lost_sigma_xy_m == 0.01, 10, page)
    page.get_by_role("tab", name="Run").click()
    x, y = truth[0] + 4.0, truth[1] + 2.5
    _set_pose_typed(page, f"{x:.2f}, {y:.2f}, 60")
    _wait("the typed pose", lambda: abs(dash.state.frame.result.pose[0] - x) < 0.05, 10, page)
    pose = dash.state.frame.result.pose
    assert np.hypot(pose[0] - x, pose[1] - y) < 0.05 and math.degrees(pose[2]) == pytest.approx(60.0, abs=1.0)
    m = _wait("the pose on the status line", lambda: _pose_line(page, x, 60.0), 10, page)
    assert float(m[1]) == pytest.approx(x, abs=0.05) and float(m[3]) == pytest.approx(60.0, abs=1.0)
    _wait("the LOST badge", lambda: _badge(page)[1] == "lost", 10, page)
    assert _badge(page) == ("LOST", "lost", _rgb(STATUS_COLORS["lost"]))
    banner = page.locator("[data-vecloc=banner]").first
    banner.wait_for(timeout=10_000)
    assert "LOST" in banner.inner_text()
    assert banner.evaluate("e => getComputedStyle(e).backgroundColor") == "rgb(200, 20, 20)"
    assert np.hypot(*(_robot_xy(dash, STATUS_COLORS["lost"]) - [x, y])) < 0.3  # drawn red where typed
    _shot(page, "lost-robot")

    _set_pose_typed(page, f"{truth[0]:.3f}, {truth[1]:.3f}, {math.degrees(truth[2]):.2f}")
    _wait("the OK badge", lambda: _badge(page)[1] == "ok", 10, page)
    assert _badge(page) == ("OK", "ok", _rgb(STATUS_COLORS["ok"]))
    _wait("no banner", lambda: page.locator("[data-vecloc=banner]").count() == 0, 10, page)
    assert np.hypot(*(dash.state.frame.result.pose[:2] - truth[:2])) < 0.05
    assert np.hypot(*(_robot_xy(dash, COLORS["robot"]) - truth[:2])) < 0.3
    dash.apply_params(lambda: dash.state.reset_params())


def test_the_legend_names_every_colour_and_the_dxf_layers(dash, page):
    """Layers > Legend: a row per DXF layer of the map, per overlay colour, per status of the
    estimate and per map-check kind, each with its colour swatch."""
    from app.panel_layers import legend_html

    page.get_by_role("tab", name="Layers").click()
    legend = page.locator("[data-vecloc=legend]").first
    if not legend.is_visible():
        page.get_by_text("Legend", exact=True).first.click()
    legend.wait_for(timeout=10_000)
    rows = legend.locator("[data-legend]")
    want = re.findall(r'data-legend="([^"]+)"', legend_html(dash.state.map.layer_names))
    assert rows.count() == len(want)
    labels = [rows.nth(i).get_attribute("data-legend") for i in range(rows.count())]
    assert labels == want
    for name in dash.state.map.layer_names:
        assert f"map layer {name}" in labels
    swatches = {
        rows.nth(i).locator("span").first.evaluate("e => getComputedStyle(e).backgroundColor")
        for i in range(rows.count())
    }
    assert _rgb(STATUS_COLORS["lost"]) in swatches and _rgb(COLORS["points"]) in swatches
    assert any("CHECK_MISSING" in v for v in labels) and any("CHECK_UNMAPPED" in v for v in labels)
    legend.scroll_into_view_if_needed()
    _shot(page, "legend", legend)
