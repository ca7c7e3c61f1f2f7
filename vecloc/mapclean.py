"""Orientation and clean-up of map vectors, as pure functions over segment arrays.

The paper's map (Sec. 2.1) is a set of directed vectors q1 -> q2 with the free space on their
left. CAD drawings carry no such convention, so this module turns drawn lines into map vectors:

- :func:`orient_outlines`: closed outlines (rooms, pillars, furniture) are turned by nesting and
  winding: a room faces inward (counter-clockwise), an obstacle faces outward (clockwise).
- :func:`orient_from_seeds`: every vector that bounds the free space holding a seed point is turned
  to face it; vectors seen from both sides can get an opposite twin.
- :func:`clean_segments`: drops zero-length and duplicate vectors, merges collinear touching or
  overlapping ones, optionally splits at intersections, and reports what changed.

Segments are (M, 4) arrays ``x1, y1, x2, y2`` [m]; ``loop_ids`` (M,) give the closed outline a
segment belongs to (-1: none), its segments in drawing order.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numba as nb
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vecloc.errors import MapError, ParameterError
from vecloc.geometry import line_crossings
from vecloc.spatial import build_grid_index

__all__ = [
    "CleanParams",
    "CleanReport",
    "CleanResult",
    "OrientResult",
    "add_twins",
    "candidate_pairs",
    "clean_segments",
    "drop_duplicates",
    "drop_zero_length",
    "line_crossings",
    "loop_signed_areas",
    "merge_collinear",
    "merge_collinear_groups",
    "orient_from_seeds",
    "orient_outlines",
    "points_in_polygon",
    "reverse_segments",
    "split_at_intersections",
]


# -- parameters and results ----------------------------------------------------------------------
@dataclass(frozen=True)
class CleanParams:
    """Tolerances of the clean-up. Distances [m], angles [rad]."""

    dist_tol_m: float = 0.002  # end points closer than this are the same point
    angle_tol_rad: float = math.radians(0.5)  # vectors closer in direction than this are parallel
    merge_collinear: bool = True
    split_intersections: bool = False

    def __post_init__(self) -> None:
        if not (0.0 < self.dist_tol_m <= 1.0) or not math.isfinite(self.dist_tol_m):
            raise ParameterError(f"dist_tol_m must be in (0, 1] m, got {self.dist_tol_m}")
        if not (0.0 < self.angle_tol_rad <= math.radians(10.0)):
            raise ParameterError(f"angle_tol_rad must be in (0, 10 deg], got {self.angle_tol_rad}")


@dataclass(frozen=True)
class CleanReport:
    """What :func:`clean_segments` changed (counts of vectors)."""

    input_vectors: int
    zero_length: int  # dropped: shorter than dist_tol_m
    duplicates: int  # dropped: same end points (within dist_tol_m) and same direction
    merged_removed: int  # vectors that disappeared by merging collinear touching or overlapping ones
    split_added: int  # extra vectors created by splitting at intersections
    output_vectors: int

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class CleanResult:
    segments_m: np.ndarray  # (M', 4)
    layer_ids: np.ndarray  # (M',) int32
    report: CleanReport


@dataclass(frozen=True)
class OrientResult:
    segments_m: np.ndarray  # (M', 4)
    layer_ids: np.ndarray  # (M',) int32
    loop_ids: np.ndarray  # (M',) int64, -1 outside closed outlines
    report: dict  # counts, JSON-ready


# -- small geometric helpers ---------------------------------------------------------------------
def _as_segments(segments) -> np.ndarray:
    seg = np.asarray(segments, np.float64)
    if seg.ndim != 2 or seg.shape[1] != 4:
        raise MapError(f"segments must be an (M, 4) array, got shape {seg.shape}")
    return seg


def _layers(layer_ids, m: int) -> np.ndarray:
    if layer_ids is None:
        return np.zeros(m, np.int32)
    ids = np.asarray(layer_ids, np.int32)
    if ids.shape != (m,):
        raise MapError("layer_ids must have one entry per segment")
    return ids


def reverse_segments(segments: np.ndarray) -> np.ndarray:
    """The same segments pointing the other way (free side swapped)."""
    seg = _as_segments(segments)
    return seg[:, [2, 3, 0, 1]]


def loop_signed_areas(segments: np.ndarray, loop_ids: np.ndarray, n_loops: int) -> np.ndarray:
    """Shoelace area of each closed outline [m^2]; > 0 when counter-clockwise (interior on the left)."""
    seg = _as_segments(segments)
    ids = np.asarray(loop_ids)
    m = ids >= 0
    cross = seg[m, 0] * seg[m, 3] - seg[m, 2] * seg[m, 1]
    return 0.5 * np.bincount(ids[m], weights=cross, minlength=n_loops)


def points_in_polygon(points_xy: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Even-odd rule: which of the (N, 2) points lie inside the polygon given by its (K, 4) edges."""
    p = np.asarray(points_xy, np.float64).reshape(-1, 2)
    x1, y1, x2, y2 = (edges[:, k][None, :] for k in range(4))
    px, py = p[:, 0:1], p[:, 1:2]
    straddle = (y1 > py) != (y2 > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
    return (np.count_nonzero(straddle & (px < x_cross), axis=1) % 2) == 1


def _point_segment_distance(p_xy: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Distance from one point to each segment [m]."""
    a, d = seg[:, 0:2], seg[:, 2:4] - seg[:, 0:2]
    t = np.clip(np.einsum("ij,ij->i", p_xy - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0.0, 1.0)
    return np.hypot(*(a + t[:, None] * d - p_xy).T)


def _crosses_any(p_xy: np.ndarray, q_xy: np.ndarray, seg: np.ndarray) -> bool:
    """Whether the straight line p -> q crosses or touches any segment."""
    r = q_xy - p_xy
    a, s = seg[:, 0:2] - p_xy, seg[:, 2:4] - seg[:, 0:2]
    den = r[0] * s[:, 1] - r[1] * s[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (a[:, 0] * s[:, 1] - a[:, 1] * s[:, 0]) / den
        u = (a[:, 0] * r[1] - a[:, 1] * r[0]) / den
    return bool(np.any((np.abs(den) > 1e-15) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)))


def _ray_distances(origin_xy: np.ndarray, dirs_xy: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """(R, M) distance along each unit ray (R, 2) from one origin to each segment it crosses [m], inf if none."""
    if seg.shape[0] == 0:
        return np.full((dirs_xy.shape[0], 0), np.inf)
    a = seg[:, 0:2] - origin_xy  # (M, 2)
    b = seg[:, 2:4] - seg[:, 0:2]
    dx, dy = dirs_xy[:, 0:1], dirs_xy[:, 1:2]  # (R, 1)
    denom = dx * b[None, :, 1] - dy * b[None, :, 0]  # cross(d, b)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (a[None, :, 0] * b[None, :, 1] - a[None, :, 1] * b[None, :, 0]) / denom  # along the ray
        u = (a[None, :, 0] * dy - a[None, :, 1] * dx) / denom  # along the segment
    ok = (np.abs(denom) > 1e-15) & (s > 0) & (u >= 0) & (u <= 1)
    return np.where(ok, s, np.inf)


# -- candidate pairs (segments that come within a tolerance of each other) -----------------------
#: more pairs of touching or crossing vectors than this is no floor plan (hatching, text, a point
#: cloud drawn as lines): clean-up refuses such a map instead of running out of memory
MAX_PAIRS = 5_000_000
_MAX_CELLS_PER_AXIS = 2048


@nb.njit(cache=True)
def _cell_of(v, o, cell, n):
    i = int(np.floor((v - o) / cell))
    if i < 0:
        return 0
    if i >= n:
        return n - 1
    return i


@nb.njit(cache=True)
def _register(seg, lo, cell, nx, ny, grow, fill, cell_start, items):
    """Cells (ids j * nx + i) the capsule of radius ``grow`` around each segment meets (a superset).

    Walks the segment along its major axis one cell column (or row) at a time, so a long segment
    is registered in O(length / cell) cells, not in every cell of its bounding box. With
    ``fill`` False only counts cells into ``cell_start[c + 1]``; with ``fill`` True writes ``items``.
    """
    # a capsule point q in this column is within grow of a segment point s at most grow away in x,
    # so q.y is within grow + |slope| * grow <= 2 grow (|slope| <= 1) of the column's y range
    g = 2.0 * grow
    for s in range(seg.shape[0]):
        x1, y1, x2, y2 = seg[s, 0], seg[s, 1], seg[s, 2], seg[s, 3]
        steep = abs(y2 - y1) > abs(x2 - x1)
        if steep:  # walk rows: swap the roles of x and y
            x1, y1, x2, y2 = y1, x1, y2, x2
        if x2 < x1:
            x1, y1, x2, y2 = x2, y2, x1, y1
        slope = (y2 - y1) / (x2 - x1) if x2 > x1 else 0.0
        o_a, o_b = (lo[1], lo[0]) if steep else (lo[0], lo[1])
        n_a, n_b = (ny, nx) if steep else (nx, ny)
        a0 = _cell_of(x1 - grow, o_a, cell, n_a)
        a1 = _cell_of(x2 + grow, o_a, cell, n_a)
        for a in range(a0, a1 + 1):
            xa = min(max(o_a + a * cell, x1), x2)
            xb = min(max(o_a + (a + 1) * cell, x1), x2)
            ya = y1 + slope * (xa - x1)
            yb = y1 + slope * (xb - x1)
            b0 = _cell_of(min(ya, yb) - g, o_b, cell, n_b)
            b1 = _cell_of(max(ya, yb) + g, o_b, cell, n_b)
            for b in range(b0, b1 + 1):
                c = a * nx + b if steep else b * nx + a
                if fill:
                    items[cell_start[c]] = s
                    cell_start[c] += 1
                else:
                    cell_start[c + 1] += 1


@nb.njit(cache=True)
def _point_seg_d2(px, py, ax, ay, bx, by):
    """Squared distance from point p to segment a-b, and the parameter of the nearest point."""
    dx, dy = bx - ax, by - ay
    dd = dx * dx + dy * dy
    t = 0.0
    if dd > 0.0:
        t = min(max(((px - ax) * dx + (py - ay) * dy) / dd, 0.0), 1.0)
    ex, ey = ax + t * dx - px, ay + t * dy - py
    return ex * ex + ey * ey, t


@nb.njit(cache=True)
def _near_point(seg, i, j):
    """Squared distance between segments i and j, and a point of segment i nearest to j.

    Deterministic in (i, j): every grid cell that holds both computes the same point.
    """
    ax, ay, bx, by = seg[i, 0], seg[i, 1], seg[i, 2], seg[i, 3]
    cx, cy, ex, ey = seg[j, 0], seg[j, 1], seg[j, 2], seg[j, 3]
    rx, ry, sx, sy = bx - ax, by - ay, ex - cx, ey - cy
    den = rx * sy - ry * sx
    if den != 0.0:
        qx, qy = cx - ax, cy - ay
        t = (qx * sy - qy * sx) / den
        w = (qx * ry - qy * rx) / den
        if 0.0 <= t <= 1.0 and 0.0 <= w <= 1.0:
            return 0.0, ax + t * rx, ay + t * ry
    best, px, py = np.inf, ax, ay
    d, _ = _point_seg_d2(ax, ay, cx, cy, ex, ey)
    if d < best:
        best, px, py = d, ax, ay
    d, _ = _point_seg_d2(bx, by, cx, cy, ex, ey)
    if d < best:
        best, px, py = d, bx, by
    d, t = _point_seg_d2(cx, cy, ax, ay, bx, by)
    if d < best:
        best, px, py = d, ax + t * rx, ay + t * ry
    d, t = _point_seg_d2(ex, ey, ax, ay, bx, by)
    if d < best:
        best, px, py = d, ax + t * rx, ay + t * ry
    return best, px, py


@nb.njit(cache=True)
def _cell_pairs(seg, bbox, lo, cell, nx, ny, cell_start, cell_items, tol, out):
    """Pairs i < j within ``tol`` of each other, each found once: in the cell that holds the point
    of i nearest to j. Inside a cell, a sweep over the boxes' x ranges skips far pairs, so a
    crowded cell costs about its overlapping pairs, not k(k-1)/2. With ``out`` of length 0 only
    counts. Returns the number of pairs."""
    tol2 = tol * tol
    n = 0
    cap = out.shape[0]
    for c in range(nx * ny):
        a0 = cell_start[c]
        a1 = cell_start[c + 1]
        if a1 - a0 < 2:
            continue
        ids = cell_items[a0:a1]
        order = np.argsort(bbox[ids, 0])
        ids = ids[order]
        k = ids.shape[0]
        cx = c % nx
        cy = c // nx
        for p in range(k):
            i0 = ids[p]
            for q in range(p + 1, k):
                j0 = ids[q]
                if bbox[j0, 0] > bbox[i0, 2] + tol:
                    break  # sorted by x min: no later box reaches back to i0
                if bbox[j0, 1] > bbox[i0, 3] + tol or bbox[i0, 1] > bbox[j0, 3] + tol:
                    continue
                if bbox[i0, 0] > bbox[j0, 2] + tol:
                    continue
                i, j = (i0, j0) if i0 < j0 else (j0, i0)
                d2, px, py = _near_point(seg, i, j)
                if d2 > tol2:
                    continue
                if _cell_of(px, lo[0], cell, nx) != cx or _cell_of(py, lo[1], cell, ny) != cy:
                    continue  # this pair is reported in another cell
                if n < cap:
                    out[n, 0] = i
                    out[n, 1] = j
                n += 1
    return n


def candidate_pairs(segments: np.ndarray, tol_m: float, *, max_pairs: int = MAX_PAIRS) -> np.ndarray:
    """(P, 2) index pairs ``i < j`` (sorted) of segments that come within ``tol_m`` of each other
    (they cross or touch, or an end point of one is that close to the other).

    Time and memory grow with the number of segments, their length in grid cells and the number
    of pairs found, never with the square of a cell's population: a map with a few long lines
    across many short ones stays near-linear. More than ``max_pairs`` pairs raise :class:`MapError`.
    """
    seg = np.ascontiguousarray(_as_segments(segments))
    m = seg.shape[0]
    if m < 2:
        return np.zeros((0, 2), np.int64)
    if not np.isfinite(seg).all():
        raise MapError("candidate pairs need finite coordinates")
    bbox = np.ascontiguousarray(np.hstack([np.minimum(seg[:, 0:2], seg[:, 2:4]), np.maximum(seg[:, 0:2], seg[:, 2:4])]))
    lo = bbox[:, 0:2].min(axis=0)
    hi = bbox[:, 2:4].max(axis=0)
    scale = float(max(np.abs(lo).max(), np.abs(hi).max(), 1.0))
    grow = float(tol_m) + 1e-9 * scale  # registration margin: rounding never puts a pair's point outside
    lo = lo - 2.0 * grow
    extent = np.maximum(hi - lo + 2.0 * grow, 1e-9)
    lengths = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    cell = max(
        float(np.median(lengths)),
        float(np.sqrt(extent[0] * extent[1] * 2.0 / m)),
        float(extent.max()) / _MAX_CELLS_PER_AXIS,
        4.0 * grow,
        1e-9,
    )
    nx = int(extent[0] // cell) + 1
    ny = int(extent[1] // cell) + 1
    cell_start = np.zeros(nx * ny + 1, np.int64)
    empty = np.zeros(0, np.int64)
    _register(seg, lo, cell, nx, ny, grow, False, cell_start, empty)
    cell_start = np.cumsum(cell_start)
    fill = cell_start[:-1].copy()
    items = np.empty(int(cell_start[-1]), np.int64)
    fill_start = np.concatenate([fill, cell_start[-1:]])
    _register(seg, lo, cell, nx, ny, grow, True, fill_start, items)
    n = _cell_pairs(seg, bbox, lo, cell, nx, ny, cell_start, items, float(tol_m), np.zeros((0, 2), np.int64))
    if n > max_pairs:
        raise MapError(
            f"{n:,} pairs of crossing or touching vectors, more than clean-up handles ({max_pairs:,}): "
            "this is no floor plan (hatching, text, a point cloud?); keep only the wall layers"
        )
    out = np.empty((n, 2), np.int64)
    _cell_pairs(seg, bbox, lo, cell, nx, ny, cell_start, items, float(tol_m), out)
    if n == 0:
        return out
    key = np.sort(out[:, 0] * m + out[:, 1])
    return np.stack([key // m, key % m], axis=1)


# -- clean-up ------------------------------------------------------------------------------------
def drop_zero_length(segments: np.ndarray, tol_m: float) -> np.ndarray:
    """Boolean mask of the segments to keep (length > tol_m)."""
    seg = _as_segments(segments)
    return np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1]) > tol_m


def drop_duplicates(segments: np.ndarray, tol_m: float) -> np.ndarray:
    """Mask keeping the first of each group of segments with the same end points and direction (within tol_m)."""
    seg = _as_segments(segments)
    keep = np.ones(seg.shape[0], bool)
    if seg.shape[0] < 2:
        return keep
    pairs = cKDTree(seg).query_pairs(tol_m, p=np.inf, output_type="ndarray")
    if pairs.size:
        keep[pairs.max(axis=1)] = False
    return keep


def _unit_dirs(seg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = seg[:, 2:4] - seg[:, 0:2]
    length = np.hypot(d[:, 0], d[:, 1])
    return d / np.maximum(length, 1e-300)[:, None], length


def merge_collinear_groups(
    segments: np.ndarray, layer_ids: np.ndarray, dist_tol_m: float, angle_tol_rad: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Merge same-layer vectors that lie on one line, point the same way and overlap or touch.

    Touching vectors are merged only where nothing else meets them (the shared end point has no
    third end point within ``dist_tol_m``), so junctions and splits at intersections survive.
    A merged vector runs from the first start point to the last end point along the line; a
    group whose members would stray more than ``dist_tol_m`` from it is left alone.
    Returns (segments, layer_ids, origin, inputs merged, outputs made); ``origin[i]`` is the
    output vector that holds input vector i.
    """
    seg = _as_segments(segments)
    ids = _layers(layer_ids, seg.shape[0])
    m = seg.shape[0]
    pairs = candidate_pairs(seg, 2.0 * dist_tol_m)  # merged pairs are within sqrt(2) dist_tol_m
    if pairs.shape[0] == 0:
        return seg, ids, np.arange(m), 0, 0
    u, length = _unit_dirs(seg)
    i, j = pairs[:, 0], pairs[:, 1]
    ok = (ids[i] == ids[j]) & (np.einsum("ij,ij->i", u[i], u[j]) >= math.cos(angle_tol_rad))
    i, j = i[ok], j[ok]
    n_i = np.stack([-u[i, 1], u[i, 0]], axis=1)
    n_j = np.stack([-u[j, 1], u[j, 0]], axis=1)

    def dot(a, b):
        return np.einsum("ij,ij->i", a, b)

    near = (
        (np.abs(dot(n_i, seg[j, 0:2] - seg[i, 0:2])) <= dist_tol_m)
        & (np.abs(dot(n_i, seg[j, 2:4] - seg[i, 0:2])) <= dist_tol_m)
        & (np.abs(dot(n_j, seg[i, 0:2] - seg[j, 0:2])) <= dist_tol_m)
        & (np.abs(dot(n_j, seg[i, 2:4] - seg[j, 0:2])) <= dist_tol_m)
    )
    i, j = i[near], j[near]
    a0 = dot(u[i], seg[j, 0:2] - seg[i, 0:2])  # j's interval on i's axis, i's own is [0, L_i]
    a1 = dot(u[i], seg[j, 2:4] - seg[i, 0:2])
    overlap = np.minimum(a1, length[i]) - np.maximum(a0, 0.0)
    close = overlap >= -dist_tol_m
    i, j, a0, overlap = i[close], j[close], a0[close], overlap[close]
    # touching only: the contact point must be a plain joint of exactly these two end points
    touch = overlap <= dist_tol_m
    if touch.any():
        pts = np.vstack([seg[:, 0:2], seg[:, 2:4]])
        degree = cKDTree(pts).query_ball_point(pts, dist_tol_m, return_length=True)
        starts_at_i_end = a0 > 0.5 * length[i]  # j continues after i, else j comes before i
        contact = np.where(starts_at_i_end, m + i, i)  # end point of i, or start point of i
        plain = degree[contact] == 2
        keep = ~touch | plain
        i, j = i[keep], j[keep]
    if i.size == 0:
        return seg, ids, np.arange(m), 0, 0
    n_groups, group = connected_components(coo_matrix((np.ones(i.size), (i, j)), shape=(m, m)), directed=False)
    sizes = np.bincount(group, minlength=n_groups)
    multi = sizes[group] > 1
    members = np.flatnonzero(multi)
    g = group[members]
    # reference axis per group: its longest member
    order = np.lexsort((-length[members], g))
    first = np.r_[True, g[order][1:] != g[order][:-1]]
    ref = np.full(n_groups, -1)
    ref[g[order][first]] = members[order][first]
    u_g = u[ref[g]]
    p0 = seg[ref[g], 0:2]
    ps = np.einsum("ij,ij->i", u_g, seg[members, 0:2] - p0)
    pe = np.einsum("ij,ij->i", u_g, seg[members, 2:4] - p0)
    o_s = np.lexsort((ps, g))
    o_e = np.lexsort((-pe, g))
    head = np.r_[True, g[o_s][1:] != g[o_s][:-1]]
    head_e = np.r_[True, g[o_e][1:] != g[o_e][:-1]]
    start_pt = np.zeros((n_groups, 2))
    end_pt = np.zeros((n_groups, 2))
    start_pt[g[o_s][head]] = seg[members[o_s][head], 0:2]
    end_pt[g[o_e][head_e]] = seg[members[o_e][head_e], 2:4]
    # every member must stay within the tolerance of the merged line
    du, dl = _unit_dirs(np.hstack([start_pt, end_pt]))
    nrm = np.stack([-du[:, 1], du[:, 0]], axis=1)
    dev = np.maximum(
        np.abs(np.einsum("ij,ij->i", nrm[g], seg[members, 0:2] - start_pt[g])),
        np.abs(np.einsum("ij,ij->i", nrm[g], seg[members, 2:4] - start_pt[g])),
    )
    worst = np.zeros(n_groups)
    np.maximum.at(worst, g, dev)
    good = (worst <= dist_tol_m) & (dl > dist_tol_m) & (sizes > 1)
    merged_member = multi & good[group]
    keep = ~merged_member
    out_groups = np.flatnonzero(good)
    new_seg = np.vstack([seg[keep], np.hstack([start_pt[out_groups], end_pt[out_groups]])])
    new_ids = np.concatenate([ids[keep], ids[ref[out_groups]]]).astype(np.int32)
    n_keep = int(np.count_nonzero(keep))
    group_pos = np.full(n_groups, -1, np.int64)
    group_pos[out_groups] = n_keep + np.arange(out_groups.size)
    origin = np.where(keep, np.cumsum(keep) - 1, group_pos[group])
    return new_seg, new_ids, origin, int(merged_member.sum()), int(out_groups.size)


def merge_collinear(
    segments: np.ndarray, layer_ids: np.ndarray, dist_tol_m: float, angle_tol_rad: float
) -> tuple[np.ndarray, np.ndarray, int, int]:
    """:func:`merge_collinear_groups` without the origin: (segments, layer_ids, inputs merged, outputs made)."""
    seg, ids, _, n_in, n_out = merge_collinear_groups(segments, layer_ids, dist_tol_m, angle_tol_rad)
    return seg, ids, n_in, n_out


def split_at_intersections(
    segments: np.ndarray, layer_ids: np.ndarray, dist_tol_m: float
) -> tuple[np.ndarray, np.ndarray, int]:
    """Split vectors where another vector crosses them or ends on them (T-junction).

    Both pieces keep the vector's direction and layer. Returns (segments, layer_ids, pieces added).
    """
    seg = _as_segments(segments)
    ids = _layers(layer_ids, seg.shape[0])
    pairs = candidate_pairs(seg, 2.0 * dist_tol_m)  # the crossing is within dist_tol_m of both
    if pairs.shape[0] == 0:
        return seg, ids, 0
    i, j = pairs[:, 0], pairs[:, 1]
    p, r, t, w, ok, len_i, len_j = line_crossings(seg, i, j)
    on_i = ok & (t * len_i >= -dist_tol_m) & (t * len_i <= len_i + dist_tol_m)
    on_j = ok & (w * len_j >= -dist_tol_m) & (w * len_j <= len_j + dist_tol_m)
    inner_i = (t * len_i > dist_tol_m) & (t * len_i < len_i - dist_tol_m)
    inner_j = (w * len_j > dist_tol_m) & (w * len_j < len_j - dist_tol_m)
    x = p + t[:, None] * r  # one point for both pieces, so the pieces meet exactly
    cut_i = on_i & on_j & inner_i
    cut_j = on_i & on_j & inner_j
    sid = np.concatenate([i[cut_i], j[cut_j]])
    par = np.concatenate([t[cut_i], w[cut_j]])
    pts = np.vstack([x[cut_i], x[cut_j]])
    if sid.size == 0:
        return seg, ids, 0
    m = seg.shape[0]
    all_id = np.concatenate([np.arange(m), np.arange(m), sid])
    all_par = np.concatenate([np.zeros(m), np.ones(m), par])
    all_pts = np.vstack([seg[:, 0:2], seg[:, 2:4], pts])
    order = np.lexsort((all_par, all_id))
    all_id, all_pts = all_id[order], all_pts[order]
    same = all_id[1:] == all_id[:-1]
    pieces = np.hstack([all_pts[:-1][same], all_pts[1:][same]])
    piece_ids = ids[all_id[:-1][same]]
    long_enough = drop_zero_length(pieces, dist_tol_m)
    pieces, piece_ids = pieces[long_enough], piece_ids[long_enough]
    return pieces, piece_ids.astype(np.int32), int(pieces.shape[0] - m)


def clean_segments(segments, layer_ids=None, params: CleanParams | None = None) -> CleanResult:
    """Drop zero-length and duplicate vectors, merge collinear ones, optionally split at intersections.

    Non-finite coordinates raise :class:`MapError` (they are bad input, not something to repair).
    """
    params = params or CleanParams()
    seg = _as_segments(segments)
    ids = _layers(layer_ids, seg.shape[0])
    if not np.isfinite(seg).all():
        bad = int(np.count_nonzero(~np.isfinite(seg).all(axis=1)))
        raise MapError(f"{bad} vector(s) have non-finite coordinates")
    n_in = seg.shape[0]
    keep = drop_zero_length(seg, params.dist_tol_m)
    n_zero = int((~keep).sum())
    seg, ids = seg[keep], ids[keep]
    keep = drop_duplicates(seg, params.dist_tol_m)
    n_dup = int((~keep).sum())
    seg, ids = seg[keep], ids[keep]
    n_before_merge = seg.shape[0]
    if params.merge_collinear:
        for _ in range(5):  # a merged vector can line up with another group; stop when nothing changes
            seg, ids, merged, _ = merge_collinear(seg, ids, params.dist_tol_m, params.angle_tol_rad)
            if merged == 0:
                break
    merged_removed = n_before_merge - seg.shape[0]
    keep = drop_duplicates(seg, params.dist_tol_m)  # merged vectors of two layers may now coincide
    n_dup += int((~keep).sum())
    seg, ids = seg[keep], ids[keep]
    split_added = 0
    if params.split_intersections:
        seg, ids, split_added = split_at_intersections(seg, ids, params.dist_tol_m)
        keep = drop_duplicates(seg, params.dist_tol_m)
        n_dup += int((~keep).sum())
        seg, ids = seg[keep], ids[keep]
    report = CleanReport(n_in, n_zero, n_dup, merged_removed, split_added, int(seg.shape[0]))
    return CleanResult(np.ascontiguousarray(seg), ids.astype(np.int32), report)


# -- orientation ---------------------------------------------------------------------------------
def _loop_probes(seg: np.ndarray, loop_ids: np.ndarray, n_loops: int, area: np.ndarray):
    """A point just inside and one just outside each outline, next to the middle of its longest edge."""
    u, length = _unit_dirs(seg)
    m = loop_ids >= 0
    idx = np.flatnonzero(m)
    order = np.lexsort((-length[idx], loop_ids[idx]))
    head = np.r_[True, loop_ids[idx][order][1:] != loop_ids[idx][order][:-1]]
    longest = np.zeros(n_loops, np.int64)
    longest[loop_ids[idx][order][head]] = idx[order][head]
    mid = 0.5 * (seg[longest, 0:2] + seg[longest, 2:4])
    left = np.stack([-u[longest, 1], u[longest, 0]], axis=1)
    edge = length[longest]
    delta = np.minimum(1e-3 * edge, 0.05 * np.abs(area) / np.maximum(edge, 1e-300))
    inward = np.where(area[:, None] > 0, left, -left)  # interior is on the left of a CCW outline
    return mid + delta[:, None] * inward, mid - delta[:, None] * inward


def orient_outlines(
    segments,
    loop_ids,
    *,
    enclosure_rays: int = 16,
    enclosure_share: float = 0.75,
    enclosure_range_m: float = 30.0,
) -> OrientResult:
    """Turn each closed outline so that its free side is right: rooms inward, obstacles outward.

    Nesting decides (even-odd): an outline inside a room is an obstacle, an outline inside an
    obstacle is a room (a courtyard, a hole). An outermost outline is a room if other outlines lie
    inside it or if it stands in the open; it is an obstacle (a pillar, a piece of furniture in a
    room whose walls are drawn as lines) when other geometry surrounds it: at least
    ``enclosure_share`` of ``enclosure_rays`` rays cast from inside it meet other vectors within
    ``enclosure_range_m`` past its own edges. (An empty room outline among other geometry is taken
    for an obstacle: seed points settle such cases, :func:`orient_from_seeds`.) The winding (signed area) then says
    whether the outline must be reversed: a room runs counter-clockwise, an obstacle clockwise.
    """
    seg = _as_segments(segments).copy()
    loops = np.asarray(loop_ids, np.int64)
    ids = np.zeros(seg.shape[0], np.int32)
    report = {"outlines": 0, "rooms": 0, "obstacles": 0, "flipped_outlines": 0, "flipped_vectors": 0}
    if loops.size == 0 or loops.max() < 0:
        return OrientResult(seg, ids, loops, report)
    loops_c = np.full(loops.shape, -1, np.int64)
    loops_c[loops >= 0] = np.unique(loops[loops >= 0], return_inverse=True)[1].reshape(-1)
    n_loops = int(loops_c.max()) + 1
    area = loop_signed_areas(seg, loops_c, n_loops)
    inside_pt, _ = _loop_probes(seg, loops_c, n_loops, area)
    in_loop = loops_c >= 0
    lo = np.full((n_loops, 2), np.inf)
    hi = np.full((n_loops, 2), -np.inf)
    np.minimum.at(lo, loops_c[in_loop], np.minimum(seg[in_loop, 0:2], seg[in_loop, 2:4]))
    np.maximum.at(hi, loops_c[in_loop], np.maximum(seg[in_loop, 0:2], seg[in_loop, 2:4]))
    abs_area = np.abs(area)
    # nesting: b contains a when a's inside probe is inside b (a smaller than b)
    order = np.argsort(loops_c[in_loop], kind="stable")
    loop_seg = np.flatnonzero(in_loop)[order]
    bounds = np.searchsorted(loops_c[loop_seg], np.arange(n_loops + 1))
    depth = np.zeros(n_loops, np.int64)
    parent = np.full(n_loops, -1)
    parent_area = np.full(n_loops, np.inf)
    for b in range(n_loops):
        cand = np.flatnonzero(
            (lo[:, 0] >= lo[b, 0])
            & (lo[:, 1] >= lo[b, 1])
            & (hi[:, 0] <= hi[b, 0])
            & (hi[:, 1] <= hi[b, 1])
            & (abs_area < abs_area[b])
        )
        if cand.size == 0:
            continue
        edges = seg[loop_seg[bounds[b] : bounds[b + 1]]]
        inside = cand[points_in_polygon(inside_pt[cand], edges)]
        depth[inside] += 1
        closer = inside[abs_area[b] < parent_area[inside]]
        parent[closer] = b
        parent_area[closer] = abs_area[b]
    # kind of the outermost outlines: a room if it holds other outlines or stands in the open,
    # an obstacle if other geometry surrounds it (rays from inside it, past its own edges)
    has_child = np.bincount(parent[parent >= 0], minlength=n_loops) > 0
    is_room = np.zeros(n_loops, bool)
    angles = np.arange(enclosure_rays) * (2 * np.pi / enclosure_rays)
    dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    index = build_grid_index(seg[:, 0:2], seg[:, 2:4])
    for a in np.flatnonzero(depth == 0):
        if has_child[a]:
            is_room[a] = True
            continue
        near = index.query_box(np.r_[lo[a] - enclosure_range_m, hi[a] + enclosure_range_m])
        own = near[loops_c[near] == a]
        other = near[loops_c[near] != a]
        d_own = _ray_distances(inside_pt[a], dirs, seg[own])
        d_exit = np.where(np.isfinite(d_own), d_own, 0.0).max(axis=1, initial=0.0)  # last crossing of its edges
        d_other = _ray_distances(inside_pt[a], dirs, seg[other])
        beyond = (d_other > d_exit[:, None]) & (d_other <= d_exit[:, None] + enclosure_range_m)
        hits = np.count_nonzero(beyond.any(axis=1))
        is_room[a] = hits < enclosure_share * enclosure_rays
    # nested outlines alternate between room and obstacle (parents are larger: go by depth)
    for a in np.argsort(depth, kind="stable"):
        if depth[a] > 0:
            is_room[a] = not is_room[parent[a]]
    flip_loop = is_room != (area > 0)
    flip = in_loop & flip_loop[np.maximum(loops_c, 0)]
    seg[flip] = seg[flip][:, [2, 3, 0, 1]]
    report.update(
        outlines=n_loops,
        rooms=int(is_room.sum()),
        obstacles=int((~is_room).sum()),
        flipped_outlines=int(flip_loop.sum()),
        flipped_vectors=int(flip.sum()),
    )
    return OrientResult(seg, ids, loops_c, report)


def add_twins(segments, layer_ids, loop_ids, mask) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Append an opposite copy of the masked vectors (a thin wall seen from both sides)."""
    seg = _as_segments(segments)
    mask = np.asarray(mask, bool)
    twins = seg[mask][:, [2, 3, 0, 1]]
    return (
        np.vstack([seg, twins]),
        np.concatenate([layer_ids, np.asarray(layer_ids)[mask]]).astype(np.int32),
        np.concatenate([loop_ids, np.full(int(mask.sum()), -1, np.int64)]),
    )


def orient_from_seeds(
    segments,
    seeds_xy,
    *,
    layer_ids=None,
    loop_ids=None,
    both_sides: bool = False,
    cell_m: float = 0.05,
    max_cells: int = 20_000_000,
) -> OrientResult:
    """Turn every vector that bounds the free space holding a seed point so that it faces that space.

    The vectors are drawn into an occupancy grid of ``cell_m`` (coarsened so the grid has at most
    ``max_cells`` cells); the free cells 4-connected to a seed form its free space. Each vector is
    probed at seven points on both sides, 1.5 cells away: it is reversed when more probes on its
    right than on its left fall into seeded free space. A closed outline turns as a whole (summed
    probes). An open vector with free space on both sides is two-sided: with ``both_sides`` it
    gets an opposite twin. Vectors no seed reaches keep their direction.
    """
    seg = _as_segments(segments).copy()
    m = seg.shape[0]
    ids = _layers(layer_ids, m)
    loops = np.full(m, -1, np.int64) if loop_ids is None else np.asarray(loop_ids, np.int64)
    seeds = np.asarray(seeds_xy, np.float64).reshape(-1, 2)
    if not np.isfinite(seeds).all():
        raise MapError("seed points must be finite")
    report = {"seeds": int(seeds.shape[0]), "flipped_vectors": 0, "flipped_outlines": 0, "two_sided": 0}
    report.update(twins_added=0, unreached=m, cell_m=float(cell_m))
    if m == 0 or seeds.shape[0] == 0:
        return OrientResult(seg, ids, loops, report)
    pts = np.vstack([seg[:, 0:2], seg[:, 2:4], seeds])
    lo = pts.min(axis=0)
    hi = pts.max(axis=0)
    extent = hi - lo
    cell = max(float(cell_m), float(np.sqrt(max(extent[0] * extent[1], 1e-12) / max_cells)))
    lo = lo - 4 * cell
    nx = int(np.ceil((extent[0] + 8 * cell) / cell)) + 1
    ny = int(np.ceil((extent[1] + 8 * cell) / cell)) + 1
    occupied = np.zeros((ny, nx), bool)
    # draw every vector with samples half a cell apart
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    n_samp = np.ceil(length / (0.5 * cell)).astype(np.int64) + 1
    sid = np.repeat(np.arange(m), n_samp)
    t = (np.arange(sid.size) - np.repeat(np.cumsum(n_samp) - n_samp, n_samp)) / np.repeat(
        np.maximum(n_samp - 1, 1), n_samp
    )
    xy = seg[sid, 0:2] + t[:, None] * (seg[sid, 2:4] - seg[sid, 0:2])
    ij = np.floor((xy - lo) / cell).astype(np.int64)
    occupied[ij[:, 1], ij[:, 0]] = True
    from scipy import ndimage  # here, not at import: it alone takes 0.3 s to import

    labels, _ = ndimage.label(~occupied)  # 4-connected free space
    seed_ij = np.floor((seeds - lo) / cell).astype(np.int64)
    seed_labels = []
    for (ix, iy), xy_seed in zip(seed_ij, seeds):
        if labels[iy, ix] > 0:
            seed_labels.append(int(labels[iy, ix]))
            continue
        # the seed's cell holds a line: take the nearest free cell that the seed sees directly
        if _point_segment_distance(xy_seed, seg).min() < 1e-3:
            raise MapError(f"seed point {xy_seed[0]:g},{xy_seed[1]:g} lies on a wall; move it into free space")
        jy, jx = np.mgrid[max(iy - 3, 0) : iy + 4, max(ix - 3, 0) : ix + 4]
        jy, jx = jy.ravel(), jx.ravel()
        ok = labels[jy, jx] > 0
        centres = lo + (np.stack([jx[ok], jy[ok]], axis=1) + 0.5) * cell
        order = np.argsort(np.hypot(*(centres - xy_seed).T))
        for k in order:
            if not _crosses_any(xy_seed, centres[k], seg):
                seed_labels.append(int(labels[jy[ok][k], jx[ok][k]]))
                break
        else:
            raise MapError(f"seed point {xy_seed[0]:g},{xy_seed[1]:g} is boxed in by walls; move it into free space")
    free = np.isin(labels, np.asarray(seed_labels))
    # probe both sides
    u, _ = _unit_dirs(seg)
    left = np.stack([-u[:, 1], u[:, 0]], axis=1)
    ts = np.array([0.1, 0.25, 0.4, 0.5, 0.6, 0.75, 0.9])
    base = seg[:, None, 0:2] + ts[None, :, None] * (seg[:, None, 2:4] - seg[:, None, 0:2])  # (M, 7, 2)

    def probe(offset_sign: float) -> np.ndarray:
        p = base + offset_sign * 1.5 * cell * left[:, None, :]
        k = np.floor((p - lo) / cell).astype(np.int64)
        kx = np.clip(k[..., 0], 0, nx - 1)
        ky = np.clip(k[..., 1], 0, ny - 1)
        return np.count_nonzero(free[ky, kx], axis=1)

    n_left, n_right = probe(1.0), probe(-1.0)
    in_loop = loops >= 0
    flip = ~in_loop & (n_right > n_left)
    n_flipped_loops = 0
    if in_loop.any():
        n_loops = int(loops.max()) + 1
        net = np.bincount(loops[in_loop], weights=(n_right - n_left)[in_loop], minlength=n_loops)
        flip_loop = net > 0
        flip |= in_loop & flip_loop[np.maximum(loops, 0)]
        n_flipped_loops = int(flip_loop.sum())
    seg[flip] = seg[flip][:, [2, 3, 0, 1]]
    two_sided = ~in_loop & (n_left >= 2) & (n_right >= 2)
    report.update(
        flipped_vectors=int(flip.sum()),
        flipped_outlines=n_flipped_loops,
        two_sided=int(two_sided.sum()),
        unreached=int(np.count_nonzero(n_left + n_right == 0)),
        cell_m=cell,
    )
    if both_sides and two_sided.any():
        seg, ids, loops = add_twins(seg, ids, loops, two_sided)
        report["twins_added"] = int(two_sided.sum())
    return OrientResult(seg, ids, loops, report)
