"""``vecloc localize``: run the localizer over a log and write the trajectory (CSV, optionally TUM)."""

from __future__ import annotations

import argparse
import csv
import itertools
import logging
import math
import sys
from array import array
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from vecloc.atomic import AtomicFile
from vecloc.calibrate import apply_sensor_params, sensor_params_set
from vecloc.cli import termination_requested
from vecloc.errors import LogError, OutputError
from vecloc.geometry import yaw_to_quaternion
from vecloc.localizer import Localizer, StepResult
from vecloc.logs import ScanStream
from vecloc.params import LocalizerParams, load_params
from vecloc.progress import progress
from vecloc.vmap import VectorMap, load_map

log = logging.getLogger("vecloc")

#: a run in which fewer scans than this share got a correction (status ok / singular) ends with a
#: diagnosis of the likely cause (and fails with --strict)
MIN_CORRECTED_SHARE = 0.5
#: in such a run, the map's units look wrong when it is more than this many times larger than the
#: scans' reach (a drawing in mm read as metres), or smaller than this share of it (metres read as mm)
UNITS_TOO_LARGE = 100.0
UNITS_TOO_SMALL = 0.25
CORRECTED = ("ok", "singular")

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
    p.add_argument(
        "--strict",
        action="store_true",
        help=f"exit 1 when fewer than {MIN_CORRECTED_SHARE * 100:.0f}%% of the scans were corrected by the map "
        "(status ok or singular); the outputs are written all the same",
    )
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


@dataclass
class RunSummary:
    """What a run did, gathered scan by scan in a few bytes per scan (the log is not held)."""

    counts: Counter[str] = field(default_factory=Counter)
    times_s: array = field(default_factory=lambda: array("f"))  # per scan [s]
    reach_m: array = field(default_factory=lambda: array("f"))  # farthest valid return of each scan [m]
    no_vectors: int = 0  # scans that gave no scan vector
    first_corrected: int | None = None  # index of the first scan with status ok / singular

    @property
    def n_scans(self) -> int:
        return sum(self.counts.values())

    def add(self, r: StepResult) -> None:
        status = r.status.value
        if self.first_corrected is None and status in CORRECTED:
            self.first_corrected = self.n_scans
        self.counts[status] += 1
        self.times_s.append(r.timings_s.get("total", math.nan))
        pts = r.points_xy
        self.reach_m.append(float(np.sqrt((pts * pts).sum(axis=1).max())) if len(pts) else math.nan)
        self.no_vectors += r.n_scan_vectors == 0


def _layers_left_out(vm: VectorMap) -> dict[str, int]:
    """DXF layers that hold entities but were not chosen for the map: name -> number of entities."""
    layers = (vm.meta.get("dxf") or {}).get("layers") or {}
    out = {}
    for name, info in sorted(layers.items()):
        if isinstance(info, Mapping) and not info.get("chosen", True):
            n = sum(int(v) for v in (info.get("entities") or {}).values())
            if n:
                out[str(name)] = n
    return out


