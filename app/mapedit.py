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

import json
import math
import os
import re
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vecloc import mapclean
from vecloc.errors import MapError, ParameterError
from vecloc.vmap import VectorMap, load_map, save_map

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
    p = _xy(seed_xy, "the free-space point")
    if len(vm) == 0:
        return vm, {"flipped_vectors": 0}
    res = mapclean.orient_from_seeds(vm.segments, p[None, :], layer_ids=vm.layer_ids, cell_m=cell_m)
    return _new_map(vm, res.segments_m, res.layer_ids), dict(res.report)


# -- validation ----------------------------------------------------------------------------------
def crossings(seg: np.ndarray, tol_m: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """(P, 2) pairs of vectors whose interiors cross (not at or near an end point), and the (P, 2) points."""
    seg = np.asarray(seg, np.float64)
    finite = np.isfinite(seg).all(axis=1)
    if np.count_nonzero(finite) < 2:
        return np.zeros((0, 2), np.int64), np.zeros((0, 2))
    fid = np.flatnonzero(finite)
    pairs = mapclean.candidate_pairs(seg[fid], tol_m)
    if pairs.shape[0] == 0:
        return np.zeros((0, 2), np.int64), np.zeros((0, 2))
    i, j = fid[pairs[:, 0]], fid[pairs[:, 1]]
    p, r, t, w, ok, len_i, len_j = mapclean.line_crossings(seg, i, j)
    cross = ok & (t * len_i > tol_m) & (t * len_i < len_i - tol_m) & (w * len_j > tol_m) & (w * len_j < len_j - tol_m)
    pts = p[cross] + t[cross, None] * r[cross]
    return np.stack([i[cross], j[cross]], axis=1), pts


def validate(vm: VectorMap, tol_m: float = 1e-6) -> tuple[Finding, ...]:
    """Warnings about the map: non-finite, zero-length and duplicate vectors, and vectors that cross."""
    out: list[Finding] = []
    mid = 0.5 * (vm.start_xy + vm.end_xy)
    for p in vm.problems(tol_m=tol_m):
        other = -1
        if p.kind == "duplicate":
            m = re.search(r"vector (\d+)", p.detail)
            other = int(m.group(1)) if m else -1
        xy = (float(mid[p.index, 0]), float(mid[p.index, 1]))
        out.append(Finding(p.kind, p.index, other, xy, "" if other >= 0 else p.detail))
    pairs, pts = crossings(vm.segments, tol_m)
    for (a, b), xy in zip(pairs.tolist(), pts.tolist()):
        out.append(Finding("crossing", int(a), int(b), (float(xy[0]), float(xy[1]))))
    return tuple(out)


# -- import --------------------------------------------------------------------------------------
def parse_layers(text: str | None) -> tuple[str, ...] | None:
    """``"A-WALL*, GLASS"`` -> ("A-WALL*", "GLASS"); empty -> None (every layer)."""
    if text is None:
        return None
    names = tuple(t.strip() for t in re.split(r"[,;\n]", str(text)) if t.strip())
    return names or None


def parse_points(text: str | None) -> np.ndarray:
    """``"1.5,2; -3,4"`` (pairs separated by ``;`` or new lines) -> (K, 2) points [m]."""
    out = []
    for part in re.split(r"[;\n]", str(text or "")):
        part = part.strip()
        if not part:
            continue
        vals = [v for v in re.split(r"[,\s]+", part.strip("() ")) if v]
        try:
            xy = [float(v) for v in vals]
        except ValueError as err:
            raise EditError(f"expected X,Y in metres, got {part!r}") from err
        if len(xy) != 2 or not all(map(math.isfinite, xy)):
            raise EditError(f"expected X,Y in metres, got {part!r}")
        out.append(xy)
    return np.asarray(out, np.float64).reshape(-1, 2)


@dataclass(frozen=True)
class ImportOptions:
    """The DXF import options of :func:`vecloc.dxf.read_dxf` the editor offers."""

    layers: tuple[str, ...] | None = None
    exclude_layers: tuple[str, ...] | None = None
    units: str | None = None  # None: from $INSUNITS
    orient_from: tuple[tuple[float, float], ...] = ()
    both_sides: bool = False
    clean: bool = True

    def dxf_kwargs(self) -> dict:
        kw: dict = {"layers": self.layers, "exclude_layers": self.exclude_layers, "units": self.units}
        kw.update(both_sides=self.both_sides, clean=self.clean)
        if self.orient_from:
            kw["orient_from"] = np.asarray(self.orient_from, np.float64)
        return kw


def _safe_name(name: str) -> str:
    base = Path(str(name)).name or "upload"
    return re.sub(r"[^A-Za-z0-9._-]+", "_", base)[:120] or "upload"


def import_map(
    source: str | os.PathLike[str] | bytes, options: ImportOptions | None = None, *, name: str = ""
) -> VectorMap:
    """Read a DXF or JSON map from a path, or from uploaded bytes named ``name`` (the suffix chooses the format).

    Uploaded bytes are read from a private temporary copy, which is removed afterwards; the map's
    ``meta["source"]`` is then ``"upload:<name>"`` (no file on disk to protect).
    """
    opts = options or ImportOptions()
    if isinstance(source, bytes | bytearray):
        fname = _safe_name(name)
        suffix = Path(fname).suffix.lower()
        if suffix not in MAP_SUFFIXES:
            raise EditError(f"{name!r}: expected a .dxf or .json file")
        with tempfile.TemporaryDirectory(prefix="vecloc-upload-") as tmp:
            p = Path(tmp) / fname
            p.write_bytes(bytes(source))
            vm = load_map(p, **(opts.dxf_kwargs() if suffix == ".dxf" else {}))
        meta = dict(vm.meta)
        meta["source"] = f"upload:{fname}"
        if isinstance(meta.get("dxf"), dict):
            meta["dxf"] = {**meta["dxf"], "source": f"upload:{fname}"}
        return VectorMap(vm.start_xy, vm.end_xy, vm.layer_ids, vm.layer_names, meta)
    p = Path(os.path.expanduser(os.fspath(source)))
    if p.suffix.lower() not in MAP_SUFFIXES:
        raise EditError(f"{p}: expected a .dxf or .json file")
    vm = load_map(p, **(opts.dxf_kwargs() if p.suffix.lower() == ".dxf" else {}))
    meta = dict(vm.meta)
    meta["source"] = str(p.resolve())
    return VectorMap(vm.start_xy, vm.end_xy, vm.layer_ids, vm.layer_names, meta)


# -- saving --------------------------------------------------------------------------------------
def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def save_edited(
    vm: VectorMap,
    path: str | os.PathLike[str],
    *,
    protected: Iterable[str | os.PathLike[str]] = (),
    confirm: bool = False,
) -> Path:
    """Write ``vm`` to ``path`` (.dxf or .json), atomically.

    An existing file, and above all a protected one (the file the map was read from), is replaced
    only with ``confirm``. Returns the path written.
    """
    p = Path(os.path.expanduser(os.fspath(path)))
    if p.suffix.lower() not in MAP_SUFFIXES:
        raise EditError(f"{p}: the file name must end in .dxf or .json")
    if not p.parent.is_dir():
        raise EditError(f"{p.parent} is not a folder")
    for src in protected:
        if src and not str(src).startswith("upload:") and _same_file(p, Path(src)) and not confirm:
            raise EditError(f"{p} is the source file of this map; tick 'confirm overwrite' to replace it")
    if p.exists() and not confirm:
        raise EditError(f"{p} exists; tick 'confirm overwrite' to replace it")
    try:
        save_map(vm, p, overwrite=confirm)
    except OSError as err:
        raise EditError(f"cannot write {p}: {err.strerror or err}") from err
    return p


def map_bytes(vm: VectorMap, fmt: str) -> bytes:
    """The map as a DXF or JSON file's bytes (the same content :func:`save_edited` writes)."""
    fmt = fmt.lower().lstrip(".")
    if fmt == "json":
        return (json.dumps(vm.to_json_dict()) + "\n").encode()
    if fmt == "dxf":
        with tempfile.TemporaryDirectory(prefix="vecloc-download-") as tmp:
            p = Path(tmp) / "map.dxf"
            save_map(vm, p)
            return p.read_bytes()
    raise EditError(f"unknown map format {fmt!r}; expected dxf or json")


def same_vectors(a: VectorMap, b: VectorMap) -> bool:
    """Same vectors in the same order with the same layer names (exact)."""
    return (
        len(a) == len(b)
        and np.array_equal(a.start_xy, b.start_xy)
        and np.array_equal(a.end_xy, b.end_xy)
        and [a.layer_names[k] for k in a.layer_ids] == [b.layer_names[k] for k in b.layer_ids]
    )


# -- the stateful editor -------------------------------------------------------------------------
@dataclass(frozen=True)
class _Step:
    label: str
    before: VectorMap
    before_sel: int | None
    after: VectorMap
    after_sel: int | None


class MapEditor:
    """The current map, the selection, and undo/redo as stacks of immutable maps.

    Every edit method returns an :class:`EditResult`; one that changes nothing pushes no step.
    Refusals raise :class:`EditError` and leave everything as it was.
    """

    def __init__(self, vm: VectorMap, params: EditParams | None = None, *, protected: Sequence[str] = ()) -> None:
        self.params = params or EditParams()
        self._map = vm
        self._selection: int | None = None
        self._undo: list[_Step] = []
        self._redo: list[_Step] = []
        self._findings: tuple[Finding, ...] | None = None
        self.protected: list[str] = list(protected)
        self._protect(vm)

    # -- state
    @property
    def map(self) -> VectorMap:
        return self._map

    @property
    def selection(self) -> int | None:
        return self._selection

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    @property
    def history(self) -> list[str]:
        """Labels of the steps that can be undone, oldest first."""
        return [s.label for s in self._undo]

    @property
    def redo_labels(self) -> list[str]:
        return [s.label for s in reversed(self._redo)]

    @property
    def findings(self) -> tuple[Finding, ...]:
        """Validation warnings for the current map (computed once per map)."""
        if self._findings is None:
            self._findings = validate(self._map, self.params.check_tol_m)
        return self._findings

    def _protect(self, vm: VectorMap) -> None:
        src = vm.meta.get("source")
        if isinstance(src, str) and src and not src.startswith("upload:") and src not in self.protected:
            self.protected.append(src)

    def reset(self, vm: VectorMap) -> None:
        """Start over on ``vm`` (a map changed outside the editor): history and selection cleared."""
        self._map = vm
        self._selection = None
        self._undo.clear()
        self._redo.clear()
        self._findings = None
        self._protect(vm)

    def snapshot(self) -> tuple:
        """Everything :meth:`restore` needs to go back to this moment (maps are shared, not copied)."""
        return (self._map, self._selection, list(self._undo), list(self._redo))

    def restore(self, snap: tuple) -> None:
        """Back to a :meth:`snapshot`, e.g. when the host refused the edited map."""
        self._map, self._selection, undo, redo = snap
        self._undo[:], self._redo[:] = undo, redo
        self._findings = None

    def select(self, index: int | None) -> int | None:
        self._selection = None if index is None else _index(self._map, index)
        return self._selection

    def select_at(self, xy, radius_m: float | None = None) -> Pick | None:
        """Select the vector nearest to ``xy`` within ``radius_m`` (default ``params.pick_radius_m``); else none."""
        pick = nearest_vector(self._map, xy, self.params.pick_radius_m if radius_m is None else radius_m)
        self._selection = None if pick is None else pick.index
        return pick

    def _commit(self, label: str, vm: VectorMap, selection: int | None, detail: str = "", report=None) -> EditResult:
        if vm is self._map or same_vectors(vm, self._map):
            return EditResult(label, False, self._selection, detail or "nothing changed", dict(report or {}))
        self._undo.append(_Step(label, self._map, self._selection, vm, selection))
        self._redo.clear()
        del self._undo[: max(0, len(self._undo) - self.params.history_depth)]
        # each step keeps its 'before' map alive: 36 bytes per vector (two points and a layer id)
        budget = self.params.history_mb * 1e6
        used = np.cumsum([36.0 * len(s.before) for s in reversed(self._undo)])
        keep = max(1, int(np.searchsorted(used, budget, side="right")))
        del self._undo[: max(0, len(self._undo) - keep)]
        self._map, self._selection, self._findings = vm, selection, None
        return EditResult(label, True, selection, detail, dict(report or {}))

    def undo(self) -> EditResult:
        if not self._undo:
            raise EditError("nothing to undo")
        step = self._undo.pop()
        self._redo.append(step)
        self._map, self._selection, self._findings = step.before, step.before_sel, None
        return EditResult(f"undo {step.label}", True, self._selection)

    def redo(self) -> EditResult:
        if not self._redo:
            raise EditError("nothing to redo")
        step = self._redo.pop()
        self._undo.append(step)
        self._map, self._selection, self._findings = step.after, step.after_sel, None
        return EditResult(f"redo {step.label}", True, self._selection)

    # -- edits
    def replace(self, vm: VectorMap, label: str = "replace map") -> EditResult:
        """A whole new map (an import), undoable like any edit."""
        self._protect(vm)
        return self._commit(label, vm, None, f"{len(vm)} vectors")

    def flip(self, index: int | None = None) -> EditResult:
        i = _index(self._map, self._selection if index is None else index)
        return self._commit(f"flip {i}", flipped(self._map, i), i)

    def delete(self, index: int | None = None) -> EditResult:
        i = _index(self._map, self._selection if index is None else index)
        return self._commit(f"delete {i}", deleted(self._map, i), None)

    def split_at(self, xy, index: int | None = None) -> EditResult:
        i = _index(self._map, self._selection if index is None else index)
        vm, t = split(self._map, i, xy, self.params.min_length_m)
        return self._commit(f"split {i}", vm, i, f"cut at t = {t:.3f}; pieces {i} and {i + 1}")

    def merge_collinear(self, index: int | None = None) -> EditResult:
        i = _index(self._map, self._selection if index is None else index)
        p = self.params
        vm, k, n = merged_collinear(self._map, i, p.merge_dist_tol_m, p.merge_angle_tol_rad)
        if n == 0:
            return EditResult(f"merge {i}", False, self._selection, "no collinear touching neighbour on the same layer")
        return self._commit(f"merge {i}", vm, k, f"{n} vector(s) merged into {k}")

    def merge_all_collinear(self) -> EditResult:
        p = self.params
        vm, n = merged_all_collinear(self._map, p.merge_dist_tol_m, p.merge_angle_tol_rad)
        return self._commit("merge all collinear", vm, None, f"{n} fewer vectors")

    def set_endpoints(self, start_xy, end_xy, index: int | None = None) -> EditResult:
        i = _index(self._map, self._selection if index is None else index)
        vm = moved_endpoints(self._map, i, start_xy, end_xy, self.params.min_length_m)
        return self._commit(f"move end points of {i}", vm, i)

    def add_vector(self, start_xy, end_xy, *, layer: str | None = None, snap: bool = True) -> EditResult:
        """A new vector ``start_xy`` -> ``end_xy``, each end snapped to an existing end point within ``snap_tol_m``."""
        a, b = _xy(start_xy, "the start point"), _xy(end_xy, "the end point")
        snapped = []
        if snap:
            a, ka = snap_point(self._map, a, self.params.snap_tol_m)
            b, kb = snap_point(self._map, b, self.params.snap_tol_m)
            snapped = [k for k in (ka, kb) if k is not None]
        if layer is None and self._selection is not None:
            layer = self._map.layer_names[int(self._map.layer_ids[self._selection])]
        vm = added(self._map, a, b, layer=layer, min_length_m=self.params.min_length_m)
        n = len(vm) - 1
        return self._commit(f"add {n}", vm, n, f"{len(snapped)} end point(s) snapped", {"snapped": len(snapped)})

    def reorient_from(self, seed_xy) -> EditResult:
        vm, report = reoriented(self._map, seed_xy, self.params.seed_cell_m)
        n = int(report.get("flipped_vectors", 0))
        return self._commit("re-orient", vm, self._selection, f"{n} vector(s) turned", report)

    # -- output
    def save(self, path, *, confirm: bool = False) -> Path:
        return save_edited(self._map, path, protected=self.protected, confirm=confirm)
