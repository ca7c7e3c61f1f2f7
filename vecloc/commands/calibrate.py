"""``vecloc calibrate``: the laser's mount, its beam angles and the odometry time offset, from a log and a map."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from vecloc.errors import OutputError, ParameterError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate", help="laser mount (yaw, offset), beam angle step and odometry time offset from a log and a map"
    )
    p.add_argument("--map", type=Path, required=True, help="map of the building (.dxf or .json)")
    p.add_argument("--log", type=Path, required=True, help="log with scans and odometry")
    p.add_argument(
        "--init",
        type=_pose,
        default=None,
        help="the laser's pose X,Y,THETA at the first scan (m, m, rad); default: its odometry",
    )
    p.add_argument("--out", type=Path, required=True, help="parameter file to write (.toml or .json)")
    p.add_argument("--params", type=Path, default=None, help="start from this parameter file")
    p.add_argument("--no-beam-step", action="store_true", help="keep the log's beam angles")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--force", action="store_true", help="overwrite --out")
    p.set_defaults(func=run)


def _pose(text: str) -> tuple[float, float, float]:
    from vecloc.commands.localize import parse_pose

    return parse_pose(text)


def _toml(d: dict) -> str:
    lines = ["# written by vecloc calibrate; read it with vecloc localize --params FILE"]
    for stage, values in d.items():
        lines.append(f"\n[{stage}]")
        lines += [f"{k} = {v!r}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    from vecloc.atomic import AtomicFile
    from vecloc.calibrate import CalibrateParams, calibrate
    from vecloc.logs import ScanStream
    from vecloc.params import LocalizerParams, load_params
    from vecloc.progress import progress
    from vecloc.vmap import load_map

    if args.out.suffix.lower() not in (".toml", ".json"):
        raise ParameterError(f"--out {args.out}: give a .toml or .json file")
    if args.out.exists() and not args.force:
        raise OutputError(f"{args.out} exists; refusing to overwrite it (use --force)")
    for p in (args.map, args.log, args.params):
        if p is not None and args.out.exists() and args.out.resolve() == Path(p).resolve():
            raise OutputError(f"--out {args.out} is an input file; refusing to overwrite it")
    base = load_params(args.params) if args.params else LocalizerParams()
    vm = load_map(args.map)
    passes = [0]

    def open_scans():
        passes[0] += 1

        def gen():
            with ScanStream(args.log) as stream:
                yield from progress(stream, stream.expected_scans, label=f"calibrate (pass {passes[0]})")

        return gen()

    init = args.init
    if init is None:
        with ScanStream(args.log) as stream:
            first = next(iter(stream))
        if first.odom_pose is None:
            raise ParameterError(f"{args.log} has no odometry; give the laser's start pose with --init X,Y,THETA")
        init = first.odom_pose
    cp = CalibrateParams(beam_step_search=0.0) if args.no_beam_step else CalibrateParams()
    cal = calibrate(vm, open_scans, init, cp, base.segmentation)
    found = cal.params_dict()
    merged = base.to_dict()
    for stage, values in found.items():
        merged[stage].update(values)
    LocalizerParams.from_dict(merged)  # validated before anything is written
    with AtomicFile(args.out, overwrite=args.force) as out:
        out.fh.write(json.dumps(found, indent=2) + "\n" if args.out.suffix.lower() == ".json" else _toml(found))
    if args.json:
        json.dump({"calibration": cal.__dict__, "params": found, "out": str(args.out)}, sys.stdout, indent=1)
        sys.stdout.write("\n")
        return 0
    print(
        f"laser mount: x {cal.mount_x_m * 100:+.1f} cm, y {cal.mount_y_m * 100:+.1f} cm, yaw "
        f"{math.degrees(cal.mount_yaw_rad):+.3f} deg (robot frame)"
    )
    print(
        f"beam angles: first {math.degrees(cal.beam_first_rad):.3f} deg, step {math.degrees(cal.beam_step_rad):.5f} deg "
        f"(the log says {math.degrees(cal.beam_step_logged_rad):.5f} deg)"
    )
    print(f"odometry time offset: {cal.odom_time_offset_s * 1e3:+.1f} ms (motion.odom_time_offset_s)")
    print(
        f"{cal.scans_registered} scans registered (median RMS {cal.icp_rms_m * 100:.1f} cm), {cal.pairs} motion pairs "
        f"(hand-eye RMS {cal.hand_eye_rms_m * 100:.1f} cm); wrote {args.out}"
    )
    return 0
