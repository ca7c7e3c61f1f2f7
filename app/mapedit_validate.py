"""The map editor's checks and text boxes: vectors that cross, the map's other problems as
findings to show, and the parsing of the import boxes (layer lists, seed points). Re-exported by
:mod:`app.mapedit`."""

from __future__ import annotations

import math
import re
from typing import TYPE_CHECKING

import numpy as np

from vecloc.geometry import line_crossings
from vecloc.vmap import VectorMap

__all__ = ["crossings", "parse_layers", "parse_points", "validate"]

if TYPE_CHECKING:
    from app.mapedit import Finding

# app.mapedit re-exports these functions: its EditError and Finding are imported where they are
# used, so that either module can be imported first


# -- validation ----------------------------------------------------------------------------------
_ALL_PAIRS_MAX = 1500  # up to this many vectors every pair is tested directly (numpy, no grid)


def crossings(seg: np.ndarray, tol_m: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """(P, 2) pairs of vectors whose interiors cross (not at or near an end point), and the (P, 2) points."""
    seg = np.asarray(seg, np.float64)
    finite = np.isfinite(seg).all(axis=1)
    if np.count_nonzero(finite) < 2:
        return np.zeros((0, 2), np.int64), np.zeros((0, 2))
    fid = np.flatnonzero(finite)
    if fid.size <= _ALL_PAIRS_MAX:
        pairs = _overlapping_boxes(seg[fid], tol_m)
    else:  # the grid of the clean-up: imported when needed (scipy and its kernels cost a start 0.5 s)
        from vecloc import mapclean

        pairs = mapclean.candidate_pairs(seg[fid], tol_m)
    if pairs.shape[0] == 0:
        return np.zeros((0, 2), np.int64), np.zeros((0, 2))
    i, j = fid[pairs[:, 0]], fid[pairs[:, 1]]
    p, r, t, w, ok, len_i, len_j = line_crossings(seg, i, j)
    with np.errstate(invalid="ignore"):  # parallel pairs: t and w are not numbers (ok is False)
        ti, wj = t * len_i, w * len_j
        cross = ok & (ti > tol_m) & (ti < len_i - tol_m) & (wj > tol_m) & (wj < len_j - tol_m)
    pts = p[cross] + t[cross, None] * r[cross]
    order = np.lexsort((j[cross], i[cross]))  # the same order whichever way the pairs were found
    return np.stack([i[cross], j[cross]], axis=1)[order], pts[order]


def _overlapping_boxes(seg: np.ndarray, tol_m: float) -> np.ndarray:
    """(P, 2) pairs i < j of segments whose bounding boxes, grown by ``tol_m``, overlap (a superset
    of the pairs that cross)."""
    lo = np.minimum(seg[:, 0:2], seg[:, 2:4]) - tol_m
    hi = np.maximum(seg[:, 0:2], seg[:, 2:4]) + tol_m
    i, j = np.triu_indices(seg.shape[0], 1)
    keep = (lo[i] <= hi[j]).all(axis=1) & (lo[j] <= hi[i]).all(axis=1)
    return np.stack([i[keep], j[keep]], axis=1)


def validate(vm: VectorMap, tol_m: float = 1e-6) -> tuple[Finding, ...]:
    """Warnings about the map: non-finite, zero-length and duplicate vectors, and vectors that cross."""
    from app.mapedit import Finding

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
    from app.mapedit import EditError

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
