"""A directed vector map from a robot's log and trusted poses (a SLAM result), one scan at a time.

Every scan's vectors (:func:`vecloc.extraction.extract_vectors`, free space on their left) are placed
at the scan's trusted pose and fused into *walls*: a piece joins the wall whose fitted line it lies
on (direction within ``angle_tol_rad``, both end points within ``dist_tol_m`` of the line, within
``join_gap_m`` of its extent along it), else it starts a new one. A wall keeps

- the sums of its points (n, x, y, x^2, y^2, xy about a fixed origin), so its line is the total
  least-squares line of every point seen on it from every pose, and its sigma the points' spread
  about that line (the wall band: sensor noise plus pose error);
- a coverage count along its axis in ``bin_m`` bins: how many views saw each stretch.

At the end, walls that lie on one line and touch are merged (:func:`vecloc.mapclean.candidate_pairs`
finds the pairs), each wall's stretches seen from at least ``min_views`` poses (over at least
``min_seen_s`` or from poses ``min_baseline_m`` apart) become map vectors on
its fitted line, and end points of walls that meet at a corner are moved to the corner. What was
seen from fewer poses (people, doors that moved, glimpses) is dropped and reported. Vectors at
least ``wall_length_m`` long are walls, shorter ones furniture.

Memory holds the walls, never the scans: :func:`build_map_from_log` streams the log.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from vecloc.calibrate import apply_sensor_params
from vecloc.errors import MapError, VeclocError
from vecloc.extraction import extract_vectors
from vecloc.params import SegmentationParams, _p, _Validated
from vecloc.scan import Scan, scan_points_xy
from vecloc.vmap import VectorMap

__all__ = [
    "KIND_DROPPED",
    "KIND_FURNITURE",
    "KIND_WALL",
    "LAYER_DROPPED",
    "LAYER_FURNITURE",
    "LAYER_WALLS",
    "BuiltMap",
    "MapBuildError",
    "MapBuildParams",
    "MapBuilder",
    "PoseLookup",
    "build_map",
    "build_map_from_log",
]

LAYER_WALLS = "WALLS"
LAYER_FURNITURE = "FURNITURE"
LAYER_DROPPED = "DROPPED_TRANSIENT"
KIND_WALL, KIND_FURNITURE, KIND_DROPPED = 0, 1, 2
_KIND_LAYERS = (LAYER_WALLS, LAYER_FURNITURE, LAYER_DROPPED)
#: statuses of a localize CSV whose poses are trusted
TRUSTED_STATUS = ("ok", "singular")


class MapBuildError(VeclocError):
    """A map cannot be built: no trusted pose for any scan, nothing seen often enough, bad poses."""


@dataclass(frozen=True)
class MapBuildParams(_Validated):
    """Fusing scan vectors into map vectors (``vecloc map build``)."""

    min_views: int = _p(3, "views", 1, 10000, "a stretch of wall must be seen from this many poses to be kept", 1)
    angle_tol_rad: float = _p(0.07, "rad", 0.001, 0.5, "a piece joins a wall whose direction differs less", 0.005)
    dist_tol_m: float = _p(0.08, "m", 0.001, 1.0, "and whose line passes this close to both its end points", 0.005)
    join_gap_m: float = _p(0.3, "m", 0.0, 5.0, "and whose extent along the line it reaches within this", 0.01)
    bin_m: float = _p(0.02, "m", 0.001, 1.0, "resolution of a wall's coverage count along its line", 0.005)
    close_gap_m: float = _p(0.1, "m", 0.0, 5.0, "gaps in a wall's coverage shorter than this are closed", 0.01)
    min_length_m: float = _p(0.3, "m", 0.0, 100.0, "shortest map vector kept", 0.01)
    wall_length_m: float = _p(1.0, "m", 0.0, 1000.0, "kept vectors this long are walls, shorter ones furniture", 0.1)
    corner_snap_m: float = _p(
        0.25, "m", 0.0, 5.0, "end points of two walls this close to the corner of their lines move to it", 0.01
    )
    corner_min_angle_rad: float = _p(0.5, "rad", 0.0, 1.57, "only walls meeting at this angle or more make a corner")
    max_range_m: float = _p(30.0, "m", 0.5, 1000.0, "scan points farther than this are not used", 0.5)
    min_move_m: float = _p(
        0.02, "m", 0.0, 10.0, "a scan is used once the pose moved this far (or turned) since the last used one", 0.005
    )
    min_turn_rad: float = _p(0.02, "rad", 0.0, 3.2, "or turned this much", 0.005)
    min_seen_s: float = _p(
        0.5,
        "s",
        0.0,
        1e6,
        "a wall must be seen over at least this long, or from poses min_baseline_m apart (a person passing by "
        "is not a wall)",
        0.1,
    )
    min_baseline_m: float = _p(0.3, "m", 0.0, 1e3, "or from poses at least this far apart", 0.05)


@dataclass(frozen=True, eq=False)
class BuiltMap:
    """Map vectors built from a log. ``segments`` (K, 4) ``x1, y1, x2, y2`` [m], free space on the left;
    ``views`` (K,) poses that saw each (the most of any stretch of it); ``sigma_m`` (K,) the spread of
    its points about its line; ``kind`` (K,) :data:`KIND_WALL`, :data:`KIND_FURNITURE` or
    :data:`KIND_DROPPED` (seen from fewer than ``min_views`` poses, or shorter than ``min_length_m``)."""

    segments: np.ndarray
    views: np.ndarray
    sigma_m: np.ndarray
    kind: np.ndarray
    layer_names: tuple[str, ...] = _KIND_LAYERS
    layer_ids: np.ndarray | None = None
    stats: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.segments.shape[0])

    def count(self, kind: int) -> int:
        return int(np.count_nonzero(self.kind == kind))

    def to_vector_map(self, *, include_dropped: bool = False, meta: dict | None = None) -> VectorMap:
        """The kept vectors (and the dropped ones on their own layer, if asked) as a :class:`VectorMap`.

        ``meta`` gains ``views`` and ``sigma_m``: one entry per vector of the map, in its order
        (the JSON map keeps them, and ``load_map`` reads such a file as any other)."""
        keep = np.ones(len(self), bool) if include_dropped else self.kind != KIND_DROPPED
        ids = self.layer_ids if self.layer_ids is not None else self.kind
        m = dict(meta or {})
        m["mapbuild"] = dict(self.stats)
        m["views"] = [int(v) for v in self.views[keep]]
        m["sigma_m"] = [round(float(s), 5) for s in self.sigma_m[keep]]
        if len(self) and not keep.any():
            raise MapBuildError("no wall was seen often enough to be kept (lower --min-views?)")
        return VectorMap(
            self.segments[keep, 0:2], self.segments[keep, 2:4], np.asarray(ids[keep], np.int32), self.layer_names, m
        )


# -- the walls being built -----------------------------------------------------------------------------
_CELL_M = 1.0


class _Walls:
    """Walls under construction: reference axis, point sums, fitted line, extent, coverage."""

    def __init__(self, p: MapBuildParams) -> None:
        self.p = p
        self.p0: list[tuple[float, float]] = []  # origin of the reference axis
        self.u0: list[tuple[float, float]] = []  # its unit direction
        self.sums: list[np.ndarray] = []  # n, sx, sy, sxx, syy, sxy of points - p0
        self.line: list[tuple[float, float, float]] = []  # ux, uy, rho: n = (-uy, ux), n . p = rho
        self.extent: list[list[float]] = []  # [tmin, tmax] on the reference axis
        self.cov_lo: list[int] = []  # first bin of the coverage array
        self.cover: list[np.ndarray] = []  # views per bin
        self.n_views: list[int] = []
        self.last_scan: list[int] = []
        self.seen_s: list[list[float]] = []  # [first, last] time seen
        self.view0: list[tuple[float, float]] = []  # the first viewing position
        self.baseline: list[float] = []  # farthest viewing position from it
        self.alive: list[bool] = []
        self.cells: dict[tuple[int, int], list[int]] = {}

    def __len__(self) -> int:
        return len(self.p0)

    # -- spatial lookup
    def _register(self, w: int, t_a: float, t_b: float) -> None:
        (px, py), (ux, uy) = self.p0[w], self.u0[w]
        g = self.p.join_gap_m
        n = max(2, math.ceil((t_b - t_a + 2 * g) / (0.5 * _CELL_M)) + 1)
        seen = set()
        for t in np.linspace(t_a - g, t_b + g, n).tolist():
            c = (math.floor((px + ux * t) / _CELL_M), math.floor((py + uy * t) / _CELL_M))
            if c in seen:
                continue
            seen.add(c)
            lst = self.cells.setdefault(c, [])
            if not lst or lst[-1] != w:
                if w not in lst:
                    lst.append(w)

    def candidates(self, ax: float, ay: float, bx: float, by: float) -> set[int]:
        r = self.p.dist_tol_m + self.p.join_gap_m + 0.1
        x0, x1 = math.floor((min(ax, bx) - r) / _CELL_M), math.floor((max(ax, bx) + r) / _CELL_M)
        y0, y1 = math.floor((min(ay, by) - r) / _CELL_M), math.floor((max(ay, by) + r) / _CELL_M)
        out: set[int] = set()
        if (x1 - x0 + 1) * (y1 - y0 + 1) > 4 * (abs(bx - ax) + abs(by - ay) + 4 * r) / _CELL_M + 16:
            # a long diagonal piece: walk along it instead of its whole bounding box
            n = int(math.hypot(bx - ax, by - ay) / (0.5 * _CELL_M)) + 2
            k = math.ceil(r / _CELL_M)
            for t in np.linspace(0.0, 1.0, n).tolist():
                cx = math.floor((ax + t * (bx - ax)) / _CELL_M)
                cy = math.floor((ay + t * (by - ay)) / _CELL_M)
                for i in range(cx - k, cx + k + 1):
                    for j in range(cy - k, cy + k + 1):
                        out.update(self.cells.get((i, j), ()))
            return out
        for i in range(x0, x1 + 1):
            for j in range(y0, y1 + 1):
                out.update(self.cells.get((i, j), ()))
        return out

    # -- geometry
    @staticmethod
    def fit(p0, u0, s: np.ndarray) -> tuple[float, float, float, float]:
        """ux, uy, rho and the point variance about the line, from sums about p0."""
        n = s[0]
        mx, my = s[1] / n, s[2] / n
        cxx = s[3] / n - mx * mx
        cyy = s[4] / n - my * my
        cxy = s[5] / n - mx * my
        half = 0.5 * (cxx - cyy)
        root = math.sqrt(half * half + cxy * cxy)
        lam_max = 0.5 * (cxx + cyy) + root
        lam_min = max(0.5 * (cxx + cyy) - root, 0.0)
        # eigenvector of the largest eigenvalue: the line's direction
        if abs(cxx - lam_max) > abs(cyy - lam_max):
            ux, uy = cxy, lam_max - cxx
        else:
            ux, uy = lam_max - cyy, cxy
        norm = math.hypot(ux, uy)
        if norm < 1e-15:
            ux, uy = u0
        else:
            ux, uy = ux / norm, uy / norm
        if ux * u0[0] + uy * u0[1] < 0:
            ux, uy = -ux, -uy
        rho = -uy * (mx + p0[0]) + ux * (my + p0[1])
        return ux, uy, rho, lam_min

    def new(self, a, b, sums_abs: np.ndarray, scan_id: int, t_s: float = 0.0, view_xy=(0.0, 0.0)) -> int:
        w = len(self.p0)
        dx, dy = b[0] - a[0], b[1] - a[1]
        length = math.hypot(dx, dy)
        u0 = (dx / length, dy / length)
        p0 = (float(a[0]), float(a[1]))
        self.p0.append(p0)
        self.u0.append(u0)
        s = _shift_sums(sums_abs, p0)
        self.sums.append(s)
        ux, uy, rho, _ = self.fit(p0, u0, s)
        self.line.append((ux, uy, rho))
        self.extent.append([0.0, length])
        lo = 0
        hi = math.floor(length / self.p.bin_m + 0.5)
        self.cov_lo.append(lo)
        self.cover.append(np.ones(max(hi - lo, 1), np.int32))
        self.n_views.append(1)
        self.last_scan.append(scan_id)
        self.seen_s.append([t_s, t_s])
        self.view0.append((float(view_xy[0]), float(view_xy[1])))
        self.baseline.append(0.0)
        self.alive.append(True)
        self._register(w, 0.0, length)
        return w

    def add(self, w: int, a, b, sums_abs: np.ndarray, scan_id: int, t_s: float = 0.0, view_xy=(0.0, 0.0)) -> None:
        p0, u0 = self.p0[w], self.u0[w]
        self.sums[w] += _shift_sums(sums_abs, p0)
        ux, uy, rho, _ = self.fit(p0, u0, self.sums[w])
        self.line[w] = (ux, uy, rho)
        ta = u0[0] * (a[0] - p0[0]) + u0[1] * (a[1] - p0[1])
        tb = u0[0] * (b[0] - p0[0]) + u0[1] * (b[1] - p0[1])
        ta, tb = min(ta, tb), max(ta, tb)
        ext = self.extent[w]
        grow = ta < ext[0] or tb > ext[1]
        if grow:
            old = (ext[0], ext[1])
            ext[0], ext[1] = min(ext[0], ta), max(ext[1], tb)
            if ext[0] < old[0]:
                self._register(w, ext[0], old[0])
            if ext[1] > old[1]:
                self._register(w, old[1], ext[1])
        self._count(w, ta, tb, 1)
        if self.last_scan[w] != scan_id:
            self.n_views[w] += 1
            self.last_scan[w] = scan_id
        seen = self.seen_s[w]
        seen[0], seen[1] = min(seen[0], t_s), max(seen[1], t_s)
        v0 = self.view0[w]
        self.baseline[w] = max(self.baseline[w], math.hypot(view_xy[0] - v0[0], view_xy[1] - v0[1]))

    def _count(self, w: int, ta: float, tb: float, k) -> None:
        b = self.p.bin_m
        i0 = math.floor(ta / b + 0.5)
        i1 = max(math.floor(tb / b + 0.5), i0 + 1)
        lo, cov = self.cov_lo[w], self.cover[w]
        hi = lo + cov.shape[0]
        if i0 < lo or i1 > hi:
            nlo, nhi = min(lo, i0), max(hi, i1)
            grown = np.zeros(nhi - nlo, np.int32)
            grown[lo - nlo : lo - nlo + cov.shape[0]] = cov
            self.cov_lo[w], self.cover[w] = nlo, grown
            lo, cov = nlo, grown
        cov[i0 - lo : i1 - lo] += k

    def match(self, a, b, d) -> int:
        """The wall a piece a -> b (unit direction d) joins, or -1."""
        p = self.p
        cos_tol = math.cos(p.angle_tol_rad)
        best, best_err = -1, p.dist_tol_m
        for w in self.candidates(a[0], a[1], b[0], b[1]):
            if not self.alive[w]:
                continue
            ux, uy, rho = self.line[w]
            if ux * d[0] + uy * d[1] < cos_tol:
                continue
            ea = abs(-uy * a[0] + ux * a[1] - rho)
            eb = abs(-uy * b[0] + ux * b[1] - rho)
            err = max(ea, eb)
            if err > best_err:
                continue
            (px, py), (vx, vy) = self.p0[w], self.u0[w]
            ta = vx * (a[0] - px) + vy * (a[1] - py)
            tb = vx * (b[0] - px) + vy * (b[1] - py)
            ext = self.extent[w]
            if min(ta, tb) > ext[1] + p.join_gap_m or max(ta, tb) < ext[0] - p.join_gap_m:
                continue
            best, best_err = w, err
        return best

    # -- merging walls at the end
    def absorb(self, w: int, v: int) -> None:
        """Wall v joins wall w."""
        p0w, u0w = self.p0[w], self.u0[w]
        p0v, u0v = self.p0[v], self.u0[v]
        self.sums[w] += _move_sums(self.sums[v], p0v, p0w)
        ux, uy, rho, _ = self.fit(p0w, u0w, self.sums[w])
        self.line[w] = (ux, uy, rho)
        b = self.p.bin_m
        lo, cov = self.cov_lo[v], self.cover[v]
        idx = np.flatnonzero(cov)
        if idx.size:
            t_v = (lo + idx + 0.5) * b  # bin centres on v's axis
            x = p0v[0] + u0v[0] * t_v - p0w[0]
            y = p0v[1] + u0v[1] * t_v - p0w[1]
            t_w = u0w[0] * x + u0w[1] * y
            # bin edges of v's runs on w's axis: add each bin's count where its centre falls
            bins = np.floor(t_w / b).astype(np.int64)
            self._count(w, float(bins.min()) * b, float(bins.max() + 1) * b, 0)  # grow to fit
            np.add.at(self.cover[w], bins - self.cov_lo[w], cov[idx])
            ext = self.extent[w]
            ext[0], ext[1] = min(ext[0], float(t_w.min()) - 0.5 * b), max(ext[1], float(t_w.max()) + 0.5 * b)
        self.n_views[w] += self.n_views[v]
        sw, sv = self.seen_s[w], self.seen_s[v]
        sw[0], sw[1] = min(sw[0], sv[0]), max(sw[1], sv[1])
        gap = math.hypot(self.view0[v][0] - self.view0[w][0], self.view0[v][1] - self.view0[w][1])
        self.baseline[w] = max(self.baseline[w], gap + self.baseline[v] if self.baseline[v] else gap)
        self.alive[v] = False

    def segment(self, w: int) -> list[float]:
        """The wall's extent as a segment on its fitted line."""
        return self.piece(w, self.extent[w][0], self.extent[w][1], self.line[w])

    def piece(self, w: int, t_a: float, t_b: float, line) -> list[float]:
        """x1, y1, x2, y2 of the stretch [t_a, t_b] of the reference axis, on ``line`` (ux, uy, rho)."""
        ux, uy, rho = line
        (px, py), (vx, vy) = self.p0[w], self.u0[w]
        out: list[float] = []
        for t in (t_a, t_b):
            x, y = px + vx * t, py + vy * t
            s = ux * x + uy * y
            out += [-uy * rho + ux * s, ux * rho + uy * s]
        return out


