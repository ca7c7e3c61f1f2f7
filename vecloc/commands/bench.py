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

    for name, quick in (("quick", True), ("paper", False)):
        q = bsub.add_parser(name, help=("small" if quick else "full") + " reproduction of the paper's experiments")
        q.add_argument("--out", type=Path, required=True, help="output directory (results.json, report.md, figures)")
        q.add_argument("--seed", type=int, default=1)
        q.set_defaults(func=_paper, quick=quick)


def _localize(args: argparse.Namespace) -> int:
    from vecloc.bench.localize import main

    return main(args)


def _paper(args: argparse.Namespace) -> int:
    from vecloc.bench.paper import main

    return main(args)
