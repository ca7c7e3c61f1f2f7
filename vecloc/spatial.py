"""A uniform-grid spatial index over line segments, for candidate look-ups in O(cells touched).

Each segment is registered in every grid cell its bounding box overlaps. The cell table is a
CSR pair (``cell_start``, ``cell_items``), so queries run in compiled code without Python objects.
The cell size is chosen from the map's density so that memory stays O(number of segments).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

__all__ = ["GridIndex", "build_grid_index"]


@dataclass(frozen=True, eq=False)
class GridIndex:
    origin_xy: np.ndarray  # (2,) lower-left corner of cell (0, 0) [m]
    cell_m: float
    n_cells_xy: tuple[int, int]
    cell_start: np.ndarray  # (nx*ny + 1,) int64
    cell_items: np.ndarray  # (K,) int64 segment ids
    seg_bbox: np.ndarray  # (M, 4) xmin, ymin, xmax, ymax

    def query_box(self, box: np.ndarray) -> np.ndarray:
        """Ids (sorted) of segments whose bounding box overlaps ``box`` = (xmin, ymin, xmax, ymax)."""
        return _query(
            self.origin_xy,
            self.cell_m,
            self.n_cells_xy[0],
            self.n_cells_xy[1],
            self.cell_start,
            self.cell_items,
            self.seg_bbox,
            np.asarray(box, np.float64),
        )


def build_grid_index(start_xy: np.ndarray, end_xy: np.ndarray, cell_m: float | None = None) -> GridIndex:
    """Index segments ``start_xy[i] -> end_xy[i]`` (both (M, 2) [m])."""
    start_xy = np.asarray(start_xy, np.float64).reshape(-1, 2)
    end_xy = np.asarray(end_xy, np.float64).reshape(-1, 2)
    bbox = np.empty((start_xy.shape[0], 4))
    bbox[:, 0:2] = np.minimum(start_xy, end_xy)
    bbox[:, 2:4] = np.maximum(start_xy, end_xy)
    if start_xy.shape[0] == 0:
        return GridIndex(np.zeros(2), 1.0, (1, 1), np.zeros(2, np.int64), np.zeros(0, np.int64), bbox)
    lo = bbox[:, 0:2].min(axis=0)
    hi = bbox[:, 2:4].max(axis=0)
    extent = np.maximum(hi - lo, 1e-6)
    if cell_m is None:
        # about two segments per cell on average, never finer than 0.5 m, and at most ~4M cells
        lengths = np.hypot(*(end_xy - start_xy).T)
        cell_m = max(
            0.5, float(np.median(lengths)), float(np.sqrt(extent[0] * extent[1] / max(1, start_xy.shape[0]) * 2))
        )
        cell_m = max(cell_m, float(np.sqrt(extent[0] * extent[1] / 4e6)))
    nx = int(extent[0] // cell_m) + 1
    ny = int(extent[1] // cell_m) + 1
    cell_start, cell_items = _build(lo, float(cell_m), nx, ny, bbox)
    return GridIndex(lo.copy(), float(cell_m), (nx, ny), cell_start, cell_items, bbox)


@nb.njit(cache=True)
def _cell_range(v, o, cell, n):
    i = int(np.floor((v - o) / cell))
    if i < 0:
        return 0
    if i >= n:
        return n - 1
    return i


@nb.njit(cache=True)
def _build(lo, cell, nx, ny, bbox):
    m = bbox.shape[0]
    counts = np.zeros(nx * ny + 1, np.int64)
    for s in range(m):
        i0 = _cell_range(bbox[s, 0], lo[0], cell, nx)
        i1 = _cell_range(bbox[s, 2], lo[0], cell, nx)
        j0 = _cell_range(bbox[s, 1], lo[1], cell, ny)
        j1 = _cell_range(bbox[s, 3], lo[1], cell, ny)
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                counts[j * nx + i + 1] += 1
    start = np.cumsum(counts)
    fill = start[:-1].copy()
    items = np.empty(start[-1], np.int64)
    for s in range(m):
        i0 = _cell_range(bbox[s, 0], lo[0], cell, nx)
        i1 = _cell_range(bbox[s, 2], lo[0], cell, nx)
        j0 = _cell_range(bbox[s, 1], lo[1], cell, ny)
        j1 = _cell_range(bbox[s, 3], lo[1], cell, ny)
        for j in range(j0, j1 + 1):
            for i in range(i0, i1 + 1):
                c = j * nx + i
                items[fill[c]] = s
                fill[c] += 1
    return start, items


@nb.njit(cache=True)
def _query(lo, cell, nx, ny, cell_start, cell_items, bbox, box):
    if box[2] < lo[0] or box[3] < lo[1] or box[0] > lo[0] + nx * cell or box[1] > lo[1] + ny * cell:
        return np.empty(0, np.int64)
    i0 = _cell_range(box[0], lo[0], cell, nx)
    i1 = _cell_range(box[2], lo[0], cell, nx)
    j0 = _cell_range(box[1], lo[1], cell, ny)
    j1 = _cell_range(box[3], lo[1], cell, ny)
    total = 0
    for j in range(j0, j1 + 1):
        total += cell_start[j * nx + i1 + 1] - cell_start[j * nx + i0]
    out = np.empty(total, np.int64)
    k = 0
    for j in range(j0, j1 + 1):
        for p in range(cell_start[j * nx + i0], cell_start[j * nx + i1 + 1]):
            s = cell_items[p]
            if bbox[s, 2] >= box[0] and bbox[s, 0] <= box[2] and bbox[s, 3] >= box[1] and bbox[s, 1] <= box[3]:
                out[k] = s
                k += 1
    out = np.sort(out[:k])
    # drop the duplicates of segments registered in several cells
    n = 0
    for p in range(k):
        if n == 0 or out[p] != out[n - 1]:
            out[n] = out[p]
            n += 1
    return out[:n]