def _shift_sums(s_abs: np.ndarray, p0) -> np.ndarray:
    """Sums of points (n, sx, sy, sxx, syy, sxy) re-expressed about p0."""
    return _move_sums(s_abs, (0.0, 0.0), p0)


def _move_sums(s: np.ndarray, p_from, p_to) -> np.ndarray:
    """Sums about p_from -> sums about p_to (points q - p_to = (q - p_from) + delta)."""
    dx, dy = p_from[0] - p_to[0], p_from[1] - p_to[1]
    n, sx, sy, sxx, syy, sxy = s
    return np.array(
        [
            n,
            sx + n * dx,
            sy + n * dy,
            sxx + 2 * dx * sx + n * dx * dx,
            syy + 2 * dy * sy + n * dy * dy,
            sxy + dx * sy + dy * sx + n * dx * dy,
        ]
    )


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True."""
    if not mask.any():
        return []
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _close_gaps(mask: np.ndarray, max_gap: int) -> np.ndarray:
    if max_gap <= 0:
        return mask
    out = mask.copy()
    runs = _runs(~mask)
    for a, b in runs:
        if a > 0 and b < mask.shape[0] and b - a <= max_gap:
            out[a:b] = True
    return out


# -- the builder -------------------------------------------------------------------------------------
class MapBuilder:
    """Fuses scans placed at trusted poses into map vectors; :meth:`add_scan` per scan, :meth:`result` once.

    >>> b = MapBuilder()                                    # doctest: +SKIP
    >>> for scan, pose in zip(scans, poses): b.add_scan(scan, pose)
    >>> built = b.result()
    """

    def __init__(self, params: MapBuildParams | None = None, segmentation: SegmentationParams | None = None) -> None:
        self.params = params or MapBuildParams()
        self.segmentation = segmentation or SegmentationParams()
        self._walls = _Walls(self.params)
        self._last_pose: tuple[float, float, float] | None = None
        self.scans_seen = 0
        self.scans_used = 0
        self.pieces = 0

    def _moved(self, pose) -> bool:
        if self._last_pose is None:
            return True
        x, y, th = self._last_pose
        dth = abs(math.atan2(math.sin(pose[2] - th), math.cos(pose[2] - th)))
        return math.hypot(pose[0] - x, pose[1] - y) >= self.params.min_move_m or dth >= self.params.min_turn_rad

    def add_scan(self, scan: Scan, pose_map_robot) -> int:
        """Place ``scan`` at the robot pose (x, y, theta) in the map frame; returns the pieces added
        (0 when the robot has not moved enough since the last scan used)."""
        self.scans_seen += 1
        pose = tuple(float(v) for v in pose_map_robot)
        if not all(math.isfinite(v) for v in pose):
            return 0
        if not self._moved(pose):
            return 0
        sp = self.segmentation
        scan = apply_sensor_params(scan, sp)
        pts = scan_points_xy(scan, sp.min_range_m, min(sp.max_range_m, self.params.max_range_m))
        self._last_pose = pose  # type: ignore[assignment]
        self.scans_used += 1
        if pts.shape[0] < 3:
            return 0
        vec = extract_vectors(pts, sp)
        if not len(vec):
            return 0
        c, s = math.cos(pose[2]), math.sin(pose[2])
        world = pts @ np.array([[c, s], [-s, c]]) + np.array(pose[:2])
        a_w = vec.start_xy @ np.array([[c, s], [-s, c]]) + np.array(pose[:2])
        b_w = vec.end_xy @ np.array([[c, s], [-s, c]]) + np.array(pose[:2])
        # sums of each vector's points (first..last), from cumulative sums over the scan
        x, y = world[:, 0], world[:, 1]
        cs = np.vstack([np.zeros(5), np.cumsum(np.column_stack([x, y, x * x, y * y, x * y]), axis=0)])
        first, last = vec.first_index, vec.last_index + 1
        sums = np.column_stack([(last - first).astype(np.float64), cs[last] - cs[first]])
        return self.add_pieces(a_w, b_w, sums, float(scan.t), pose[:2])

    def add_pieces(self, a_w: np.ndarray, b_w: np.ndarray, sums: np.ndarray, t_s: float, view_xy) -> int:
        """Fuse pieces seen from one pose: start and end points (K, 2) in the map frame, free space on
        the left, and the sums (K, 6) ``n, sx, sy, sxx, syy, sxy`` of each piece's points (map frame)."""
        scan_id = self.scans_used
        pose = (float(view_xy[0]), float(view_xy[1]))
        for k in range(a_w.shape[0]):
            a, b = a_w[k].tolist(), b_w[k].tolist()
            length = math.hypot(b[0] - a[0], b[1] - a[1])
            if length <= 1e-9:
                continue
            d = ((b[0] - a[0]) / length, (b[1] - a[1]) / length)
            w = self._walls.match(a, b, d)
            if w < 0:
                self._walls.new(a, b, sums[k], scan_id, t_s, pose)
            else:
                self._walls.add(w, a, b, sums[k], scan_id, t_s, pose)
            self.pieces += 1
        return a_w.shape[0]

    def _merge_walls(self) -> int:
        """Merge walls on one line that overlap or touch; returns how many were absorbed."""
        from vecloc.mapclean import candidate_pairs

        W, p = self._walls, self.params
        total = 0
        for _ in range(4):
            ids = [w for w in range(len(W)) if W.alive[w]]
            if len(ids) < 2:
                break
            seg = np.array([W.segment(w) for w in ids])
            pairs = candidate_pairs(seg, p.dist_tol_m + p.join_gap_m)
            if pairs.shape[0] == 0:
                break
            cos_tol = math.cos(p.angle_tol_rad)
            parent = list(range(len(ids)))
            merged = 0
            for i, j in pairs.tolist():
                wi, wj = ids[i], ids[j]
                ui, uj = W.line[wi], W.line[wj]
                if ui[0] * uj[0] + ui[1] * uj[1] < cos_tol:
                    continue
                if not (_near_line(seg[j], ui, p.dist_tol_m) and _near_line(seg[i], uj, p.dist_tol_m)):
                    continue
                d = np.array([ui[0], ui[1]])
                a0, a1 = seg[i, 0:2] @ d, seg[i, 2:4] @ d
                b0, b1 = seg[j, 0:2] @ d, seg[j, 2:4] @ d
                if min(b0, b1) > max(a0, a1) + p.join_gap_m or max(b0, b1) < min(a0, a1) - p.join_gap_m:
                    continue
                ri, rj = _find(parent, i), _find(parent, j)
                if ri != rj:
                    parent[rj] = ri
            groups: dict[int, list[int]] = {}
            for i in range(len(ids)):
                groups.setdefault(_find(parent, i), []).append(i)
            for members in groups.values():
                if len(members) < 2:
                    continue
                members.sort(key=lambda i: -float(W.sums[ids[i]][0]))
                head = ids[members[0]]
                for i in members[1:]:
                    W.absorb(head, ids[i])
                    merged += 1
            total += merged
            if not merged:
                break
        return total

    def result(self) -> BuiltMap:
        """The map vectors of everything added so far (walls, furniture, dropped pieces)."""
        p = self.params
        n_merged = self._merge_walls()
        W = self._walls
        segs, views, sigmas, kinds = [], [], [], []
        gap_bins = round(p.close_gap_m / p.bin_m)
        for w in range(len(W)):
            if not W.alive[w]:
                continue
            ux, uy, rho, var = W.fit(W.p0[w], W.u0[w], W.sums[w])
            sigma = math.sqrt(var)
            cov = W.cover[w]
            lo = W.cov_lo[w]
            seen = _close_gaps(cov > 0, gap_bins)
            lasting = W.seen_s[w][1] - W.seen_s[w][0] >= p.min_seen_s or W.baseline[w] >= p.min_baseline_m
            often = W.n_views[w] >= p.min_views and lasting
            good = _close_gaps(cov >= p.min_views, gap_bins) if often else np.zeros_like(seen)
            for a, b in _runs(seen):
                sub = good[a:b]
                kept = [(a + i, a + j) for i, j in _runs(sub) if (j - i) * p.bin_m >= p.min_length_m]
                for i, j in kept:
                    length = (j - i) * p.bin_m
                    segs.append(W.piece(w, (lo + i) * p.bin_m, (lo + j) * p.bin_m, (ux, uy, rho)))
                    views.append(int(cov[i:j].max()))
                    sigmas.append(sigma)
                    kinds.append(KIND_WALL if length >= p.wall_length_m else KIND_FURNITURE)
                if not kept and (b - a) * p.bin_m >= p.min_length_m:
                    segs.append(W.piece(w, (lo + a) * p.bin_m, (lo + b) * p.bin_m, (ux, uy, rho)))
                    views.append(int(cov[a:b].max()))
                    sigmas.append(sigma)
                    kinds.append(KIND_DROPPED)
        seg = np.asarray(segs, np.float64).reshape(-1, 4)
        kind = np.asarray(kinds, np.int32)
        views_a = np.asarray(views, np.int64)
        n_shadows = _drop_shadows(seg, kind, views_a, p.dist_tol_m, 3.0 * p.angle_tol_rad)
        n_snapped = _snap_corners(seg, kind != KIND_DROPPED, p.corner_snap_m, p.corner_min_angle_rad)
        stats = {
            "scans_seen": self.scans_seen,
            "scans_used": self.scans_used,
            "pieces": self.pieces,
            "walls_fused": int(sum(W.alive)),
            "walls_merged_at_end": n_merged,
            "corners_snapped": n_snapped,
            "shadows_dropped": n_shadows,
            "min_views": p.min_views,
        }
        built = BuiltMap(seg, np.asarray(views, np.int64), np.asarray(sigmas, np.float64), kind, stats=stats)
        stats.update(
            walls=built.count(KIND_WALL), furniture=built.count(KIND_FURNITURE), dropped=built.count(KIND_DROPPED)
        )
        return built


