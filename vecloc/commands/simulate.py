"""``vecloc simulate``: drive a simulated robot with an LMS200 through a world; write a CARMEN log
and the ground truth (CSV and TUM).

    vecloc simulate --world maps/sim-cluttered.dxf --out run.clf --truth truth.csv
    vecloc simulate --world clean --path "0.5,0;20,0;20,11" --out run.clf --truth truth.csv
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from vecloc.atomic import OutputSet
from vecloc.errors import VeclocError


class SimulateError(VeclocError):
    """Bad ``vecloc simulate`` input (path, world)."""


def _parse_path(text: str) -> np.ndarray:
    """``"x,y;x,y;..."`` or a CSV/text file of ``x,y`` rows (``#`` comments, an optional header)."""
    p = Path(text)
    try:
        if p.is_file():
            rows = [
                ln.replace(",", " ").split()
                for ln in p.read_text().splitlines()
                if ln.strip() and not ln.lstrip().startswith("#")
            ]
            if rows and not _is_number(rows[0][0]):
                rows = rows[1:]
            pts = np.array([[float(r[0]), float(r[1])] for r in rows])
        else:
            pts = np.array([[float(v) for v in pair.split(",")] for pair in text.split(";") if pair.strip()])
    except (ValueError, IndexError) as err:
        raise SimulateError(f"--path {text!r}: expected 'x,y;x,y;...' or a file of x,y rows") from err
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 2 or not np.isfinite(pts).all():
        raise SimulateError(f"--path {text!r}: needs at least two finite x,y waypoints")
    return pts


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="simulate an LMS200 run through a world; write a CARMEN log and ground truth")
    p.add_argument("--world", required=True, help="world DXF (WALLS, OBSTACLES*, PATH layers) or 'clean'/'cluttered'")
    p.add_argument("--path", default=None, help="waypoints 'x,y;x,y;...' or a file of x,y rows (default: the world's)")
    p.add_argument("--out", type=Path, required=True, help="CARMEN log to write (.clf)")
    p.add_argument("--truth", type=Path, required=True, help="ground truth CSV (t,x,y,theta) to write")
    p.add_argument("--tum", type=Path, default=None, help="ground truth in TUM format (default: TRUTH with .tum)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--speed", type=float, default=0.3, help="robot speed [m/s]")
    p.add_argument("--angular-res", type=float, default=0.5, choices=(0.25, 0.5, 1.0), help="LMS200 resolution [deg]")
    p.add_argument("--fov", type=float, default=180.0, choices=(100.0, 180.0), help="field of view [deg]")
    p.add_argument("--range-mode", type=float, default=8.0, choices=(8.0, 32.0, 80.0), help="LMS200 range mode [m]")
    p.add_argument("--range-noise", type=float, default=0.01, help="range noise std-dev [m]")
    p.add_argument("--dropout", type=float, default=0.002, help="probability of a no-return beam")
    p.add_argument("--odom-noise", type=float, default=0.1, help="wheel noise std-dev as a fraction of the rotation")
    p.add_argument("--tilt-deg", type=float, default=0.0, help="scan plane tilted down by this (paper Sec. 3.2)")
    p.add_argument("--height", type=float, default=1.69, help="scanner height over the floor [m] (tilt only)")
    p.add_argument("--max-scans", type=int, default=None)
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.set_defaults(func=func)


def func(args: argparse.Namespace) -> int:
    from vecloc.sim.output import write_carmen, write_truth_csv, write_truth_tum
    from vecloc.sim.simulate import LMS200_PERIOD_S, SimConfig, simulate_run
    from vecloc.sim.worlds import World, world_by_name

    world = world_by_name(args.world) if args.path is None else None
    if world is None:
        path_xy = _parse_path(args.path)
        if args.world in ("clean", "cluttered"):
            base = world_by_name(args.world)
        else:
            from vecloc.sim.worlds import load_world

            base = load_world(args.world, path_xy=path_xy)
        world = World(base.map, base.obstacles_xy, path_xy, base.name)
    cfg = SimConfig(
        speed_mps=args.speed,
        scan_period_s=LMS200_PERIOD_S[args.angular_res],
        fov_deg=args.fov,
        angular_res_deg=args.angular_res,
        range_mode_m=args.range_mode,
        range_noise_m=args.range_noise,
        dropout_prob=args.dropout,
        odom_noise_frac=args.odom_noise,
        tilt_deg=args.tilt_deg,
        sensor_height_m=args.height,
        seed=args.seed,
    )
    if args.seed < 0:
        raise SimulateError(f"--seed must be 0 or more, got {args.seed}")
    if args.max_scans is not None and args.max_scans < 1:
        raise SimulateError(f"--max-scans must be at least 1, got {args.max_scans}")
    tum = args.tum or args.truth.with_suffix(".tum")
    outs = [Path(args.out), Path(args.truth), Path(tum)]
    if len({o.resolve() for o in outs}) < 3:
        raise SimulateError("--out, --truth and the TUM file must be three different files")
    inputs = [p for p in (args.world, args.path) if p and Path(p).is_file()]
    # every output checked before anything is simulated; written together: all three or none
    with OutputSet(outs, inputs=inputs, overwrite=args.force) as out:
        run = simulate_run(world, cfg, max_scans=args.max_scans)
        write_carmen(run, out.temp(args.out), overwrite=True)
        write_truth_csv(run, out.temp(args.truth), overwrite=True)
        write_truth_tum(run, out.temp(tum), overwrite=True)
    print(
        f"{args.out}: {len(run.scans)} scans over {run.times_s[-1]:.1f} s, world {world.name!r}, "
        f"obstacle ratio {100 * run.obstacle_ratio:.2f} %; truth in {args.truth} and {tum}",
        file=sys.stderr,
    )
    return 0
