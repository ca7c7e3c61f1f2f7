"""End to end in headless Chromium: upload a DXF into the map editor, click a wall, flip it, save.

The host app is a minimal one of the test's own (a map layer under ``/map`` and the panel's
callables), so this test depends only on :mod:`app.mapedit_gui`. The wall's pixel is computed
from the camera the browser reports (viser's OpenCV convention: ``P_world = R p_camera + t``,
+z forward, +y down) and the selection is then checked on the server.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from app.measure import CHROMIUM as _CHROMIUM
from app.measure import CHROMIUM_ARGS as ARGS
from vecloc.dxf import read_dxf, write_dxf
from vecloc.vmap import VectorMap

CHROMIUM = Path(_CHROMIUM)

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is missing"),
    pytest.mark.timeout(120),
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(cond, timeout_s: float, what: str, step_s: float = 0.05):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = cond()
        if v:
            return v
        time.sleep(step_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


class Host:
    """The smallest host app: one map, drawn under /map, replaced by the panel's set_map."""

    def __init__(self, server, vm: VectorMap) -> None:
        self.server, self.vm = server, vm
        self.reasons: list[str] = []
        self.notes: list[tuple[str, str, str]] = []
        self.lock = threading.Lock()
        self._draw()

    def get_map(self) -> VectorMap:
        return self.vm

    def set_map(self, vm: VectorMap, reason: str) -> None:
        with self.lock:
            self.vm = vm
            self.reasons.append(reason)
        self._draw()

    def notify(self, title: str, body: str, level: str) -> None:
        self.notes.append((title, body, level))

    def _draw(self) -> None:
        seg = self.vm.segments
        pts = np.zeros((len(seg), 2, 3), np.float32)
        pts[:, 0, :2], pts[:, 1, :2] = seg[:, :2], seg[:, 2:]
        self.server.scene.add_line_segments("/map/vectors", pts, (30, 30, 30), thickness=2.0, thickness_units="screen")


def plan_map() -> VectorMap:
    """An 8 x 5 m room, a 1 x 1 m pillar and an inner wall; no two vectors collinear and touching."""
    seg = [
        [0, 0, 8, 0],
        [8, 0, 8, 5],
        [8, 5, 0, 5],
        [0, 5, 0, 0],
        [2, 2, 2, 3],
        [2, 3, 3, 3],
        [3, 3, 3, 2],
        [3, 2, 2, 2],
        [5.5, 0, 5.5, 3.5],  # the inner wall the test clicks, drawn upward
    ]
    return VectorMap.from_segments(np.asarray(seg, float), layer_ids=[0] * 4 + [1] * 4 + [0], layer_names=("W", "P"))


def project(cam, xyz) -> tuple[float, float]:
    """World point -> (u, v) in [0, 1] of the canvas, from the camera state the browser sent."""
    w, x, y, z = cam.wxyz
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    p = r.T @ (np.asarray(xyz, float) - np.asarray(cam.position, float))
    assert p[2] > 0, "the point is behind the camera"
    f = 0.5 / math.tan(0.5 * cam.fov)  # focal length in units of the canvas height
    return 0.5 + f * p[0] / p[2] / cam.aspect, 0.5 + f * p[1] / p[2]


