"""The pair index: every pair of non-parallel map vectors near each other, sorted by their angle.

Two directed vectors that are not parallel fix a pose: the angle between them is invariant, and
their lines cross at one point. A scan pair (a, b) and a map pair (i, j) with the same angle give
the heading (direction of i minus direction of a) and the position (the scan's crossing point
moved onto the map's). Scan vectors are pieces of map vectors (occlusion, range), so each scan
vector must lie within its map vector's extent along the line, measured from the crossing: the
index keeps those extents.

Pairs are stored once, in the order that makes the angle from the first to the second vector lie
in (0, pi) (the second is counter-clockwise from the first); a scan pair is put in the same order
before the look-up. Only pairs whose segments are within ``max_pair_distance_m`` (both seen from
one place) are indexed, and each vector keeps its ``max_pairs_per_vector`` nearest partners, so
the memory is O(number of vectors). The index refers to the vectors of the map's matching view
(touching collinear vectors merged, :attr:`vecloc.vmap.VectorMap.matching_view`).
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numba as nb
import numpy as np

from vecloc.atomic import AtomicFile
from vecloc.errors import MapError, OutputError
from vecloc.globalloc.params import GlobalParams
from vecloc.matching import _point_seg_d2 as _pt_seg_d2
from vecloc.vmap import VectorMap

__all__ = ["INDEX_FORMAT", "PairIndex", "build_pair_index", "cached_pair_index", "load_pair_index", "save_pair_index"]

log = logging.getLogger(__name__)

INDEX_FORMAT = "vecloc-pair-index-1"

#: the parameters the index depends on (a cached index is used only when these agree)
_KEY_FIELDS = (
    "min_vector_length_m",
    "extent_tol_m",
    "min_pair_angle_rad",
    "max_pair_distance_m",
    "max_pairs_per_vector",
)


@dataclass(frozen=True, eq=False)
class PairIndex:
    """Map vector pairs sorted by angle; vector ids are rows of the map's matching view.

    ``alpha_rad[k]`` in (0, pi): angle from ``first[k]``'s direction to ``second[k]``'s.
    ``extents_m[k]`` = (u0, u1, v0, v1): the first vector runs from u0 to u1 along its direction,
    measured from the point where the two lines cross; the second from v0 to v1.
    ``map_hash``: content hash of the map it was built for; ``build_time_s``: how long it took.
    """

    alpha_rad: np.ndarray  # (P,) float32, sorted
    first: np.ndarray  # (P,) int32
    second: np.ndarray  # (P,) int32
    extents_m: np.ndarray  # (P, 4) float32
    n_map_vectors: int  # vectors of the matching view
    map_hash: str
    params_key: tuple
    build_time_s: float

    def __len__(self) -> int:
        return int(self.alpha_rad.shape[0])

    @property
    def nbytes(self) -> int:
        """Memory held by the index's arrays [bytes]."""
        return int(self.alpha_rad.nbytes + self.first.nbytes + self.second.nbytes + self.extents_m.nbytes)

    def fits(self, vector_map: VectorMap, params: GlobalParams) -> bool:
        """Whether this index was built for ``vector_map`` with ``params``' index settings."""
        return self.map_hash == map_hash(vector_map) and self.params_key == params_key(params)


