"""Global search on one scan: pose hypotheses from vector pairs, refined, scored, clustered, ranked.

1. **Pairs.** The scan's vectors of at least ``min_vector_length_m`` form pairs (non-parallel,
   near each other), each in the index's canonical order (:mod:`vecloc.globalloc.index`).
2. **Votes.** Each scan pair is looked up among the map pairs of the same angle (``angle_tol_rad``
   plus ``angle_tol_sigma`` std-devs of the two directions); a map pair whose vectors contain the
   scan vectors (their extents along the lines from the crossing, within ``extent_tol_m``) gives
   a pose: the heading from the directions, the position from the crossings. Poses vote into
   cells of ``vote_cell_m`` x ``vote_cell_rad``, weighted by the scan vectors' lengths. A scan with
   few pairs (a corridor) also lays its longest vectors along map vectors, the position along
   them voted by its other points (:func:`_corridor_votes`).
3. **Refinement.** The ``max_seeds`` best-voted cells (one per neighbourhood) and the corridor
   seeds are refined with the core's own matching (:func:`vecloc.matching.match_at`) and
   closed-form estimate (:func:`vecloc.estimation.estimate_pairs`), with gates from
   ``refine_distance_m`` down to ``final_distance_m``; a singular result slides along its
   parallel vectors to where the points fit best.
4. **Score.** A refined pose is scored by how much of the scan the map explains: each scan point's
   distance d to the nearest map segment that faces the sensor, through the likelihood
   ``log(eps + (1 - eps) exp(-d^2 / 2 sigma^2))`` per point (eps = ``outlier_level``, sigma =
   ``hit_sigma_m`` growing with the range), times ``through_wall_level`` for a point whose beam
   passes through a map wall (``free_through_wall_level`` for a beam without return), summed and
   multiplied by ``point_weight`` (neighbouring points are not independent evidence).
   ``explained_fraction`` is the share of points within ``explained_distance_m``.
5. **Decision.** Near-identical poses merge; the best hypothesis is *found* when it explains
   ``min_explained``, is not singular, and its log-likelihood beats the runner-up's and that of a
   reference explaining ``reference_explained`` of the points by ``found_log_ratio``; otherwise
   the place is *ambiguous* (some hypothesis explains the scan, not clearly) or there is *none*.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from enum import StrEnum

import numba as nb
import numpy as np

from vecloc.estimation import PoseEstimate, estimate_pairs
from vecloc.extraction import ScanVectors, extract_vectors
from vecloc.globalloc.index import PairIndex, _pt_seg_d2, _seg_seg_distance, build_pair_index
from vecloc.globalloc.params import GlobalParams
from vecloc.matching import match_at
from vecloc.params import EstimationParams, SegmentationParams
from vecloc.scan import FLAG_NO_RETURN, Scan, scan_points_xy
from vecloc.vmap import VectorMap

__all__ = ["GlobalResult", "GlobalStatus", "Hypothesis", "PoseScore", "global_localize", "score_pose"]


class GlobalStatus(StrEnum):
    """What the global search concluded."""

    FOUND = "found"  #: one hypothesis clearly wins
    AMBIGUOUS = "ambiguous"  #: several hypotheses explain the scan(s) about as well (a symmetric place)
    NONE = "none"  #: no hypothesis explains enough of the scan


@dataclass(frozen=True, eq=False)
class Hypothesis:
    """One pose hypothesis (map frame).

    ``score``: its posterior probability among the reported hypotheses and a "none of these"
    reference (they sum to at most 1). ``log_likelihood``: the evidence accumulated over
    ``n_scans`` scans [nats]. ``explained_fraction``: share of the scans' points within
    ``explained_distance_m`` of a map segment facing the sensor, ``through_fraction``: share whose
    beams pass through a map wall (both means over its scans). ``n_matches``: matched vectors of
    the last refinement. ``singular``: all of them parallel (the position along them comes from
    the scan's points only).
    """

    pose: np.ndarray  # (3,) x [m], y [m], theta [rad]
    cov: np.ndarray  # (3, 3)
    score: float
    explained_fraction: float
    through_fraction: float
    n_scans: int
    log_likelihood: float
    n_matches: int
    singular: bool = False
    votes: float = 0.0

    def to_dict(self) -> dict:
        return {
            "x": float(self.pose[0]),
            "y": float(self.pose[1]),
            "theta": float(self.pose[2]),
            "cov": [[float(v) for v in row] for row in self.cov],
            "score": float(self.score),
            "explained_fraction": float(self.explained_fraction),
            "through_fraction": float(self.through_fraction),
            "n_scans": int(self.n_scans),
            "log_likelihood": float(self.log_likelihood),
            "n_matches": int(self.n_matches),
            "singular": bool(self.singular),
        }


@dataclass(frozen=True, eq=False)
class GlobalResult:
    """``hypotheses`` best first; ``log_ratio``: the best's margin over the runner-up [nats]."""

    status: GlobalStatus
    hypotheses: tuple[Hypothesis, ...]
    log_ratio: float
    n_scan_vectors: int = 0
    n_scan_pairs: int = 0
    n_votes: int = 0
    n_seeds: int = 0
    reason: str = ""
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def best(self) -> Hypothesis | None:
        return self.hypotheses[0] if self.hypotheses else None

    def to_dict(self) -> dict:
        return {
            "status": self.status.value,
            "log_ratio": float(self.log_ratio) if math.isfinite(self.log_ratio) else None,
            "reason": self.reason,
            "n_scan_vectors": self.n_scan_vectors,
            "n_scan_pairs": self.n_scan_pairs,
            "n_votes": self.n_votes,
            "n_seeds": self.n_seeds,
            "timings_ms": {k: v * 1e3 for k, v in self.timings_s.items()},
            "hypotheses": [h.to_dict() for h in self.hypotheses],
        }


# -- one scan, prepared once --------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ScanData:
    """A scan's points (P, 2) and vectors in the robot frame, and the weights of eq. 9."""

    t: float
    points_xy: np.ndarray
    sensor_xy: np.ndarray
    vectors: ScanVectors
    weights: np.ndarray
    free_xy: np.ndarray  # (F, 2) ends of the beams with no return within max_range_m (robot frame)
    ranges_m: np.ndarray  # (P,) distance of each point from the sensor


def prepare_scan(scan: Scan, params: GlobalParams, segmentation: SegmentationParams | None = None) -> ScanData:
    """Points up to ``params.max_range_m``, the vectors extracted from them, and the beams that
    saw nothing within that range (free space up to it)."""
    sp = dataclasses.replace(segmentation or SegmentationParams(), max_range_m=params.max_range_m)
    points = scan_points_xy(scan, sp.min_range_m, sp.max_range_m)
    vectors = extract_vectors(points, sp)
    w = vectors.n_points * vectors.length_m / np.maximum(vectors.sigma_m, 0.002)  # eq. 9: N_k l_k / sigma_k
    sx, sy, sth = (float(v) for v in scan.sensor_offset)
    r = scan.ranges_m
    with np.errstate(invalid="ignore"):
        far = ~np.isfinite(r) | (r >= min(sp.max_range_m, scan.max_range_m))
    if scan.flags is not None and np.shape(scan.flags) == r.shape:
        far &= (np.asarray(scan.flags, np.int64) | FLAG_NO_RETURN) == FLAG_NO_RETURN  # dazzled, floor: unknown
    reach = min(sp.max_range_m, scan.max_range_m)
    a = scan.angles_rad[far] + sth
    free = np.column_stack([sx + reach * np.cos(a), sy + reach * np.sin(a)])
    ranges = np.hypot(points[:, 0] - sx, points[:, 1] - sy)
    return ScanData(float(scan.t), points, np.array([sx, sy]), vectors, w, free, ranges)


@dataclass(frozen=True, eq=False)
class MapData:
    """What the search needs of a map: its matching view, the pair index, the parameters."""

    vm: VectorMap  # the matching view (merged collinear vectors): the index's and the matcher's ids
    index: PairIndex
    params: GlobalParams
    estimation: EstimationParams

    @classmethod
    def build(
        cls,
        vector_map: VectorMap,
        params: GlobalParams | None = None,
        index: PairIndex | None = None,
        estimation: EstimationParams | None = None,
    ) -> MapData:
        gp = params or GlobalParams()
        if index is None:
            index = build_pair_index(vector_map, gp)
        elif not index.fits(vector_map, gp):
            from vecloc.errors import MapError

            raise MapError("the pair index was built for another map or with other index settings")
        mm = vector_map.matching_view.merged
        _ = mm.index, mm.unit_directions, mm.directions_rad  # built once, not per scan
        return cls(mm, index, gp, estimation or EstimationParams())

    def candidates(self, pose) -> np.ndarray:
        r = self.params.max_range_m + 1.0
        return self.vm.index.query_box(np.array([pose[0] - r, pose[1] - r, pose[0] + r, pose[1] + r]))


# -- kernels ---------------------------------------------------------------------------------------------
@nb.njit(cache=True)
def _scan_pairs(start, end, var_theta, min_len, min_sin, max_dist, tol0, tol_k, tol_max):
    """Canonical pairs (a, b) of scan vectors: angle alpha in (0, pi), crossing X (2,), extents (4,),
    weight, the angle tolerance (``tol0`` + ``tol_k`` std-devs of the two directions, at most
    ``tol_max``), and the share of a's direction in the heading (inverse-variance weights)."""
    k = start.shape[0]
    n_max = k * (k - 1) // 2
    a_idx = np.empty(n_max, np.int64)
    b_idx = np.empty(n_max, np.int64)
    alpha = np.empty(n_max)
    cross_xy = np.empty((n_max, 2))
    ext = np.empty((n_max, 4))
    wgt = np.empty(n_max)
    tol = np.empty(n_max)
    share_a = np.empty(n_max)
    dirs = np.empty((k, 2))
    lens = np.empty(k)
    for i in range(k):
        dx = end[i, 0] - start[i, 0]
        dy = end[i, 1] - start[i, 1]
        lens[i] = math.hypot(dx, dy)
        dirs[i, 0] = dx / max(lens[i], 1e-12)
        dirs[i, 1] = dy / max(lens[i], 1e-12)
    n = 0
    for i in range(k):
        if lens[i] < min_len:
            continue
        for j in range(i + 1, k):
            if lens[j] < min_len:
                continue
            cr = dirs[i, 0] * dirs[j, 1] - dirs[i, 1] * dirs[j, 0]
            if abs(cr) < min_sin:
                continue
            if _seg_seg_distance(start[i], end[i], start[j], end[j]) > max_dist:
                continue
            a, b = (i, j) if cr > 0.0 else (j, i)
            c = abs(cr)
            wx = start[b, 0] - start[a, 0]
            wy = start[b, 1] - start[a, 1]
            # X = start_a + u d_a on both lines (cross(d_a, d_b) = c > 0)
            u = (wx * dirs[b, 1] - wy * dirs[b, 0]) / c
            xx = start[a, 0] + u * dirs[a, 0]
            xy = start[a, 1] + u * dirs[a, 1]
            a_idx[n] = a
            b_idx[n] = b
            alpha[n] = math.atan2(c, dirs[a, 0] * dirs[b, 0] + dirs[a, 1] * dirs[b, 1])
            cross_xy[n, 0] = xx
            cross_xy[n, 1] = xy
            ext[n, 0] = (start[a, 0] - xx) * dirs[a, 0] + (start[a, 1] - xy) * dirs[a, 1]
            ext[n, 1] = (end[a, 0] - xx) * dirs[a, 0] + (end[a, 1] - xy) * dirs[a, 1]
            ext[n, 2] = (start[b, 0] - xx) * dirs[b, 0] + (start[b, 1] - xy) * dirs[b, 1]
            ext[n, 3] = (end[b, 0] - xx) * dirs[b, 0] + (end[b, 1] - xy) * dirs[b, 1]
            wgt[n] = math.sqrt(lens[a] * lens[b])
            va = max(var_theta[a], 1e-12)
            vb = max(var_theta[b], 1e-12)
            tol[n] = min(tol0 + tol_k * math.sqrt(va + vb), tol_max)
            share_a[n] = vb / (va + vb)
            n += 1
    return a_idx[:n], b_idx[:n], alpha[:n], cross_xy[:n], ext[:n], wgt[:n], tol[:n], share_a[:n], dirs


@nb.njit(cache=True)
def _vote(
    q_a,
    q_b,
    q_alpha,
    q_cross,
    q_ext,
    q_w,
    q_tol,
    q_share,
    s_dirs,
    p_alpha,
    p_first,
    p_second,
    p_ext,
    m_start,
    m_unit,
    ext_tol,
    max_votes,
):
    """Poses (x, y, theta, weight) from every scan pair x map pair of the same angle whose map
    vectors contain the scan vectors. Returns (votes, truncated)."""
    out = np.empty((min(max_votes, 1 << 16), 4))
    n = 0
    for q in range(q_alpha.shape[0]):
        angle_tol = q_tol[q]
        half_tol = 0.5 * angle_tol
        lo = np.searchsorted(p_alpha, np.float32(q_alpha[q] - angle_tol))
        hi = np.searchsorted(p_alpha, np.float32(q_alpha[q] + angle_tol), side="right")
        sin_q = math.sin(q_alpha[q])
        sa0 = q_ext[q, 0]
        sa1 = q_ext[q, 1]
        sb0 = q_ext[q, 2]
        sb1 = q_ext[q, 3]
        # a direction error moves the crossing along the other line: grow the tolerance with the distance
        ta = ext_tol + max(abs(sa0), abs(sa1)) * half_tol / sin_q
        tb = ext_tol + max(abs(sb0), abs(sb1)) * half_tol / sin_q
        ax = s_dirs[q_a[q], 0]
        ay = s_dirs[q_a[q], 1]
        bx = s_dirs[q_b[q], 0]
        by = s_dirs[q_b[q], 1]
        for p in range(lo, hi):
            if sa0 < p_ext[p, 0] - ta or sa1 > p_ext[p, 1] + ta:
                continue
            if sb0 < p_ext[p, 2] - tb or sb1 > p_ext[p, 3] + tb:
                continue
            i = p_first[p]
            j = p_second[p]
            # heading: rotation taking a onto i and b onto j (weighted by the directions' precision)
            ci = ax * m_unit[i, 0] + ay * m_unit[i, 1]
            si = ax * m_unit[i, 1] - ay * m_unit[i, 0]
            cj = bx * m_unit[j, 0] + by * m_unit[j, 1]
            sj = bx * m_unit[j, 1] - by * m_unit[j, 0]
            wa = q_share[q]
            th = math.atan2(wa * si + (1.0 - wa) * sj, wa * ci + (1.0 - wa) * cj)
            c = math.cos(th)
            s = math.sin(th)
            # the map pair's crossing
            dix = m_unit[i, 0]
            diy = m_unit[i, 1]
            djx = m_unit[j, 0]
            djy = m_unit[j, 1]
            cr = dix * djy - diy * djx
            wx = m_start[j, 0] - m_start[i, 0]
            wy = m_start[j, 1] - m_start[i, 1]
            u = (wx * djy - wy * djx) / cr
            mx = m_start[i, 0] + u * dix
            my = m_start[i, 1] + u * diy
            if n == out.shape[0]:
                if n >= max_votes:
                    return out[:n], True
                grown = np.empty((min(2 * n, max_votes), 4))
                grown[:n] = out[:n]
                out = grown
            out[n, 0] = mx - (c * q_cross[q, 0] - s * q_cross[q, 1])
            out[n, 1] = my - (s * q_cross[q, 0] + c * q_cross[q, 1])
            out[n, 2] = th
            out[n, 3] = q_w[q]
            n += 1
    return out[:n], False


@nb.njit(cache=True)
def _corridor_votes(
    a_start,
    a_end,
    pts,
    sensor,
    m_start,
    m_end,
    m_unit,
    m_len,
    min_map_len,
    min_sin,
    origin,
    cell,
    nx,
    ny,
    cell_start,
    cell_items,
    bin_m,
    min_votes,
    max_peaks,
):
    """Poses from one long scan vector (the anchor) laid on each map vector at least
    ``min_map_len`` long: the heading and the offset across the line are fixed, the position along
    it is voted by the other points (``pts``): each point, slid along the line, votes where it meets
    a map segment that crosses the line (at least ``min_sin``) and faces the sensor.
    Returns rows (x, y, theta, votes) of the ``max_peaks`` best positions per map vector."""
    dax = a_end[0] - a_start[0]
    day = a_end[1] - a_start[1]
    la = math.hypot(dax, day)
    dax /= la
    day /= la
    m = m_start.shape[0]
    n_p = pts.shape[0]
    out = np.empty((m * max_peaks, 4))
    n_out = 0
    last = np.full(m, -1, np.int64)
    stamp = 0
    for i in range(m):
        if m_len[i] < min_map_len:
            continue
        dix = m_unit[i, 0]
        diy = m_unit[i, 1]
        th = math.atan2(dax * diy - day * dix, dax * dix + day * diy)
        c = math.cos(th)
        s = math.sin(th)
        # anchor start on the map vector's start at s = 0; overlap of at least half the shorter one
        tx = m_start[i, 0] - (c * a_start[0] - s * a_start[1])
        ty = m_start[i, 1] - (s * a_start[0] + c * a_start[1])
        ov = 0.5 * min(la, m_len[i])
        s_lo = -la + ov
        s_hi = m_len[i] - ov
        n_bins = int((s_hi - s_lo) / bin_m) + 1
        hist = np.zeros(n_bins + 2)
        sxr = c * sensor[0] - s * sensor[1] + tx
        syr = s * sensor[0] + c * sensor[1] + ty
        span = s_hi - s_lo
        for k in range(n_p):
            stamp += 1
            px = c * pts[k, 0] - s * pts[k, 1] + tx + s_lo * dix
            py = s * pts[k, 0] + c * pts[k, 1] + ty + s_lo * diy
            ex = px + span * dix
            ey = py + span * diy
            # walk the cells of the swept segment (px, py) -> (ex, ey)
            gx = (px - origin[0]) / cell
            gy = (py - origin[1]) / cell
            ddx = (ex - px) / cell
            ddy = (ey - py) / cell
            ix = int(np.floor(gx))
            iy = int(np.floor(gy))
            step_x = 1 if ddx > 0 else -1
            step_y = 1 if ddy > 0 else -1
            t_dx = abs(1.0 / ddx) if ddx != 0.0 else np.inf
            t_dy = abs(1.0 / ddy) if ddy != 0.0 else np.inf
            t_x = ((ix + (1 if ddx > 0 else 0)) - gx) / ddx if ddx != 0.0 else np.inf
            t_y = ((iy + (1 if ddy > 0 else 0)) - gy) / ddy if ddy != 0.0 else np.inf
            t = 0.0
            while t <= 1.0:
                if 0 <= ix < nx and 0 <= iy < ny:
                    cc = iy * nx + ix
                    for p in range(cell_start[cc], cell_start[cc + 1]):
                        j = cell_items[p]
                        if last[j] == stamp:
                            continue
                        last[j] = stamp
                        qx = m_end[j, 0] - m_start[j, 0]
                        qy = m_end[j, 1] - m_start[j, 1]
                        den = dix * qy - diy * qx
                        if abs(den) < min_sin * m_len[j]:
                            continue
                        wx = m_start[j, 0] - px
                        wy = m_start[j, 1] - py
                        u = (wx * qy - wy * qx) / den  # slide along d_i [m]
                        v = (wx * diy - wy * dix) / den  # along segment j (0..1)
                        if u < 0.0 or u > span or v < 0.0 or v > 1.0:
                            continue
                        # the sensor, slid as far, must be on j's free side
                        if (sxr + (s_lo + u) * dix - m_start[j, 0]) * -m_unit[j, 1] + (
                            syr + (s_lo + u) * diy - m_start[j, 1]
                        ) * m_unit[j, 0] <= 0.0:
                            continue
                        hist[int(u / bin_m) + 1] += 1.0
                if t_x < t_y:
                    t = t_x
                    t_x += t_dx
                    ix += step_x
                else:
                    t = t_y
                    t_y += t_dy
                    iy += step_y
        # peaks of the histogram smoothed over three bins
        for _q in range(max_peaks):
            best = -1.0
            arg = -1
            for b in range(1, n_bins + 1):
                v3 = hist[b - 1] + hist[b] + hist[b + 1]
                if v3 > best:
                    best = v3
                    arg = b
            if arg < 0 or best < min_votes:
                break
            w = hist[arg - 1] + hist[arg] + hist[arg + 1]
            centre = ((arg - 1.5) * hist[arg - 1] + (arg - 0.5) * hist[arg] + (arg + 0.5) * hist[arg + 1]) / w
            sv = s_lo + (centre - 0.5 + 0.5) * bin_m
            out[n_out, 0] = tx + sv * dix
            out[n_out, 1] = ty + sv * diy
            out[n_out, 2] = th
            out[n_out, 3] = best
            n_out += 1
            for b in range(max(arg - 2, 0), min(arg + 3, n_bins + 2)):
                hist[b] = 0.0
    return out[:n_out]


_OFF = 1 << 20


@nb.njit(cache=True)
def _vote_keys(votes, cell, cell_rad, n_th):
    """One int64 per vote naming its (x, y, theta) cell."""
    n = votes.shape[0]
    keys = np.empty(n, np.int64)
    for k in range(n):
        ix = int(np.floor(votes[k, 0] / cell)) + _OFF
        iy = int(np.floor(votes[k, 1] / cell)) + _OFF
        it = int(np.floor((votes[k, 2] + math.pi) / cell_rad)) % n_th
        keys[k] = (ix << 42) | (iy << 21) | it
    return keys


@nb.njit(cache=True)
def _sum_runs(votes, keys):
    """Rows (weight, mean x, mean y, mean theta, ix, iy, it) of the runs of equal (sorted) keys."""
    n = votes.shape[0]
    out = np.empty((n, 7))
    nb_ = 0
    k = 0
    while k < n:
        key = keys[k]
        sw = 0.0
        sx = 0.0
        sy = 0.0
        sc = 0.0
        ss = 0.0
        while k < n and keys[k] == key:
            w = votes[k, 3]
            sw += w
            sx += w * votes[k, 0]
            sy += w * votes[k, 1]
            sc += w * math.cos(votes[k, 2])
            ss += w * math.sin(votes[k, 2])
            k += 1
        out[nb_, 0] = sw
        out[nb_, 1] = sx / sw
        out[nb_, 2] = sy / sw
        out[nb_, 3] = math.atan2(ss, sc)
        out[nb_, 4] = (key >> 42) - _OFF
        out[nb_, 5] = ((key >> 21) & ((1 << 21) - 1)) - _OFF
        out[nb_, 6] = key & ((1 << 21) - 1)
        nb_ += 1
    return out[:nb_]


def _bin_votes(votes: np.ndarray, cell: float, cell_rad: float) -> tuple[np.ndarray, int]:
    """Sum the votes per (x, y, theta) cell: rows (weight, mean x, mean y, mean theta, ix, iy, it)."""
    n_th = int(np.ceil(2.0 * math.pi / cell_rad))
    keys = _vote_keys(votes, cell, cell_rad, n_th)
    order = np.argsort(keys)
    return _sum_runs(np.ascontiguousarray(votes[order]), keys[order]), n_th


@nb.njit(cache=True)
def _ray_hits_wall(sx, sy, ex, ey, m_start, m_end, origin, cell, nx, ny, cell_start, cell_items):
    """Whether the segment (sx, sy) -> (ex, ey) crosses a map segment (cells walked by DDA)."""
    gx = (sx - origin[0]) / cell
    gy = (sy - origin[1]) / cell
    dx = (ex - sx) / cell
    dy = (ey - sy) / cell
    ix = int(np.floor(gx))
    iy = int(np.floor(gy))
    step_x = 1 if dx > 0 else -1
    step_y = 1 if dy > 0 else -1
    t_dx = abs(1.0 / dx) if dx != 0.0 else np.inf
    t_dy = abs(1.0 / dy) if dy != 0.0 else np.inf
    t_x = ((ix + (1 if dx > 0 else 0)) - gx) / dx if dx != 0.0 else np.inf
    t_y = ((iy + (1 if dy > 0 else 0)) - gy) / dy if dy != 0.0 else np.inf
    rx = ex - sx
    ry = ey - sy
    t = 0.0
    while t <= 1.0:
        if 0 <= ix < nx and 0 <= iy < ny:
            c = iy * nx + ix
            for p in range(cell_start[c], cell_start[c + 1]):
                j = cell_items[p]
                qx = m_end[j, 0] - m_start[j, 0]
                qy = m_end[j, 1] - m_start[j, 1]
                den = rx * qy - ry * qx
                if den == 0.0:
                    continue
                wx = m_start[j, 0] - sx
                wy = m_start[j, 1] - sy
                u = (wx * qy - wy * qx) / den  # along the ray
                v = (wx * ry - wy * rx) / den  # along the map segment
                if 0.0 <= u <= 1.0 and 0.0 <= v <= 1.0:
                    return True
        if t_x < t_y:
            t = t_x
            t_x += t_dx
            ix += step_x
        else:
            t = t_y
            t_y += t_dy
            iy += step_y
    return False


@nb.njit(cache=True)
def _through_wall(sx, sy, px, py, margin, m_start, m_end, origin, cell, nx, ny, cell_start, cell_items):
    """Whether the beam from the sensor (sx, sy) to the point (px, py), stopped ``margin`` short of
    it, crosses a map wall."""
    length = math.hypot(px - sx, py - sy)
    if length <= margin:
        return False
    f = (length - margin) / length
    return _ray_hits_wall(
        sx, sy, sx + f * (px - sx), sy + f * (py - sy), m_start, m_end, origin, cell, nx, ny, cell_start, cell_items
    )


# -- refinement and score --------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Refined:
    """A pose refined by matching; ``along_xy``: the unit direction the matched vectors leave
    free (all parallel: a corridor), or None."""

    pose: np.ndarray
    cov: np.ndarray
    n_matches: int
    along_xy: np.ndarray | None

    @property
    def singular(self) -> bool:
        return self.along_xy is not None


def refine(sd: ScanData, md: MapData, pose0, first_gate_m: float) -> Refined | None:
    """Match and estimate from ``pose0``, the gate halving from ``first_gate_m`` to ``final_distance_m``;
    then a last pass without pairs whose residual exceeds half the final gate. None: too few matches."""
    gp = md.params
    v = sd.vectors
    if len(v) < gp.min_matches:
        return None
    pose = np.asarray(pose0, np.float64)
    cand = md.candidates(pose)
    gate = max(first_gate_m, gp.final_distance_m)
    est: PoseEstimate | None = None
    matches = None
    while True:
        angle = gp.refine_angle_rad if gate > 2 * gp.final_distance_m else 0.5 * gp.refine_angle_rad
        m = match_at(v, pose, md.vm, cand, angle, gate)
        if len(m) < gp.min_matches:
            return None
        e = estimate_pairs(pose, v, sd.weights, m.scan_index, md.vm, m.map_index, md.estimation)
        if not e.ok:
            return None
        est, matches, pose = e, m, e.pose
        if gate <= gp.final_distance_m:
            break
        gate = max(0.5 * gate, gp.final_distance_m)
    assert est is not None and matches is not None
    bad = est.residual_rms_m > 0.5 * gp.final_distance_m
    if bad.any() and (~bad).sum() >= gp.min_matches:
        kept = matches.subset(~bad)
        e = estimate_pairs(pose, v, sd.weights, kept.scan_index, md.vm, kept.map_index, md.estimation)
        if e.ok:
            est, matches = e, kept
    along = np.array([-est.observable[0, 1], est.observable[0, 0]]) if est.singular else None
    return Refined(est.pose, _hypothesis_cov(est, gp), len(matches), along)


def _hypothesis_cov(est: PoseEstimate, gp: GlobalParams) -> np.ndarray:
    cov = np.array(est.cov, np.float64)
    if est.singular:
        # along the parallel vectors the matching says nothing: as uncertain as the sensing range
        ex, ey = est.observable[0, 0], est.observable[0, 1]
        along = np.array([-ey, ex, 0.0])
        cov += gp.max_range_m**2 * np.outer(along, along)
    cov += np.diag([gp.sigma_floor_xy_m**2, gp.sigma_floor_xy_m**2, gp.sigma_floor_theta_rad**2])
    return 0.5 * (cov + cov.T)


@dataclass(frozen=True)
class PoseScore:
    """How well the map explains one scan at one pose."""

    log_likelihood: float  # [nats]
    explained_fraction: float  # share of points near a map segment facing the sensor
    through_fraction: float  # share of points whose beams pass through a map wall


@nb.njit(cache=True)
def _score(
    points,
    ranges,
    stride,
    free,
    pose,
    sensor,
    m_start,
    m_end,
    m_unit,
    origin,
    cell,
    nx,
    ny,
    cell_start,
    cell_items,
    sigma0,
    sigma_per_m,
    explained0,
    eps,
    through,
    margin,
):
    """Sum over every stride-th point of log(eps + (1 - eps) exp(-d^2 / 2 sigma^2)) (d: distance to
    the nearest map segment facing the sensor), the number of points within their explained
    distance, and (``through``) the numbers of points and of free beams beyond a map wall."""
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    sx = pose[0] + c * sensor[0] - s * sensor[1]
    sy = pose[1] + s * sensor[0] + c * sensor[1]
    ll = 0.0
    n_expl = 0
    n_thr = 0
    n_used = 0
    log_eps = math.log(eps)
    for k in range(0, points.shape[0], stride):
        n_used += 1
        grow = sigma_per_m * ranges[k]
        sigma = sigma0 + grow
        expl = explained0 + grow
        cutoff = max(3.0 * sigma, expl)
        px = pose[0] + c * points[k, 0] - s * points[k, 1]
        py = pose[1] + s * points[k, 0] + c * points[k, 1]
        i0 = min(max(int(np.floor((px - cutoff - origin[0]) / cell)), 0), nx - 1)
        i1 = min(max(int(np.floor((px + cutoff - origin[0]) / cell)), 0), nx - 1)
        j0 = min(max(int(np.floor((py - cutoff - origin[1]) / cell)), 0), ny - 1)
        j1 = min(max(int(np.floor((py + cutoff - origin[1]) / cell)), 0), ny - 1)
        best = cutoff * cutoff
        for cj in range(j0, j1 + 1):
            for p in range(cell_start[cj * nx + i0], cell_start[cj * nx + i1 + 1]):
                j = cell_items[p]
                # the sensor must be on the segment's free (left) side
                if (sx - m_start[j, 0]) * -m_unit[j, 1] + (sy - m_start[j, 1]) * m_unit[j, 0] <= 0.0:
                    continue
                d2 = _pt_seg_d2(px, py, m_start[j, 0], m_start[j, 1], m_end[j, 0], m_end[j, 1])
                if d2 < best:
                    best = d2
        if best < cutoff * cutoff:
            ll += math.log(eps + (1.0 - eps) * math.exp(-0.5 * best / (sigma * sigma)))
            if best <= expl * expl:
                n_expl += 1
        else:
            ll += log_eps
        if through and _through_wall(
            sx, sy, px, py, margin, m_start, m_end, origin, cell, nx, ny, cell_start, cell_items
        ):
            n_thr += 1
    n_free_thr = 0
    if through:
        for k in range(0, free.shape[0], stride):
            px = pose[0] + c * free[k, 0] - s * free[k, 1]
            py = pose[1] + s * free[k, 0] + c * free[k, 1]
            if _through_wall(sx, sy, px, py, margin, m_start, m_end, origin, cell, nx, ny, cell_start, cell_items):
                n_free_thr += 1
    return ll, n_expl, n_thr, n_free_thr, n_used


def score_points(sd: ScanData, md: MapData, pose, *, stride: int = 1, through: bool = True) -> PoseScore:
    """Score the scan's points (and free beams) at ``pose``: see the module doc, step 4.
    ``stride`` > 1 scores every stride-th point only (the log-likelihood scaled back up);
    ``through=False`` leaves out the through-wall test (a quick pre-score)."""
    gp = md.params
    n_all = sd.points_xy.shape[0]
    if n_all == 0:
        return PoseScore(0.0, 0.0, 0.0)
    grid = md.vm.index
    ll, n_expl, n_thr, n_free_thr, n = _score(
        sd.points_xy,
        sd.ranges_m,
        int(stride),
        sd.free_xy,
        np.asarray(pose, np.float64),
        sd.sensor_xy,
        md.vm.start_xy,
        md.vm.end_xy,
        md.vm.unit_directions,
        grid.origin_xy,
        grid.cell_m,
        grid.n_cells_xy[0],
        grid.n_cells_xy[1],
        grid.cell_start,
        grid.cell_items,
        gp.hit_sigma_m,
        gp.hit_sigma_per_m,
        gp.explained_distance_m,
        gp.outlier_level,
        bool(through),
        gp.through_wall_margin_m,
    )
    ll += math.log(gp.through_wall_level) * n_thr + math.log(gp.free_through_wall_level) * n_free_thr
    return PoseScore(float(gp.point_weight * ll * n_all / n), n_expl / n, n_thr / n)


def null_log_likelihood(sd: ScanData, gp: GlobalParams) -> float:
    """The reference: a pose that explains exactly ``reference_explained`` of the points, perfectly."""
    return float(gp.point_weight * sd.points_xy.shape[0] * (1.0 - gp.reference_explained) * math.log(gp.outlier_level))


#: offsets tried along a corridor [m] (coarse, then fine about the best)
_ALONG_COARSE = np.arange(-0.6, 0.6001, 0.15)
_ALONG_FINE = np.array([-0.1, -0.05, 0.05, 0.1])


def slide_along(sd: ScanData, md: MapData, r: Refined) -> np.ndarray:
    """A singular refinement leaves the position along the parallel vectors to the seed: move it
    to where the scan's points fit best (coarse, then fine steps)."""
    assert r.along_xy is not None
    u = np.array([r.along_xy[0], r.along_xy[1], 0.0])
    ll = [score_points(sd, md, r.pose + o * u, stride=2, through=False).log_likelihood for o in _ALONG_COARSE]
    best, best_ll = float(_ALONG_COARSE[int(np.argmax(ll))]), max(ll)
    for o in best + _ALONG_FINE:
        v = score_points(sd, md, r.pose + o * u, stride=2, through=False).log_likelihood
        if v > best_ll:
            best, best_ll = float(o), v
    return r.pose + best * u


# -- the search --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Candidate:
    """A refined, scored hypothesis of one scan. ``singular``: its matched vectors are all
    parallel (the position along them comes from the scan's points only)."""

    pose: np.ndarray
    cov: np.ndarray
    log_likelihood: float
    explained_fraction: float
    through_fraction: float
    n_matches: int
    singular: bool
    votes: float


@dataclass(frozen=True, eq=False)
class SearchStats:
    n_scan_vectors: int
    n_scan_pairs: int
    n_votes: int
    n_seeds: int
    truncated: bool
    timings_s: dict[str, float]


def candidate_at(
    sd: ScanData, md: MapData, pose0, first_gate_m: float, votes: float = 0.0, *, slide: bool = True
) -> Candidate | None:
    """Refine from ``pose0`` (sliding along a corridor when singular and ``slide``) and score."""
    r = refine(sd, md, pose0, first_gate_m)
    if r is None:
        return None
    pose = slide_along(sd, md, r) if slide and r.along_xy is not None else r.pose
    sc = score_points(sd, md, pose)
    return Candidate(
        pose, r.cov, sc.log_likelihood, sc.explained_fraction, sc.through_fraction, r.n_matches, r.singular, votes
    )


def search(sd: ScanData, md: MapData) -> tuple[list[Candidate], SearchStats]:
    """Steps 1-4 on one prepared scan: candidates best first (clustered)."""
    gp = md.params
    t0 = time.perf_counter()
    v = sd.vectors
    idx = md.index
    q_a, q_b, q_alpha, q_cross, q_ext, q_w, q_tol, q_share, s_dirs = _scan_pairs(
        v.start_xy,
        v.end_xy,
        np.ascontiguousarray(v.line_cov[:, 0, 0]),
        gp.min_vector_length_m,
        math.sin(gp.min_pair_angle_rad),
        gp.max_pair_distance_m,
        gp.angle_tol_rad,
        gp.angle_tol_sigma,
        gp.max_angle_tol_rad,
    )
    votes, truncated = _vote(
        q_a,
        q_b,
        q_alpha,
        q_cross,
        q_ext,
        q_w,
        q_tol,
        q_share,
        s_dirs,
        idx.alpha_rad,
        idx.first,
        idx.second,
        idx.extents_m,
        md.vm.start_xy,
        md.vm.unit_directions,
        gp.extent_tol_m,
        gp.max_votes,
    )
    t1 = time.perf_counter()
    seeds = _seeds(votes, gp)
    if gp.corridor_seeds > 0 and q_alpha.shape[0] <= gp.corridor_max_scan_pairs:
        seeds = _merge_seeds(seeds, _corridor_seeds(sd, md), gp)
    t2 = time.perf_counter()
    cands = [c for c in (candidate_at(sd, md, sd_[:3], gp.refine_distance_m, sd_[3]) for sd_ in seeds) if c]
    t3 = time.perf_counter()
    cands = cluster(cands, gp)
    t4 = time.perf_counter()
    timings = {"vote": t1 - t0, "seeds": t2 - t1, "refine_score": t3 - t2, "cluster": t4 - t3, "total": t4 - t0}
    return cands, SearchStats(len(v), int(q_alpha.shape[0]), int(votes.shape[0]), len(seeds), bool(truncated), timings)


def _seeds(votes: np.ndarray, gp: GlobalParams) -> list[tuple[float, float, float, float]]:
    """The best-voted cells, at most one per 3 x 3 x 3 neighbourhood of cells."""
    if votes.shape[0] == 0:
        return []
    bins, n_th = _bin_votes(votes, gp.vote_cell_m, gp.vote_cell_rad)
    order = np.argsort(-bins[:, 0], kind="stable")
    chosen: list[tuple[float, float, float]] = []
    out = []
    for k in order[: 50 * gp.max_seeds].tolist():
        ix, iy, it = bins[k, 4], bins[k, 5], bins[k, 6]
        near = False
        for cx, cy, ct in chosen:
            dt = abs(it - ct) % n_th
            if abs(ix - cx) <= 1 and abs(iy - cy) <= 1 and min(dt, n_th - dt) <= 1:
                near = True
                break
        if near:
            continue
        chosen.append((ix, iy, it))
        out.append((float(bins[k, 1]), float(bins[k, 2]), float(bins[k, 3]), float(bins[k, 0])))
        if len(out) >= gp.max_seeds:
            break
    return out


def _corridor_seeds(sd: ScanData, md: MapData) -> list[tuple[float, float, float, float]]:
    """Seeds from the longest scan vectors laid along map vectors, positioned by the other points
    (see :func:`_corridor_votes`): a corridor seen with only its two parallel walls and far points."""
    gp = md.params
    v = sd.vectors
    if len(v) == 0:
        return []
    order = np.argsort(-v.length_m)[:2]
    rows = []
    grid = md.vm.index
    u = (v.end_xy - v.start_xy) / np.maximum(v.length_m, 1e-12)[:, None]
    min_sin = math.sin(gp.min_pair_angle_rad)
    for a in order.tolist():
        if v.length_m[a] < gp.corridor_min_length_m:
            break
        # points on vectors parallel to the anchor cannot say where along it the robot is
        cross = np.abs(u[a, 0] * u[:, 1] - u[a, 1] * u[:, 0])
        mask = np.ones(sd.points_xy.shape[0], bool)
        for k in np.flatnonzero(cross < min_sin).tolist():
            mask[v.first_index[k] : v.last_index[k] + 1] = False
        pts = np.ascontiguousarray(sd.points_xy[mask][:: max(1, int(mask.sum()) // gp.corridor_max_points + 1)])
        if pts.shape[0] < gp.corridor_min_votes:
            continue
        rows.append(
            _corridor_votes(
                v.start_xy[a],
                v.end_xy[a],
                pts,
                sd.sensor_xy,
                md.vm.start_xy,
                md.vm.end_xy,
                md.vm.unit_directions,
                md.vm.lengths_m,
                0.5 * v.length_m[a],
                min_sin,
                grid.origin_xy,
                grid.cell_m,
                grid.n_cells_xy[0],
                grid.n_cells_xy[1],
                grid.cell_start,
                grid.cell_items,
                gp.corridor_bin_m,
                float(gp.corridor_min_votes),
                2,
            )
        )
    if not rows:
        return []
    allr = np.vstack(rows)
    # many map vectors give a peak by chance: keep the ones the scan's points fit best
    top = allr[np.argsort(-allr[:, 3], kind="stable")[: 4 * gp.corridor_seeds]]
    pre = np.array([score_points(sd, md, r[:3], stride=3, through=False).log_likelihood for r in top])
    best = np.argsort(-pre, kind="stable")[: gp.corridor_seeds]
    return [(float(r[0]), float(r[1]), float(r[2]), float(r[3])) for r in top[best]]


def _merge_seeds(a: list, b: list, gp: GlobalParams) -> list:
    """``a`` then the seeds of ``b`` that are not near one of ``a``."""
    out = list(a)
    for sb in b:
        if not any(same_pose(sb, sa, gp) for sa in a):
            out.append(sb)
    return out


def same_pose(a, b, gp: GlobalParams) -> bool:
    dth = abs(math.atan2(math.sin(a[2] - b[2]), math.cos(a[2] - b[2])))
    return math.hypot(a[0] - b[0], a[1] - b[1]) <= gp.cluster_distance_m and dth <= gp.cluster_angle_rad


def cluster(cands: list[Candidate], gp: GlobalParams) -> list[Candidate]:
    """Best first; a candidate near a better one is merged into it (dropped), votes summed."""
    out: list[Candidate] = []
    for c in sorted(cands, key=lambda c: -c.log_likelihood):
        for k, o in enumerate(out):
            if same_pose(c.pose, o.pose, gp):
                out[k] = dataclasses.replace(o, votes=o.votes + c.votes)
                break
        else:
            out.append(c)
    return out


def plausible(explained_fraction: float, through_fraction: float, gp: GlobalParams) -> bool:
    """Whether a hypothesis explains enough of the scan and contradicts little of the map."""
    return explained_fraction >= gp.min_explained and through_fraction <= gp.max_through_fraction


def decide(
    log_likelihoods, plausibles, n_scans, null_ll: float, gp: GlobalParams, *, singular: bool = False
) -> tuple[GlobalStatus, float, np.ndarray]:
    """Status, the best's log-likelihood ratio over the runner-up (or the reference), and each
    hypothesis' posterior (with the reference as one more alternative). Inputs best first.

    Found: the best is plausible, not ``singular`` (its matched vectors fix the position in
    every direction: along parallel walls only the points would, which map gaps and look-alike
    corridors make unreliable; over several scans, see :class:`GlobalTracker`), was scored on
    ``min_scans`` scans, and beats every other hypothesis and the reference by ``found_log_ratio``. Ambiguous: some hypothesis is
    plausible, but not by that margin. None: no plausible hypothesis.
    """
    if len(log_likelihoods) == 0:
        return GlobalStatus.NONE, -math.inf, np.zeros(0)
    ll = np.asarray(log_likelihoods, np.float64)
    allll = np.append(ll, null_ll)
    post = np.exp(allll - allll.max())
    post = post[:-1] / post.sum()
    runner = max(float(ll[1]) if ll.size > 1 else -math.inf, null_ll)
    ratio = float(ll[0] - runner)
    if not plausibles[0]:
        return (GlobalStatus.AMBIGUOUS if any(plausibles) else GlobalStatus.NONE), ratio, post
    if not singular and ratio >= gp.found_log_ratio and n_scans[0] >= gp.min_scans:
        return GlobalStatus.FOUND, ratio, post
    return GlobalStatus.AMBIGUOUS, ratio, post


def global_localize(
    vector_map: VectorMap,
    scan: Scan,
    *,
    params: GlobalParams | None = None,
    index: PairIndex | None = None,
    segmentation: SegmentationParams | None = None,
    estimation: EstimationParams | None = None,
    top_k: int | None = None,
) -> GlobalResult:
    """Where is the robot, from one scan and no prior pose? Ranked hypotheses and a status.

    ``index`` (from :func:`build_pair_index` for this map and ``params``) is built when not given;
    pass it to avoid rebuilding per call. ``segmentation``: how vectors are extracted (its
    ``max_range_m`` is replaced by ``params.max_range_m``); ``estimation``: ``singular_ratio`` and
    ``map_sigma_m`` of the refinement. At most ``top_k`` (default ``params.max_hypotheses``)
    hypotheses are returned, best first. Never raises on a bad scan: no vectors gives ``none``.
    """
    md = MapData.build(vector_map, params, index, estimation)
    gp = md.params
    sd = prepare_scan(scan, gp, segmentation)
    cands, stats = search(sd, md)
    null_ll = null_log_likelihood(sd, gp)
    k = gp.max_hypotheses if top_k is None else max(int(top_k), 1)

    def judge(cands):
        ok = [plausible(c.explained_fraction, c.through_fraction, gp) for c in cands]
        singular = bool(cands and cands[0].singular)
        return ok, decide([c.log_likelihood for c in cands], ok, [1] * len(cands), null_ll, gp, singular=singular)

    ok, (status, ratio, post) = judge(cands)
    hyps = tuple(
        Hypothesis(
            c.pose,
            c.cov,
            float(p),
            c.explained_fraction,
            c.through_fraction,
            1,
            c.log_likelihood,
            c.n_matches,
            c.singular,
            c.votes,
        )
        for c, p, good in zip(cands, post, ok, strict=True)
        if good
    )[:k]
    reason = _reason(status, stats, cands, gp)
    return GlobalResult(
        status,
        hyps,
        ratio,
        stats.n_scan_vectors,
        stats.n_scan_pairs,
        stats.n_votes,
        stats.n_seeds,
        reason,
        stats.timings_s,
    )


def _reason(status: GlobalStatus, stats: SearchStats, cands: list[Candidate], gp: GlobalParams) -> str:
    if status is not GlobalStatus.NONE:
        return "votes truncated at max_votes" if stats.truncated else ""
    if stats.n_scan_vectors == 0:
        return "no vectors in the scan"
    if stats.n_scan_pairs == 0:
        return "no pair of non-parallel scan vectors (a plain corridor or too few walls)"
    if not cands:
        return "no voted pose survived refinement"
    c = cands[0]
    return (
        f"no plausible hypothesis (the best explains {c.explained_fraction:.0%} of the scan, "
        f"{c.through_fraction:.0%} of its beams through walls)"
    )


def score_pose(
    vector_map: VectorMap,
    scan: Scan,
    pose,
    *,
    params: GlobalParams | None = None,
    segmentation: SegmentationParams | None = None,
) -> PoseScore:
    """How well the map explains ``scan`` at ``pose`` (log-likelihood, explained and through-wall
    fractions): a health score for a tracker."""
    gp = params or GlobalParams()
    sd = prepare_scan(scan, gp, segmentation)
    md = MapData(vector_map.matching_view.merged, _EMPTY_INDEX, gp, EstimationParams())
    return score_points(sd, md, pose)


_EMPTY_INDEX = PairIndex(
    np.zeros(0, np.float32), np.zeros(0, np.int32), np.zeros(0, np.int32), np.zeros((0, 4), np.float32), 0, "", (), 0.0
)
