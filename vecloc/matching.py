"""Step 2: vector matching (paper Sec. 2.3, Table 4).

Candidate map vectors are those inside psi_G: the sensing rectangle psi_L grown by the odometry
error bounds (delta_x, delta_y, delta_phi), transformed to the map at the predicted pose and
simplified to an axis-aligned box, looked up in the map's grid index. Each scan vector (already
in the map frame) is matched to the candidate of the same direction that minimises the end-point
distance of eq. 7-8, if that distance is under the threshold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from vecloc.extraction import ScanVectors
from vecloc.params import MatchingParams
from vecloc.spatial import _cell_range
from vecloc.vmap import VectorMap

__all__ = [
    "Matches",
    "candidate_box",
    "explained_fraction",
    "explained_fraction_in",
    "match_full_search",
    "match_points",
    "match_vectors",
    "segment_distance2",
]


@dataclass(frozen=True, eq=False)
class Matches:
    """Matched pairs H = {<s_i, m_j>}: ``scan_index[k]`` is matched to ``map_index[k]``.

    ``distance2_m2[k]`` is dist^2(s_i, m_j) of eq. 7; ``n_candidates`` the size of M'.
    """

    scan_index: np.ndarray
    map_index: np.ndarray
    distance2_m2: np.ndarray
    n_candidates: int

    def __len__(self) -> int:
        return int(self.scan_index.shape[0])

    def subset(self, keep: np.ndarray) -> Matches:
        return Matches(self.scan_index[keep], self.map_index[keep], self.distance2_m2[keep], self.n_candidates)


def candidate_box(
    pose_xyt,
    params: MatchingParams,
    *,
    max_range_m: float,
    fov_min_rad: float = -math.pi / 2,
    fov_max_rad: float = math.pi / 2,
    grow_x_m: float = 0.0,
    grow_y_m: float = 0.0,
    grow_phi_rad: float = 0.0,
) -> np.ndarray:
    """psi_G: (xmin, ymin, xmax, ymax) [m] in the map frame.

    ``grow_*`` add to the odometry error bounds delta_x, delta_y, delta_phi (the tracker widens
    the region with its predicted uncertainty).

    psi_L is the bounding rectangle of the sensing sector (and the sensor origin) in the robot
    frame, grown by delta_x and delta_y; its corners are rotated by the predicted heading +-
    delta_phi (and swept along the arcs in between) and translated to the predicted position;
    psi_G is their axis-aligned bounding box.
    """
    return _candidate_box(
        np.asarray(pose_xyt, np.float64),
        params.odom_error_x_m + grow_x_m,
        params.odom_error_y_m + grow_y_m,
        min(params.odom_error_phi_rad + grow_phi_rad, math.pi),
        float(max_range_m),
        float(fov_min_rad),
        float(fov_max_rad),
    )


@nb.njit(cache=True)
def _candidate_box(pose, ex, ey, ephi, max_range, fov_min, fov_max):
    # the sector's extreme points: the origin, its two edge rays, and any axis direction inside it
    x0 = min(0.0, max_range * math.cos(fov_min), max_range * math.cos(fov_max))
    x1 = max(0.0, max_range * math.cos(fov_min), max_range * math.cos(fov_max))
    y0 = min(0.0, max_range * math.sin(fov_min), max_range * math.sin(fov_max))
    y1 = max(0.0, max_range * math.sin(fov_min), max_range * math.sin(fov_max))
    for k in range(-4, 5):
        a = k * math.pi / 2
        if fov_min < a < fov_max:
            x0 = min(x0, max_range * math.cos(a))
            x1 = max(x1, max_range * math.cos(a))
            y0 = min(y0, max_range * math.sin(a))
            y1 = max(y1, max_range * math.sin(a))
    x0 -= ex
    x1 += ex
    y0 -= ey
    y1 += ey
    cx = np.array([x0, x1, x1, x0])
    cy = np.array([y0, y0, y1, y1])
    box = np.array([np.inf, np.inf, -np.inf, -np.inf])
    for dphi in (-ephi, 0.0, ephi):
        c = math.cos(pose[2] + dphi)
        s = math.sin(pose[2] + dphi)
        for q in range(4):
            gx = pose[0] + c * cx[q] - s * cy[q]
            gy = pose[1] + s * cx[q] + c * cy[q]
            box[0] = min(box[0], gx)
            box[1] = min(box[1], gy)
            box[2] = max(box[2], gx)
            box[3] = max(box[3], gy)
    if ephi > 0.0:
        # between -delta_phi and +delta_phi the corners sweep arcs: grow by the arcs' sagitta
        r = 0.0
        for q in range(4):
            r = max(r, math.hypot(cx[q], cy[q]))
        grow = r * (1.0 - math.cos(min(ephi, math.pi) / 2.0))
        box[0] -= grow
        box[1] -= grow
        box[2] += grow
        box[3] += grow
    return box


@nb.njit(cache=True, inline="always")
def _point_seg_d2(rx, ry, q1x, q1y, q2x, q2y):
    """eq. 8: min over lambda in [0, 1] of |r - ((1 - lambda) q1 + lambda q2)|^2."""
    ex = q2x - q1x
    ey = q2y - q1y
    a = ex * ex + ey * ey
    b = -2.0 * ((rx - q1x) * ex + (ry - q1y) * ey)
    c = (rx - q1x) * (rx - q1x) + (ry - q1y) * (ry - q1y)
    lam = -b / (2.0 * a) if a > 0.0 else 0.0
    if lam < 0.0:
        lam = 0.0
    elif lam > 1.0:
        lam = 1.0
    return max(a * lam * lam + b * lam + c, 0.0)


@nb.njit(cache=True, inline="always")
def _expected_d2(p_s, p_e, pose, m_s, m_e, u, cov_xy, var_theta) -> float:
    """The expected dist^2 (eq. 7) of a true pair from the predicted pose's uncertainty: the end points
    ``p`` (map frame; q = p - the pose's position) against the map segment m_s -> m_e (direction ``u``).
    The position moves both across the segment. A turn dtheta moves an end point beside the segment
    across it by dtheta (q . u), and one beyond an end of it by up to dtheta |q|."""
    nx = -u[1]
    ny = u[0]
    var_n = nx * nx * cov_xy[0, 0] + 2.0 * nx * ny * cov_xy[0, 1] + ny * ny * cov_xy[1, 1]
    ln = (m_e[0] - m_s[0]) * u[0] + (m_e[1] - m_s[1]) * u[1]
    turn = 0.0
    for k in range(2):
        px, py = (p_s[0], p_s[1]) if k == 0 else (p_e[0], p_e[1])
        qx = px - pose[0]
        qy = py - pose[1]
        t = (px - m_s[0]) * u[0] + (py - m_s[1]) * u[1]
        if 0.0 <= t <= ln:
            a = qx * u[0] + qy * u[1]
            turn += a * a
        else:
            turn += qx * qx + qy * qy
    return 2.0 * var_n + turn * var_theta


@nb.njit(cache=True)
def _match(
    pose,
    s_start_r,
    s_end_r,
    cand,
    m_start,
    m_end,
    m_dir,
    max_angle,
    max_d2,
    cov_xy,
    var_theta,
    k2,
    cap_d2,
    out_map,
    out_d2,
):
    """Scan vectors given in the robot frame are placed at ``pose`` (x, y, theta) on the fly.

    A pair is accepted when dist^2 (eq. 7) is under ``max_d2``, or under ``k2`` times its
    expected value from the predicted pose uncertainty (:func:`_expected_d2`): 2 n^T cov_xy n
    across the map vector (normal n) for the position; for the heading, a turn dtheta moves an end
    point q (from the robot, map axes) by dtheta q^perp, whose part across the map vector (direction
    u) is dtheta (q . u). A wall seen head-on hardly moves across itself when the heading is
    uncertain; one seen at a grazing angle far away does, and an end point beyond either end of the
    map vector may move off it by the whole dtheta |q|. A robot whose position along a corridor has
    drifted still matches the next door jamb, and one whose heading is uncertain still matches far walls,
    while the gate stays as tight as the prediction is; it never grows beyond ``cap_d2``.
    """
    n_s = s_start_r.shape[0]
    cos_gate = np.cos(max_angle)
    widest = max(max_d2, cap_d2) if k2 > 0.0 else max_d2  # no gate is wider
    c = np.cos(pose[2])
    s = np.sin(pose[2])
    s_start = np.empty((n_s, 2))
    s_end = np.empty((n_s, 2))
    for i in range(n_s):
        s_start[i, 0] = pose[0] + c * s_start_r[i, 0] - s * s_start_r[i, 1]
        s_start[i, 1] = pose[1] + s * s_start_r[i, 0] + c * s_start_r[i, 1]
        s_end[i, 0] = pose[0] + c * s_end_r[i, 0] - s * s_end_r[i, 1]
        s_end[i, 1] = pose[1] + s * s_end_r[i, 0] + c * s_end_r[i, 1]
    for i in range(n_s):
        dx = s_end[i, 0] - s_start[i, 0]
        dy = s_end[i, 1] - s_start[i, 1]
        norm = np.sqrt(dx * dx + dy * dy)
        best = np.inf
        arg = -1
        if norm > 0.0:
            ux = dx / norm
            uy = dy / norm
            for p in range(cand.shape[0]):
                j = cand[p]
                # direction gate: |angle(s_i) - angle(m_j)| under the threshold (as a cosine)
                if ux * m_dir[j, 0] + uy * m_dir[j, 1] < cos_gate:
                    continue
                # eq. 7: both end points to the map segment (the start alone rules out most candidates)
                d2 = _point_seg_d2(s_start[i, 0], s_start[i, 1], m_start[j, 0], m_start[j, 1], m_end[j, 0], m_end[j, 1])
                if d2 >= min(widest, best):
                    continue
                d2 += _point_seg_d2(s_end[i, 0], s_end[i, 1], m_start[j, 0], m_start[j, 1], m_end[j, 0], m_end[j, 1])
                if d2 >= best:
                    continue
                gate = max_d2
                if d2 >= gate and k2 > 0.0:
                    exp_d2 = _expected_d2(s_start[i], s_end[i], pose, m_start[j], m_end[j], m_dir[j], cov_xy, var_theta)
                    gate = max(gate, min(k2 * exp_d2, cap_d2))
                if d2 < gate:
                    best = d2
                    arg = j
        out_map[i] = arg
        out_d2[i] = best


_IDENTITY = np.zeros(3)
_NO_COV = np.zeros((2, 2))


def _run(
    vectors: ScanVectors,
    vm: VectorMap,
    cand: np.ndarray,
    max_angle_rad: float,
    max_distance_m: float,
    pose=_IDENTITY,
    cov_xy=_NO_COV,
    gate_sigma: float = 0.0,
    var_theta: float = 0.0,
    max_gate_m: float = math.inf,
) -> Matches:
    k = len(vectors)
    out_map = np.empty(k, np.int64)
    out_d2 = np.empty(k)
    if k:
        _match(
            np.asarray(pose, np.float64),
            vectors.start_xy,
            vectors.end_xy,
            cand,
            vm.start_xy,
            vm.end_xy,
            vm.unit_directions,
            max_angle_rad,
            max_distance_m**2,
            np.asarray(cov_xy, np.float64),
            float(var_theta),
            gate_sigma**2,
            max_gate_m**2,
            out_map,
            out_d2,
        )
    ok = out_map >= 0
    return Matches(np.flatnonzero(ok), out_map[ok], out_d2[ok], int(cand.shape[0]))


def match_vectors(
    vectors_map: ScanVectors,
    vm: VectorMap,
    box: np.ndarray,
    params: MatchingParams,
    *,
    max_distance_m: float | None = None,
) -> Matches:
    """Match scan vectors (already in the map frame) to the map vectors inside ``box`` (psi_G)."""
    cand = vm.index.query_box(box)
    d = params.max_distance_m if max_distance_m is None else max_distance_m
    return _run(vectors_map, vm, cand, params.max_angle_rad, d)


def match_at(
    vectors: ScanVectors,
    pose_xyt,
    vm: VectorMap,
    cand: np.ndarray,
    max_angle_rad: float,
    max_distance_m: float,
    *,
    cov_xy=None,
    gate_sigma: float = 0.0,
    var_theta: float = 0.0,
    max_gate_m: float = math.inf,
) -> Matches:
    """Match robot-frame scan vectors placed at ``pose_xyt`` against the candidate ids ``cand``.

    With ``cov_xy`` (the predicted position covariance, 2 x 2), ``var_theta`` (the predicted
    heading variance [rad^2]) and ``gate_sigma`` > 0 the distance gate also widens to
    ``gate_sigma`` standard deviations of the end points' predicted displacement across each map
    vector, up to ``max_gate_m`` (on sqrt(dist^2) of eq. 7).
    """
    cov = _NO_COV if cov_xy is None else cov_xy
    return _run(vectors, vm, cand, max_angle_rad, max_distance_m, pose_xyt, cov, gate_sigma, var_theta, max_gate_m)


def match_full_search(vectors_map: ScanVectors, vm: VectorMap, params: MatchingParams) -> Matches:
    """The same matching against every map vector (no candidate region): the comparison method."""
    return _run(vectors_map, vm, np.arange(len(vm), dtype=np.int64), params.max_angle_rad, params.max_distance_m)


def segment_distance2(r_xy: np.ndarray, q1_xy: np.ndarray, q2_xy: np.ndarray) -> float:
    """eq. 8 for one point and one segment (for tests and tools)."""
    return float(_point_seg_d2(r_xy[0], r_xy[1], q1_xy[0], q1_xy[1], q2_xy[0], q2_xy[1]))


@nb.njit(cache=True)
def _explained(pose, pts, cand, m_start, m_end, d2_max):
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    n = pts.shape[0]
    hit = 0
    for i in range(n):
        gx = pose[0] + c * pts[i, 0] - s * pts[i, 1]
        gy = pose[1] + s * pts[i, 0] + c * pts[i, 1]
        for p in range(cand.shape[0]):
            j = cand[p]
            if _point_seg_d2(gx, gy, m_start[j, 0], m_start[j, 1], m_end[j, 0], m_end[j, 1]) < d2_max:
                hit += 1
                break
    return hit


def explained_fraction(points_xy: np.ndarray, pose_xyt, vm: VectorMap, cand: np.ndarray, distance_m: float) -> float:
    """Share of the robot-frame scan points that lie within ``distance_m`` of a map vector when placed at ``pose_xyt``.

    This is how much of the scan the map explains: near 1 in an empty building, lower with clutter,
    and near 0 at a wrong pose. ``cand`` are the map vector ids to test (the candidate region's).
    NaN for a scan without points.
    """
    pts = np.ascontiguousarray(points_xy, np.float64).reshape(-1, 2)
    if pts.shape[0] == 0:
        return math.nan
    hit = _explained(np.asarray(pose_xyt, np.float64), pts, cand, vm.start_xy, vm.end_xy, float(distance_m) ** 2)
    return hit / pts.shape[0]


@nb.njit(cache=True)
def _explained_grid(pose, pts, box, lo, cell, nx, ny, cell_start, cell_items, bbox, m_start, m_end, d_max):
    """:func:`_explained` over the segments whose bounding box overlaps ``box`` (the ids
    ``GridIndex.query_box(box)`` returns), each point testing only the grid cells within ``d_max``."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    d2_max = d_max * d_max
    hit = 0
    for i in range(pts.shape[0]):
        gx = pose[0] + c * pts[i, 0] - s * pts[i, 1]
        gy = pose[1] + s * pts[i, 0] + c * pts[i, 1]
        i0 = _cell_range(gx - d_max, lo[0], cell, nx)
        i1 = _cell_range(gx + d_max, lo[0], cell, nx)
        j0 = _cell_range(gy - d_max, lo[1], cell, ny)
        j1 = _cell_range(gy + d_max, lo[1], cell, ny)
        found = False
        for jc in range(j0, j1 + 1):
            for p in range(cell_start[jc * nx + i0], cell_start[jc * nx + i1 + 1]):
                j = cell_items[p]
                if not (
                    bbox[j, 2] >= box[0] and bbox[j, 0] <= box[2] and bbox[j, 3] >= box[1] and bbox[j, 1] <= box[3]
                ):
                    continue
                if _point_seg_d2(gx, gy, m_start[j, 0], m_start[j, 1], m_end[j, 0], m_end[j, 1]) < d2_max:
                    found = True
                    break
            if found:
                break
        if found:
            hit += 1
    return hit


def explained_fraction_in(points_xy: np.ndarray, pose_xyt, vm: VectorMap, box: np.ndarray, distance_m: float) -> float:
    """:func:`explained_fraction` with the map vectors of the candidate region ``box`` (xmin, ymin,
    xmax, ymax), the same figure as with ``cand = vm.index.query_box(box)``, found through the map's grid index."""
    pts = np.ascontiguousarray(points_xy, np.float64).reshape(-1, 2)
    if pts.shape[0] == 0:
        return math.nan
    g = vm.index
    hit = _explained_grid(
        np.asarray(pose_xyt, np.float64), pts, np.asarray(box, np.float64), g.origin_xy, g.cell_m, g.n_cells_xy[0],
        g.n_cells_xy[1], g.cell_start, g.cell_items, g.seg_bbox, vm.start_xy, vm.end_xy, float(distance_m),
    )  # fmt: skip
    return hit / pts.shape[0]


@nb.njit(cache=True)
def _point_pairs(pose, pts, cand, m_start, m_end, m_dir, max_d2, out_map, out_d2):
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    for i in range(pts.shape[0]):
        gx = pose[0] + c * pts[i, 0] - s * pts[i, 1]
        gy = pose[1] + s * pts[i, 0] + c * pts[i, 1]
        best = max_d2
        arg = -1
        for p in range(cand.shape[0]):
            j = cand[p]
            # the map vector must face the sensor (free space on its left)
            if m_dir[j, 0] * (pose[1] - m_start[j, 1]) - m_dir[j, 1] * (pose[0] - m_start[j, 0]) <= 0.0:
                continue
            d2 = _point_seg_d2(gx, gy, m_start[j, 0], m_start[j, 1], m_end[j, 0], m_end[j, 1])
            if d2 < best:
                best = d2
                arg = j
        out_map[i] = arg
        out_d2[i] = best


@nb.njit(cache=True)
def _point_pairs_grid(
    pose, pts, rank, lo, cell, nx, ny, cell_start, cell_items, m_start, m_end, m_dir, max_d2, out_map, out_d2
):
    """:func:`_point_pairs` through the map's grid: each point tests only the candidates (``rank[j]``:
    the place of vector j among the candidates, -1 if it is not one) in the grid cells within the
    gate; equal distances go to the earlier candidate, as the full loop has it."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    d_max = math.sqrt(max_d2)
    for i in range(pts.shape[0]):
        gx = pose[0] + c * pts[i, 0] - s * pts[i, 1]
        gy = pose[1] + s * pts[i, 0] + c * pts[i, 1]
        best = max_d2
        arg = -1
        i0 = _cell_range(gx - d_max, lo[0], cell, nx)
        i1 = _cell_range(gx + d_max, lo[0], cell, nx)
        j0 = _cell_range(gy - d_max, lo[1], cell, ny)
        j1 = _cell_range(gy + d_max, lo[1], cell, ny)
        for jc in range(j0, j1 + 1):
            for p in range(cell_start[jc * nx + i0], cell_start[jc * nx + i1 + 1]):
                j = cell_items[p]
                if rank[j] < 0:
                    continue
                # the map vector must face the sensor (free space on its left)
                if m_dir[j, 0] * (pose[1] - m_start[j, 1]) - m_dir[j, 1] * (pose[0] - m_start[j, 0]) <= 0.0:
                    continue
                d2 = _point_seg_d2(gx, gy, m_start[j, 0], m_start[j, 1], m_end[j, 0], m_end[j, 1])
                if d2 < best or (d2 == best and arg >= 0 and rank[j] < rank[arg]):
                    best = d2
                    arg = j
        out_map[i] = arg
        out_d2[i] = best


def match_points(points_xy: np.ndarray, pose_xyt, vm: VectorMap, cand: np.ndarray, max_distance_m: float) -> Matches:
    """Each robot-frame scan point placed at ``pose_xyt`` paired with the nearest candidate map
    vector that faces the sensor, if within ``max_distance_m`` (``scan_index`` indexes the points).

    The fallback of step 2 where a scan holds too few vectors (a hall of pillars and far walls).
    Each point tests the candidates in the map's grid cells within the gate only (the same pairs
    as testing every candidate: :func:`match_points_all`).
    """
    pts = np.ascontiguousarray(points_xy, np.float64).reshape(-1, 2)
    out_map = np.empty(pts.shape[0], np.int64)
    out_d2 = np.empty(pts.shape[0])
    if pts.shape[0]:
        cand = np.asarray(cand, np.int64)
        rank = np.full(len(vm), -1, np.int64)
        rank[cand] = np.arange(cand.shape[0])  # ids are unique (GridIndex.query_box)
        g = vm.index
        _point_pairs_grid(
            np.asarray(pose_xyt, np.float64), pts, rank, g.origin_xy, g.cell_m, g.n_cells_xy[0], g.n_cells_xy[1],
            g.cell_start, g.cell_items, vm.start_xy, vm.end_xy, vm.unit_directions, float(max_distance_m) ** 2,
            out_map, out_d2,
        )  # fmt: skip
    ok = out_map >= 0
    return Matches(np.flatnonzero(ok), out_map[ok], out_d2[ok], int(cand.shape[0]))


def match_points_all(
    points_xy: np.ndarray, pose_xyt, vm: VectorMap, cand: np.ndarray, max_distance_m: float
) -> Matches:
    """:func:`match_points` testing every candidate for every point (the reference it is checked against)."""
    pts = np.ascontiguousarray(points_xy, np.float64).reshape(-1, 2)
    out_map = np.empty(pts.shape[0], np.int64)
    out_d2 = np.empty(pts.shape[0])
    if pts.shape[0]:
        _point_pairs(
            np.asarray(pose_xyt, np.float64),
            pts,
            cand,
            vm.start_xy,
            vm.end_xy,
            vm.unit_directions,
            float(max_distance_m) ** 2,
            out_map,
            out_d2,
        )
    ok = out_map >= 0
    return Matches(np.flatnonzero(ok), out_map[ok], out_d2[ok], int(cand.shape[0]))
