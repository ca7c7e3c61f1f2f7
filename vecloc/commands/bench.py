"""``vecloc bench``: commands that measure and print figures (never asserted in tests)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run benchmarks and print their figures")
    bsub = p.add_subparsers(dest="bench", required=True, metavar="BENCH")

    loc = bsub.add_parser("localize", help="accuracy, consistency and per-scan time of the core (issue targets)")
    loc.add_argument("--out", type=Path, default=None, help="write results.json here (a directory)")
    loc.add_argument("--scans", type=int, default=None, help="limit the number of scans per world")
    loc.add_argument("--seed", type=int, default=1)
    loc.set_defaults(func=_localize)

    ext = bsub.add_parser("extract", help="vectors per scan and extraction time per scan on real logs")
    ext.add_argument("logs", nargs="+", type=Path, help="logs (CARMEN, ROS bag, LMS200 capture)")
    ext.set_defaults(func=_extract)

    real = bsub.add_parser(
        "real", help="the localizer on the real logs with a reference map (relation and keyframe error)"
    )
    real.add_argument("--out", type=Path, required=True, help="output directory (results.json, report.md, figures)")
    real.add_argument("--data", type=Path, default=None, help="data folder (default: ../shared/data from here)")
    real.add_argument(
        "--no-odometry",
        action="store_true",
        help="only the runs with the odometry removed (and the raw-odometry floor)",
    )
    real.add_argument(
        "--restarts",
        action="store_true",
        help="also runs without odometry restarted from the keyframe truth every 50 s, 120 s each",
    )
    real.add_argument("--sets", nargs="+", default=None, help="only these reference sets (names in DATA/real/)")
    real.add_argument("--force", action="store_true", help="overwrite an earlier report in --out")
    real.set_defaults(func=_real)

    rob = bsub.add_parser(
        "robustness",
        help="the localizer over the wide simulated suite (20 floor plans, clutter, noise, kidnapping, no odometry)",
    )
    rob.add_argument("--out", type=Path, required=True, help="output directory (results.json, report.md)")
    rob.add_argument(
        "--quick", action="store_true", help="seed 0 of every kind, 10 %% odometry noise, runs cut to 2,500 scans"
    )
    rob.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    rob.add_argument(
        "--suite", choices=("odom", "bare", "kidnap", "all"), default="all", help="which runs (default all)"
    )
    rob.add_argument("--worlds", nargs="+", metavar="KIND[-SEED]", help="only these worlds, e.g. corridor office-3")
    rob.add_argument("--max-scans", type=int, default=None, help="cut every run to this many scans")
    rob.add_argument(
        "--run-budget",
        dest="run_budget_s",
        type=float,
        default=None,
        metavar="S",
        help="stop a run after S seconds of localizer time; it fails every target (default 30, 10 with --quick)",
    )
    rob.add_argument(
        "--no-cache", action="store_true", help="generate the worlds afresh (default: kept in ~/.cache/vecloc/worlds)"
    )
    rob.add_argument("--force", action="store_true", help="overwrite an earlier report in --out")
    rob.set_defaults(func=_robustness)

    fz = bsub.add_parser("fuzz", help="hypothesis against the CARMEN, bag, DXF, JSON map and LMS200 readers")
    fz.add_argument("--cases", type=int, default=10_000, help="cases per reader (default 10,000)")
    fz.add_argument("--readers", nargs="+", default=None, help="carmen bag dxf json lms200 (default: all)")
    fz.add_argument("--seed", type=int, default=0)
    fz.add_argument("--out", type=Path, default=None, help="write fuzz.json and the crashing inputs here")
    fz.set_defaults(func=_fuzz)

    mc = bsub.add_parser("mapclean", help="time and peak memory of map clean-up on long lines over many short ones")
    mc.add_argument("--short", type=int, default=100_000, help="short lines (default 100,000)")
    mc.add_argument("--long", type=int, default=300, help="long lines across the map (default 300)")
    mc.add_argument("--size", type=float, default=300.0, help="side of the square map [m] (default 300)")
    mc.add_argument("--seed", type=int, default=0)
    mc.add_argument("--stages", nargs="+", default=None, help="load clean clean-split matching-view (default: all)")
    mc.add_argument("--out", type=Path, default=None, help="write mapclean.json here (a directory)")
    mc.set_defaults(func=_mapclean)

    mb = bsub.add_parser("mapbuild", help="maps built from logs: relation error on the real logs, wall lines, speed")
    mb.add_argument("--out", type=Path, required=True, help="output directory (results.json, maps, figures)")
    mb.add_argument("--data", type=Path, default=None, help="data folder (default: ../shared/data from here)")
    mb.add_argument("--scans", type=int, default=5000, help="scans of the speed run (default 5,000)")
    mb.add_argument("--no-real", action="store_true", help="skip the real logs")
    mb.add_argument("--force", action="store_true", help="overwrite an earlier results.json in --out")
    mb.set_defaults(func=_mapbuild)

    glb = bsub.add_parser("global", help="global localization from no prior pose: real logs, simulated worlds, speed")
    glb.add_argument("--out", type=Path, required=True, help="output directory (results.json, report.md)")
    glb.add_argument("--starts", type=int, default=120, help="start scans per real log (spread over the log)")
    glb.add_argument("--horizon", type=float, default=3.0, help="log time allowed to find the pose [s]")
    glb.add_argument("--sim-starts", type=int, default=30, help="start scans per simulated world")
    glb.add_argument("--sim-period", type=float, default=0.15, help="simulated worlds: one update every this [s]")
    glb.add_argument("--no-sim", action="store_true", help="real logs and speed only")
    glb.add_argument("--seed", type=int, default=1)
    glb.add_argument("--force", action="store_true", help="overwrite results.json and report.md in --out")
    glb.set_defaults(func=_global)

    tn = bsub.add_parser(
        "tune", help="vecloc tune: trials/min with local workers and Ray, overhead, and whether tuned sets generalize"
    )
    tn.add_argument("--out", type=Path, required=True, help="output directory (results.json, report.md, studies/)")
    tn.add_argument("--data", type=Path, default=None, help="data folder (default: ../shared/data from here)")
    tn.add_argument("--parts", nargs="+", choices=("throughput", "real", "sim"), default=None, help="default: all")
    tn.add_argument("--trials", type=int, default=30, help="trials per real-log study (default 30)")
    tn.add_argument("--sim-trials", type=int, default=30, help="trials of the simulated-suite study (default 30)")
    tn.add_argument("--throughput-trials", type=int, default=30, help="trials per throughput run (default 30)")
    tn.add_argument("--repeats", type=int, default=2, help="throughput runs per back-end and worker count")
    tn.add_argument("--no-ray", action="store_true", help="local workers only")
    tn.add_argument("--force", action="store_true", help="overwrite an earlier report in --out")
    tn.set_defaults(func=_tune)

    for name, quick in (("quick", True), ("paper", False)):
        q = bsub.add_parser(name, help=("small" if quick else "full") + " reproduction of the paper's experiments")
        q.add_argument("--out", type=Path, required=True, help="output directory (results.json, report.md, figures)")
        q.add_argument("--seed", type=int, default=1)
        q.set_defaults(func=_paper, quick=quick)


def _localize(args: argparse.Namespace) -> int:
    from vecloc.bench.localize import main

    return main(args)


def _global(args: argparse.Namespace) -> int:
    from vecloc.bench.globalloc import main

    return main(args)


def _extract(args: argparse.Namespace) -> int:
    import time

    import numpy as np

    from vecloc.extraction import extract_vectors, split_and_merge
    from vecloc.logs import read_scans
    from vecloc.params import SegmentationParams
    from vecloc.scan import scan_points_xy

    p = SegmentationParams()
    for path in args.logs:
        scans, _ = read_scans(path)
        counts, t_seq, t_sm = [], [], []
        for s in scans:
            pts = scan_points_xy(s, p.min_range_m, p.max_range_m)
            t0 = time.perf_counter()
            v = extract_vectors(pts, p)
            t1 = time.perf_counter()
            split_and_merge(pts, p)
            t2 = time.perf_counter()
            counts.append(len(v))
            t_seq.append(t1 - t0)
            t_sm.append(t2 - t1)
        c = np.array(counts)
        print(
            f"{path.name}: {len(scans)} scans x {scans[0].n_beams} beams; vectors per scan mean {c.mean():.1f} "
            f"median {np.median(c):.0f} max {c.max()}; extraction per scan median {np.median(t_seq) * 1e6:.1f} us "
            f"(split-and-merge {np.median(t_sm) * 1e6:.1f} us)"
        )
    return 0


def _real(args: argparse.Namespace) -> int:
    from vecloc.bench.real import main

    return main(args)


def _robustness(args: argparse.Namespace) -> int:
    from vecloc.bench.robustness import main

    return main(args)


def _paper(args: argparse.Namespace) -> int:
    from vecloc.bench.paper import main

    return main(args)


def _fuzz(args: argparse.Namespace) -> int:
    from vecloc.bench.fuzz import main

    return main(args)


def _mapclean(args: argparse.Namespace) -> int:
    from vecloc.bench.mapclean import main

    return main(args)


def _mapbuild(args: argparse.Namespace) -> int:
    from vecloc.bench.mapbuild import main

    return main(args)


def _tune(args: argparse.Namespace) -> int:
    from vecloc.bench.tune import main

    return main(args)
