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
    MapEditor,
    same_vectors,
    snap_point,
)
from app.mapedit_draw import EditorDrawing, _fmt_xy
from app.mapedit_files import EditorFiles
from vecloc.errors import VeclocError
from vecloc.vmap import VectorMap

__all__ = ["UNIT_CHOICES", "MapEditorPanel", "ray_to_plane_xy"]

log = logging.getLogger(__name__)

UNIT_CHOICES = ("from file", "mm", "cm", "m", "in", "ft")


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


class MapEditorPanel(EditorFiles, EditorDrawing):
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
