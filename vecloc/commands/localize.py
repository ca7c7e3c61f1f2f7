"""``vecloc localize``: run the localizer over a log and write the trajectory (CSV, optionally TUM)."""

from __future__ import annotations

import argparse
import csv
import logging
import math
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from vecloc.atomic import AtomicFile
from vecloc.errors import LogError, OutputError
from vecloc.geometry import yaw_to_quaternion
from vecloc.localizer import Localizer
from vecloc.logs import read_scans
from vecloc.params import LocalizerParams, load_params
from vecloc.progress import progress
from vecloc.vmap import load_map

log = logging.getLogger("vecloc")

CSV_HEADER = [
    "t",
    "x",
    "y",
    "theta",
    "cov_xx",
    "cov_xy",
    "cov_xtheta",
    "cov_yy",
    "cov_ytheta",
    "cov_thetatheta",
    "n_scan_vectors",
    "n_matches",
    "status",
]


def parse_pose(text: str) -> tuple[float, float, float]:
    """``X,Y,THETA`` [m, m, rad] -> a tuple; a clear error otherwise."""
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        vals = ()
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"must be X,Y,THETA (metres, metres, radians), got {text!r}")
    return vals  # type: ignore[return-value]


def parse_init(text: str) -> tuple[float, float, float] | str:
    """``global`` or ``X,Y,THETA`` [m, m, rad]."""
    if text.strip().lower() == "global":
        return "global"
    return parse_pose(text)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("localize", help="localize a robot through a log against a vector map")
    p.add_argument("--map", required=True, type=Path, help="vector map (.json, or .dxf)")
    p.add_argument(
        "--layers",
        nargs="+",
        default=None,
        help="DXF layers (names or glob patterns; spaces or commas) that form the map",
    )
    p.add_argument("--exclude-layers", nargs="+", default=None, help="DXF layers to leave out (names or patterns)")
    p.add_argument(
        "--units", choices=("mm", "cm", "m", "in", "ft"), default=None, help="DXF drawing units (overrides $INSUNITS)"
    )
    p.add_argument(
        "--log", required=True, type=Path, help="CARMEN log (.clf/.log, plain or gzip), ROS bag, LMS200 capture"
    )
    p.add_argument("--scan-topic", default=None, help="ROS bags: the sensor_msgs/LaserScan topic (default: found)")
    p.add_argument("--odom-topic", default=None, help="ROS bags: the nav_msgs/Odometry topic (default: found)")
    p.add_argument(
        "--init",
        type=parse_init,
        default=None,
        metavar="X,Y,THETA|global",
        help="start pose X,Y,THETA (metres, metres, radians; --init -1,2,0 works), or 'global': found by "
        "global localization (rows have status 'global' until it is); default: the first odometry pose",
    )
    p.add_argument("--params", type=Path, default=None, help="parameter file (.json or .toml)")
    p.add_argument("--out", required=True, type=Path, help="trajectory CSV")
    p.add_argument("--tum", type=Path, default=None, help="also write the trajectory in TUM format")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.set_defaults(func=run)


def _check_outputs(args: argparse.Namespace) -> None:
    """Outputs must not be an input, each other, or a folder."""
    inputs = {Path(p).resolve() for p in (args.map, args.log, args.params) if p}
    outs = [Path(p) for p in (args.out, args.tum) if p]
    for o in outs:
        if o.resolve() in inputs:
            raise OutputError(f"output {o} is one of the inputs; choose another name")
        if o.is_dir():
            raise OutputError(f"output {o} is a folder; give a file name")
    if len(outs) == 2 and outs[0].resolve() == outs[1].resolve():
        raise OutputError(f"--out and --tum are the same file ({outs[0]})")


def run(args: argparse.Namespace) -> int:
    params = load_params(args.params) if args.params else LocalizerParams()
    options: dict = {}
    if args.layers:
        options["layers"] = [name for item in args.layers for name in item.split(",") if name]
    if args.units:
        options["units"] = args.units
    if args.exclude_layers:
        options["exclude_layers"] = [name for item in args.exclude_layers for name in item.split(",") if name]
    vm = load_map(args.map, **options)
    log_options = {k: v for k, v in (("scan_topic", args.scan_topic), ("odom_topic", args.odom_topic)) if v}
    scans, _ = read_scans(args.log, **log_options)
    init = args.init
    if init is None:
        first = next((s.odom_pose for s in scans if s.odom_pose is not None), None)
        if first is None:
            raise LogError(f"{args.log} has no odometry; give the start pose with --init X,Y,THETA or --init global")
        init = first
    _check_outputs(args)
    outputs = [AtomicFile(args.out, overwrite=args.force)]
    if args.tum:
        try:
            outputs.append(AtomicFile(args.tum, overwrite=args.force))
        except BaseException:
            outputs[0].abort()
            raise
    counts: Counter[str] = Counter()
    times = []
    try:
        writer = csv.writer(outputs[0].fh)
        writer.writerow(CSV_HEADER)
        loc = Localizer(vm, params, init_pose=init)
        for scan in progress(scans, label="localize"):
            r = loc.step(scan)
            c = r.cov
            x, y, th = (float(v) for v in r.pose)
            writer.writerow(
                [
                    f"{r.t:.6f}",
                    f"{x:.6f}",
                    f"{y:.6f}",
                    f"{th:.6f}",
                    *(f"{v:.6e}" for v in (c[0, 0], c[0, 1], c[0, 2], c[1, 1], c[1, 2], c[2, 2])),
                    r.n_scan_vectors,
                    r.n_matches,
                    r.status.value,
                ]
            )
            if args.tum and math.isfinite(x):  # no row while global localization has no pose yet
                qx, qy, qz, qw = yaw_to_quaternion(th)
                outputs[1].fh.write(f"{r.t:.6f} {x:.6f} {y:.6f} 0.0 {qx:.6f} {qy:.6f} {qz:.6f} {qw:.6f}\n")
            counts[r.status.value] += 1
            times.append(r.timings_s["total"])
        for o in outputs:
            o.commit()
    except BaseException:
        for o in outputs:
            o.abort()
        raise
    summary = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
    print(
        f"vecloc: {len(scans)} scans ({summary}); median {np.median(times) * 1e3:.3f} ms per scan; wrote {args.out}",
        file=sys.stderr,
    )
    return 0
