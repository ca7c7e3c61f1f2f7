"""``vecloc bench mapclean``: time and peak memory of map clean-up on a map built to break it.

The map of issue 13 (item 6): ``--short`` short lines (0.2-1 m, random directions) scattered over a
``--size`` square, and ``--long`` long lines across the whole square. Before the clean-up was made
near-linear, 300 long lines over 100,000 short ones took 23.6 GB. Each stage runs in a fresh
process so that its peak resident memory is its own:

- ``load``: reading the JSON map (:func:`vecloc.vmap.load_map`);
- ``clean``: :func:`vecloc.mapclean.clean_segments` with the default tolerances (what ``map convert``
  and the DXF reader run);
- ``clean-split``: the same with ``split_intersections`` (``--split-intersections``);
- ``matching-view``: the matcher's merged view of the map and its grid index (what ``localize``
  and the dashboard build on first use).

    vecloc bench mapclean                       # 100,000 short + 300 long lines, 300 m square
    vecloc bench mapclean --short 20000 --long 100 --out DIR
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = ["STAGES", "diagonal_map", "main", "run_stage"]

STAGES = ("load", "clean", "clean-split", "matching-view")


def diagonal_map(n_short: int = 100_000, n_long: int = 300, size_m: float = 300.0, seed: int = 0) -> np.ndarray:
    """(n_short + n_long, 4) segments [m]: short random lines and long lines from the left edge to the right."""
    rng = np.random.default_rng(seed)
    centre = rng.uniform(0.0, size_m, (n_short, 2))
    angle = rng.uniform(0.0, np.pi, n_short)
    half = 0.5 * rng.uniform(0.2, 1.0, n_short)
    d = np.stack([np.cos(angle), np.sin(angle)], axis=1) * half[:, None]
    short = np.hstack([centre - d, centre + d])
    long_ = np.column_stack(
        [np.zeros(n_long), rng.uniform(0, size_m, n_long), np.full(n_long, size_m), rng.uniform(0, size_m, n_long)]
    )
    return np.vstack([short, long_])


def run_stage(stage: str, map_path: Path) -> dict:
    """Run one stage in this process; its time [s], peak RSS [MB] and the counts it produced."""
    from vecloc import mapclean
    from vecloc.vmap import load_map

    t0 = time.perf_counter()
    vm = load_map(map_path)
    out: dict = {"stage": stage, "vectors_in": len(vm)}
    if stage == "clean":
        t0 = time.perf_counter()
        rep = mapclean.clean_segments(vm.segments, vm.layer_ids).report
        out["vectors_out"] = rep.output_vectors
    elif stage == "clean-split":
        t0 = time.perf_counter()
        rep = mapclean.clean_segments(vm.segments, vm.layer_ids, mapclean.CleanParams(split_intersections=True)).report
        out.update(vectors_out=rep.output_vectors, split_added=rep.split_added)
    elif stage == "matching-view":
        t0 = time.perf_counter()
        view = vm.matching_view
        _ = view.merged.index
        out["vectors_out"] = len(view.merged)
    elif stage != "load":
        raise ValueError(f"unknown stage {stage!r}")
    out["seconds"] = round(time.perf_counter() - t0, 3)
    out["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)
    return out


def main(args: argparse.Namespace) -> int:
    seg = diagonal_map(args.short, args.long, args.size, args.seed)
    with tempfile.TemporaryDirectory(prefix="vecloc-bench-mapclean-") as tmp:
        path = Path(tmp) / "diagonals.json"
        doc = {"format": "vecloc-map", "version": 1, "units": "m", "layers": ["0"], "vectors": seg.tolist()}
        path.write_text(json.dumps(doc))
        print(
            f"map: {args.short:,} short lines (0.2-1 m) + {args.long} long lines across a {args.size:g} m square "
            f"({path.stat().st_size / 1e6:.1f} MB of JSON)"
        )
        rows = []
        for stage in args.stages or STAGES:
            proc = subprocess.run(
                [sys.executable, "-m", "vecloc.bench.mapclean", stage, str(path)],
                capture_output=True,
                text=True,
                check=False,
            )
            if proc.returncode != 0:
                tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
                print(f"  {stage:14s} failed: {tail}")
                rows.append({"stage": stage, "error": tail})
                continue
            row = json.loads(proc.stdout.strip().splitlines()[-1])
            rows.append(row)
            print(
                f"  {stage:14s} {row['seconds']:8.2f} s  peak RSS {row['peak_rss_mb']:8.1f} MB  "
                f"({row['vectors_in']:,} -> {row.get('vectors_out', row['vectors_in']):,} vectors)"
            )
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "mapclean.json").write_text(json.dumps(rows, indent=1) + "\n")
    return 0 if all("error" not in r for r in rows) else 1


if __name__ == "__main__":  # one stage in a fresh process (called by main)
    print(json.dumps(run_stage(sys.argv[1], Path(sys.argv[2]))))
