"""The scene's geometry as arrays: arrowheads, free-side ticks, match lines, the robot's outline,
3-sigma ellipses and the global hypotheses' symbols, all (K, 4) segments x0, y0, x1, y1 [m] in the
map frame (no viser here), and the size of a screen pixel at a camera's zoom."""

from __future__ import annotations

import math

import numpy as np

from app.state import pose_known
from vecloc.geometry import ellipse_xy
from vecloc.vmap import VectorMap

__all__ = [
    "arrowheads_xy",
    "ellipse_segments",
    "endpoint_ellipse_segments",
    "free_side_ticks_xy",
    "hypothesis_segments",
    "match_lines_xy",
    "pixel_size_m",
    "polyline_segments",
    "pose_ellipse_segments",
    "robot_outline",
    "to3",
]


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


def polyline_segments(xy: np.ndarray, closed: bool = False) -> np.ndarray:
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if closed and len(xy) > 1:
        xy = np.vstack([xy, xy[:1]])
    if len(xy) < 2:
        return np.zeros((0, 2, 2))
    return np.stack([xy[:-1], xy[1:]], axis=1)


def robot_outline(pose, size_m: float = 0.4) -> np.ndarray:
    x, y, th = (float(v) for v in pose)
    c, s = math.cos(th), math.sin(th)
    body = np.array(
        [[size_m, 0.0], [-0.55 * size_m, 0.5 * size_m], [-0.3 * size_m, 0.0], [-0.55 * size_m, -0.5 * size_m]]
    )
    pts = body @ np.array([[c, s], [-s, c]]) + [x, y]
    return polyline_segments(pts, closed=True)


def ellipse_segments(xy, cov_xy, sigma: float = 3.0, n: int = 48) -> np.ndarray:
    """Segments of the ``sigma`` ellipse of a position covariance (none when it is not finite)."""
    cov_xy = np.asarray(cov_xy, np.float64)
    if not (pose_known(xy) and np.isfinite(cov_xy).all()):
        return np.zeros((0, 2, 2))
    return polyline_segments(ellipse_xy(np.asarray(xy, np.float64), cov_xy, sigma, n), closed=False)


def hypothesis_segments(hypotheses, size_m: float = 0.5) -> list[np.ndarray]:
    """Per hypothesis (pose, cov): its outline (an arrow of ``size_m`` along its heading) and its
    3-sigma position ellipse, as (K, 2, 2) segments; hypotheses without a finite pose give none."""
    out = []
    for h in hypotheses:
        pose = np.asarray(h.pose, np.float64)
        if not pose_known(pose):
            out.append(np.zeros((0, 2, 2)))
            continue
        out.append(np.concatenate([robot_outline(pose, size_m), ellipse_segments(pose[:2], np.asarray(h.cov)[:2, :2])]))
    return out


def to3(seg_xy: np.ndarray, z: float) -> np.ndarray:
    seg = np.asarray(seg_xy, np.float32).reshape(-1, 2, 2)
    out = np.empty((seg.shape[0], 2, 3), np.float32)
    out[..., :2] = seg
    out[..., 2] = z
    return out


def pose_ellipse_segments(pose, cov) -> np.ndarray:
    """The 3-sigma position ellipse and the 3-sigma heading wedge of a pose (none without a finite
    pose and covariance)."""
    cov = np.asarray(cov, np.float64)
    if not (pose_known(pose) and np.isfinite(cov).all()):
        return np.zeros((0, 2, 2))
    ell = ellipse_segments(np.asarray(pose, np.float64)[:2], cov[:2, :2])
    x, y, th = (float(v) for v in pose)
    dth = 3.0 * math.sqrt(max(cov[2, 2], 0.0))
    r = 0.8
    wedge = [
        [[x, y], [x + r * math.cos(th + a), y + r * math.sin(th + a)]] for a in (-min(dth, math.pi), min(dth, math.pi))
    ]
    return np.concatenate([ell, np.asarray(wedge)])


def endpoint_ellipse_segments(vec) -> np.ndarray:
    """The 3-sigma ellipses of the scan vectors' end points (``vec``: vectors in the map frame)."""
    parts = []
    for xy, cov in ((vec.start_xy, vec.start_cov), (vec.end_xy, vec.end_cov)):
        for p, c in zip(xy, cov):
            parts.append(polyline_segments(ellipse_xy(p, c, 3.0, 20)))
    return np.concatenate(parts) if parts else np.zeros((0, 2, 2))
