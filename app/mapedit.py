"""Map editing: pure edit operations over the immutable :class:`~vecloc.vmap.VectorMap`, with undo/redo.

The paper's map (Sec. 2.1) is a set of directed vectors q1 -> q2 with the free space on their
left. A CAD file rarely gives exactly that: walls face the wrong way, doors are drawn closed,
furniture is missing or present. This module is the model behind the dashboard's map editor
(:mod:`app.mapedit_gui`); it knows nothing about viser and is tested without a browser.

- Pure functions take a map and return a new one: :func:`flipped`, :func:`deleted`, :func:`split`,
  :func:`merged_collinear`, :func:`moved_endpoints`, :func:`added`, :func:`reoriented`. Picking
  (:func:`nearest_vector`), snapping (:func:`snap_point`) and checks (:func:`validate`) only read.
- :class:`MapEditor` holds the current map, the selection and two stacks of immutable maps (undo,
  redo). Every edit pushes the map it replaced, so undoing all edits returns the very same object.
- :func:`save_edited` writes DXF or JSON atomically and never over a protected (source) file unless
  confirmed; :func:`map_bytes` gives the same file as bytes for a browser download.

Orientation from a free-space point and the collinear merge reuse :mod:`vecloc.mapclean`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from vecloc.errors import MapError, ParameterError
from vecloc.vmap import VectorMap

__all__ = [
    "EditError",
    "EditParams",
    "EditResult",
    "Finding",
    "ImportOptions",
    "MapEditor",
    "Pick",
    "added",
    "crossings",
    "deleted",
    "flipped",
    "import_map",
    "map_bytes",
    "merged_all_collinear",
    "merged_collinear",
    "moved_endpoints",
    "nearest_vector",
    "parse_layers",
    "parse_points",
    "reoriented",
    "same_vectors",
    "save_edited",
    "segment_distances",
    "snap_point",
    "split",
    "validate",
    "vector_info",
]

MAP_SUFFIXES = (".dxf", ".json")


class EditError(MapError):
    """An edit cannot be made (nothing selected, a piece would be too short, a refused save, ...)."""


# -- parameters and records ----------------------------------------------------------------------
@dataclass(frozen=True)
class EditParams:
    """Tolerances of the editor. Distances [m], angles [rad]."""

    pick_radius_m: float = 0.5  # a click selects the nearest vector within this distance
    snap_tol_m: float = 0.15  # a drawn end point snaps to an existing end point within this distance
    min_length_m: float = 0.01  # split pieces and new vectors must be at least this long
    merge_dist_tol_m: float = 0.02  # collinear merge: end points this close to the line are on it
    merge_angle_tol_rad: float = math.radians(1.0)  # collinear merge: directions this close are parallel
    check_tol_m: float = 1e-6  # validation: zero length, duplicates, crossings beyond the end points
    seed_cell_m: float = 0.05  # free-space grid for re-orientation (vecloc.mapclean.orient_from_seeds)
    history_depth: int = 500  # undo steps kept (each holds one immutable map) ...
    history_mb: float = 512.0  # ... and at most this much memory of vector arrays [MB]

    def __post_init__(self) -> None:
        for name in ("pick_radius_m", "snap_tol_m", "min_length_m", "merge_dist_tol_m", "check_tol_m", "seed_cell_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 < v <= 100.0):
                raise ParameterError(f"{name} must be in (0, 100] m, got {v}")
        if not (0.0 < self.merge_angle_tol_rad <= math.radians(10.0)):
            raise ParameterError(f"merge_angle_tol_rad must be in (0, 10 deg], got {self.merge_angle_tol_rad}")
        if not (1 <= self.history_depth <= 100_000):
            raise ParameterError(f"history_depth must be in [1, 100000], got {self.history_depth}")
        if not (1.0 <= self.history_mb <= 1e6):
            raise ParameterError(f"history_mb must be in [1, 1e6] MB, got {self.history_mb}")


@dataclass(frozen=True)
class Pick:
    """The vector nearest to a point: its index, distance [m], foot point and parameter t in [0, 1]."""

    index: int
    distance_m: float
    foot_xy: tuple[float, float]
    t: float


@dataclass(frozen=True)
class Finding:
    """A validation warning: kind (zero_length, duplicate, crossing, non_finite), the vector(s), where."""

    kind: str
    index: int
    other: int = -1
    xy: tuple[float, float] = (math.nan, math.nan)
    detail: str = ""

    def __str__(self) -> str:
        where = "" if not all(map(math.isfinite, self.xy)) else f" at ({self.xy[0]:.3f}, {self.xy[1]:.3f})"
        who = f"vectors {self.index} and {self.other}" if self.other >= 0 else f"vector {self.index}"
        return f"{self.kind.replace('_', ' ')}: {who}{where}" + (f" ({self.detail})" if self.detail else "")


@dataclass(frozen=True)
class EditResult:
    """What an edit did: its label, whether the map changed, the selection after it, and details."""

    label: str
    changed: bool
    selection: int | None
    detail: str = ""
    report: dict = field(default_factory=dict)


# -- helpers -------------------------------------------------------------------------------------
def _new_map(vm: VectorMap, seg: np.ndarray, layer_ids: np.ndarray, layer_names=None) -> VectorMap:
    """A map with new vectors and the provenance of ``vm``."""
    return VectorMap(
        seg[:, 0:2], seg[:, 2:4], np.asarray(layer_ids, np.int32), layer_names or vm.layer_names, dict(vm.meta)
    )


def _index(vm: VectorMap, index) -> int:
    if index is None:
        raise EditError("no vector selected")
    i = int(index)
    if not (0 <= i < len(vm)):
        raise EditError(f"vector {i} does not exist (the map has {len(vm)})")
    return i


def _xy(value, what: str) -> np.ndarray:
    p = np.asarray(value, np.float64).reshape(-1)
    if p.shape != (2,) or not np.isfinite(p).all():
        raise EditError(f"{what} must be two finite numbers, got {value!r}")
    return p


def segment_distances(seg: np.ndarray, xy) -> tuple[np.ndarray, np.ndarray]:
    """Distance [m] from a point to each segment (M, 4), and the parameter t in [0, 1] of the foot point."""
    p = np.asarray(xy, np.float64).reshape(2)
    a, d = seg[:, 0:2], seg[:, 2:4] - seg[:, 0:2]
    l2 = np.einsum("ij,ij->i", d, d)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(l2 > 0, np.einsum("ij,ij->i", p - a, d) / l2, 0.0)
    t = np.clip(t, 0.0, 1.0)
    foot = a + t[:, None] * d
    return np.hypot(foot[:, 0] - p[0], foot[:, 1] - p[1]), t


def nearest_vector(vm: VectorMap, xy, max_dist_m: float) -> Pick | None:
    """The vector nearest to ``xy`` if it is within ``max_dist_m``; ties go to the lower index."""
    p = _xy(xy, "the point")
    if len(vm) == 0:
        return None
    dist, t = segment_distances(vm.segments, p)
    dist = np.where(np.isfinite(dist), dist, np.inf)
    i = int(np.argmin(dist))
    if not dist[i] <= max_dist_m:
        return None
    s, e = vm.start_xy[i], vm.end_xy[i]
    foot = s + t[i] * (e - s)
    return Pick(i, float(dist[i]), (float(foot[0]), float(foot[1])), float(t[i]))


def snap_point(vm: VectorMap, xy, tol_m: float) -> tuple[np.ndarray, int | None]:
    """``xy`` moved onto the nearest existing end point within ``tol_m``; (point, end point id or None).

    End point ids: ``i`` is the start of vector ``i``, ``M + i`` its end.
    """
    p = _xy(xy, "the point")
    if len(vm) == 0:
        return p, None
    pts = np.vstack([vm.start_xy, vm.end_xy])
    d = np.hypot(pts[:, 0] - p[0], pts[:, 1] - p[1])
    k = int(np.argmin(d))
    if d[k] <= tol_m:
        return pts[k].copy(), k
    return p, None


def vector_info(vm: VectorMap, index: int) -> dict:
    """Properties of one vector for display: index, layer, length [m], direction [deg], end points [m]."""
    i = _index(vm, index)
    s, e = vm.start_xy[i], vm.end_xy[i]
    d = e - s
    return {
        "index": i,
        "layer": vm.layer_names[int(vm.layer_ids[i])],
        "length_m": float(math.hypot(d[0], d[1])),
        "direction_deg": float(math.degrees(math.atan2(d[1], d[0]))),
        "start_xy": (float(s[0]), float(s[1])),
        "end_xy": (float(e[0]), float(e[1])),
    }


# -- edit operations (pure) ----------------------------------------------------------------------
def flipped(vm: VectorMap, indices) -> VectorMap:
    """The vectors at ``indices`` reversed (q1 <-> q2: the free side swaps); everything else unchanged."""
    idx = np.atleast_1d(np.asarray(indices, np.int64))
    for i in idx:
        _index(vm, i)
    seg = vm.segments
    seg[idx] = seg[idx][:, [2, 3, 0, 1]]
    return _new_map(vm, seg, vm.layer_ids)


def deleted(vm: VectorMap, indices) -> VectorMap:
    """The map without the vectors at ``indices``; the others keep their order."""
    idx = np.atleast_1d(np.asarray(indices, np.int64))
    for i in idx:
        _index(vm, i)
    keep = np.ones(len(vm), bool)
    keep[idx] = False
    return vm.subset(keep)


def split(vm: VectorMap, index: int, xy, min_piece_m: float) -> tuple[VectorMap, float]:
    """Vector ``index`` cut where the point ``xy`` projects onto it: pieces ``index`` (q1 -> p) and ``index + 1``.

    Both pieces keep the direction and the layer. Returns (map, parameter t of the cut point).
    """
    i = _index(vm, index)
    p = _xy(xy, "the split point")
    s, e = vm.start_xy[i], vm.end_xy[i]
    d = e - s
    length = float(math.hypot(d[0], d[1]))
    if length < 2 * min_piece_m:
        raise EditError(f"vector {i} is {length:.3f} m long; too short to split into pieces of >= {min_piece_m} m")
    t = float(np.dot(p - s, d) / (length * length))
    if not (min_piece_m / length <= t <= 1.0 - min_piece_m / length):
        raise EditError(f"the split point is within {min_piece_m} m of an end of vector {i} (or beyond it)")
    cut = s + t * d
    seg = vm.segments
    pieces = np.array([[*s, *cut], [*cut, *e]])
    new_seg = np.vstack([seg[:i], pieces, seg[i + 1 :]])
    ids = np.concatenate([vm.layer_ids[:i], vm.layer_ids[[i, i]], vm.layer_ids[i + 1 :]])
    return _new_map(vm, new_seg, ids), t


def moved_endpoints(vm: VectorMap, index: int, start_xy, end_xy, min_length_m: float = 0.0) -> VectorMap:
    """Vector ``index`` with new end points q1 = ``start_xy``, q2 = ``end_xy`` [m]."""
    i = _index(vm, index)
    s, e = _xy(start_xy, "the start point"), _xy(end_xy, "the end point")
    length = float(math.hypot(*(e - s)))
    if length <= max(min_length_m, 0.0) or length == 0.0:
        raise EditError(f"the new end points are {length:.4f} m apart; a vector must be longer than {min_length_m} m")
    seg = vm.segments
    seg[i] = [*s, *e]
    return _new_map(vm, seg, vm.layer_ids)


def added(vm: VectorMap, start_xy, end_xy, *, layer: str | None = None, min_length_m: float = 0.0) -> VectorMap:
    """The map with a new vector ``start_xy`` -> ``end_xy`` appended (index M), on ``layer`` (new names appended)."""
    s, e = _xy(start_xy, "the start point"), _xy(end_xy, "the end point")
    length = float(math.hypot(*(e - s)))
    if length <= max(min_length_m, 0.0) or length == 0.0:
        raise EditError(f"the two points are {length:.4f} m apart; a vector must be longer than {min_length_m} m")
    names = tuple(vm.layer_names)
    name = names[0] if layer is None or not str(layer).strip() else str(layer).strip()
    if name not in names:
        names = (*names, name)
    lid = names.index(name)
    seg = np.vstack([vm.segments, [[*s, *e]]])
    ids = np.concatenate([vm.layer_ids, [lid]])
    return _new_map(vm, seg, ids, names)


def _rows_kept(sub: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """Which rows of ``sub`` survive unchanged in ``kept`` (a subsequence of them, in order)."""
    out = np.zeros(sub.shape[0], bool)
    k = 0
    for r in range(sub.shape[0]):
        if k < kept.shape[0] and np.array_equal(sub[r], kept[k]):
            out[r] = True
            k += 1
    return out


def merged_collinear(vm: VectorMap, index: int, dist_tol_m: float, angle_tol_rad: float) -> tuple[VectorMap, int, int]:
    """Vector ``index`` merged with the collinear same-layer vectors that touch or overlap it, repeatedly.

    The rule is :func:`vecloc.mapclean.merge_collinear` (same direction, on one line within
    ``dist_tol_m``, touching only at a plain joint), applied around the selected vector until nothing
    more joins it. The merged vector takes the position of ``index`` in the order (shifted down by
    the members removed before it). Returns (map, index of the merged vector, vectors merged into it).
    """
    from vecloc import mapclean  # imported when used: scipy and its kernels cost a start half a second

    i = _index(vm, index)
    seg = vm.segments
    ids = vm.layer_ids
    m = len(vm)
    lo_all = np.minimum(seg[:, 0:2], seg[:, 2:4])
    hi_all = np.maximum(seg[:, 0:2], seg[:, 2:4])
    members = {i}
    cur = seg[i].copy()
    for _ in range(m):
        lo = np.minimum(cur[0:2], cur[2:4]) - dist_tol_m
        hi = np.maximum(cur[0:2], cur[2:4]) + dist_tol_m
        near = (lo_all <= hi).all(axis=1) & (hi_all >= lo).all(axis=1) & (ids == ids[i])
        near[list(members)] = False
        cand = np.flatnonzero(near)
        if cand.size == 0:
            break
        # every vector near the current one, so that junction degrees are counted correctly
        near_any = (lo_all <= hi).all(axis=1) & (hi_all >= lo).all(axis=1)
        near_any[list(members)] = False
        others = np.setdiff1d(np.flatnonzero(near_any), cand)
        sub = np.vstack([cur[None, :], seg[cand], seg[others]])
        sub_ids = np.concatenate([[ids[i]], ids[cand], ids[others]]).astype(np.int32)
        out, _, n_in, n_out = mapclean.merge_collinear(sub, sub_ids, dist_tol_m, angle_tol_rad)
        if n_in == 0:
            break
        kept = _rows_kept(sub, out[: out.shape[0] - n_out])
        if kept[0]:
            break  # something merged, but not with the selected vector
        merged_out = out[out.shape[0] - n_out :]
        mid = 0.5 * (cur[0:2] + cur[2:4])
        k = int(np.argmin(segment_distances(merged_out, mid)[0]))
        new = merged_out[k]
        gone_rows = np.flatnonzero(~kept[1 : 1 + cand.size])
        # a merged candidate belongs to this group when it lies on the new vector
        gone = []
        for r in gone_rows:
            dd, _ = segment_distances(new[None, :], seg[cand[r], 0:2])
            de, _ = segment_distances(new[None, :], seg[cand[r], 2:4])
            if dd[0] <= 2 * dist_tol_m and de[0] <= 2 * dist_tol_m:
                gone.append(int(cand[r]))
        if not gone:
            break
        members.update(gone)
        cur = new.copy()
    if len(members) == 1:
        return vm, i, 0
    drop = np.zeros(m, bool)
    drop[list(members)] = True
    drop[i] = False
    new_seg = seg.copy()
    new_seg[i] = cur
    keep = ~drop
    out_map = _new_map(vm, new_seg[keep], ids[keep])
    return out_map, int(np.count_nonzero(keep[:i])), len(members) - 1


def merged_all_collinear(vm: VectorMap, dist_tol_m: float, angle_tol_rad: float) -> tuple[VectorMap, int]:
    """Every group of collinear touching vectors merged (:func:`vecloc.mapclean.merge_collinear`, repeated)."""
    from vecloc import mapclean  # imported when used: scipy and its kernels cost a start half a second

    seg, ids = vm.segments, vm.layer_ids
    for _ in range(10):
        seg, ids, n, _ = mapclean.merge_collinear(seg, ids, dist_tol_m, angle_tol_rad)
        if n == 0:
            break
    return _new_map(vm, np.asarray(seg), ids), len(vm) - int(seg.shape[0])


def reoriented(vm: VectorMap, seed_xy, cell_m: float = 0.05) -> tuple[VectorMap, dict]:
    """Every vector bounding the free space that ``seed_xy`` lies in turned to face it.

    This is :func:`vecloc.mapclean.orient_from_seeds` with one seed (the free space is the region
    reachable from the point without crossing a vector, on a ``cell_m`` grid). Vectors it does not
    reach keep their direction, and no vector is added or removed.
    """
    from vecloc import mapclean  # imported when used: scipy and its kernels cost a start half a second

    p = _xy(seed_xy, "the free-space point")
    if len(vm) == 0:
        return vm, {"flipped_vectors": 0}
    res = mapclean.orient_from_seeds(vm.segments, p[None, :], layer_ids=vm.layer_ids, cell_m=cell_m)
    return _new_map(vm, res.segments_m, res.layer_ids), dict(res.report)


# validation and the import boxes' parsing live in app.mapedit_validate, the stateful part in
# app.mapedit_editor (imported last: they build on the functions above)
from app.mapedit_editor import ImportOptions, MapEditor, import_map, map_bytes, same_vectors, save_edited  # noqa: E402
from app.mapedit_validate import crossings, parse_layers, parse_points, validate  # noqa: E402
