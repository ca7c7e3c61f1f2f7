"""Candidate look-up speed of the map's grid index (vecloc.spatial) for 1k, 10k and 100k vector maps.

The maps tile the built-in office (maps/office.dxf, 182 vectors in 10.25 m x 7.75 m) on a grid, so
the density is an office building's. Queries are the boxes a localizer asks for: the scanner's
reach around a pose (+-8 m) and a small box around one scan vector (+-1 m), at random poses inside
the map. Each index answer is checked against a brute-force numpy filter, whose time is shown too.

    python tools/bench_index.py [--queries 2000] [--seed 1]

Prints figures; nothing is asserted (speed is not tested, see docs/CONTRIBUTING-TEAM.md).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from vecloc.dxf import read_dxf
from vecloc.spatial import build_grid_index

ROOT = Path(__file__).resolve().parents[1]


def tiled(segments: np.ndarray, n_vectors: int) -> np.ndarray:
    """Copies of a map side by side on a near-square grid until there are ``n_vectors`` vectors."""
    lo = np.minimum(segments[:, :2], segments[:, 2:]).min(axis=0)
    hi = np.maximum(segments[:, :2], segments[:, 2:]).max(axis=0)
    size = hi - lo + 0.5
    n_tiles = -(-n_vectors // segments.shape[0])
    cols = int(np.ceil(np.sqrt(n_tiles * size[1] / size[0])))
    k = np.arange(n_tiles)
    offsets = np.stack([(k % cols) * size[0], (k // cols) * size[1]], axis=1)
    out = (segments[None, :, :] + np.tile(offsets, 2)[:, None, :]).reshape(-1, 4)
    return out[:n_vectors]


def bench(seg: np.ndarray, half_m: float, n_queries: int, rng: np.random.Generator) -> dict:
    t0 = time.perf_counter()
    index = build_grid_index(seg[:, :2], seg[:, 2:])
    build_s = time.perf_counter() - t0
    lo = np.minimum(seg[:, :2], seg[:, 2:])
    hi = np.maximum(seg[:, :2], seg[:, 2:])
    centres = rng.uniform(lo.min(axis=0), hi.max(axis=0), (n_queries, 2))
    boxes = np.hstack([centres - half_m, centres + half_m])
    index.query_box(boxes[0])  # compiled on first use (cached on disk after the first run)
    t_index = np.empty(n_queries)
    found = np.empty(n_queries, np.int64)
    for q, box in enumerate(boxes):
        t = time.perf_counter()
        ids = index.query_box(box)
        t_index[q] = time.perf_counter() - t
        found[q] = ids.size
    t_brute = np.empty(min(n_queries, 200))
    for q in range(t_brute.size):
        box = boxes[q]
        t = time.perf_counter()
        want = np.flatnonzero((hi[:, 0] >= box[0]) & (lo[:, 0] <= box[2]) & (hi[:, 1] >= box[1]) & (lo[:, 1] <= box[3]))
        t_brute[q] = time.perf_counter() - t
        if not np.array_equal(want, index.query_box(box)):
            raise SystemExit(f"index and brute force disagree on box {box}")
    return {
        "build_ms": 1e3 * build_s,
        "cells": index.n_cells_xy,
        "cell_m": index.cell_m,
        "median_us": 1e6 * float(np.median(t_index)),
        "p99_us": 1e6 * float(np.percentile(t_index, 99)),
        "brute_us": 1e6 * float(np.median(t_brute)),
        "candidates": float(found.mean()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    office = read_dxf(ROOT / "maps" / "office.dxf").segments
    rng = np.random.default_rng(args.seed)
    print(
        "vectors  extent [m]      build [ms]  grid        box     median [us]  p99 [us]  brute force [us]  candidates"
    )
    for n in (1_000, 10_000, 100_000):
        seg = tiled(office, n)
        ext = np.ptp(seg[:, [0, 2]]), np.ptp(seg[:, [1, 3]])
        for half in (8.0, 1.0):
            r = bench(seg, half, args.queries, rng)
            grid = f"{r['cells'][0]}x{r['cells'][1]}"
            print(
                f"{n:>7}  {ext[0]:6.0f} x {ext[1]:5.0f}  {r['build_ms']:10.1f}  {grid:<10}  +-{half:3.0f} m"
                f"  {r['median_us']:11.1f}  {r['p99_us']:8.1f}  {r['brute_us']:16.1f}  {r['candidates']:10.1f}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
