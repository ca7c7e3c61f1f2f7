"""``vecloc tune``: search the localizer's parameters for the set that scores best on logs with truth.

The study lives in a database (SQLite beside ``--out`` by default), so the same command resumes it
after Ctrl-C or a crash; ``--ray`` runs the trials on a Ray cluster. See docs/tuning.md.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from pathlib import Path

from vecloc.atomic import AtomicFile, check_outputs
from vecloc.commands.localize import parse_init
from vecloc.errors import ParameterError
from vecloc.evaluation import json_clean


def _window(text: str) -> float | None:
    if text.strip().lower() == "full":
        return None
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not v > 1.0:
        raise argparse.ArgumentTypeError(f"must be a factor > 1 or 'full', got {text!r}")
    return v


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return v


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return v


def register(sub: argparse._SubParsersAction) -> None:
    from vecloc.tuning.objectives import OBJECTIVES
    from vecloc.tuning.study import GUARDS, INSIDE_SLACK, SAMPLERS

    p = sub.add_parser(
        "tune",
        help="search the parameters for the set that is accurate, never lost and fast on logs with truth",
        description="Tune the localizer's thresholds with Optuna over the parameter specs (vecloc params show). "
        "The study is kept in a database and resumes when the same command is run again.",
    )
    g = p.add_argument_group("logs")
    g.add_argument("--map", type=Path, default=None, help="vector map of --log (.json or .dxf)")
    g.add_argument("--log", type=Path, default=None, help="a log to tune on (CARMEN, ROS bag, LMS200 capture)")
    g.add_argument("--relations", type=Path, default=None, help="relation file of --log (t1 t2 x y z r p y)")
    g.add_argument("--truth", type=Path, default=None, help="map-frame truth of --log (CSV t,x,y,theta or TUM)")
    g.add_argument(
        "--init",
        type=parse_init,
        default=None,
        metavar="X,Y,THETA|global",
        help="start pose of --log (default: its first odometry pose)",
    )
    g.add_argument("--max-scans", type=_positive, default=None, help="only the first N scans of --log")
    g.add_argument("--set", type=Path, default=None, help="a set file (TOML) of logs and worlds to tune on at once")
    g.add_argument(
        "--holdout", type=Path, default=None, help="a set file of logs to score the chosen set on (not tuned on)"
    )
    s = p.add_argument_group("search")
    s.add_argument("--trials", type=_positive, required=True, help="finished trials the study should have")
    s.add_argument(
        "--objective",
        nargs="+",
        choices=list(OBJECTIVES),
        default=None,
        help="what to optimise; several: a Pareto front (default: relation when every log has relations, "
        "else keyframe)",
    )
    s.add_argument(
        "--guards",
        nargs="*",
        choices=list(GUARDS),
        default=list(GUARDS),
        help="the chosen set is no worse than the defaults on these, on every log tuned on: lost samples, "
        f"share inside 3 sigma (down to {INSIDE_SLACK:g} less); the samplers steer by them (default: both; "
        "--guards alone: none)",
    )
    s.add_argument(
        "--sampler", choices=SAMPLERS, default="auto", help="auto: TPE for one objective, NSGA-II for several"
    )
    s.add_argument("--seed", type=int, default=0, help="the sampler's seed (default 0)")
    s.add_argument(
        "--space", nargs="+", default=None, metavar="PATTERN", help="parameters to search (stage.name or globs)"
    )
    s.add_argument(
        "--window",
        type=_window,
        default=3.0,
        help="search default/F .. default*F inside each valid range (default 3), or 'full': the valid range",
    )
    s.add_argument("--params", type=Path, default=None, help="base parameter file: defaults of the search")
    s.add_argument(
        "--trial-budget",
        type=float,
        default=None,
        metavar="S",
        help="a run over S s of localizer time on a log fails (default: 5 times the defaults' time there)",
    )
    r = p.add_argument_group("running")
    r.add_argument("--workers", type=_count, default=None, help="worker processes (default: one per core; 0: here)")
    r.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS|auto|local",
        help="run the trials as Ray actors on this cluster (auto: the one on this machine; local: start one)",
    )
    r.add_argument(
        "--study", default=None, metavar="URL", help="SQLAlchemy URL of the study (default sqlite:///OUT.study.db)"
    )
    r.add_argument("--study-name", default="vecloc-tune", help="name of the study in the database")
    r.add_argument("--importance", choices=("ped-anova", "fanova"), default="ped-anova")
    o = p.add_argument_group("outputs")
    o.add_argument("--out", type=Path, required=True, help="the chosen parameter set (TOML; vecloc localize --params)")
    o.add_argument("--report", type=Path, default=None, help="report (markdown; .json beside it; default OUT.md)")
    o.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.set_defaults(func=run)


def _specs(args: argparse.Namespace):
    from vecloc.tuning.cases import CaseSpec, read_set_file

    specs = []
    if args.log is not None:
        if args.map is None:
            raise ParameterError("--log needs --map")
        specs.append(
            CaseSpec(
                name=args.log.name,
                log=args.log,
                map=args.map,
                relations=args.relations,
                truth=args.truth,
                init=args.init,
                max_scans=args.max_scans,
            )
        )
    elif args.map is not None or args.relations is not None or args.truth is not None:
        raise ParameterError("--map, --relations and --truth belong to --log")
    if args.set is not None:
        specs += read_set_file(args.set)
    if not specs:
        raise ParameterError("give a log to tune on (--map M --log L) or a set file (--set FILE.toml)")
    names = [s.name for s in specs]
    if len(set(names)) != len(names):
        raise ParameterError("two logs have the same name; name them in the set file")
    return specs


def _status(t0: float, start_done: int, n_trials: int, state: dict) -> str:
    k = state["k"]
    elapsed = time.monotonic() - t0
    left = n_trials - start_done - k
    eta = elapsed / k * left if k else math.nan
    best = state.get("best")
    text = f"trials {start_done + k}/{n_trials}"
    if best is not None:
        text += f"  best {best}"
    if math.isfinite(eta):
        text += f"  ETA {int(eta // 60)}:{int(eta % 60):02d}"
    return text


def run(args: argparse.Namespace) -> int:
    from vecloc.params import LocalizerParams, load_params
    from vecloc.progress import progress
    from vecloc.tuning.cases import read_set_file
    from vecloc.tuning.report import report_md, write_params_toml
    from vecloc.tuning.run import TuneConfig, tune
    from vecloc.tuning.study import best_trial

    specs = _specs(args)
    holdout = tuple(read_set_file(args.holdout)) if args.holdout else ()
    out = Path(args.out)
    report = Path(args.report) if args.report else out.with_suffix(".md")
    report_json = report.with_suffix(".json")
    inputs = [args.map, args.log, args.relations, args.truth, args.set, args.holdout, args.params]
    check_outputs([out, report, report_json], inputs, overwrite=args.force)
    storage = args.study or f"sqlite:///{out.with_suffix('.study.db')}"
    base = load_params(args.params) if args.params else LocalizerParams()
    if args.trial_budget is not None and not args.trial_budget > 0:
        raise ParameterError("--trial-budget must be > 0 seconds")
    config = TuneConfig(
        cases=tuple(specs),
        storage=storage,
        n_trials=args.trials,
        objectives=tuple(args.objective or ()),
        study_name=args.study_name,
        sampler=args.sampler,
        seed=args.seed,
        workers=args.workers,
        ray=args.ray,
        space=tuple(args.space) if args.space else None,
        window=args.window,
        base=base,
        holdout=holdout,
        budget_s=args.trial_budget,
        importance=args.importance,
        guards=tuple(args.guards),
    )

    def log(msg: str) -> None:
        print(f"tune: {msg}", file=sys.stderr, flush=True)

    state: dict = {"k": 0, "bar": None}
    t0 = time.monotonic()

    def on_trial(frozen, stats) -> None:
        if state["bar"] is None:
            return
        state["k"] += 1
        study = state["study"]
        b = best_trial(study, state["objectives"], guards=config.guards)
        if b is not None:
            state["best"] = ", ".join(f"{v:.4g}" for v in b.values) + f" (#{b.number})"
        next(state["bar"], None)

    # the progress bar: its total is what is left of the study when the run starts
    from vecloc.tuning.objectives import check_objectives
    from vecloc.tuning.run import default_objectives
    from vecloc.tuning.space import build_space
    from vecloc.tuning.study import done_count, open_study

    objectives = check_objectives(config.objectives or default_objectives(specs), specs)
    space = build_space(config.space, window=config.window, base=base)
    study = open_study(
        storage, config.study_name, objectives, space, sampler=config.sampler, seed=config.seed, n_trials=args.trials
    )
    done, _, _ = done_count(study)
    left = max(0, args.trials - done)
    state.update(study=study, objectives=objectives)
    if left:
        state["bar"] = progress(
            itertools.repeat(None, left),
            total=left,
            label="tune",
            status=lambda: _status(t0, done, args.trials, state),
        )
        next(state["bar"], None)  # primed: each trial told draws the next count
    try:
        res = tune(config, on_trial=on_trial, log=log)
    except KeyboardInterrupt:
        print(file=sys.stderr)
        log(f"stopped; the study is kept in {storage}: the same command continues it")
        raise
    if res["best"] is None:
        raise ParameterError("no trial completed; nothing to write")
    header = (
        f"vecloc tune: study {config.study_name} ({storage}), trial {res['best']['number']}\n"
        + ", ".join(f"{o['name']} {v:.6g} {o['unit']}" for o, v in zip(res["objectives"], res["best"]["values"]))
        + "\nvecloc localize --params reads this file"
    )
    write_params_toml(res["best_params"], out, tuned=res["best"]["params"], header=header, overwrite=args.force)
    res_json = {k: v for k, v in res.items() if k != "best_params"}
    with AtomicFile(report_json, overwrite=args.force) as fh:
        fh.fh.write(json.dumps(json_clean(res_json), indent=2, default=str) + "\n")
    with AtomicFile(report, overwrite=args.force) as fh:
        fh.fh.write(report_md(res))
    st = res["study"]
    best = res["best"]
    print(
        f"study {st['name']}: {st['finished']}/{st['n_trials']} trials; chosen trial {best['number']}: "
        + ", ".join(f"{o['name']} {v:.4g} {o['unit']}" for o, v in zip(res["objectives"], best["values"]))
    )
    for name, by in (res.get("figures_holdout") or {}).items():
        d, c = by.get("defaults", {}), by.get("chosen", {})
        print(
            f"held out {name}: "
            + ", ".join(
                f"{o['name']} {d.get(o['name'], math.nan):.4g} -> {c.get(o['name'], math.nan):.4g}"
                for o in res["objectives"]
            )
        )
    print(f"wrote {out}, {report} and {report_json}")
    return 0
