"""``vecloc eval``: score a trajectory (vecloc's CSV, TUM) or a log's raw odometry against relations
(Kuemmerle et al. 2009) and/or a map-frame truth; a table or JSON on stdout, figures with ``--plot``.

Only parsing and printing here: reading is :mod:`vecloc.io.trajectory`, the metrics are
:mod:`vecloc.evaluation`, the figures :mod:`vecloc.evaluation_plot`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from vecloc.errors import OutputError
from vecloc.evaluation import ALIGNMENTS, DEFAULT_LOST_M, DEFAULT_MAX_DT_S, Evaluation, evaluate, json_clean
from vecloc.io.trajectory import Trajectory, read_odometry, read_relations, read_trajectory

__all__ = ["format_table", "register", "run"]


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="score a trajectory or a log's raw odometry (relation error, error against a truth)",
        description=(
            "Relation error of Kuemmerle et al. 2009 (--relations) and absolute error against a map-frame "
            "truth (--truth): mean, median, p95, max, lost count, share inside the reported 3 sigma."
        ),
    )
    p.add_argument(
        "--est",
        type=Path,
        default=None,
        metavar="RUN",
        help="trajectory: vecloc localize CSV, any t,x,y,theta CSV, TUM",
    )
    p.add_argument("--odometry", type=Path, default=None, metavar="LOG", help="score this log's raw odometry too")
    p.add_argument(
        "--scan-topic", default=None, metavar="TOPIC", help="ROS bags given to --odometry: the LaserScan topic"
    )
    p.add_argument(
        "--odom-topic", default=None, metavar="TOPIC", help="ROS bags given to --odometry: the Odometry topic"
    )
    p.add_argument(
        "--relations",
        type=Path,
        default=None,
        metavar="FILE",
        help="relation file: t1 t2 x y z roll pitch yaw per line",
    )
    p.add_argument("--truth", type=Path, default=None, metavar="FILE", help="map-frame truth: t,x,y,theta CSV or TUM")
    p.add_argument(
        "--align",
        choices=("auto", *ALIGNMENTS),
        default="auto",
        help="frame alignment before the error against --truth: none, first (first pose onto the truth's), "
        "se2 (least squares); auto: none for --est, first for --odometry",
    )
    p.add_argument(
        "--max-dt",
        type=_positive,
        default=DEFAULT_MAX_DT_S,
        metavar="S",
        help=f"pair times within this many seconds (default {DEFAULT_MAX_DT_S})",
    )
    p.add_argument(
        "--lost-m",
        type=_positive,
        default=DEFAULT_LOST_M,
        help=f"lost beyond this error [m] (default {DEFAULT_LOST_M})",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--plot", type=Path, default=None, metavar="DIR", help="write figures (PNG) into this folder")
    p.add_argument("--force", action="store_true", help="overwrite existing figures")
    p.set_defaults(func=run, eval_parser=p)


def _f(v, digits: int = 4) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"


def format_table(columns: list[tuple[str, dict]]) -> str:
    """A readable table: one column per scored trajectory, one row per figure (``summary()`` dicts)."""
    rows: list[tuple[str, list[str]]] = [("poses", [str(s["poses"]) for _, s in columns])]

    def add(label: str, fn) -> None:
        rows.append((label, [fn(s) for _, s in columns]))

    if any("relations" in s for _, s in columns):

        def rel(fn):
            return lambda s: fn(s["relations"]) if "relations" in s else "-"

        add("relations used / skipped", rel(lambda r: f"{r['used']} / {r['skipped']}"))
        for key, label, d in (
            ("trans_error_m", "relation trans. error [m]", 4),
            ("trans_error_sq_m2", "relation trans. error^2 [m^2]", 4),
            ("rot_error_deg", "relation rot. error [deg]", 3),
            ("rot_error_sq_deg2", "relation rot. error^2 [deg^2]", 3),
        ):
            add(f"{label} mean (std)", rel(lambda r, k=key, d=d: f"{_f(r[k]['mean'], d)} ({_f(r[k]['std'], d)})"))
        add(
            "relation trans. [m] / rot. [deg] median",
            rel(lambda r: f"{_f(r['trans_error_m']['median'])} / {_f(r['rot_error_deg']['median'], 3)}"),
        )
    if any("absolute" in s for _, s in columns):

        def ab(fn):
            return lambda s: fn(s["absolute"]) if "absolute" in s else "-"

        add("truth samples matched / unmatched", ab(lambda a: f"{a['matched']} / {a['unmatched']}"))
        add("alignment", ab(lambda a: a["align"]))
        add(
            "position error mean / median [m]",
            ab(lambda a: f"{_f(a['position_error_m']['mean'])} / {_f(a['position_error_m']['median'])}"),
        )
        add(
            "position error p95 / max [m]",
            ab(lambda a: f"{_f(a['position_error_m']['p95'])} / {_f(a['position_error_m']['max'])}"),
        )
        add(
            "heading error mean / median [deg]",
            ab(lambda a: f"{_f(a['heading_error_deg']['mean'], 3)} / {_f(a['heading_error_deg']['median'], 3)}"),
        )
        add(
            "heading error p95 / max [deg]",
            ab(lambda a: f"{_f(a['heading_error_deg']['p95'], 3)} / {_f(a['heading_error_deg']['max'], 3)}"),
        )

        def lost(a):
            first = a["first_lost_t_s"]
            share = f" ({a['lost_share'] * 100:.1f} %)" if a["matched"] else ""
            return f"{a['lost']}{share}" + (f", first at t={first:.3f}" if first is not None else "")

        add(f"lost (> {columns[0][1].get('absolute', {}).get('lost_m', DEFAULT_LOST_M):g} m)", ab(lost))

        def inside(a):
            i = a.get("inside_3sigma")
            if i is None:
                return "n/a"
            return " / ".join(f"{i[k] * 100:.1f}" if i[k] is not None else "n/a" for k in ("x", "y", "theta", "all"))

        add("inside 3 sigma x / y / theta / all [%]", ab(inside))
        add(
            "status of matched samples",
            ab(lambda a: ", ".join(f"{k} {v}" for k, v in a.get("status", {}).items()) or "n/a"),
        )
    header = ["", *(name for name, _ in columns)]
    table = [header, *([label, *vals] for label, vals in rows)]
    widths = [max(len(r[i]) for r in table) for i in range(len(header))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in table)


def _figures(scored: list[tuple[str, Trajectory, Evaluation]]) -> dict:
    from vecloc.evaluation_plot import (
        error_over_time_figure,
        relation_error_over_time_figure,
        relation_histogram_figure,
    )

    figs = {}
    with_truth = [(n, ev.absolute) for n, _, ev in scored if ev.absolute is not None]
    if with_truth:
        track = next(((tr.t_s, tr.status) for _, tr, _ in scored if tr.status is not None), None)
        figs["error_over_time"] = error_over_time_figure(
            with_truth, title="error against the truth", status_track=track
        )
    with_rel = [(n, tr, ev.relations) for n, tr, ev in scored if ev.relations is not None]
    if with_rel:
        figs["relation_error_over_time"] = relation_error_over_time_figure(
            [(n, r, tr.status) for n, tr, r in with_rel], title="relation errors (Kuemmerle et al. 2009)"
        )
        figs["relation_error_histogram"] = relation_histogram_figure(
            [(n, r) for n, _, r in with_rel], title="relation errors (Kuemmerle et al. 2009)"
        )
    return figs


def run(args: argparse.Namespace) -> int:
    parser = args.eval_parser
    if args.est is None and args.odometry is None:
        parser.error("give a trajectory to score: --est RUN.csv|RUN.tum and/or --odometry LOG")
    if args.relations is None and args.truth is None:
        parser.error("give something to score against: --relations FILE and/or --truth FILE")
    if args.plot is not None:
        inputs = {Path(p).resolve() for p in (args.est, args.odometry, args.relations, args.truth) if p}
        if args.plot.resolve() in inputs:
            raise OutputError(f"--plot {args.plot} is one of the inputs; give a folder")
        if args.plot.exists() and not args.plot.is_dir():
            raise OutputError(f"--plot {args.plot} is a file; give a folder")
    relations = read_relations(args.relations) if args.relations else None
    truth = read_trajectory(args.truth) if args.truth else None
    trajectories: list[tuple[str, Trajectory, str]] = []
    if args.est is not None:
        trajectories.append((args.est.name, read_trajectory(args.est), "estimate"))
    if args.odometry is not None:
        opts = {k: v for k, v in (("scan_topic", args.scan_topic), ("odom_topic", args.odom_topic)) if v}
        trajectories.append((f"{args.odometry.name} (raw odometry)", read_odometry(args.odometry, **opts), "odometry"))
    scored = []
    for name, tr, kind in trajectories:
        ev = evaluate(
            tr.t_s,
            tr.poses,
            est_cov=tr.cov,
            status=tr.status,
            relations=(relations.t1_s, relations.t2_s, relations.delta) if relations else None,
            truth=(truth.t_s, truth.poses) if truth else None,
            align=({"estimate": "none", "odometry": "first"}[kind] if args.align == "auto" else args.align),
            max_dt_s=args.max_dt,
            lost_m=args.lost_m,
        )
        scored.append((name, tr, ev))
    written = []
    if args.plot is not None:
        from vecloc.evaluation_plot import save_figures

        written = save_figures(_figures(scored), args.plot, force=args.force)
    columns = [(name, ev.summary()) for name, _, ev in scored]
    if args.json:
        out = {
            "relations_file": str(args.relations) if args.relations else None,
            "truth_file": str(args.truth) if args.truth else None,
            "trajectories": [
                {"name": name, "source": tr.source, "kind": kind} | s
                for (name, tr, kind), (_, s) in zip(trajectories, columns)
            ],
            "figures": [str(p) for p in written],
        }
        print(json.dumps(json_clean(out), indent=2))
    else:
        print(format_table(columns))
        if written:
            print(f"vecloc: wrote {len(written)} figure(s) in {args.plot}", file=sys.stderr)
    return 0