def map_hash(vector_map: VectorMap) -> str:
    """SHA-256 of the map's vectors (end points, in order), hex."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vector_map.start_xy, np.float64).tobytes())
    h.update(np.ascontiguousarray(vector_map.end_xy, np.float64).tobytes())
    return h.hexdigest()


def params_key(params: GlobalParams) -> tuple:
    return tuple(float(getattr(params, name)) for name in _KEY_FIELDS)


# -- building ---------------------------------------------------------------------------------------
@nb.njit(cache=True)
def _seg_seg_distance(a, b, c, d):
    """Distance between segments a-b and c-d (0 when they cross)."""
    r0 = b[0] - a[0]
    r1 = b[1] - a[1]
    s0 = d[0] - c[0]
    s1 = d[1] - c[1]
    den = r0 * s1 - r1 * s0
    if den != 0.0:
        qx = c[0] - a[0]
        qy = c[1] - a[1]
        t = (qx * s1 - qy * s0) / den
        u = (qx * r1 - qy * r0) / den
        if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0:
            return 0.0
    m = _pt_seg_d2(a[0], a[1], c[0], c[1], d[0], d[1])
    m = min(m, _pt_seg_d2(b[0], b[1], c[0], c[1], d[0], d[1]))
    m = min(m, _pt_seg_d2(c[0], c[1], a[0], a[1], b[0], b[1]))
    m = min(m, _pt_seg_d2(d[0], d[1], a[0], a[1], b[0], b[1]))
    return math.sqrt(m)


@nb.njit(cache=True)
def _build_pairs(start, end, unit, keep, origin, cell, nx, ny, cell_start, cell_items, max_dist, min_sin, k_max):
    """Canonical pairs (i, j): kept vectors, |sin angle| >= min_sin, segments within max_dist;
    each vector contributes its k_max nearest partners. Returns (P, 2) int64, deduplicated."""
    m = start.shape[0]
    out = np.empty((m * k_max, 2), np.int64)
    n_out = 0
    seen = np.full(m, -1, np.int64)
    buf_j = np.empty(m, np.int64)
    buf_d = np.empty(m)
    for i in range(m):
        if not keep[i]:
            continue
        x0 = min(start[i, 0], end[i, 0]) - max_dist
        x1 = max(start[i, 0], end[i, 0]) + max_dist
        y0 = min(start[i, 1], end[i, 1]) - max_dist
        y1 = max(start[i, 1], end[i, 1]) + max_dist
        i0 = min(max(int(np.floor((x0 - origin[0]) / cell)), 0), nx - 1)
        i1 = min(max(int(np.floor((x1 - origin[0]) / cell)), 0), nx - 1)
        j0 = min(max(int(np.floor((y0 - origin[1]) / cell)), 0), ny - 1)
        j1 = min(max(int(np.floor((y1 - origin[1]) / cell)), 0), ny - 1)
        n_buf = 0
        for cj in range(j0, j1 + 1):
            for p in range(cell_start[cj * nx + i0], cell_start[cj * nx + i1 + 1]):
                j = cell_items[p]
                if j == i or not keep[j] or seen[j] == i:
                    continue
                seen[j] = i
                cross = unit[i, 0] * unit[j, 1] - unit[i, 1] * unit[j, 0]
                if abs(cross) < min_sin:
                    continue
                dist = _seg_seg_distance(start[i], end[i], start[j], end[j])
                if dist > max_dist:
                    continue
                buf_j[n_buf] = j
                buf_d[n_buf] = dist
                n_buf += 1
        if n_buf > k_max:
            order = np.argsort(buf_d[:n_buf])[:k_max]
        else:
            order = np.arange(n_buf)
        for q in order:
            j = buf_j[q]
            cross = unit[i, 0] * unit[j, 1] - unit[i, 1] * unit[j, 0]
            # canonical order: the second vector counter-clockwise from the first (sin > 0)
            if cross > 0.0:
                out[n_out, 0] = i
                out[n_out, 1] = j
            else:
                out[n_out, 0] = j
                out[n_out, 1] = i
            n_out += 1
    return out[:n_out]


@nb.njit(cache=True)
def _pair_geometry(pairs, start, end, unit):
    """Angle in (0, pi) and extents (u0, u1, v0, v1) about the lines' crossing, per pair."""
    n = pairs.shape[0]
    alpha = np.empty(n, np.float32)
    ext = np.empty((n, 4), np.float32)
    for k in range(n):
        i = pairs[k, 0]
        j = pairs[k, 1]
        dix = unit[i, 0]
        diy = unit[i, 1]
        djx = unit[j, 0]
        djy = unit[j, 1]
        cross = dix * djy - diy * djx
        alpha[k] = math.atan2(cross, dix * djx + diy * djy)
        # crossing X = start_i + u d_i = start_j + v d_j
        wx = start[j, 0] - start[i, 0]
        wy = start[j, 1] - start[i, 1]
        u = (wx * djy - wy * djx) / cross
        xx = start[i, 0] + u * dix
        xy = start[i, 1] + u * diy
        ext[k, 0] = (start[i, 0] - xx) * dix + (start[i, 1] - xy) * diy
        ext[k, 1] = (end[i, 0] - xx) * dix + (end[i, 1] - xy) * diy
        ext[k, 2] = (start[j, 0] - xx) * djx + (start[j, 1] - xy) * djy
        ext[k, 3] = (end[j, 0] - xx) * djx + (end[j, 1] - xy) * djy
    return alpha, ext


