"""Drawing the top-down scene: map, scan, vectors, matches, candidate region, poses, ellipses, paths.

All geometry is sent as float32 in metres on the z = 0 plane (small z offsets keep layers in a
fixed order when seen from above). Every layer is one or more scene nodes under its own prefix
(the map under ``/map``), and can be hidden from the GUI. Callers batch a redraw in
``server.atomic()``; the functions here only build arrays and set nodes.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np
import viser

from app import scene_geometry as geo
from app import scene_style as style
from app.state import STATUS_COLORS, Frame, GlobalSearch, pose_known
from vecloc.extraction import ScanVectors
from vecloc.localizer import StepResult
from vecloc.vmap import VectorMap

__all__ = ["SceneView"]

_CHUNK = 512  # trajectory points per committed scene node
_TRACKING = ("ok", "singular")  # statuses drawn in the estimate's own colour


@dataclass
class _Traj:
    drawn: int = 0  # points committed in chunk nodes
    chunks: int = 0
    key: tuple = ()


class SceneView:
    """The dashboard's scene on one viser server (every connected browser sees it)."""

    def __init__(self, server: viser.ViserServer, *, chunk: int = _CHUNK) -> None:
        self.server = server
        self.chunk = int(chunk)
        self.scene = server.scene
        self.visible = {k: v for k, (_, v) in style.LAYERS.items()}
        self._nodes: dict[str, list] = {k: [] for k in style.LAYERS}
        self._handles: dict[str, object] = {}
        self._traj = {k: _Traj() for k in ("estimated", "odometry", "truth")}
        self._labels: list = []  # hypothesis labels
        self.hypotheses_drawn = 0
        self.map_bbox = (-1.0, -1.0, 1.0, 1.0)
        self.scene.set_up_direction("+z")
        self.lock = threading.RLock()  # every redraw (callers, and the zoom below)
        self.pixel_m = 0.02  # one screen pixel [m]: symbols are drawn at this zoom
        self._vm: VectorMap | None = None
        self._frame: Frame | None = None
        self._grid = None
        self._last_zoom = 0.0

    # -- symbols in screen pixels ------------------------------------------------------------------
    def watch_camera(self, client: viser.ClientHandle) -> None:
        """Redraw the pixel-sized symbols (scan points, arrowheads, free-side ticks, the robot) when
        this browser zooms by more than 20 % (viser sizes points in metres, so they follow the zoom
        of the browser that moved last)."""

        @client.camera.on_update
        def _(cam) -> None:
            px = geo.pixel_size_m(cam)
            if not (math.isfinite(px) and px > 0) or abs(px / self.pixel_m - 1.0) < 0.2:
                return
            if time.monotonic() - self._last_zoom < 0.1:
                return
            self._last_zoom = time.monotonic()
            self.set_pixel_m(px)

    def set_pixel_m(self, px: float) -> None:
        with self.lock, self.server.atomic():
            self.pixel_m = float(px)
            if self._vm is not None:
                self._draw_map_symbols(self._vm)
            if self._frame is not None and self._vm is not None:
                self.draw_frame(self._frame, self._vm)

    # -- helpers -----------------------------------------------------------------------------------
    def _segments(self, layer: str, name: str, seg_xy, color, thickness_px: float = 2.0) -> None:
        """Set node ``name`` of ``layer`` to these 2-D segments (hidden when there are none).

        ``color`` is one RGB or one per segment (K, 3). A node that exists is updated in place (its
        points and colours only, and only when they changed): re-creating nodes costs far more.
        """
        seg = geo.to3(seg_xy, style.Z_ORDER[layer])
        n = seg.shape[0]
        visible = self.visible[layer] and n > 0
        if n == 0:
            seg = np.zeros((1, 2, 3), np.float32)
        col = np.asarray(color, np.uint8)
        if col.size == 0:
            col = np.zeros(3, np.uint8)  # nothing to draw (no vectors in this scan): any colour
        if col.ndim == 1 or n == 0:
            colors = np.broadcast_to(col.reshape(-1, 3)[:1].reshape(1, 1, 3), (seg.shape[0], 2, 3))
        else:
            colors = np.repeat(col[:, None, :], 2, axis=1)
        colors = np.ascontiguousarray(colors, np.uint8)
        h = self._handles.get(name)
        if h is None:
            h = self.scene.add_line_segments(
                name, seg, colors, thickness=thickness_px, thickness_units="screen", visible=visible
            )
            self._handles[name] = h
            self._nodes[layer].append(h)
            return
        if h.points.shape != seg.shape or not np.array_equal(h.points, seg):
            h.points = seg
        if h.colors.shape != colors.shape or not np.array_equal(h.colors, colors):
            h.colors = colors
        if h.visible != visible:
            h.visible = visible

    def set_visible(self, layer: str, visible: bool) -> None:
        self.visible[layer] = bool(visible)
        for h in self._nodes[layer]:
            # an empty node stays hidden (it holds one placeholder segment)
            h.visible = bool(visible) and not self._empty(h)
        if layer == "hypotheses":
            for lab in self._labels:
                lab.visible = bool(visible)
        if layer == "grid" and self._grid is not None:
            self._grid.visible = bool(visible)

    @staticmethod
    def _empty(h) -> bool:
        pts = getattr(h, "points", None)
        return pts is not None and pts.shape[0] == 1 and not np.any(pts[..., :2])

    def clear_layer(self, layer: str) -> None:
        for h in self._nodes[layer]:
            self._handles.pop(h.name, None)
            h.remove()
        self._nodes[layer] = []
        if layer == "hypotheses":
            for lab in self._labels:
                lab.remove()
            self._labels = []
            self.hypotheses_drawn = 0

    # -- map ---------------------------------------------------------------------------------------
    def draw_map(self, vm: VectorMap) -> None:
        """The map vectors coloured by layer, an arrowhead on each and a tick on its free side (its
        left), and the metric grid under it."""
        self.clear_layer("map")
        self._vm = vm
        for lid, lname in enumerate(vm.layer_names):
            keep = vm.layer_ids == lid
            if not keep.any():
                continue
            s, e = vm.start_xy[keep], vm.end_xy[keep]
            self._segments(
                "map", f"/map/{_safe(lname)}/vectors", np.stack([s, e], axis=1), style.layer_color(lname, lid), 2.5
            )
        self._draw_map_symbols(vm)
        if len(vm):
            x0, y0, x1, y1 = vm.bbox_m
            self.map_bbox = (float(x0), float(y0), float(x1), float(y1))
            self._draw_grid()

    def _draw_map_symbols(self, vm: VectorMap) -> None:
        for lid, lname in enumerate(vm.layer_names):
            keep = vm.layer_ids == lid
            if not keep.any():
                continue
            s, e = vm.start_xy[keep], vm.end_xy[keep]
            marks = np.concatenate(
                [
                    geo.arrowheads_xy(s, e, style.ARROW_PX * self.pixel_m),
                    geo.free_side_ticks_xy(s, e, style.TICK_PX * self.pixel_m),
                ]
            )
            self._segments("map", f"/map/{_safe(lname)}/arrows", marks, style.layer_color(lname, lid), 1.5)

    def _draw_grid(self) -> None:
        """1 m cells, 10 m sections, over the map and 10 m around it, under everything."""
        x0, y0, x1, y1 = self.map_bbox
        w = math.ceil((x1 - x0) / 10.0 + 2) * 10.0
        h = math.ceil((y1 - y0) / 10.0 + 2) * 10.0
        cx, cy = math.floor(0.5 * (x0 + x1)), math.floor(0.5 * (y0 + y1))
        if self._grid is not None:
            self._grid.remove()
        self._grid = self.scene.add_grid(
            "/grid",
            width=w,
            height=h,
            plane="xy",
            cell_size=1.0,
            section_size=10.0,
            cell_color=(225, 225, 225),
            section_color=(185, 185, 185),
            cell_thickness=0.8,
            section_thickness=1.2,
            shadow_opacity=0.0,
            position=(float(cx), float(cy), style.Z_ORDER["grid"]),
            visible=self.visible["grid"],
        )

    def fit_camera(self, client: viser.ClientHandle | None = None, around_xy=None, span_m: float | None = None) -> None:
        """Look straight down on the whole map, or on ``span_m`` around ``around_xy`` (one client,
        or the default for new ones)."""
        x0, y0, x1, y1 = self.map_bbox
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        span = 1.1 * max(x1 - x0, y1 - y0, 2.0)
        if around_xy is not None and pose_known(around_xy):  # no pose yet (global): the whole map
            cx, cy = float(around_xy[0]), float(around_xy[1])
            span = span_m or 16.0
        # ``span`` across the narrower side of the canvas (viser's default field of view: 75 deg)
        fov, aspect = math.radians(75.0), 1.0
        if client is not None and client.camera.image_height > 0:
            fov, aspect = float(client.camera.fov), float(client.camera.aspect)
        h = 0.5 * span / (math.tan(0.5 * fov) * min(aspect, 1.0))
        cams = [client.camera] if client is not None else [self.server.initial_camera]
        for cam in cams:
            if client is not None:
                cam.up_direction = (0.0, 0.0, 1.0)
            else:
                cam.up = (0.0, 0.0, 1.0)
            cam.position = (cx, cy - 0.02 * h, h)  # position first: setting it moves look_at along
            cam.look_at = (cx, cy, 0.0)

    def follow(self, client: viser.ClientHandle, pose) -> None:
        """Keep the camera's height, looking down on the robot (north up); no pose yet: stay."""
        if not pose_known(np.asarray(pose)[:2]):
            return
        cam = client.camera
        h = float(np.linalg.norm(np.asarray(cam.position) - np.asarray(cam.look_at)))
        h = h if np.isfinite(h) and h > 1.0 else 20.0
        off = np.array([0.0, -0.02 * h, h])
        target = np.array([float(pose[0]), float(pose[1]), 0.0])
        cam.position = target + off
        cam.look_at = target

    # -- the scan on screen ------------------------------------------------------------------------
    def draw_frame(self, frame: Frame, vm: VectorMap) -> None:
        """The scan on screen at its pose. With no pose yet (status ``global`` before a hypothesis,
        a NaN pose) the scan, its vectors and the estimate are hidden: there is nowhere to draw them."""
        self._frame = frame
        res: StepResult = frame.result
        pose = np.asarray(res.pose, np.float64)
        known = pose_known(pose)
        if known:
            vec = res.vectors.transformed(pose)
            c, s = math.cos(pose[2]), math.sin(pose[2])
            pts = res.points_xy @ np.array([[c, s], [-s, c]]) + pose[:2]
        else:
            vec = ScanVectors.empty()
            pts = np.zeros((0, 2))
        p3 = np.zeros((max(len(pts), 1), 3), np.float32)
        p3[: len(pts), :2] = pts
        p3[:, 2] = style.Z_ORDER["points"]
        h = self._handles.get("/scan/points")
        visible = self.visible["points"] and len(pts) > 0
        if h is None:
            h = self.scene.add_point_cloud(
                "/scan/points",
                p3,
                np.asarray(style.COLORS["points"], np.uint8),
                point_size=style.POINT_PX * self.pixel_m,
                point_shape="circle",
                precision="float32",
                visible=visible,
            )
            self._handles["/scan/points"] = h
            self._nodes["points"].append(h)
        else:
            h.points = p3
            size = style.POINT_PX * self.pixel_m
            if abs(h.point_size - size) > 1e-9:
                h.point_size = size
            if h.visible != visible:
                h.visible = visible
        matched = np.zeros(len(vec), bool)
        if known:
            matched[res.matches.scan_index] = True
        seg = np.stack([vec.start_xy, vec.end_xy], axis=1)
        colors = np.where(matched[:, None], style.COLORS["vector_matched"], style.COLORS["vector_unmatched"])
        self._segments("vectors", "/scan/vectors", seg, colors, 4.0)
        lines = geo.match_lines_xy(vec, res.matches, vm) if known else np.zeros((0, 2, 2))
        self._segments("matches", "/scan/matches/lines", lines, style.COLORS["matches"], 1.5)
        mi = np.unique(res.matches.map_index) if known else np.zeros(0, np.int64)
        self._segments(
            "matches",
            "/scan/matches/map",
            np.stack([vm.start_xy[mi], vm.end_xy[mi]], axis=1),
            style.COLORS["matched_map"],
            5.0,
        )
        x0, y0, x1, y1 = (float(v) for v in res.candidate_box)
        box = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        has_box = np.isfinite(box).all() and x1 > x0 and y1 > y0  # global localization has none
        box_seg = geo.polyline_segments(box, closed=True) if has_box else np.zeros((0, 2, 2))
        self._segments("candidate", "/scan/candidate", box_seg, style.COLORS["candidate"], 1.5)
        status = str(res.status)
        own = style.COLORS["robot"] if status in _TRACKING else STATUS_COLORS.get(status, style.COLORS["robot"])
        parts = []
        size = max(0.4, style.ROBOT_PX * self.pixel_m)  # the robot's size, or a symbol that reads at any zoom
        if pose_known(res.predicted_pose) and not np.array_equal(res.predicted_pose, pose):
            parts.append((geo.robot_outline(res.predicted_pose, size), style.COLORS["predicted"]))
        if frame.truth_xyt is not None and pose_known(frame.truth_xyt):
            parts.append((geo.robot_outline(frame.truth_xyt, size), style.COLORS["truth_pose"]))
        if known:
            parts.append((geo.robot_outline(pose, size), own))  # last: drawn on top
        robot = np.concatenate([p for p, _ in parts]) if parts else np.zeros((0, 2, 2))
        robot_colors = np.concatenate([np.tile(c, (len(p), 1)) for p, c in parts]) if parts else np.zeros((0, 3))
        self._segments("robot", "/robot", robot, robot_colors, 2.5)
        ell_color = style.COLORS["ellipse"] if status in _TRACKING else own
        self._segments("ellipse", "/pose/ellipse", geo.pose_ellipse_segments(res.pose, res.cov), ell_color, 2.0)
        if self.visible["endpoint_ellipses"] or self._nodes["endpoint_ellipses"]:
            self._segments(
                "endpoint_ellipses",
                "/scan/endpoint_ellipses",
                geo.endpoint_ellipse_segments(vec) if self.visible["endpoint_ellipses"] else np.zeros((0, 2, 2)),
                style.COLORS["endpoint_ellipses"],
                1.0,
            )

    # -- global hypotheses -------------------------------------------------------------------------
    def draw_hypotheses(self, search: GlobalSearch | None, selected: int | None = None) -> None:
        """The hypotheses of a *Where am I?*: each an arrow at its pose with its 3-sigma ellipse and
        a label (rank, score, share of the scan explained); the best in orange and thicker, the
        others purple; ``selected`` (the one the GUI would adopt) also thicker. None: clear them."""
        hyps = () if search is None else search.result.hypotheses
        segs = geo.hypothesis_segments(hyps)
        thick = {0} | ({selected} if selected is not None else set())
        best = [s for i, s in enumerate(segs) if i in thick]
        rest = [s for i, s in enumerate(segs) if i not in thick]
        best_colors = [
            np.tile(style.COLORS["hypothesis_best"] if i == 0 else style.COLORS["hypothesis"], (len(s), 1))
            for i, s in enumerate(segs)
            if i in thick
        ]
        cat = lambda parts: np.concatenate(parts) if parts else np.zeros((0, 2, 2))  # noqa: E731
        colors = np.concatenate(best_colors) if best_colors else np.zeros((0, 3))
        self._segments("hypotheses", "/global/best", cat(best), colors, 4.0)
        self._segments("hypotheses", "/global/others", cat(rest), style.COLORS["hypothesis"], 2.0)
        visible = self.visible["hypotheses"]
        shown = [(i, h) for i, h in enumerate(hyps) if pose_known(h.pose)]
        for n, (i, h) in enumerate(shown):
            text = f"#{i + 1} {h.score:.2f} ({100 * h.explained_fraction:.0f} %)"
            pos = (float(h.pose[0]) + 0.3, float(h.pose[1]) + 0.3, style.Z_ORDER["hypotheses"])
            if n < len(self._labels):
                lab = self._labels[n]
                if lab.text != text:
                    lab.text = text
                lab.position = pos
                if lab.visible != visible:
                    lab.visible = visible
            else:
                self._labels.append(
                    self.scene.add_label(
                        f"/global/label{n}", text, position=pos, font_screen_scale=0.8, visible=visible
                    )
                )
        for lab in self._labels[len(shown) :]:
            lab.remove()
        del self._labels[len(shown) :]
        self.hypotheses_drawn = len(shown)

    # -- trajectories ------------------------------------------------------------------------------
    def draw_trajectory(self, layer: str, xy: np.ndarray, key: tuple = ()) -> None:
        """A polyline that grows: committed chunks of ``chunk`` points stay, only the head is re-sent.

        A different ``key`` (another run) or a shorter polyline redraws it from scratch.
        """
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        st = self._traj[layer]
        if key != st.key or len(xy) < st.drawn:
            self.clear_layer(layer)
            self._traj[layer] = st = _Traj(key=key)
        color = style.COLORS[layer]
        width = 2.5 if layer == "estimated" else 1.5
        while len(xy) - st.drawn > self.chunk:
            a, b = st.drawn, st.drawn + self.chunk
            self._segments(layer, f"/traj/{layer}/c{st.chunks}", geo.polyline_segments(xy[a : b + 1]), color, width)
            st.drawn, st.chunks = b, st.chunks + 1
        self._segments(layer, f"/traj/{layer}/head", geo.polyline_segments(xy[st.drawn :]), color, width)

    def draw_ab(self, a_xy: np.ndarray | None, b_xy: np.ndarray | None) -> None:
        """The trajectories of an A/B comparison (None: none)."""
        for key, xy in (("ab_a", a_xy), ("ab_b", b_xy)):
            seg = geo.polyline_segments(xy[np.isfinite(xy).all(axis=1)]) if xy is not None else np.zeros((0, 2, 2))
            self._segments("ab", f"/ab/{key}", seg, style.COLORS[key], 2.5)


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name) or "layer"
