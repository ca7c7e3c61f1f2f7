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

from app.state import STATUS_COLORS, Frame, GlobalSearch, pose_known
from vecloc.extraction import ScanVectors
from vecloc.geometry import ellipse_xy
from vecloc.localizer import StepResult
from vecloc.vmap import VectorMap

__all__ = [
    "COLORS",
    "LAYERS",
    "LEGEND",
    "SceneView",
    "arrowheads_xy",
    "free_side_ticks_xy",
    "hypothesis_segments",
    "layer_color",
    "match_lines_xy",
    "pixel_size_m",
]

#: layer key -> (label, visible by default)
LAYERS: dict[str, tuple[str, bool]] = {
    "map": ("Map (with direction arrows)", True),
    "points": ("Scan points", True),
    "vectors": ("Scan vectors", True),
    "matches": ("Match lines", True),
    "candidate": ("Candidate region", True),
    "robot": ("Robot pose (estimate, prediction, truth)", True),
    "ellipse": ("3-sigma pose ellipse", True),
    "endpoint_ellipses": ("End-point 3-sigma ellipses", False),
    "estimated": ("Estimated trajectory", True),
    "odometry": ("Odometry trajectory", True),
    "truth": ("Ground-truth trajectory", True),
    "hypotheses": ("Global hypotheses (Where am I?)", True),
    "ab": ("A/B trajectories", True),
    "grid": ("Metric grid (1 m cells, 10 m sections)", True),
}

_Z = {
    "map": 0.0,
    "candidate": 0.005,
    "odometry": 0.01,
    "truth": 0.012,
    "estimated": 0.015,
    "matches": 0.02,
    "points": 0.03,
    "vectors": 0.04,
    "endpoint_ellipses": 0.045,
    "ellipse": 0.05,
    "robot": 0.06,
    "hypotheses": 0.07,
    "ab": 0.016,
    "grid": -0.01,
}
#: DXF layer colours (other layers take the palette in turn); all distinct from the overlays' colours
_LAYER_COLORS = {
    "WALLS": (70, 70, 70),
    "GLASS": (0, 120, 255),
    "DOORS": (150, 90, 40),
    "FURNITURE": (110, 110, 0),
}
_PALETTE = [(100, 60, 150), (0, 110, 80), (170, 100, 0), (110, 110, 110)]
#: one colour per thing drawn, all distinct (the legend of the Layers tab lists them)
COLORS = {
    "points": (230, 40, 40),
    "vector_matched": (30, 160, 50),
    "vector_unmatched": (250, 150, 0),
    "matches": (210, 0, 210),
    "matched_map": (0, 190, 200),
    "candidate": (120, 170, 255),
    "robot": (20, 70, 230),
    "predicted": (150, 150, 150),
    "truth_pose": (200, 160, 0),
    "ellipse": (20, 70, 230),
    "endpoint_ellipses": (120, 90, 200),
    "estimated": (20, 70, 230),
    "odometry": (185, 185, 185),
    "truth": (200, 160, 0),
    "hypothesis_best": (255, 110, 0),
    "hypothesis": (150, 50, 200),
    "ab_a": (20, 70, 230),
    "ab_b": (230, 60, 120),
}
#: the legend: (label, colour key or RGB, layer)
LEGEND: tuple[tuple[str, str, str], ...] = (
    ("scan points", "points", "points"),
    ("scan vector, matched", "vector_matched", "vectors"),
    ("scan vector, unmatched", "vector_unmatched", "vectors"),
    ("map vector matched by the scan", "matched_map", "matches"),
    ("match line", "matches", "matches"),
    ("candidate region psi_G", "candidate", "candidate"),
    ("prediction (odometry)", "predicted", "robot"),
    ("estimate, its 3-sigma ellipse and trajectory", "robot", "robot"),
    ("ground truth (pose and path)", "truth", "truth"),
    ("odometry trajectory", "odometry", "odometry"),
    ("end-point 3-sigma ellipses", "endpoint_ellipses", "endpoint_ellipses"),
    ("best global hypothesis", "hypothesis_best", "hypotheses"),
    ("other global hypotheses", "hypothesis", "hypotheses"),
    ("A/B: run A", "ab_a", "ab"),
    ("A/B: run B", "ab_b", "ab"),
)
#: symbols sized in screen pixels (at the zoom of the last browser that moved its camera)
POINT_PX = 4.0
ARROW_PX = 10.0
TICK_PX = 6.0
ROBOT_PX = 22.0
_CHUNK = 512  # trajectory points per committed scene node
_TRACKING = ("ok", "singular")  # statuses drawn in the estimate's own colour


