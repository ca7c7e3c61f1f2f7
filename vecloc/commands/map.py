"""``vecloc map``: inspect a map (``info``) and convert between DXF and the JSON map format (``convert``)."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from pathlib import Path

import numpy as np

from vecloc.errors import MapError

_FORMATS = (".dxf", ".json")
log = logging.getLogger(__name__)


def _xy(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected X,Y in metres, got {text!r}") from err
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"seed point {text!r} is not finite")
    return x, y


def _positive(text: str) -> float:
    v = float(text)
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return v


def _add_map_options(p: argparse.ArgumentParser) -> None:
    from vecloc.dxf import UNITS_TO_M

    g = p.add_argument_group("reading")
    g.add_argument("--units", choices=sorted(UNITS_TO_M), help="drawing units of a DXF file (overrides $INSUNITS)")
    g.add_argument(
        "--layers", nargs="+", action="extend", metavar="LAYER", help="keep only these layers (names or glob patterns)"
    )
    g.add_argument("--exclude-layers", nargs="+", action="extend", metavar="LAYER", help="drop these layers")
    g.add_argument(
        "--orient-from",
        type=_xy,
        action="append",
        metavar="X,Y",
        help="free-space seed point [m]; vectors bounding its free space turn to face it (repeatable; "
        "write --orient-from=-3,4 for negative values)",
    )
    g.add_argument("--both-sides", action="store_true", help="a line seen from both sides becomes two opposite vectors")
    g.add_argument("--as-drawn", action="store_true", help="keep closed outlines as drawn (no nesting rule)")
    g.add_argument("--no-clean", action="store_true", help="keep duplicates and collinear pieces")
    g.add_argument("--split-intersections", action="store_true", help="split vectors where others cross them")
    g.add_argument("--chord-tol", type=_positive, default=0.01, metavar="M", help="arc-to-chord tolerance [m]")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("map", help="inspect maps and convert them between DXF and JSON")
    msub = p.add_subparsers(dest="map_command", required=True, metavar="ACTION")

    info = msub.add_parser("info", help="vector count, size, units, layers and problems of a map")
    info.add_argument("map", type=Path, help="map file (.dxf or .json)")
    _add_map_options(info)
    info.add_argument("--json", action="store_true", help="print one JSON object")
    info.set_defaults(func=_info)

    conv = msub.add_parser("convert", help="convert a map DXF <-> JSON (written atomically)")
    conv.add_argument("input", type=Path, help="map file to read (.dxf or .json)")
    conv.add_argument("output", type=Path, help="map file to write (.dxf or .json)")
    _add_map_options(conv)
    conv.add_argument("--force", action="store_true", help="overwrite the output file, even if it is the input")
    conv.add_argument(
        "--accept-truncated",
        action="store_true",
        help="convert a DXF file that ends without EOF (its last part is missing) instead of refusing it",
    )
    conv.set_defaults(func=_convert)

    from vecloc.commands import mapbuild_cli  # map build / map check (vecloc/mapbuild.py, vecloc/mapcheck.py)

    mapbuild_cli.register(msub)


def _suffix(path: Path, role: str) -> str:
    s = path.suffix.lower()
    if s not in _FORMATS:
        raise MapError(f"{role} {path}: unknown map format {path.suffix or '(none)'!r}; use .dxf or .json")
    return s


def load_map_for_cli(path: Path, args: argparse.Namespace):
    """The map as the options ask for it, and the DXF import report (None for JSON)."""
    from vecloc import mapclean
    from vecloc.dxf import layer_matches, layer_patterns, read_dxf
    from vecloc.vmap import VectorMap, load_map

    if _suffix(path, "input") == ".dxf":
        vm = read_dxf(
            path,
            layers=args.layers,
            exclude_layers=args.exclude_layers,
            units=args.units,
            orient_from=args.orient_from,
            both_sides=args.both_sides,
            clean=not args.no_clean,
            orient_outlines=not args.as_drawn,
            chord_tol_m=args.chord_tol,
            split_intersections=args.split_intersections,
        )
        return vm, vm.meta.get("dxf")
    if args.units:
        raise MapError("--units applies to DXF input only (a JSON map gives its units in its 'units' field)")
    try:
        vm = load_map(path)
    except MapError as err:
        if str(path) in str(err):
            raise
        raise MapError(f"{path}: {err}") from err
    bad = [d for d in vm.meta.get("dropped", []) if str(d).startswith("non_finite")]
    if bad:
        raise MapError(f"{path}: {len(bad)} vector(s) have non-finite coordinates (first: {bad[0]})")
    include, exclude = layer_patterns(args.layers), layer_patterns(args.exclude_layers) or ()
    if include is not None or exclude:
        ok = [(include is None or layer_matches(n, include)) and not layer_matches(n, exclude) for n in vm.layer_names]
        mask = np.asarray(ok, bool)[vm.layer_ids]
        if not mask.any():
            raise MapError(f"{path}: no vectors on the chosen layers; layers: {', '.join(vm.layer_names)}")
        vm = vm.subset(mask)
    seg, ids = vm.segments, vm.layer_ids
    changed = False
    if args.orient_from:
        res = mapclean.orient_from_seeds(seg, args.orient_from, layer_ids=ids, both_sides=args.both_sides)
        seg, ids, changed = res.segments_m, res.layer_ids, True
    elif args.both_sides:
        seg, ids, _ = mapclean.add_twins(seg, ids, np.full(len(ids), -1), np.ones(len(ids), bool))
        changed = True
    if args.split_intersections:
        res = mapclean.clean_segments(seg, ids, mapclean.CleanParams(split_intersections=True))
        seg, ids, changed = res.segments_m, res.layer_ids, True
    if changed:
        vm = VectorMap.from_segments(seg, layer_ids=ids, layer_names=vm.layer_names, meta=vm.meta, drop_invalid=True)
    return vm, None


def _summary(path: Path, vm, rep: dict | None) -> dict:
    x0, y0, x1, y1 = vm.bbox_m
    layers: dict = {}
    counts = np.bincount(vm.layer_ids, minlength=len(vm.layer_names))
    if rep is not None:
        layers = rep["layers"]
    else:
        layers = {n: {"vectors": int(c)} for n, c in zip(vm.layer_names, counts)}
    problems = _report_problems(rep) if rep is not None else []
    problems += [{"kind": p.kind, "detail": str(p)} for p in vm.problems()]
    problems += [{"kind": "dropped", "detail": str(d)} for d in vm.meta.get("dropped", [])]
    out = {
        "source": str(path),
        "format": path.suffix.lower().lstrip("."),
        "vectors": len(vm),
        "bbox_m": [x0, y0, x1, y1],
        "size_m": [x1 - x0, y1 - y0],
        "total_length_m": float(vm.lengths_m.sum()),
        "units": rep["units"] if rep else vm.meta.get("units_read", "m"),
        "units_source": rep["units_source"] if rep else "json",
        "scale_to_m": rep["scale_to_m"] if rep else float(vm.meta.get("scale_to_m", 1.0)),
        "layers_used": list(vm.layer_names),
        "layers": layers,
        "problems": problems,
    }
    if rep is not None:
        out.update(
            entities_used=rep["entities_used"],
            unsupported=rep["unsupported"],
            inserts_expanded=rep["inserts_expanded"],
            block_depth=rep["block_depth"],
            repairs=len(rep["repairs"]),
            orientation=rep["orientation"],
            cleanup=rep["cleanup"],
        )
    return out


def _report_problems(rep: dict) -> list[dict]:
    from vecloc.dxf import DxfReport

    return DxfReport.from_dict(rep).problems


def _info(args: argparse.Namespace) -> int:
    vm, rep = load_map_for_cli(args.map, args)
    s = _summary(args.map, vm, rep)
    if args.json:
        json.dump(s, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    x0, y0, x1, y1 = s["bbox_m"]
    print(f"{s['source']}: {s['vectors']} vectors, {s['total_length_m']:.1f} m of wall")
    print(f"  bbox [m]: x {x0:.3f} .. {x1:.3f}, y {y0:.3f} .. {y1:.3f} ({x1 - x0:.2f} x {y1 - y0:.2f} m)")
    print(f"  units: {s['units']} ({s['units_source']}), 1 unit = {s['scale_to_m']:g} m")
    print("  layers:")
    for name, d in s["layers"].items():
        ents = ", ".join(f"{t} {n}" for t, n in d.get("entities", {}).items())
        mark = "" if d.get("chosen", True) else "  (not chosen)"
        print(f"    {name}: {d.get('vectors', 0)} vectors" + (f"; entities: {ents}" if ents else "") + mark)
    if rep is not None:
        print(f"  orientation: {s['orientation']}")
        print(f"  clean-up: {s['cleanup']}")
    kinds: dict[str, list[str]] = {}
    for p in s["problems"]:
        kinds.setdefault(p["kind"], []).append(p["detail"])
    for kind, details in kinds.items():
        for d in details[:3]:
            print(f"  problem: {kind}: {d}")
        if len(details) > 3:
            print(f"  problem: {kind}: ... {len(details) - 3} more (see --json)")
    return 0


def _convert(args: argparse.Namespace) -> int:
    from vecloc.vmap import save_map

    inp, out = args.input, args.output
    _suffix(inp, "input")
    _suffix(out, "output")
    if not inp.is_file():
        raise MapError(f"map file {inp} does not exist" if not inp.exists() else f"map path {inp} is not a file")
    if out.exists() and os.path.samefile(inp, out) and not args.force:
        raise MapError(f"output {out} is the input file; refusing to overwrite it (use --force)")
    if out.exists() and not args.force:
        raise MapError(f"{out} exists; refusing to overwrite it (use --force)")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise MapError(f"output directory {parent} does not exist")
    vm, rep = load_map_for_cli(inp, args)  # read fully before anything is written
    if rep is not None:
        for what in ("repairs", "errors", "warnings"):
            for item in rep.get(what, []):
                log.warning("%s: %s", inp, item)
        if rep.get("truncated") and not args.accept_truncated:
            raise MapError(
                f"{inp} ends without EOF (truncated?): the map would miss the file's last part "
                f"({len(vm)} vectors read); give --accept-truncated to convert it anyway"
            )
        if rep.get("truncated"):
            log.warning("%s is truncated: %s holds only the %d vectors read before the cut", inp, out, len(vm))
    renamed = save_map(vm, out, overwrite=args.force) or {}
    x0, y0, x1, y1 = vm.bbox_m
    print(f"{inp} -> {out}: {len(vm)} vectors on {len(vm.layer_names)} layer(s), {x1 - x0:.2f} x {y1 - y0:.2f} m")
    for a, b in renamed.items():
        print(f"  layer {a!r} written as {b!r} (not a valid DXF layer name)")
    return 0