def build_pair_index(vector_map: VectorMap, params: GlobalParams | None = None) -> PairIndex:
    """Index the pairs of ``vector_map``'s matching view (see the module doc); O(M) memory."""
    gp = params or GlobalParams()
    t0 = time.perf_counter()
    mm = vector_map.matching_view.merged
    m = len(mm)
    if m == 0:
        raise MapError("the map has no vectors to index")
    keep = mm.lengths_m >= max(gp.min_vector_length_m - gp.extent_tol_m, 0.05)
    grid = mm.index
    pairs = _build_pairs(
        mm.start_xy,
        mm.end_xy,
        mm.unit_directions,
        keep,
        grid.origin_xy,
        grid.cell_m,
        grid.n_cells_xy[0],
        grid.n_cells_xy[1],
        grid.cell_start,
        grid.cell_items,
        gp.max_pair_distance_m,
        math.sin(gp.min_pair_angle_rad),
        gp.max_pairs_per_vector,
    )
    if pairs.shape[0]:
        pairs = np.unique(pairs[:, 0] * m + pairs[:, 1])
        pairs = np.stack([pairs // m, pairs % m], axis=1)
    alpha, ext = _pair_geometry(pairs, mm.start_xy, mm.end_xy, mm.unit_directions)
    order = np.argsort(alpha, kind="stable")
    return PairIndex(
        np.ascontiguousarray(alpha[order]),
        np.ascontiguousarray(pairs[order, 0].astype(np.int32)),
        np.ascontiguousarray(pairs[order, 1].astype(np.int32)),
        np.ascontiguousarray(ext[order]),
        m,
        map_hash(vector_map),
        params_key(gp),
        time.perf_counter() - t0,
    )


# -- files --------------------------------------------------------------------------------------------
def save_pair_index(index: PairIndex, path: str | os.PathLike[str], *, overwrite: bool = False) -> None:
    """Write the index as ``.npz``, atomically; an existing file is kept unless ``overwrite``."""
    with AtomicFile(path, overwrite=overwrite, binary=True) as out:
        np.savez(
            out.fh,
            format=np.array(INDEX_FORMAT),
            alpha_rad=index.alpha_rad,
            first=index.first,
            second=index.second,
            extents_m=index.extents_m,
            n_map_vectors=np.array(index.n_map_vectors),
            map_hash=np.array(index.map_hash),
            params_key=np.array(index.params_key, np.float64),
            build_time_s=np.array(index.build_time_s),
        )


def load_pair_index(path: str | os.PathLike[str]) -> PairIndex:
    """Read an index written by :func:`save_pair_index`; :class:`MapError` if it is not one."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != INDEX_FORMAT:
                raise MapError(f"{path} is not a {INDEX_FORMAT} file")
            return PairIndex(
                z["alpha_rad"].astype(np.float32),
                z["first"].astype(np.int32),
                z["second"].astype(np.int32),
                z["extents_m"].astype(np.float32).reshape(-1, 4),
                int(z["n_map_vectors"]),
                str(z["map_hash"]),
                tuple(float(v) for v in z["params_key"]),
                float(z["build_time_s"]),
            )
    except (OSError, ValueError, KeyError, EOFError) as err:
        raise MapError(f"{path} is not a readable pair index ({type(err).__name__})") from err


def cache_path(map_path: str | os.PathLike[str], vector_map: VectorMap, params: GlobalParams) -> Path:
    """Where the index of ``vector_map`` is cached: beside the map, named by map and settings."""
    key = hashlib.sha256((map_hash(vector_map) + repr(params_key(params))).encode()).hexdigest()[:16]
    p = Path(map_path)
    return p.with_name(f"{p.name}.pairs-{key}.npz")


def cached_pair_index(
    vector_map: VectorMap, params: GlobalParams | None = None, map_path: str | os.PathLike[str] | None = None
) -> PairIndex:
    """The index of ``vector_map``: read from beside ``map_path`` when cached there, else built
    (and cached there when the folder is writable). A file of that name that is not this map's
    index is left alone (never overwritten); the index is then built in memory."""
    gp = params or GlobalParams()
    if map_path is None:
        return build_pair_index(vector_map, gp)
    path = cache_path(map_path, vector_map, gp)
    if path.exists():
        try:
            index = load_pair_index(path)
            if index.fits(vector_map, gp):
                return index
            log.warning("%s is not the pair index of this map; building one in memory", path)
        except MapError as err:
            log.warning("%s; building the pair index in memory", err)
        return build_pair_index(vector_map, gp)
    index = build_pair_index(vector_map, gp)
    if os.access(path.parent, os.W_OK):
        try:
            save_pair_index(index, path)
        except (OutputError, OSError) as err:
            log.debug("pair index not cached: %s", err)
    return index