def arrowheads_xy(start_xy: np.ndarray, end_xy: np.ndarray, size_m: float = 0.25) -> np.ndarray:
    """(2M, 2, 2) segments of an arrowhead at each vector's midpoint, pointing from start to end."""
    d = end_xy - start_xy
    length = np.hypot(d[:, 0], d[:, 1])
    u = d / np.maximum(length, 1e-12)[:, None]
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    h = np.minimum(size_m, 0.3 * length)[:, None]
    tip = 0.5 * (start_xy + end_xy) + 0.5 * h * u
    left = tip - h * u + 0.5 * h * n
    right = tip - h * u - 0.5 * h * n
    return np.concatenate([np.stack([left, tip], axis=1), np.stack([right, tip], axis=1)])


def free_side_ticks_xy(start_xy: np.ndarray, end_xy: np.ndarray, size_m: float) -> np.ndarray:
    """(M, 2, 2) a short tick from each vector's midpoint into its free side (its left)."""
    d = end_xy - start_xy
    length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
    left = np.stack([-d[:, 1], d[:, 0]], axis=1) / length[:, None]
    mid = 0.5 * (start_xy + end_xy)
    h = np.minimum(size_m, 0.3 * length)[:, None]
    return np.stack([mid, mid + h * left], axis=1)


def layer_color(name: str, layer_id: int) -> tuple[int, int, int]:
    """The colour of a DXF layer in the scene and the legend."""
    return _LAYER_COLORS.get(name.upper(), _PALETTE[layer_id % len(_PALETTE)])


def pixel_size_m(cam) -> float:
    """The size of one screen pixel at the camera's look-at point [m] (nan when the camera is unknown)."""
    try:
        dist = float(np.linalg.norm(np.asarray(cam.position) - np.asarray(cam.look_at)))
        return 2.0 * dist * math.tan(0.5 * float(cam.fov)) / max(int(cam.image_height), 1)
    except (AttributeError, TypeError, ValueError):
        return math.nan


