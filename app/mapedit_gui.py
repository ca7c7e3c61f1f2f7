"""The dashboard's map editor panel: a viser GUI folder over :class:`app.mapedit.MapEditor`.

The host app (the dashboard, or a test) creates the viser server and its scene, then::

    MapEditorPanel(server, get_map=..., set_map=..., notify=..., get_scan_result=...)

- ``get_map() -> VectorMap``: the map the localizer uses now;
- ``set_map(vm, reason)``: apply ``vm`` to the running localizer at once and redraw the map layer
  and the current scan (called after every edit, undo and redo);
- ``notify(title, body, level)``: a notification (level ``"info"``, ``"warning"`` or ``"error"``);
- ``get_scan_result() -> StepResult | None``: the current scan's result, to show the effect of an
  edit on matching (optional);
- ``workspace``: where the *Path* and *Save as* boxes may point (:class:`app.security.Workspace`;
  default: the current folder, and the built-in maps for reading). Other files come in by upload
  and go out by download.

The panel owns scene clicks (:meth:`viser.SceneApi.on_click`): the click ray is intersected with
the z = 0 plane of the top-down map view [m]. A click selects the nearest vector unless a click
action is pending (split, draw, re-orient, import seed). Its scene nodes live under ``/edit``; the
host's map layer (``/map...``) is never touched. Callbacks only change the editor under one lock
and then redraw; errors of vecloc become notifications, the server keeps running.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import viser

from app import security
from app.mapedit import (
    EditError,
    EditParams,
    EditResult,
    ImportOptions,
    MapEditor,
    import_map,
    map_bytes,
    parse_layers,
    parse_points,
    same_vectors,
    snap_point,
    vector_info,
)
from vecloc.errors import VeclocError
from vecloc.vmap import VectorMap

__all__ = ["MapEditorPanel", "ray_to_plane_xy"]

log = logging.getLogger(__name__)

UNIT_CHOICES = ("from file", "mm", "cm", "m", "in", "ft")
_Z_M = 0.02  # overlays sit just above the map layer
_COLORS = {
    "selection": (255, 200, 0),
    "start": (40, 200, 60),
    "end": (230, 40, 40),
    "preview": (255, 120, 0),
    "warning": (230, 0, 120),
    "draw": (0, 170, 255),
    "seed": (170, 0, 255),
    "click": (90, 90, 90),
}
_MODE_TEXT = {
    "select": "click a vector to select it",
    "split": "click the point where the selected vector is split",
    "draw1": "click the first end point of the new vector (snaps to end points)",
    "draw2": "click the second end point of the new vector (snaps to end points)",
    "reorient": "click a point in free space: every vector bounding it turns to face it",
    "seed": "click a free-space seed point for the import",
}


def ray_to_plane_xy(origin, direction, z_m: float = 0.0) -> np.ndarray | None:
    """Where the ray ``origin + s * direction`` (s >= 0) meets the plane z = ``z_m``; None if it does not."""
    o = np.asarray(origin, np.float64).reshape(3)
    d = np.asarray(direction, np.float64).reshape(3)
    if not (np.isfinite(o).all() and np.isfinite(d).all()) or abs(d[2]) < 1e-9:
        return None
    s = (z_m - o[2]) / d[2]
    if s < 0:
        return None
    return o[:2] + s * d[:2]


def _segments3(seg: np.ndarray, z: float = _Z_M) -> np.ndarray:
    """(M, 4) x1, y1, x2, y2 -> (M, 2, 3) float32 for viser line segments."""
    out = np.zeros((seg.shape[0], 2, 3), np.float32)
    out[:, 0, :2] = seg[:, 0:2]
    out[:, 1, :2] = seg[:, 2:4]
    out[:, :, 2] = z
    return out


def _arrowheads(seg: np.ndarray, size_m: float) -> np.ndarray:
    """Two short strokes at each vector's end (the direction q1 -> q2), (2M, 4)."""
    if seg.shape[0] == 0:
        return np.zeros((0, 4))
    d = seg[:, 2:4] - seg[:, 0:2]
    length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
    u = d / length[:, None]
    h = np.minimum(size_m, 0.3 * length)[:, None]
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    tip = seg[:, 2:4]
    a = tip - h * u + 0.5 * h * n
    b = tip - h * u - 0.5 * h * n
    return np.vstack([np.hstack([tip, a]), np.hstack([tip, b])])


