"""``vecloc map build`` (a map from a log and trusted poses) and ``vecloc map check`` (a map against a log).

Registered by :mod:`vecloc.commands.map` under its ``map`` command.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from vecloc.errors import MapError, OutputError


def register(msub: argparse._SubParsersAction) -> None:
    b = msub.add_parser(
        "build",
        help="a directed vector map from a log and trusted poses (a corrected log, or --poses from SLAM)",
    )
    b.add_argument("--log", type=Path, required=True, help="log (CARMEN, ROS bag, ...); a corrected log's own poses")
    b.add_argument(
        "--poses", type=Path, default=None, help="trusted poses: a TUM or CSV trajectory (localize CSV: ok rows only)"
    )
    b.add_argument("--out", type=Path, required=True, help="map to write (.dxf with layers, or .json)")
    b.add_argument("--min-views", type=int, default=None, help="poses that must see a wall for it to be kept (3)")
    b.add_argument("--layers-from", type=Path, default=None, help="CAD plan (.dxf/.json): kept vectors take its layers")
    b.add_argument("--params", type=Path, default=None, help="parameter file: segmentation and the laser's mount/beams")
    b.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    b.add_argument("--force", action="store_true", help="overwrite the output file")
    b.set_defaults(func=_build)

    c = msub.add_parser(
        "check", help="map vectors never seen where they should be visible, and walls seen that the map lacks"
    )
    c.add_argument("--map", type=Path, required=True, help="the map (CAD plan) to check (.dxf or .json)")
    c.add_argument("--log", type=Path, required=True, help="log of a run through the building")
    c.add_argument(
        "--est", type=Path, default=None, help="trusted poses: localize CSV (ok rows) or TUM; else the log's"
    )
    c.add_argument(
        "--out-dxf", type=Path, default=None, help="write layers CHECK_MISSING and CHECK_UNMAPPED (LINEs, m)"
    )
    c.add_argument("--params", type=Path, default=None, help="parameter file: segmentation and the laser's mount/beams")
    c.add_argument("--json", action="store_true", help="print the report as one JSON object")
    c.add_argument("--force", action="store_true", help="overwrite --out-dxf")
    c.set_defaults(func=_check)


def _check_out(out: Path, inputs: list[Path | None], force: bool) -> None:
    if out.suffix.lower() not in (".dxf", ".json"):
        raise MapError(f"--out {out}: unknown map format {out.suffix or '(none)'!r}; use .dxf or .json")
    for p in inputs:
        if p is not None and out.exists() and p.exists() and os.path.samefile(out, p):
            raise OutputError(f"--out {out} is an input file; refusing to overwrite it")
    if out.exists() and not force:
        raise OutputError(f"{out} exists; refusing to overwrite it (use --force)")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise OutputError(f"output directory {parent} does not exist")


def _build(args: argparse.Namespace) -> int:
    from vecloc import mapbuild
    from vecloc.params import LocalizerParams, load_params
    from vecloc.vmap import load_map

    _check_out(args.out, [args.log, args.poses, args.layers_from, args.params], args.force)
    params = load_params(args.params) if args.params else LocalizerParams()
    mp = mapbuild.MapBuildParams() if args.min_views is None else mapbuild.MapBuildParams(min_views=args.min_views)
    cad = load_map(args.layers_from) if args.layers_from else None  # read before the long part
    built = mapbuild.build_map_from_log(args.log, poses_path=args.poses, params=mp, segmentation=params.segmentation)
    if cad is not None:
        built = mapbuild.layers_from(built, cad)
    vm = mapbuild.save_built_map(built, args.out, overwrite=args.force)
    s = built.stats
    summary = {
        "out": str(args.out),
        "vectors_written": len(vm),
        "walls": s["walls"],
        "furniture": s["furniture"],
        "dropped_transient": s["dropped"],
        "scans_seen": s["scans_seen"],
        "scans_used": s["scans_used"],
        "pieces": s["pieces"],
        "min_views": s["min_views"],
        "dropped": [
            {"segment_m": [round(v, 3) for v in seg], "views": int(n)}
            for seg, n, k in zip(built.segments.tolist(), built.views.tolist(), built.kind.tolist())
            if k == mapbuild.KIND_DROPPED
        ],
    }
    if args.json:
        json.dump(summary, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    print(
        f"{args.out}: {s['walls']} walls, {s['furniture']} furniture vectors from {s['scans_used']} of "
        f"{s['scans_seen']} scans ({s['pieces']} scan vectors fused); {s['dropped']} pieces seen from fewer than "
        f"{s['min_views']} poses dropped"
        + (f" (on layer {mapbuild.LAYER_DROPPED})" if args.out.suffix.lower() == ".dxf" else "")
    )
    for d in summary["dropped"][:5]:
        x1, y1, x2, y2 = d["segment_m"]
        print(f"  dropped: ({x1:.2f}, {y1:.2f}) -> ({x2:.2f}, {y2:.2f}), {d['views']} view(s)")
    if len(summary["dropped"]) > 5:
        print(f"  dropped: ... {len(summary['dropped']) - 5} more (see --json)")
    if args.out.suffix.lower() == ".dxf" and s["dropped"]:
        print(f"  localize on it with --exclude-layers {mapbuild.LAYER_DROPPED}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from vecloc.mapcheck import check_map_from_log
    from vecloc.params import LocalizerParams, load_params
    from vecloc.vmap import load_map, save_map

    if args.out_dxf is not None:
        if args.out_dxf.suffix.lower() != ".dxf":
            raise MapError(f"--out-dxf {args.out_dxf}: give a .dxf file")
        _check_out(args.out_dxf, [args.map, args.log, args.est, args.params], args.force)
    params = load_params(args.params) if args.params else LocalizerParams()
    vm = load_map(args.map)
    res = check_map_from_log(vm, args.log, est_path=args.est, segmentation=params.segmentation)
    if args.out_dxf is not None:
        save_map(res.to_vector_map(), args.out_dxf, overwrite=args.force)
    if args.json:
        json.dump(res.to_dict(), sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    s = res.stats
    print(
        f"{args.map} against {args.log} ({s['scans']} scans): {s['missing']} map vector(s) never seen where they "
        f"should be visible, {s['unmapped']} wall(s) seen that the map lacks; {s['map_vectors_judged']} of "
        f"{s['map_vectors']} map vectors in sight, {s['map_vectors_out_of_sight']} never in sight"
    )
    for m in res.missing:
        x1, y1, x2, y2 = m["segment_m"]
        print(
            f"  missing: vector {m['index']} ({x1:.2f}, {y1:.2f}) -> ({x2:.2f}, {y2:.2f}) on {m['layer']}: "
            f"{m['confirmed_beams']} of {m['expected_beams']} beams from {m['scans']} scans saw it"
        )
    for u in res.unmapped:
        x1, y1, x2, y2 = u["segment_m"]
        print(
            f"  unmapped: ({x1:.2f}, {y1:.2f}) -> ({x2:.2f}, {y2:.2f}), {u['length_m']:.2f} m, seen from "
            f"{u['views']} poses, sigma {u['sigma_m'] * 100:.1f} cm"
        )
    if args.out_dxf is not None:
        print(f"wrote {args.out_dxf} (layers CHECK_MISSING, CHECK_UNMAPPED)")
    return 0
