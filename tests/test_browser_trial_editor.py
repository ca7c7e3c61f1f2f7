"""The map editor as a trial user drives it (issue 15), in headless Chromium: its keys (Delete,
Ctrl+Z, Ctrl+Shift+Z) on a wall clicked on the map, and the map-check suggestions of
``vecloc map check ... --out-dxf FILE`` (layers CHECK_MISSING and CHECK_UNMAPPED, LINEs in metres)
loaded, drawn in their own colours and accepted or rejected one by one.

One dashboard for the module: the corridor trial (300 scans), paused, in a workspace holding a
map-check DXF made with ezdxf."""

from __future__ import annotations

import math
from pathlib import Path

import ezdxf
import numpy as np
import pytest
from test_browser_trial_bugs import _box, _client, _wait, corridor_dashboard, dashboard_page

from app.mapedit_suggest import SUGGEST_COLORS
from app.measure import CHROMIUM

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium is not installed"),
    pytest.mark.timeout(120),
]

#: a wall the corridor map lacks (across the corridor at x = 30 m) and one to reject
UNMAPPED = [(30.0, -1.2, 30.0, 1.2), (40.0, -1.0, 41.0, -1.0)]


@pytest.fixture(scope="module")
def dash(tmp_path_factory):
    ws = tmp_path_factory.mktemp("ws")
    with corridor_dashboard(ws) as d:
        d.ws = ws
        yield d


@pytest.fixture(scope="module")
def page(dash, browser):
    with dashboard_page(dash, browser, script=True) as p:
        yield p


def _blur(page) -> None:
    page.evaluate("document.activeElement && document.activeElement.blur()")


def _enabled(page, name: str) -> None:
    """Wait until the page shows the button ``name`` enabled (the key presses it only then)."""
    b = page.get_by_role("button", name=name, exact=True).filter(visible=True).first
    _wait(f"{name} enabled", lambda: b.is_enabled(), 10, page)


def _canvas_xy(page, cam, xy) -> tuple[float, float]:
    """Where the map point ``xy`` [m] is on the page (viser's camera: OpenCV axes)."""
    w, x, y, z = (float(c) for c in cam.wxyz)
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    c = rot.T @ (np.array([xy[0], xy[1], 0.0]) - np.asarray(cam.position, float))
    f = 0.5 / math.tan(0.5 * float(cam.fov))
    u, v = 0.5 + f * c[0] / c[2] / float(cam.aspect), 0.5 + f * c[1] / c[2]
    r = page.locator("canvas").first.bounding_box()
    return r["x"] + u * r["width"], r["y"] + v * r["height"]


def test_editor_delete_undo_redo_keys(dash, page):
    """Map editor: a click on a wall selects it, Delete removes it from the map the localizer
    uses, Ctrl+Z brings it back, Ctrl+Shift+Z removes it again; the summary counts follow."""
    ed = dash.map_editor
    page.get_by_role("tab", name="Map editor").click()
    n = len(dash.state.map)
    client = _client(dash)
    frame = dash.state.frame
    vm = dash.state.map
    mid = 0.5 * (vm.segments[:, :2] + vm.segments[:, 2:])
    k = int(np.argmin(np.hypot(*(mid - frame.result.pose[:2]).T)))  # the wall nearest the robot: on screen
    page.mouse.click(*_canvas_xy(page, client.camera, mid[k]))
    _wait("a selection", lambda: ed.editor.selection is not None, 10, page)
    seg = dash.state.map.segments[ed.editor.selection].copy()
    page.get_by_text("selected", exact=False).first.wait_for(timeout=10_000)
    _blur(page)
    _enabled(page, "Delete")
    page.keyboard.press("Delete")
    _wait("the vector deleted", lambda: len(dash.state.map) == n - 1, 10, page)
    assert not np.any(np.all(np.isclose(dash.state.map.segments, seg), axis=1))
    _wait("the summary", lambda: f"{n - 1} vectors" in ed.gui_status.content, 10, page)
    page.get_by_text(f"{n - 1} vectors", exact=False).filter(visible=True).first.wait_for(timeout=10_000)
    _enabled(page, "Undo")
    page.keyboard.press("Control+z")
    _wait("undone", lambda: len(dash.state.map) == n, 10, page)
    assert np.any(np.all(np.isclose(dash.state.map.segments, seg), axis=1))
    page.get_by_text(f"{n} vectors", exact=False).filter(visible=True).first.wait_for(timeout=10_000)
    _enabled(page, "Redo")
    page.keyboard.press("Control+Shift+z")
    _wait("redone", lambda: len(dash.state.map) == n - 1, 10, page)
    _enabled(page, "Undo")
    page.keyboard.press("Control+z")
    _wait("undone again", lambda: len(dash.state.map) == n, 10, page)


def _has(vm, seg, tol=1e-6) -> bool:
    s = np.asarray(seg, float)
    fwd = np.all(np.abs(vm.segments - s) < tol, axis=1)
    rev = np.all(np.abs(vm.segments - np.r_[s[2:], s[:2]]) < tol, axis=1)
    return bool(np.any(fwd | rev))