def _fmt_xy(xy) -> str:
    return f"({xy[0]:.3f}, {xy[1]:.3f})"


class MapEditorPanel:
    """A "Map editor" GUI folder and the click handling that edits the host's map (see the module notes)."""

    def __init__(
        self,
        server: viser.ViserServer,
        get_map: Callable[[], VectorMap],
        set_map: Callable[[VectorMap, str], object],
        notify: Callable[[str, str, str], object],
        get_scan_result: Callable[[], object] | None = None,
        *,
        params: EditParams | None = None,
        order: float | None = None,
        pick_radius_px: float = 12.0,
        workspace: security.Workspace | None = None,
    ) -> None:
        if workspace is None:
            from app.sources import MAPS_DIR

            workspace = security.Workspace.at(Path.cwd(), read_only=[MAPS_DIR])
        self.workspace = workspace
        self.server = server
        self._get_map = get_map
        self._set_map = set_map
        self._notify = notify
        self._get_scan_result = get_scan_result
        self._lock = threading.RLock()
        self.editor = MapEditor(get_map(), params)
        self.pick_radius_px = float(pick_radius_px)
        self.mode = "select"
        self.last_click_xy: np.ndarray | None = None
        self.last_message = ""
        self._draw_first: np.ndarray | None = None
        self._import_bytes: bytes | None = None
        self._import_name = ""
        self._import_path: str | None = None
        self.preview: VectorMap | None = None
        self._import_outcome = ""  # what became of the last preview: applied or discarded
        self._nodes: dict[str, object] = {}
        self._last_matches: int | None = None
        self._build_gui(order)
        self._click_cb = server.scene.on_click()(self._on_click)
        self._refresh()

    def sync(self) -> bool:
        """Call after the host changed the map itself (another file, another trial): the editor starts over on it.

        Without this call the editor notices at its next click or button press.
        """

        def follow() -> None:
            self._sync()
            self._refresh()

        return self._guarded(follow)()

    def close(self) -> None:
        """Remove the panel: its GUI folder, its scene nodes under /edit and its click callback."""
        with self._lock:
            self.server.scene.remove_click_callback(self._click_cb)
            for name in list(self._nodes):
                self._put(name, None)
            self.gui_folder.remove()

    # -- GUI ------------------------------------------------------------------------------------
    def _build_gui(self, order: float | None) -> None:
        gui = self.server.gui
        p = self.editor.params
        self.gui_folder = gui.add_folder("Map editor", order=order, expand_by_default=True)
        with self.gui_folder:
            self.gui_status = gui.add_markdown("")
            with gui.add_folder("Open map", expand_by_default=False):
                self.gui_upload = gui.add_upload_button("Upload DXF or JSON", mime_type=".dxf,.json", icon=None)
                self.gui_path = gui.add_text("Path", "", hint="a .dxf or .json file in the workspace")
                self.gui_read_path = gui.add_button("Read path")
                self.gui_layers = gui.add_text("Layers", "", hint="names or glob patterns, comma-separated; empty: all")
                self.gui_exclude = gui.add_text("Exclude layers", "", hint="names or glob patterns, comma-separated")
                self.gui_units = gui.add_dropdown("Units", UNIT_CHOICES, initial_value="from file")
                self.gui_seeds = gui.add_text("Seeds [m]", "", hint="free-space points 'x,y; x,y': vectors face them")
                self.gui_seed_click = gui.add_button("Add seed by click")
                self.gui_both_sides = gui.add_checkbox("Both sides", False, hint="thin walls become two vectors")
                self.gui_clean = gui.add_checkbox("Clean up", True, hint="drop duplicates, merge collinear pieces")
                self.gui_preview_btn = gui.add_button("Preview")
                self.gui_apply = gui.add_button("Apply", disabled=True, hint="replace the current map (undoable)")
                self.gui_discard = gui.add_button("Discard preview", disabled=True)
                self.gui_import_info = gui.add_markdown("*No file chosen.*")
            with gui.add_folder("Selection"):
                self.gui_selection = gui.add_markdown("")
                self.gui_x1 = gui.add_number("x1 [m]", 0.0, step=0.001, disabled=True)
                self.gui_y1 = gui.add_number("y1 [m]", 0.0, step=0.001, disabled=True)
                self.gui_x2 = gui.add_number("x2 [m]", 0.0, step=0.001, disabled=True)
                self.gui_y2 = gui.add_number("y2 [m]", 0.0, step=0.001, disabled=True)
                self.gui_set_ends = gui.add_button("Set end points", disabled=True)
                self.gui_flip = gui.add_button("Flip", disabled=True, hint="reverse: the free side swaps")
                self.gui_delete = gui.add_button("Delete", disabled=True)
                self.gui_split = gui.add_button("Split at click", disabled=True)
                self.gui_merge = gui.add_button("Merge collinear", disabled=True, hint="with touching neighbours")
            with gui.add_folder("Draw and orient"):
                self.gui_draw = gui.add_button(
                    "Draw new vector", hint="two clicks: start, end (free space on the left)"
                )
                self.gui_new_layer = gui.add_text("Layer of new vectors", "", hint="empty: the selected vector's layer")
                self.gui_reorient = gui.add_button("Re-orient from click")
                self.gui_merge_all = gui.add_button("Merge all collinear")
                self.gui_cancel = gui.add_button("Cancel click action", disabled=True)
                self.gui_pick_m = gui.add_number("Pick radius [m]", p.pick_radius_m, min=0.001, max=100.0, step=0.01)
                self.gui_snap_m = gui.add_number("Snap tolerance [m]", p.snap_tol_m, min=0.001, max=100.0, step=0.01)
            with gui.add_folder("History"):
                self.gui_undo = gui.add_button("Undo", disabled=True)
                self.gui_redo = gui.add_button("Redo", disabled=True)
                self.gui_history = gui.add_markdown("")
            with gui.add_folder("Warnings"):
                self.gui_warnings = gui.add_markdown("")
            with gui.add_folder("Save"):
                self.gui_save_path = gui.add_text("Save as", "", hint="a .dxf or .json file in the workspace")
                self.gui_confirm = gui.add_checkbox(
                    "Confirm overwrite", False, hint="needed to replace an existing file or the source file"
                )
                self.gui_save = gui.add_button("Save map")
                self.gui_download_dxf = gui.add_button("Download DXF")
                self.gui_download_json = gui.add_button("Download JSON")
        # every button is a named action; :meth:`run` calls the same ones (tests, scripts)
        self._actions: dict[str, Callable[[object], object]] = {
            "read_path": lambda _c: self._read_path(),
            "seed_by_click": lambda _c: self._set_mode("seed"),
            "preview": lambda _c: self._preview(),
            "apply": lambda _c: self._apply_preview(),
            "discard": lambda _c: self._discard_preview(),
            "set_endpoints": lambda _c: self._edit(self._set_endpoints),
            "flip": lambda _c: self._edit(self.editor.flip),
            "delete": lambda _c: self._edit(self.editor.delete),
            "split_at_click": lambda _c: self._set_mode("split"),
            "merge": lambda _c: self._edit(self.editor.merge_collinear),
            "draw": lambda _c: self._set_mode("draw1"),
            "reorient_from_click": lambda _c: self._set_mode("reorient"),
            "merge_all": lambda _c: self._edit(self.editor.merge_all_collinear),
            "cancel": lambda _c: self._set_mode("select"),
            "undo": lambda _c: self._edit(self.editor.undo),
            "redo": lambda _c: self._edit(self.editor.redo),
            "save": lambda _c: self._save(),
            "download_dxf": lambda c: self._download(c, "dxf"),
            "download_json": lambda c: self._download(c, "json"),
        }
        buttons = {
            "read_path": self.gui_read_path,
            "seed_by_click": self.gui_seed_click,
            "preview": self.gui_preview_btn,
            "apply": self.gui_apply,
            "discard": self.gui_discard,
            "set_endpoints": self.gui_set_ends,
            "flip": self.gui_flip,
            "delete": self.gui_delete,
            "split_at_click": self.gui_split,
            "merge": self.gui_merge,
            "draw": self.gui_draw,
            "reorient_from_click": self.gui_reorient,
            "merge_all": self.gui_merge_all,
            "cancel": self.gui_cancel,
            "undo": self.gui_undo,
            "redo": self.gui_redo,
            "save": self.gui_save,
            "download_dxf": self.gui_download_dxf,
            "download_json": self.gui_download_json,
        }
        for name, handle in buttons.items():
            handle.on_click(lambda event, name=name: self.run(name, event.client))
        self.gui_upload.on_upload(lambda event: self.upload(event.target.value.name, event.target.value.content))

    @property
    def actions(self) -> tuple[str, ...]:
        """The names :meth:`run` accepts, one per button."""
        return tuple(self._actions)

    def run(self, action: str, client=None) -> bool:
        """Do what the button ``action`` does (``client``: the browser asking, for downloads); False on an error."""
        return self._guarded(self._actions[action])(client)

    def upload(self, name: str, content: bytes) -> bool:
        """An uploaded file: read it with the import options and show the preview (as the upload button does)."""
        return self._guarded(self._on_upload)(str(name), bytes(content))

    def _guarded(self, fn: Callable) -> Callable:
        """Run a callback under the lock; vecloc errors become notifications, nothing else stops the server."""

        def run(*args) -> bool:
            with self._lock:
                try:
                    fn(*args)
                    return True
                except VeclocError as err:
                    self._say(str(err), "error")
                except Exception as err:  # a bug: keep the server alive, but say so and log it
                    log.exception("map editor callback failed")
                    self._say(f"internal error: {err!r}", "error")
                return False

        return run

    def _say(self, text: str, level: str = "info") -> None:
        text = self.workspace.scrub(text)
        self.last_message = text
        if level != "info":
            self._notify("Map editor", text, level)
        self._refresh_status()

    # -- the editor's map and the host's map ----------------------------------------------------
    def _sync(self) -> None:
        """Follow a map the host switched to meanwhile (another file, another trial): start over on it."""
        current = self._get_map()
        if current is self.editor.map or same_vectors(current, self.editor.map):
            return
        self.editor.reset(current)
        self._draw_first = None
        self._notify("Map editor", "the map was changed outside the editor; edit history cleared", "info")

    def _edit(self, op: Callable[[], EditResult]) -> EditResult:
        self._sync()
        snap = self.editor.snapshot()
        res = op()
        if res.changed:
            try:
                self._set_map(self.editor.map, res.label)
            except Exception:
                self.editor.restore(snap)  # the host refused the map (e.g. no vectors left): nothing happened
                self._refresh()
                raise
        self.mode = "select"
        self._draw_first = None
        text = res.label + (f": {res.detail}" if res.detail else "")
        self.last_message = text if res.changed else f"{text} (no change)"
        self._refresh(scan_effect=res.changed)
        return res

    def _set_endpoints(self) -> EditResult:
        return self.editor.set_endpoints(
            (float(self.gui_x1.value), float(self.gui_y1.value)), (float(self.gui_x2.value), float(self.gui_y2.value))
        )

    def _params(self) -> EditParams:
        return dataclasses.replace(
            self.editor.params, pick_radius_m=float(self.gui_pick_m.value), snap_tol_m=float(self.gui_snap_m.value)
        )

    def _set_mode(self, mode: str) -> None:
        if mode == "split" and self.editor.selection is None:
            raise EditError("select a vector first")
        self.mode = mode
        self._draw_first = None
        self.last_message = ""
        self._refresh()

    # -- clicks ---------------------------------------------------------------------------------
    def _on_click(self, event) -> None:
        xy = ray_to_plane_xy(event.ray_origin, event.ray_direction)
        if xy is None:
            return
        self.click(xy, self._pixel_m(event.client, xy))

    def click(self, xy, pixel_m: float = 0.0) -> bool:
        """A click at ``xy`` [m] on the map plane, as from the scene; False on an error.

        ``pixel_m`` (the size of a screen pixel there) widens the pick radius to ``pick_radius_px`` pixels.
        """
        return self._guarded(self._handle_click)(xy, pixel_m)

    def _pixel_m(self, client, xy) -> float:
        """The size of one screen pixel at ``xy`` on the z = 0 plane [m] (0 when the camera is unknown)."""
        try:
            cam = client.camera
            dist = float(np.linalg.norm(np.asarray(cam.position) - np.array([xy[0], xy[1], 0.0])))
            return 2.0 * dist * math.tan(0.5 * float(cam.fov)) / max(int(cam.image_height), 1)
        except (AssertionError, AttributeError, TypeError, ValueError):
            return 0.0

    def _handle_click(self, xy, pixel_m: float = 0.0) -> None:
        """A click at ``xy`` [m] on the map plane; ``pixel_m`` widens the pick radius to ``pick_radius_px`` pixels."""
        xy = np.asarray(xy, np.float64).reshape(2)
        self.last_click_xy = xy
        self.editor.params = self._params()
        mode = self.mode
        if mode == "select":
            self._sync()
            radius = max(self.editor.params.pick_radius_m, self.pick_radius_px * pixel_m)
            pick = self.editor.select_at(xy, radius)
            self.last_message = (
                f"selected {pick.index} ({pick.distance_m:.3f} m from the click)" if pick else "nothing selected"
            )
            self._refresh()
        elif mode == "split":
            self._edit(lambda: self.editor.split_at(xy))
        elif mode == "draw1":
            self._sync()
            self._draw_first, k = snap_point(self.editor.map, xy, self.editor.params.snap_tol_m)
            self.mode = "draw2"
            self.last_message = f"first end point {_fmt_xy(self._draw_first)}" + (" (snapped)" if k is not None else "")
            self._refresh()
        elif mode == "draw2":
            first = self._draw_first
            self.mode = "select"
            layer = self.gui_new_layer.value.strip() or None
            self._edit(lambda: self.editor.add_vector(first, xy, layer=layer))
        elif mode == "reorient":
            self._edit(lambda: self.editor.reorient_from(xy))
        elif mode == "seed":
            text = self.gui_seeds.value.strip()
            self.gui_seeds.value = (text + "; " if text else "") + f"{xy[0]:.3f},{xy[1]:.3f}"
            self.mode = "select"
            self.last_message = f"seed {_fmt_xy(xy)} added"
            if self._import_bytes is not None or self._import_path is not None:
                self._preview()
            else:
                self._refresh()

    # -- import ---------------------------------------------------------------------------------
    def _on_upload(self, name: str, content: bytes) -> None:
        self._import_bytes, self._import_name, self._import_path = content, name, None
        self._preview()

    def _read_path(self) -> None:
        text = self.gui_path.value.strip()
        if not text:
            raise EditError("type the path of a .dxf or .json file first")
        path = self.workspace.read_path(text, "map file", (".dxf", ".json"))
        self._import_bytes, self._import_name, self._import_path = None, path.name, str(path)
        self._preview()

    def import_options(self) -> ImportOptions:
        units = self.gui_units.value
        seeds = parse_points(self.gui_seeds.value)
        return ImportOptions(
            layers=parse_layers(self.gui_layers.value),
            exclude_layers=parse_layers(self.gui_exclude.value),
            units=None if units == "from file" else units,
            orient_from=tuple(map(tuple, seeds.tolist())),
            both_sides=bool(self.gui_both_sides.value),
            clean=bool(self.gui_clean.value),
        )

    def _preview(self) -> None:
        if self._import_bytes is None and self._import_path is None:
            raise EditError("upload a file or read a path first")
        opts = self.import_options()
        try:
            if self._import_bytes is not None:
                vm = import_map(self._import_bytes, opts, name=self._import_name)
            else:
                vm = import_map(self._import_path, opts)
        except VeclocError:
            self.preview = None
            self._refresh()
            raise
        self.preview = vm
        self._import_outcome = ""
        self.last_message = f"preview of {self._import_name}: {len(vm)} vectors; Apply replaces the current map"
        self._refresh()

    def _apply_preview(self) -> None:
        if self.preview is None:
            raise EditError("nothing to apply: preview a file first")
        vm, self.preview = self.preview, None
        self._import_outcome = f"applied: **{len(vm)} vectors** are the map now (Undo takes it back)"
        try:
            self._edit(lambda: self.editor.replace(vm, f"import {self._import_name}"))
        except Exception:
            self._import_outcome = ""
            raise

    def _discard_preview(self) -> None:
        self.preview = None
        self._import_outcome = "preview discarded"
        self.last_message = "preview discarded"
        self._refresh()

    # -- output ---------------------------------------------------------------------------------
    def _save(self) -> None:
        text = self.gui_save_path.value.strip()
        if not text:
            raise EditError("type a path to save to (.dxf or .json)")
        path = self.workspace.write_path(text, "save as", (".dxf", ".json"))
        self._sync()
        out = self.editor.save(path, confirm=bool(self.gui_confirm.value))
        self.gui_confirm.value = False
        self.last_message = f"saved {len(self.editor.map)} vectors to {self.workspace.shown(out)}"
        self._notify("Map editor", self.last_message, "info")
        self._refresh_status()

    def download_name(self, fmt: str) -> str:
        src = str(self.editor.map.meta.get("source", "") or "map")
        stem = Path(src.removeprefix("upload:")).stem or "map"
        return f"{stem}-edited.{fmt}"

    def _download(self, client, fmt: str) -> None:
        self._sync()
        if client is None:
            raise EditError("no browser to send the download to")
        data = map_bytes(self.editor.map, fmt)
        client.send_file_download(self.download_name(fmt), data)
        self._say(f"sent {self.download_name(fmt)} ({len(data)} bytes)")

    # -- drawing --------------------------------------------------------------------------------
    def _marker_m(self, vm: VectorMap) -> float:
        x0, y0, x1, y1 = vm.bbox_m
        return float(np.clip(0.0015 * math.hypot(x1 - x0, y1 - y0), 0.02, 0.2))

    def _put(self, name: str, make: Callable[[], object] | None) -> None:
        """Replace the scene node ``name`` (under /edit) by ``make()``, or remove it when ``make`` is None."""
        old = self._nodes.pop(name, None)
        if old is not None:
            old.remove()
        if make is not None:
            self._nodes[name] = make()

    def _points(self, name: str, xy: np.ndarray, color, size_m: float) -> None:
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        if xy.shape[0] == 0:
            self._put(name, None)
            return
        pts = np.zeros((xy.shape[0], 3), np.float32)
        pts[:, :2] = xy
        pts[:, 2] = _Z_M + 0.01
        self._put(
            name,
            lambda: self.server.scene.add_point_cloud(
                name, pts, np.asarray(color, np.uint8), point_size=size_m, point_shape="circle", precision="float32"
            ),
        )

    def _lines(self, name: str, seg: np.ndarray, color, px: float) -> None:
        if seg.shape[0] == 0:
            self._put(name, None)
            return
        self._put(
            name,
            lambda: self.server.scene.add_line_segments(
                name, _segments3(seg), np.asarray(color, np.uint8), thickness=px, thickness_units="screen"
            ),
        )

    def _draw(self) -> None:
        vm = self.editor.map
        size = self._marker_m(vm)
        with self.server.atomic():
            sel = self.editor.selection
            if sel is not None and sel < len(vm):
                s = vm.segments[sel : sel + 1]
                d = s[0, 2:4] - s[0, 0:2]
                length = max(math.hypot(d[0], d[1]), 1e-12)
                mid = 0.5 * (s[0, 0:2] + s[0, 2:4])
                left = np.array([-d[1], d[0]]) / length
                tick = np.hstack([mid, mid + 2 * size * left])[None, :]  # points to the free side
                self._lines(
                    "/edit/selection/line", np.vstack([s, _arrowheads(s, 3 * size), tick]), _COLORS["selection"], 6
                )
                self._points("/edit/selection/start", s[:, 0:2], _COLORS["start"], 1.5 * size)
                self._points("/edit/selection/end", s[:, 2:4], _COLORS["end"], 1.5 * size)
            else:
                for n in ("/edit/selection/line", "/edit/selection/start", "/edit/selection/end"):
                    self._put(n, None)
            if self.preview is not None:
                ps = self.preview.segments
                self._lines("/edit/preview", np.vstack([ps, _arrowheads(ps, 2 * size)]), _COLORS["preview"], 2)
            else:
                self._put("/edit/preview", None)
            found = self.editor.findings
            self._points("/edit/warnings", np.array([f.xy for f in found]).reshape(-1, 2), _COLORS["warning"], 2 * size)
            first = self._draw_first if self.mode == "draw2" else None
            self._points("/edit/draw/first", np.zeros((0, 2)) if first is None else first, _COLORS["draw"], 1.5 * size)
            try:
                seeds = parse_points(self.gui_seeds.value)
            except EditError:
                seeds = np.zeros((0, 2))
            self._points(
                "/edit/seeds", seeds if self.preview is not None else np.zeros((0, 2)), _COLORS["seed"], 2 * size
            )
            last = self.last_click_xy
            self._points("/edit/click", np.zeros((0, 2)) if last is None else last, _COLORS["click"], 0.8 * size)

    # -- GUI state ------------------------------------------------------------------------------
    def _refresh(self, *, scan_effect: bool = False) -> None:
        ed = self.editor
        sel = ed.selection
        has = sel is not None and sel < len(ed.map)
        for h in (self.gui_flip, self.gui_delete, self.gui_split, self.gui_merge, self.gui_set_ends):
            h.disabled = not has
        for h in (self.gui_x1, self.gui_y1, self.gui_x2, self.gui_y2):
            h.disabled = not has
        if has:
            info = vector_info(ed.map, sel)
            self.gui_selection.content = (
                f"**Vector {info['index']}** on layer `{info['layer']}`  \n"
                f"length {info['length_m']:.3f} m, direction {info['direction_deg']:.1f} deg  \n"
                f"start {_fmt_xy(info['start_xy'])} -> end {_fmt_xy(info['end_xy'])}"
            )
            matched = self._matches_on(sel)
            if matched is not None:
                self.gui_selection.content += f"  \nmatched by {matched} scan vector(s) of the current scan"
            self.gui_x1.value, self.gui_y1.value = info["start_xy"]
            self.gui_x2.value, self.gui_y2.value = info["end_xy"]
        else:
            self.gui_selection.content = "*Nothing selected: click a vector.*"
        self.gui_undo.disabled = not ed.can_undo
        self.gui_redo.disabled = not ed.can_redo
        hist = ed.history[-6:]
        self.gui_history.content = f"{len(ed.history)} step(s) to undo, {len(ed.redo_labels)} to redo  \n" + (
            "last: " + ", ".join(hist[::-1]) if hist else ""
        )
        found = ed.findings
        if found:
            kinds: dict[str, int] = {}
            for f in found:
                kinds[f.kind] = kinds.get(f.kind, 0) + 1
            head = ", ".join(f"{n} {k.replace('_', ' ')}" for k, n in kinds.items())
            lines = "\n".join(f"- {f}" for f in found[:8]) + ("\n- ..." if len(found) > 8 else "")
            self.gui_warnings.content = f"**{head}**\n\n{lines}"
        else:
            self.gui_warnings.content = "No warnings (zero length, duplicates, crossings)."
        self.gui_apply.disabled = self.preview is None
        self.gui_discard.disabled = self.preview is None
        self.gui_cancel.disabled = self.mode == "select"
        self._refresh_import_info()
        self._refresh_status(scan_effect=scan_effect)
        self._draw()

    def _matches_on(self, index: int) -> int | None:
        res = self._scan_result()
        if res is None:
            return None
        return int(np.count_nonzero(np.asarray(res.matches.map_index) == index))

    def _scan_result(self):
        if self._get_scan_result is None:
            return None
        try:
            return self._get_scan_result()
        except VeclocError:
            return None

    def _refresh_status(self, *, scan_effect: bool = False) -> None:
        vm = self.editor.map
        parts = [f"**{len(vm)} vectors**, {len(vm.layer_names)} layer(s); mode: {_MODE_TEXT[self.mode]}"]
        res = self._scan_result()
        if res is not None:
            n = int(res.n_matches)
            delta = ""
            if scan_effect and self._last_matches is not None and n != self._last_matches:
                delta = f" ({n - self._last_matches:+d} after this edit)"
            self._last_matches = n
            status = getattr(res.status, "value", res.status)
            parts.append(f"current scan: {res.n_scan_vectors} scan vectors, {n} matches{delta}, {status}")
        if self.last_message:
            parts.append(self.last_message)
        self.gui_status.content = "  \n".join(parts)

    def _refresh_import_info(self) -> None:
        if self._import_bytes is None and self._import_path is None:
            return
        vm = self.preview
        src = self._import_name if self._import_path is None else self.workspace.shown(self._import_path)
        if vm is None:
            self.gui_import_info.content = f"`{src}`: " + (self._import_outcome or "not read (see the notification)")
            return
        x0, y0, x1, y1 = vm.bbox_m
        rep = vm.meta.get("dxf") or {}
        lines = [f"`{src}`: **{len(vm)} vectors**, {x1 - x0:.2f} x {y1 - y0:.2f} m"]
        if rep:
            lines.append(f"units {rep.get('units')} ({rep.get('units_source')})")
            for name, row in (rep.get("layers") or {}).items():
                ents = sum((row.get("entities") or {}).values())
                mark = "x" if row.get("chosen") else " "
                lines.append(f"- [{mark}] `{name}`: {ents} entities, {row.get('vectors', 0)} vectors")
            seeded = (rep.get("orientation") or {}).get("seeded")
            if seeded:
                lines.append(f"seeds turned {seeded.get('flipped_vectors', 0)} vector(s)")
            for p in (rep.get("warnings") or [])[:4]:
                lines.append(f"- warning: {p}")
        self.gui_import_info.content = "  \n".join(lines)