def diagnose_run(
    counts: Mapping[str, int],
    *,
    first_corrected: int | None,
    map_extent_m: float,
    scan_reach_m: float,
    no_vectors_share: float = 0.0,
    start: str = "odometry",
    start_pose: Sequence[float] | None = None,
    map_vectors: int = 0,
    layers_left_out: Mapping[str, int] | None = None,
    dxf: bool = False,
) -> str | None:
    """One line naming the likely cause of a run in which most scans got no correction, or None.

    ``counts``: scans per status; ``first_corrected``: index of the first scan with status ok or
    singular (None: none); ``map_extent_m``: the larger side of the map's bounding box;
    ``scan_reach_m``: the typical farthest return of a scan (median over scans); ``start``: where
    the start pose came from (``option``, ``odometry`` or ``global``); ``layers_left_out``: DXF
    layers with entities that are not in the map (name -> entities).

    The causes, by the strength of their evidence: the map's units (its extent against the scans'
    reach: a wrong unit is a factor of 25 to 1000), scans without line segments, then the layers
    (first when the layers left out hold at least half as many entities as the map has vectors, or
    are named as walls) and the start pose (when the first scans got no correction), else the
    tracking (corrected at first, not later).
    """
    n = sum(counts.values())
    corrected = sum(counts.get(k, 0) for k in CORRECTED)
    if n == 0 or corrected >= MIN_CORRECTED_SHARE * n:
        return None
    causes: list[str] = []
    ratio = map_extent_m / scan_reach_m if scan_reach_m > 0 and math.isfinite(scan_reach_m) else math.nan
    if ratio > UNITS_TOO_LARGE or ratio < UNITS_TOO_SMALL:
        hint = "give the drawing units with --units" if dxf else "check the JSON map's 'units'"
        how = f"{ratio:.0f} times larger than" if ratio > 1 else f"{1 / ratio:.0f} times smaller than"
        causes.append(
            f"the map's units: the map is {map_extent_m:.4g} m across, {how} the scans' reach of {scan_reach_m:.3g} m "
            f"({hint})"
        )
    if no_vectors_share > 0.5:
        causes.append(
            f"the scans: {no_vectors_share:.0%} of them gave no line segment (see the segmentation parameters)"
        )
    left_out = dict(layers_left_out or {})
    names = sorted(left_out, key=lambda k: -left_out[k])
    layer_cause = (
        f"the layers: {', '.join(names[:4])}{' ...' if len(names) > 4 else ''} ({sum(left_out.values())} entities) "
        f"left out of the map ({map_vectors} vectors); add them with --layers if they hold walls"
    )
    layers_first = bool(left_out) and (
        sum(left_out.values()) >= map_vectors / 2 or any("wall" in k.lower() for k in left_out)
    )
    judged = not causes  # with a map in the wrong units or scans without segments, nothing else can be judged
    if layers_first:
        causes.append(layer_cause)
    if judged and (first_corrected is None or first_corrected > max(20, n // 10)):
        pose = [f"{v:.3g}" for v in start_pose] if start_pose is not None else []
        if start == "global":
            causes.append(
                "the map: global localization found no pose (is this the map of this log?)"
                if first_corrected is None
                else f"the start: global localization found the pose only at scan {first_corrected + 1}"
            )
        elif start == "option":
            causes.append(
                f"the start pose: --init {','.join(pose)} puts the robot where the map does not fit its scans "
                "(X,Y in metres, THETA in radians; or --init global)"
            )
        else:
            causes.append(
                f"the start pose: the first odometry pose ({', '.join(pose)}) is not a pose in the map "
                "(give --init X,Y,THETA or --init global)"
            )
    elif judged and first_corrected is not None:
        causes.append(
            f"the tracking: the map fitted the scans from scan {first_corrected + 1}, most later ones not "
            "(the robot left the map, or the scene differs from it)"
        )
    if judged and left_out and not layers_first:
        causes.append(layer_cause)
    shares = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()) if k not in CORRECTED)
    return (
        f"only {corrected} of {n} scans ({corrected / n:.0%}) were corrected by the map ({shares}); "
        f"likely cause: {'; or '.join(causes[:3])}"
    )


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
    with ScanStream(args.log, **log_options) as stream:
        scans = iter(stream)
        if sensor_params_set(params.segmentation):  # laser mount and beam angles of the parameter file
            scans = (apply_sensor_params(s, params.segmentation) for s in scans)
        first = next(scans)  # a log without usable scans raises here
        init = args.init
        if init is None:
            if first.odom_pose is None:
                raise LogError(
                    f"{args.log} has no odometry; give the start pose with --init X,Y,THETA or --init global"
                )
            init = first.odom_pose
        _check_outputs(args)
        summary = _localize(
            vm, params, init, progress(itertools.chain([first], scans), stream.expected_scans, label="localize"), args
        )
    counts = ", ".join(f"{k} {v}" for k, v in sorted(summary.counts.items()))
    print(
        f"vecloc: {summary.n_scans} scans ({counts}); median {np.median(summary.times_s) * 1e3:.3f} ms per scan; "
        f"wrote {args.out}",
        file=sys.stderr,
    )
    xmin, ymin, xmax, ymax = vm.bbox_m
    reach = np.asarray(summary.reach_m, np.float64)
    reach = reach[np.isfinite(reach)]
    diagnosis = diagnose_run(
        summary.counts,
        first_corrected=summary.first_corrected,
        map_extent_m=max(xmax - xmin, ymax - ymin),
        scan_reach_m=float(np.median(reach)) if reach.size else math.nan,
        no_vectors_share=summary.no_vectors / max(summary.n_scans, 1),
        start="global" if init == "global" else ("option" if args.init is not None else "odometry"),
        start_pose=None if isinstance(init, str) else init,
        map_vectors=len(vm),
        layers_left_out=_layers_left_out(vm),
        dxf="dxf" in vm.meta,
    )
    if diagnosis is None:
        return 0
    if args.strict:
        print(f"vecloc: error: {diagnosis} (--strict)", file=sys.stderr)
        return 1
    print(f"vecloc: warning: {diagnosis}", file=sys.stderr)
    return 0


def _localize(vm: VectorMap, params: LocalizerParams, init, scans: Iterable, args: argparse.Namespace) -> RunSummary:
    """Localize through ``scans``, writing the CSV (and TUM) rows as they come; all outputs or none."""
    outputs = [AtomicFile(args.out, overwrite=args.force)]
    if args.tum:
        try:
            outputs.append(AtomicFile(args.tum, overwrite=args.force))
        except BaseException:
            outputs[0].abort()
            raise
    summary = RunSummary()
    try:
        writer = csv.writer(outputs[0].fh)
        writer.writerow(CSV_HEADER)
        loc = Localizer(vm, params, init_pose=init)
        for scan in scans:
            if termination_requested():  # a SIGTERM that compiled code swallowed
                raise KeyboardInterrupt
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
            summary.add(r)
        for o in outputs:
            o.commit()
    except BaseException:
        for o in outputs:
            o.abort()
        raise
    return summary