def match_lines_xy(vectors_map, matches, vm: VectorMap) -> np.ndarray:
    """(K, 2, 2) from each matched scan vector's midpoint (map frame) to the nearest point of its map vector."""
    if len(matches) == 0:
        return np.zeros((0, 2, 2))
    mid = 0.5 * (vectors_map.start_xy[matches.scan_index] + vectors_map.end_xy[matches.scan_index])
    a = vm.start_xy[matches.map_index]
    b = vm.end_xy[matches.map_index]
    ab = b - a
    u = np.clip(np.einsum("ij,ij->i", mid - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    foot = a + u[:, None] * ab
    return np.stack([mid, foot], axis=1)


def _polyline_segments(xy: np.ndarray, closed: bool = False) -> np.ndarray:
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if closed and len(xy) > 1:
        xy = np.vstack([xy, xy[:1]])
    if len(xy) < 2:
        return np.zeros((0, 2, 2))
    return np.stack([xy[:-1], xy[1:]], axis=1)


def _robot_outline(pose, size_m: float = 0.4) -> np.ndarray:
    x, y, th = (float(v) for v in pose)
    c, s = math.cos(th), math.sin(th)
    body = np.array(
        [[size_m, 0.0], [-0.55 * size_m, 0.5 * size_m], [-0.3 * size_m, 0.0], [-0.55 * size_m, -0.5 * size_m]]
    )
    pts = body @ np.array([[c, s], [-s, c]]) + [x, y]
    return _polyline_segments(pts, closed=True)


def _ellipse_segments(xy, cov_xy, sigma: float = 3.0, n: int = 48) -> np.ndarray:
    """Segments of the ``sigma`` ellipse of a position covariance (none when it is not finite)."""
    cov_xy = np.asarray(cov_xy, np.float64)
    if not (pose_known(xy) and np.isfinite(cov_xy).all()):
        return np.zeros((0, 2, 2))
    return _polyline_segments(ellipse_xy(np.asarray(xy, np.float64), cov_xy, sigma, n), closed=False)


def hypothesis_segments(hypotheses, size_m: float = 0.5) -> list[np.ndarray]:
    """Per hypothesis (pose, cov): its outline (an arrow of ``size_m`` along its heading) and its
    3-sigma position ellipse, as (K, 2, 2) segments; hypotheses without a finite pose give none."""
    out = []
    for h in hypotheses:
        pose = np.asarray(h.pose, np.float64)
        if not pose_known(pose):
            out.append(np.zeros((0, 2, 2)))
            continue
        out.append(
            np.concatenate([_robot_outline(pose, size_m), _ellipse_segments(pose[:2], np.asarray(h.cov)[:2, :2])])
        )
    return out


def _to3(seg_xy: np.ndarray, z: float) -> np.ndarray:
    seg = np.asarray(seg_xy, np.float32).reshape(-1, 2, 2)
    out = np.empty((seg.shape[0], 2, 3), np.float32)
    out[..., :2] = seg
    out[..., 2] = z
    return out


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
        self.visible = {k: v for k, (_, v) in LAYERS.items()}
        self._nodes: dict[str, list] = {k: [] for k in LAYERS}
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
            px = pixel_size_m(cam)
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
        seg = _to3(seg_xy, _Z[layer])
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
                "map", f"/map/{_safe(lname)}/vectors", np.stack([s, e], axis=1), layer_color(lname, lid), 2.5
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
                [arrowheads_xy(s, e, ARROW_PX * self.pixel_m), free_side_ticks_xy(s, e, TICK_PX * self.pixel_m)]
            )
            self._segments("map", f"/map/{_safe(lname)}/arrows", marks, layer_color(lname, lid), 1.5)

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
            position=(float(cx), float(cy), _Z["grid"]),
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
        p3[:, 2] = _Z["points"]
        h = self._handles.get("/scan/points")
        visible = self.visible["points"] and len(pts) > 0
        if h is None:
            h = self.scene.add_point_cloud(
                "/scan/points",
                p3,
                np.asarray(COLORS["points"], np.uint8),
                point_size=POINT_PX * self.pixel_m,
                point_shape="circle",
                precision="float32",
                visible=visible,
            )
            self._handles["/scan/points"] = h
            self._nodes["points"].append(h)
        else:
            h.points = p3
            size = POINT_PX * self.pixel_m
            if abs(h.point_size - size) > 1e-9:
                h.point_size = size
            if h.visible != visible:
                h.visible = visible
        matched = np.zeros(len(vec), bool)
        if known:
            matched[res.matches.scan_index] = True
        seg = np.stack([vec.start_xy, vec.end_xy], axis=1)
        colors = np.where(matched[:, None], COLORS["vector_matched"], COLORS["vector_unmatched"])
        self._segments("vectors", "/scan/vectors", seg, colors, 4.0)
        lines = match_lines_xy(vec, res.matches, vm) if known else np.zeros((0, 2, 2))
        self._segments("matches", "/scan/matches/lines", lines, COLORS["matches"], 1.5)
        mi = np.unique(res.matches.map_index) if known else np.zeros(0, np.int64)
        self._segments(
            "matches",
            "/scan/matches/map",
            np.stack([vm.start_xy[mi], vm.end_xy[mi]], axis=1),
            COLORS["matched_map"],
            5.0,
        )
        x0, y0, x1, y1 = (float(v) for v in res.candidate_box)
        box = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        has_box = np.isfinite(box).all() and x1 > x0 and y1 > y0  # global localization has none
        box_seg = _polyline_segments(box, closed=True) if has_box else np.zeros((0, 2, 2))
        self._segments("candidate", "/scan/candidate", box_seg, COLORS["candidate"], 1.5)
        status = str(res.status)
        own = COLORS["robot"] if status in _TRACKING else STATUS_COLORS.get(status, COLORS["robot"])
        parts = []
        size = max(0.4, ROBOT_PX * self.pixel_m)  # the robot's size, or a symbol that reads at any zoom
        if pose_known(res.predicted_pose) and not np.array_equal(res.predicted_pose, pose):
            parts.append((_robot_outline(res.predicted_pose, size), COLORS["predicted"]))
        if frame.truth_xyt is not None and pose_known(frame.truth_xyt):
            parts.append((_robot_outline(frame.truth_xyt, size), COLORS["truth_pose"]))
        if known:
            parts.append((_robot_outline(pose, size), own))  # last: drawn on top
        robot = np.concatenate([p for p, _ in parts]) if parts else np.zeros((0, 2, 2))
        robot_colors = np.concatenate([np.tile(c, (len(p), 1)) for p, c in parts]) if parts else np.zeros((0, 3))
        self._segments("robot", "/robot", robot, robot_colors, 2.5)
        ell_color = COLORS["ellipse"] if status in _TRACKING else own
        self._segments("ellipse", "/pose/ellipse", self._pose_ellipse(res), ell_color, 2.0)
        if self.visible["endpoint_ellipses"] or self._nodes["endpoint_ellipses"]:
            self._segments(
                "endpoint_ellipses",
                "/scan/endpoint_ellipses",
                self._endpoint_ellipses(vec) if self.visible["endpoint_ellipses"] else np.zeros((0, 2, 2)),
                COLORS["endpoint_ellipses"],
                1.0,
            )

    @staticmethod
    def _pose_ellipse(res: StepResult) -> np.ndarray:
        """The 3-sigma position ellipse and the 3-sigma heading wedge of the pose (none without a
        finite pose and covariance)."""
        cov = np.asarray(res.cov, np.float64)
        if not (pose_known(res.pose) and np.isfinite(cov).all()):
            return np.zeros((0, 2, 2))
        ell = _ellipse_segments(res.pose[:2], cov[:2, :2])
        x, y, th = (float(v) for v in res.pose)
        dth = 3.0 * math.sqrt(max(cov[2, 2], 0.0))
        r = 0.8
        wedge = [
            [[x, y], [x + r * math.cos(th + a), y + r * math.sin(th + a)]]
            for a in (-min(dth, math.pi), min(dth, math.pi))
        ]
        return np.concatenate([ell, np.asarray(wedge)])

    @staticmethod
    def _endpoint_ellipses(vec) -> np.ndarray:
        parts = []
        for xy, cov in ((vec.start_xy, vec.start_cov), (vec.end_xy, vec.end_cov)):
            for p, c in zip(xy, cov):
                parts.append(_polyline_segments(ellipse_xy(p, c, 3.0, 20)))
        return np.concatenate(parts) if parts else np.zeros((0, 2, 2))

    # -- global hypotheses -------------------------------------------------------------------------
    def draw_hypotheses(self, search: GlobalSearch | None, selected: int | None = None) -> None:
        """The hypotheses of a *Where am I?*: each an arrow at its pose with its 3-sigma ellipse and
        a label (rank, score, share of the scan explained); the best in orange and thicker, the
        others purple; ``selected`` (the one the GUI would adopt) also thicker. None: clear them."""
        hyps = () if search is None else search.result.hypotheses
        segs = hypothesis_segments(hyps)
        thick = {0} | ({selected} if selected is not None else set())
        best = [s for i, s in enumerate(segs) if i in thick]
        rest = [s for i, s in enumerate(segs) if i not in thick]
        best_colors = [
            np.tile(COLORS["hypothesis_best"] if i == 0 else COLORS["hypothesis"], (len(s), 1))
            for i, s in enumerate(segs)
            if i in thick
        ]
        cat = lambda parts: np.concatenate(parts) if parts else np.zeros((0, 2, 2))  # noqa: E731
        colors = np.concatenate(best_colors) if best_colors else np.zeros((0, 3))
        self._segments("hypotheses", "/global/best", cat(best), colors, 4.0)
        self._segments("hypotheses", "/global/others", cat(rest), COLORS["hypothesis"], 2.0)
        visible = self.visible["hypotheses"]
        shown = [(i, h) for i, h in enumerate(hyps) if pose_known(h.pose)]
        for n, (i, h) in enumerate(shown):
            text = f"#{i + 1} {h.score:.2f} ({100 * h.explained_fraction:.0f} %)"
            pos = (float(h.pose[0]) + 0.3, float(h.pose[1]) + 0.3, _Z["hypotheses"])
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
        color = COLORS[layer]
        width = 2.5 if layer == "estimated" else 1.5
        while len(xy) - st.drawn > self.chunk:
            a, b = st.drawn, st.drawn + self.chunk
            self._segments(layer, f"/traj/{layer}/c{st.chunks}", _polyline_segments(xy[a : b + 1]), color, width)
            st.drawn, st.chunks = b, st.chunks + 1
        self._segments(layer, f"/traj/{layer}/head", _polyline_segments(xy[st.drawn :]), color, width)

    def draw_ab(self, a_xy: np.ndarray | None, b_xy: np.ndarray | None) -> None:
        """The trajectories of an A/B comparison (None: none)."""
        for key, xy in (("ab_a", a_xy), ("ab_b", b_xy)):
            seg = _polyline_segments(xy[np.isfinite(xy).all(axis=1)]) if xy is not None else np.zeros((0, 2, 2))
            self._segments("ab", f"/ab/{key}", seg, COLORS[key], 2.5)


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name) or "layer"