def test_map_check_suggestions_accepted_and_rejected(dash, page):
    """The map check's DXF: one missing map vector, two unmapped walls. Loaded from the workspace,
    the three are listed and drawn in their colours; Accept on the missing one deletes it from the
    localizer's map, Accept on the first wall adds it, Reject leaves the map alone; Ctrl+Z undoes
    the added wall."""
    vm0 = dash.state.map
    miss = tuple(float(v) for v in vm0.segments[7])
    doc = ezdxf.new("R2010")
    doc.units = 6  # metres, as vecloc map check writes it
    msp = doc.modelspace()
    msp.add_line(miss[:2], miss[2:], dxfattribs={"layer": "CHECK_MISSING"})
    for seg in UNMAPPED:
        msp.add_line(seg[:2], seg[2:], dxfattribs={"layer": "CHECK_UNMAPPED"})
    msp.add_line((0, 0), (1, 1), dxfattribs={"layer": "WALLS"})  # not a suggestion
    doc.saveas(dash.ws / "check.dxf")

    page.get_by_role("tab", name="Map editor").click()
    page.get_by_text("Map check suggestions", exact=True).first.click()
    box = _box(page, "Suggestions file")
    box.fill("check.dxf")
    box.press("Tab")
    sp = dash.panels["editor"].suggestions
    _wait("the path on the server", lambda: sp.gui_path.value == "check.dxf", 10, page)
    page.get_by_role("button", name="Load suggestions", exact=True).click()
    page.get_by_text("3 pending", exact=False).first.wait_for(timeout=10_000)
    text = page.get_by_text("3 pending", exact=False).first.inner_text()
    assert "3 suggestions" in text and "1 missing" in text and "2 unmapped" in text
    nodes = dash.map_editor._nodes
    chosen = nodes["/edit/suggest/chosen"]  # the first (the missing vector), thick, in its colour
    assert np.allclose(np.asarray(chosen.points)[0, :, :2], np.reshape(miss, (2, 2)), atol=1e-5)
    assert tuple(np.asarray(chosen.colors).reshape(-1, 3)[0]) == SUGGEST_COLORS["missing"]
    others = nodes["/edit/suggest/unmapped"]
    assert len(others.points) == 2 and tuple(np.asarray(others.colors).reshape(-1, 3)[0]) == SUGGEST_COLORS["unmapped"]
    assert "/edit/suggest/missing" not in nodes  # the only missing one is the chosen one

    n = len(vm0)
    page.get_by_role("button", name="Accept", exact=True).click()
    _wait("the missing vector deleted", lambda: len(dash.state.map) == n - 1, 10, page)
    assert not _has(dash.state.map, miss)
    page.get_by_text("1 accepted", exact=False).first.wait_for(timeout=10_000)
    _wait("the next one chosen", lambda: sp.gui_choice.value.startswith("#2 unmapped"), 10, page)
    page.get_by_role("button", name="Accept", exact=True).click()
    _wait("the wall added", lambda: len(dash.state.map) == n, 10, page)
    assert _has(dash.state.map, UNMAPPED[0])
    k = int(np.flatnonzero(np.all(np.abs(dash.state.map.segments - UNMAPPED[0]) < 1e-6, axis=1))[0])
    assert dash.state.map.layer_names[dash.state.map.layer_ids[k]] == vm0.layer_names[0]
    page.get_by_role("button", name="Reject", exact=True).click()
    page.get_by_text("0 pending", exact=False).first.wait_for(timeout=10_000)
    text = page.get_by_text("0 pending", exact=False).first.inner_text()
    assert "2 accepted" in text and "1 rejected" in text
    assert len(dash.state.map) == n and not _has(dash.state.map, UNMAPPED[1])
    assert "/edit/suggest/unmapped" not in nodes and "/edit/suggest/chosen" not in nodes
    assert page.get_by_role("button", name="Accept", exact=True).is_disabled()

    _blur(page)
    page.keyboard.press("Control+z")  # the added wall is an ordinary edit
    _wait("the wall undone", lambda: not _has(dash.state.map, UNMAPPED[0]), 10, page)
    assert len(dash.state.map) == n - 1


def test_a_file_without_check_layers_is_refused(dash, page):
    """A DXF with no CHECK_ layer is refused with a notification that says what was expected."""
    doc = ezdxf.new("R2010")
    doc.modelspace().add_line((0, 0), (1, 0), dxfattribs={"layer": "WALLS"})
    doc.saveas(dash.ws / "plain.dxf")
    page.get_by_role("tab", name="Map editor").click()
    sp = dash.panels["editor"].suggestions
    before = sp.items
    if not page.get_by_text("Suggestions file", exact=True).first.is_visible():
        page.get_by_text("Map check suggestions", exact=True).first.click()
    box = _box(page, "Suggestions file")
    box.fill("plain.dxf")
    box.press("Tab")
    _wait("the path on the server", lambda: sp.gui_path.value == "plain.dxf", 10, page)
    page.get_by_role("button", name="Load suggestions", exact=True).click()
    page.get_by_text("no LINE on layers CHECK_MISSING or CHECK_UNMAPPED", exact=False).first.wait_for(timeout=10_000)
    assert sp.items is before  # what was loaded before stays
