"""``vecloc locate``: where is the robot at one place of a log, with no prior pose (global localization)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from vecloc.errors import LogError
from vecloc.geometry import relative


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive whole number, got {text!r}")
    return v


def _index(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be a whole number (negative counts from the end), got {text!r}"
        ) from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "locate",
        help="global localization: pose hypotheses for one place of a log, with no prior pose",
        description="Ranked pose hypotheses (map frame) for scan N of a log, from the map alone; with --scans K, "
        "evidence accumulated over K scans from N with the log's odometry, stopping when one hypothesis clearly "
        "wins. Status: found, ambiguous (several places explain the scans) or none.",
    )
    p.add_argument("--map", required=True, type=Path, help="vector map (.json, or .dxf)")
    p.add_argument("--layers", nargs="+", default=None, help="DXF layers (names or glob patterns) that form the map")
    p.add_argument("--exclude-layers", nargs="+", default=None, help="DXF layers to leave out (names or patterns)")
    p.add_argument("--units", choices=("mm", "cm", "m", "in", "ft"), default=None, help="DXF drawing units")
    p.add_argument("--log", required=True, type=Path, help="CARMEN log, ROS bag or LMS200 capture")
    p.add_argument("--scan-topic", default=None, help="ROS bags: the sensor_msgs/LaserScan topic")
    p.add_argument("--odom-topic", default=None, help="ROS bags: the nav_msgs/Odometry topic")
    p.add_argument("--scan", type=_index, default=0, help="index of the scan in the log (0: first; -1: last)")
    p.add_argument("--scans", type=_positive, default=1, help="accumulate over this many scans from --scan")
    p.add_argument("--top", type=_positive, default=5, help="hypotheses to report")
    p.add_argument("--params", type=Path, default=None, help="parameter file (.json or .toml)")
    p.add_argument(
        "--cache-index", action="store_true", help="keep the map's pair index beside the map (read it when there)"
    )
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def _global_params(params):
    """The global stage of a loaded parameter set, when the set has one; else the defaults."""
    from vecloc.globalloc import GlobalParams

    if params is not None and dataclasses.is_dataclass(params):
        for f in dataclasses.fields(params):
            value = getattr(params, f.name)
            if isinstance(value, GlobalParams):
                return value
    return GlobalParams()


def run(args: argparse.Namespace) -> int:
    from vecloc.globalloc import GlobalStatus, GlobalTracker, build_pair_index, cached_pair_index, global_localize
    from vecloc.logs import read_scans
    from vecloc.params import LocalizerParams, load_params
    from vecloc.vmap import load_map

    params = load_params(args.params) if args.params else LocalizerParams()
    gp = _global_params(params)
    options: dict = {}
    if args.layers:
        options["layers"] = [n for item in args.layers for n in item.split(",") if n]
    if args.exclude_layers:
        options["exclude_layers"] = [n for item in args.exclude_layers for n in item.split(",") if n]
    if args.units:
        options["units"] = args.units
    vm = load_map(args.map, **options)
    log_options = {k: v for k, v in (("scan_topic", args.scan_topic), ("odom_topic", args.odom_topic)) if v}
    scans, _ = read_scans(args.log, **log_options)
    n = len(scans)
    first = args.scan if args.scan >= 0 else n + args.scan
    if not 0 <= first < n:
        raise LogError(f"--scan {args.scan} is outside the log's {n} scans (0 to {n - 1}, or -1 to -{n})")
    last = min(first + args.scans, n)
    t0 = time.perf_counter()
    index = cached_pair_index(vm, gp, args.map) if args.cache_index else build_pair_index(vm, gp)
    t_index = time.perf_counter() - t0
    seg, est = params.segmentation, params.estimation
    used = 0
    if args.scans == 1:
        res = global_localize(
            vm, scans[first], params=gp, index=index, segmentation=seg, estimation=est, top_k=args.top
        )
        used = 1
    else:
        tracker = GlobalTracker(vm, gp, index, segmentation=seg, estimation=est)
        prev = None
        for k in range(first, last):
            s = scans[k]
            delta = None
            if prev is not None and prev.odom_pose is not None and s.odom_pose is not None:
                delta = relative(prev.odom_pose, s.odom_pose)
            res = tracker.update(s, delta)
            used += 1
            prev = s
            if res.status is GlobalStatus.FOUND:
                break
    hyps = res.hypotheses[: args.top]
    t_total = time.perf_counter() - t0
    if args.json:
        out = {
            "map": str(args.map),
            "log": str(args.log),
            "scan": first,
            "scans_used": used,
            "t": float(scans[first + used - 1].t),
            "index": {"pairs": len(index), "bytes": index.nbytes, "build_s": index.build_time_s, "load_s": t_index},
            "time_s": t_total,
            **res.to_dict(),
        }
        out["hypotheses"] = [h.to_dict() for h in hyps]
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    what = f"scan {first}" if used == 1 else f"scans {first}-{first + used - 1}"
    ratio = f", log ratio {res.log_ratio:.1f}" if math.isfinite(res.log_ratio) else ""
    print(f"{res.status.value} ({what} of {n}, {len(vm)} map vectors, {t_total * 1e3:.0f} ms{ratio})")
    if res.reason:
        print(f"  {res.reason}")
    if hyps:
        print(" rank        x [m]        y [m]  theta [rad]   score  explained  sigma_xy [m]  sigma_theta [deg]  scans")
    for k, h in enumerate(hyps, 1):
        sxy = math.sqrt(max(np.linalg.eigvalsh(h.cov[:2, :2]).max(), 0.0))
        sth = math.degrees(math.sqrt(max(h.cov[2, 2], 0.0)))
        print(
            f" {k:4d} {h.pose[0]:12.3f} {h.pose[1]:12.3f} {h.pose[2]:12.4f} {h.score:7.3f} {h.explained_fraction * 100:9.0f} %"
            f" {sxy:13.3f} {sth:18.2f} {h.n_scans:6d}"
        )
    return 0