def test_upload_click_flip_save(tmp_path):
    import viser
    from playwright.sync_api import sync_playwright

    from app.mapedit_gui import MapEditorPanel
    from app.security import Workspace

    t0 = time.monotonic()
    plan = tmp_path / "plan.dxf"
    write_dxf(plan_map(), plan)
    uploaded = read_dxf(plan)  # what the upload turns into with the default options
    wall = 8
    assert np.array_equal(uploaded.segments, plan_map().segments)

    port = _free_port()
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    page_errors: list[str] = []
    try:
        server.scene.set_up_direction("+z")
        start = VectorMap.from_segments([[20, 20, 21, 20]])  # a placeholder map far from the plan
        host = Host(server, start)
        panel = MapEditorPanel(
            server, get_map=host.get_map, set_map=host.set_map, notify=host.notify, workspace=Workspace.at(tmp_path)
        )
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.on("pageerror", lambda e: page_errors.append(str(e)))
                page.goto(f"http://127.0.0.1:{port}/", timeout=20_000)
                clients = _wait(lambda: list(server.get_clients().values()), 20, "the browser to connect")
                client = clients[0]
                page.locator("canvas").first.wait_for(state="visible", timeout=20_000)

                # -- upload the DXF (the upload button's file input), preview, apply
                page.get_by_text("Open map", exact=True).click(timeout=10_000)
                page.locator("input[type=file]").first.set_input_files(str(plan), timeout=10_000)
                _wait(lambda: panel.preview is not None, 20, "the preview")
                assert host.vm is start  # a preview does not replace the map
                page.get_by_role("button", name="Apply", exact=True).click(timeout=10_000)
                _wait(lambda: len(host.vm) == len(uploaded), 10, "the map to be applied")
                assert np.array_equal(host.vm.segments, uploaded.segments)

                # -- a top-down camera over the room, then click the inner wall at 1/3 of its length
                client.camera.position = (4.0, 2.5, 9.0)
                client.camera.look_at = (4.0, 2.5, 0.0)
                _wait(
                    lambda: abs(client.camera.position[2] - 9.0) < 1e-3 and abs(client.camera.look_at[0] - 4.0) < 1e-3,
                    10,
                    "the camera to move",
                )
                time.sleep(0.5)  # let the client report its settled camera
                target = np.array([5.5, 1.2, 0.0])
                u, v = project(client.camera, target)
                box = page.locator("canvas").first.bounding_box()
                page.mouse.click(box["x"] + u * box["width"], box["y"] + v * box["height"])
                _wait(lambda: panel.editor.selection is not None, 10, "a selection")
                assert panel.editor.selection == wall
                click_err_m = float(np.hypot(*(panel.last_click_xy - target[:2])))
                cam = client.camera
                pixel_m = 2 * np.linalg.norm(cam.position - target) * math.tan(0.5 * cam.fov) / cam.image_height
                assert click_err_m < 3 * pixel_m, (click_err_m, pixel_m)

                # -- flip it, save it
                page.get_by_role("button", name="Flip", exact=True).click(timeout=10_000)
                _wait(lambda: host.reasons and host.reasons[-1] == f"flip {wall}", 10, "the flip")
                out = tmp_path / "edited.dxf"
                # viser's labels are not tied to their inputs: take the input next to the label
                label = page.locator("label", has_text="Save as").first
                save_box = label.locator("xpath=ancestor::*[.//input][1]").locator("input").first
                save_box.fill(str(out), timeout=10_000)
                _wait(lambda: panel.gui_save_path.value == str(out), 10, "the save path to reach the server")
                page.get_by_role("button", name="Save map", exact=True).click(timeout=10_000)
                _wait(out.exists, 10, "the saved file")
                time.sleep(0.2)
            finally:
                browser.close()
    finally:
        server.stop()

    saved = read_dxf(out, clean=False)
    before = uploaded.segments
    after = saved.segments
    assert after.shape == before.shape
    assert after[wall].tolist() == before[wall][[2, 3, 0, 1]].tolist()  # exactly that vector reversed
    others = np.arange(len(before)) != wall
    assert np.array_equal(after[others], before[others])  # every other vector unchanged
    assert [saved.layer_names[i] for i in saved.layer_ids] == [uploaded.layer_names[i] for i in uploaded.layer_ids]
    assert not page_errors, page_errors
    assert not [n for n in host.notes if n[2] == "error"], host.notes
    print(
        f"browser map edit: {time.monotonic() - t0:.1f} s; the click landed {click_err_m * 1000:.1f} mm "
        f"({click_err_m / pixel_m:.2f} px of {pixel_m * 1000:.1f} mm) from the wall point"
    )
