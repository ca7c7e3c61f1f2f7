"""The map editor panel's drawing: its scene nodes under ``/edit`` (selection with its direction and
end points, the import preview, validation warnings, the vector being drawn, seeds, the last
click) and its status text. :class:`EditorDrawing` is a part of
:class:`app.mapedit_gui.MapEditorPanel` (its base class) and holds no state of its own."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from app.mapedit import EditError, parse_points, vector_info
from vecloc.errors import VeclocError
from vecloc.vmap import VectorMap

__all__ = ["EditorDrawing"]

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


class EditorDrawing:
    """Scene nodes and status text of :class:`app.mapedit_gui.MapEditorPanel`."""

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