def _find(parent: list[int], i: int) -> int:
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


def _near_line(seg: np.ndarray, line, tol: float) -> bool:
    ux, uy, rho = line
    return abs(-uy * seg[0] + ux * seg[1] - rho) <= tol and abs(-uy * seg[2] + ux * seg[3] - rho) <= tol


def _drop_shadows(seg: np.ndarray, kind: np.ndarray, views: np.ndarray, dist_m: float, angle_rad: float) -> int:
    """Kept vectors lying along a vector seen more often (end points within ``dist_m`` of it, direction
    within ``angle_rad``) are the same wall seen badly (a corner's mixed points): dropped (in place)."""
    from vecloc.mapclean import candidate_pairs

    if seg.shape[0] < 2:
        return 0
    pairs = candidate_pairs(seg, dist_m)
    d = seg[:, 2:4] - seg[:, 0:2]
    u = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
    n = 0
    for i, j in pairs.tolist():
        if kind[i] == KIND_DROPPED or kind[j] == KIND_DROPPED or u[i] @ u[j] < math.cos(angle_rad):
            continue
        weak, strong = (i, j) if views[i] < views[j] else (j, i)
        a, b = seg[strong, 0:2], seg[strong, 2:4]
        ab = b - a
        lam = np.clip(((seg[weak].reshape(2, 2) - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
        dist = np.hypot(*(a + lam[:, None] * ab - seg[weak].reshape(2, 2)).T)
        if dist.max() <= dist_m:
            kind[weak] = KIND_DROPPED
            n += 1
    return n


def _snap_corners(seg: np.ndarray, usable: np.ndarray, snap_m: float, min_angle_rad: float) -> int:
    """Move end points of walls that meet at a corner onto the intersection of their lines (in place)."""
    if snap_m <= 0 or seg.shape[0] < 2:
        return 0
    from scipy.spatial import cKDTree

    idx = np.flatnonzero(usable)
    if idx.size < 2:
        return 0
    pts = np.vstack([seg[idx, 0:2], seg[idx, 2:4]])  # row r: vector idx[r % n], start if r < n
    n = idx.size
    tree = cKDTree(pts)
    pairs = tree.query_pairs(2 * snap_m, output_type="ndarray")
    if pairs.size == 0:
        return 0
    d = seg[:, 2:4] - seg[:, 0:2]
    length = np.hypot(d[:, 0], d[:, 1])
    u = d / np.maximum(length, 1e-12)[:, None]
    best: dict[int, tuple[float, np.ndarray]] = {}
    for r, q in pairs.tolist():
        i, j = idx[r % n], idx[q % n]
        if i == j:
            continue
        cross = u[i, 0] * u[j, 1] - u[i, 1] * u[j, 0]
        if abs(cross) < math.sin(min_angle_rad):
            continue
        # intersection of the two lines
        pi, pj = seg[i, 0:2], seg[j, 0:2]
        t = ((pj[0] - pi[0]) * u[j, 1] - (pj[1] - pi[1]) * u[j, 0]) / cross
        x = pi + t * u[i]
        di, dj = np.hypot(*(x - pts[r])), np.hypot(*(x - pts[q]))
        if di > snap_m or dj > snap_m:
            continue
        for row, dist in ((r, di), (q, dj)):
            if row not in best or dist < best[row][0]:
                best[row] = (dist, x)
    moved = 0
    for row, (_, x) in best.items():
        v = idx[row % n]
        col = slice(0, 2) if row < n else slice(2, 4)
        other = seg[v, 2:4] if row < n else seg[v, 0:2]
        new_len = np.hypot(*(other - x))
        if new_len < 0.5 * length[v]:
            continue
        seg[v, col] = x
        moved += 1
    return moved


# -- poses --------------------------------------------------------------------------------------------
class PoseLookup:
    """Trusted poses at scan times, interpolated from a trajectory (times (N,), poses (N, 3)).

    A scan more than ``max_gap_s`` from the nearest pose on either side gets none."""

    def __init__(self, t_s, poses, *, max_gap_s: float = 0.25) -> None:
        t = np.asarray(t_s, np.float64).reshape(-1)
        q = np.asarray(poses, np.float64).reshape(-1, 3)
        ok = np.isfinite(t) & np.isfinite(q).all(axis=1)
        t, q = t[ok], q[ok]
        if t.size == 0:
            raise MapBuildError("the trajectory holds no finite pose")
        order = np.argsort(t, kind="stable")
        self.t, self.q = t[order], q[order]
        self.max_gap_s = max_gap_s

    def at(self, t: float) -> tuple[float, float, float] | None:
        tt = self.t
        k = int(np.searchsorted(tt, t))
        if k < tt.size and abs(tt[k] - t) < 1e-6:
            return tuple(self.q[k].tolist())  # type: ignore[return-value]
        if k == 0 or k == tt.size:
            j = 0 if k == 0 else tt.size - 1
            return tuple(self.q[j].tolist()) if abs(tt[j] - t) <= 1e-3 else None  # type: ignore[return-value]
        if t - tt[k - 1] > self.max_gap_s or tt[k] - t > self.max_gap_s:
            return None
        from vecloc.geometry import interpolate_pose

        return interpolate_pose(tt[k - 1], self.q[k - 1], tt[k], self.q[k], t)


def _trusted_rows(traj) -> tuple[np.ndarray, np.ndarray]:
    t, q = traj.t_s, traj.poses
    if traj.status is not None:
        keep = np.isin(traj.status, TRUSTED_STATUS)
        if not keep.any():
            raise MapBuildError(f"{traj.source or 'the trajectory'}: no pose has status ok or singular")
        t, q = t[keep], q[keep]
    return t, q


def build_map(
    scans: Iterable[Scan],
    poses: PoseLookup | None = None,
    params: MapBuildParams | None = None,
    segmentation: SegmentationParams | None = None,
) -> BuiltMap:
    """Fuse ``scans`` at their trusted poses: ``poses`` at the scans' times, or (None) each scan's own
    odometry pose (a SLAM-corrected log carries the corrected pose there)."""
    b = MapBuilder(params, segmentation)
    for scan in scans:
        pose = scan.odom_pose if poses is None else poses.at(scan.t)
        if pose is None:
            b.scans_seen += 1
            continue
        b.add_scan(scan, pose)
    if b.scans_used == 0:
        raise MapBuildError("no scan has a trusted pose (give --poses, or a corrected log whose scans carry poses)")
    return b.result()


def build_map_from_log(
    log_path: str | os.PathLike[str],
    *,
    poses_path: str | os.PathLike[str] | None = None,
    params: MapBuildParams | None = None,
    segmentation: SegmentationParams | None = None,
    progress_label: str | None = "map build",
    **log_options,
) -> BuiltMap:
    """:func:`build_map` over a log read one scan at a time; ``poses_path`` a TUM or CSV trajectory
    (a localize CSV: only rows with status ok / singular), else the log's own poses."""
    from vecloc.io.trajectory import read_trajectory
    from vecloc.logs import ScanStream
    from vecloc.progress import progress

    lookup = None
    if poses_path is not None:
        traj = read_trajectory(poses_path)
        lookup = PoseLookup(*_trusted_rows(traj))
    with ScanStream(log_path, **log_options) as stream:
        it: Iterator[Scan] = iter(stream)
        if progress_label:
            it = progress(it, stream.expected_scans, label=progress_label)
        built = build_map(it, lookup, params, segmentation)
    built.stats["log"] = str(log_path)
    if poses_path is not None:
        built.stats["poses"] = str(poses_path)
    return built


def layers_from(built: BuiltMap, cad: VectorMap, *, dist_m: float = 0.3, angle_rad: float = 0.2) -> BuiltMap:
    """Kept vectors near a CAD vector of the same direction take its layer; the rest keep
    WALLS / FURNITURE; dropped stay dropped."""
    if len(cad) == 0 or len(built) == 0:
        return built
    names = list(_KIND_LAYERS)
    for n in cad.layer_names:
        if n not in names:
            names.append(n)
    ids = built.kind.astype(np.int32).copy()
    seg = built.segments
    mid = 0.5 * (seg[:, 0:2] + seg[:, 2:4])
    d = seg[:, 2:4] - seg[:, 0:2]
    ang = np.arctan2(d[:, 1], d[:, 0])
    ca, cb = cad.start_xy, cad.end_xy
    cd = cb - ca
    cl2 = np.maximum(np.einsum("ij,ij->i", cd, cd), 1e-12)
    for k in np.flatnonzero(built.kind != KIND_DROPPED):
        lam = np.clip(((mid[k] - ca) * cd).sum(axis=1) / cl2, 0.0, 1.0)
        dist = np.hypot(*(ca + lam[:, None] * cd - mid[k]).T)
        dang = np.abs(np.angle(np.exp(1j * (cad.directions_rad - ang[k]))))
        ok = (dist <= dist_m) & (dang <= angle_rad)
        if ok.any():
            j = int(np.flatnonzero(ok)[np.argmin(dist[ok])])
            ids[k] = names.index(cad.layer_names[int(cad.layer_ids[j])])
    return BuiltMap(built.segments, built.views, built.sigma_m, built.kind, tuple(names), ids, dict(built.stats))


def save_built_map(built: BuiltMap, path: str | os.PathLike[str], *, overwrite: bool = False) -> VectorMap:
    """Write ``.dxf`` (kept vectors on their layers, dropped ones on ``DROPPED_TRANSIENT``) or
    ``.json`` (kept vectors, with ``views`` and ``sigma_m`` per vector in ``meta``)."""
    from pathlib import Path

    from vecloc.vmap import save_map

    p = Path(path)
    if p.suffix.lower() not in (".dxf", ".json"):
        raise MapError(f"map file {p}: unknown map format {p.suffix or '(none)'!r}; use .dxf or .json")
    vm = built.to_vector_map(include_dropped=p.suffix.lower() == ".dxf")
    save_map(vm, p, overwrite=overwrite)
    return vm
