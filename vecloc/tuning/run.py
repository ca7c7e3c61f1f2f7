"""One call for a whole tuning job: load the logs, run the study, score the chosen set on the
held-out logs, gather the report. The command line, the bench and the dashboard all use it."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from vecloc.errors import ParameterError
from vecloc.params import LocalizerParams
from vecloc.tuning.cases import Case, CaseSpec, load_cases
from vecloc.tuning.objectives import check_objectives
from vecloc.tuning.space import DEFAULT_WINDOW, SearchSpace, build_space
from vecloc.tuning.study import (
    BUDGET_FACTOR,
    GRACE_S,
    GUARDS,
    HEARTBEAT_S,
    INSIDE_SLACK,
    best_trial,
    defaults_trial,
    done_count,
    open_study,
    param_importances,
    pareto_front,
    passes_guards,
    run_study,
)
from vecloc.tuning.workers import make_workers

__all__ = ["TuneConfig", "default_objectives", "evaluate_sets", "study_summary", "tune"]


@dataclass(frozen=True)
class TuneConfig:
    """Everything a tuning job needs; see ``vecloc tune --help`` for the meaning of each."""

    cases: tuple[CaseSpec, ...]
    storage: str
    n_trials: int = 100
    objectives: tuple[str, ...] = ()  # empty: relation error when every log has relations, else keyframe
    study_name: str = "vecloc-tune"
    sampler: str = "auto"
    seed: int | None = 0
    workers: int | None = None  # local processes (0: this process; None: one per core), or Ray actors
    ray: str | None = None  # Ray address, "auto" or "local"
    space: tuple[str, ...] | None = None
    window: float | None = DEFAULT_WINDOW
    bounds: dict[str, tuple[float, float]] = field(default_factory=dict)
    base: LocalizerParams = field(default_factory=LocalizerParams)
    holdout: tuple[CaseSpec, ...] = ()
    budget_s: float | None = None  # fixed localizer time budget per log [s]; None: BUDGET_FACTOR x the defaults'
    budget_factor: float | None = BUDGET_FACTOR
    importance: str = "ped-anova"
    guards: tuple[str, ...] = GUARDS  # the chosen set is no worse than the defaults on these (empty: none)
    inside_slack: float = INSIDE_SLACK
    heartbeat_s: int = HEARTBEAT_S
    grace_s: int = GRACE_S


def default_objectives(cases: Sequence) -> tuple[str, ...]:
    """``relation`` when every log has relations, else ``keyframe``."""
    return ("relation",) if all(getattr(c, "relations", None) is not None for c in cases) else ("keyframe",)


def evaluate_sets(
    cases: Sequence[Case], base: LocalizerParams, sets: dict[str, dict], *, workers: int | None, ray: str | None = None
) -> dict[str, dict]:
    """Figures of each named parameter set (``{label: {stage.name: value}}``) on every case, evaluated
    in parallel: ``{case: {label: figures}}``."""
    n = len(sets) if workers is None else max(0, min(workers, len(sets)))
    back = make_workers(cases, base, workers=n, ray_address=ray)
    out: dict[str, dict] = {c.name: {} for c in cases}
    try:
        for label, values in sets.items():
            back.submit(label, values)
        left = len(sets)
        while left:
            for label, res in back.wait(timeout_s=5.0):
                left -= 1
                for name, fig in res.get("cases", {}).items():
                    out[name][label] = fig
    finally:
        back.close()
    return out


def study_summary(
    study,
    space: SearchSpace,
    objectives,
    *,
    importance: str = "ped-anova",
    guards: Sequence[str] = GUARDS,
    inside_slack: float = INSIDE_SLACK,
) -> dict:
    """The study's state: counts, the chosen trial, the defaults' trial, the Pareto front (of the
    trials that pass the guards), importance."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    finished, running, waiting = done_count(study)
    best = best_trial(study, objectives, guards=guards, inside_slack=inside_slack)
    d = defaults_trial(study)
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    passing = [t for t in complete if passes_guards(t, d if guards else None, guards, inside_slack=inside_slack)]
    out: dict[str, Any] = {
        "counts": {
            "finished": finished,
            "complete": sum(t.state == TrialState.COMPLETE for t in trials),
            "failed": sum(t.state == TrialState.FAIL for t in trials),
            "retried": sum("failed_trial" in t.system_attrs for t in trials),
            "running": running,
            "waiting": waiting,
            "passing_guards": len(passing),
        },
        "guards": {"names": list(guards), "inside_slack": inside_slack},
        "best": None,
        "defaults": None,
        "pareto": [],
    }
    if best is not None:
        out["best"] = {
            "number": best.number,
            "values": list(best.values),
            "params": dict(best.params),
            "is_defaults": bool(best.user_attrs.get("defaults")),
            "cases": best.user_attrs.get("cases", {}),
        }
    if d is not None:
        out["defaults"] = {"number": d.number, "values": list(d.values), "cases": d.user_attrs.get("cases", {})}
    if len(objectives) > 1:
        out["pareto"] = [
            {"number": t.number, "values": list(t.values), "params": dict(t.params)}
            for t in sorted(
                pareto_front(passing, [1.0 if o.direction == "minimize" else -1.0 for o in objectives]),
                key=lambda t: t.number,
            )
        ]
    out["importance"] = param_importances(study, objectives, evaluator=importance)
    return out


def tune(
    config: TuneConfig,
    *,
    cases: Sequence[Case] | None = None,
    on_trial: Callable[[Any, Any], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    log: Callable[[str], None] = lambda msg: None,
) -> dict:
    """Run the job of ``config`` (resuming its study when it exists) and return the result:
    ``study``, ``objectives``, ``space``, ``run`` (this run's figures), ``best``, ``pareto``,
    ``importance``, figures of the defaults and the chosen set per log (``figures_cases``, and
    ``figures_holdout`` on the held-out logs), and ``best_params`` (the chosen LocalizerParams)."""
    judged = list(cases) if cases is not None else list(config.cases)  # loaded cases carry their truth
    objectives = check_objectives(config.objectives or default_objectives(judged), judged)
    if config.holdout:
        check_objectives([o.name for o in objectives], config.holdout)
    space = build_space(config.space, window=config.window, base=config.base, bounds=config.bounds)
    study = open_study(
        config.storage,
        config.study_name,
        objectives,
        space,
        sampler=config.sampler,
        seed=config.seed,
        n_trials=config.n_trials,
        heartbeat_s=config.heartbeat_s,
        grace_s=config.grace_s,
    )
    done, _, _ = done_count(study)
    run_stats = None
    if cases is not None and not config.cases and not cases:
        raise ParameterError("nothing to tune on: no case given")
    if done < config.n_trials:
        if cases is None:
            log(f"loading {len(config.cases)} log(s)")
            cases = load_cases(config.cases)
        weights = {c.name: c.weight for c in cases}
        workers = make_workers(
            cases, config.base, workers=config.workers, ray_address=config.ray, budget_s=config.budget_s
        )
        log(
            f"study {config.study_name}: {done} of {config.n_trials} trials done; "
            f"{workers.capacity} {'Ray actor' if config.ray else 'worker'}(s)"
        )
        run_stats = run_study(
            study,
            space,
            workers,
            objectives,
            config.n_trials,
            weights=weights,
            heartbeat_s=config.heartbeat_s,
            grace_s=config.grace_s,
            on_trial=on_trial,
            should_stop=should_stop,
            budget_factor=None if config.budget_s is not None else config.budget_factor,
            guards=config.guards,
            inside_slack=config.inside_slack,
        )
    summary = study_summary(
        study, space, objectives, importance=config.importance, guards=config.guards, inside_slack=config.inside_slack
    )
    best = summary["best"]
    res: dict[str, Any] = {
        "study": {
            "name": config.study_name,
            "storage": config.storage,
            "sampler": config.sampler,
            "n_trials": config.n_trials,
            **summary["counts"],
        },
        "objectives": [{"name": o.name, "direction": o.direction, "unit": o.unit, "doc": o.doc} for o in objectives],
        "space": space.describe(),
        "cases": [c.describe() for c in config.cases]
        or [c.spec.describe() if c.spec is not None else {"name": c.name} for c in cases or ()],
        "holdout_cases": [c.describe() for c in config.holdout],
        "run": run_stats.summary() if run_stats is not None else None,
        "best": best,
        "pareto": summary["pareto"],
        "importance": summary["importance"],
        "importance_evaluator": config.importance,
        "guards": summary["guards"],
        "best_params": None,
    }
    if best is None:
        return res
    res["best_params"] = space.params(best["params"])
    figs: dict[str, dict] = {}
    for label, part in (("defaults", summary["defaults"]), ("chosen", best)):
        for name, fig in ((part or {}).get("cases") or {}).items():
            figs.setdefault(name, {})[label] = fig
    res["figures_cases"] = figs
    if config.holdout:
        log(f"scoring the defaults and the chosen set on {len(config.holdout)} held-out log(s)")
        held = load_cases(config.holdout)
        res["figures_holdout"] = evaluate_sets(
            held,
            config.base,
            {"defaults": space.defaults(), "chosen": best["params"]},
            workers=config.workers if config.workers is not None else 2,
            ray=config.ray,
        )
    res["generalizes"] = _generalizes(res, objectives)
    return res


def _generalizes(res: dict, objectives) -> dict:
    """Per held-out log and objective: whether the chosen set is no worse than the defaults."""
    out: dict[str, dict] = {}
    for name, by in (res.get("figures_holdout") or {}).items():
        if "defaults" not in by or "chosen" not in by:
            continue
        row = {}
        for o in objectives:
            a, b = by["defaults"].get(o.name), by["chosen"].get(o.name)
            if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)):
                continue
            row[o.name] = bool(b <= a) if o.direction == "minimize" else bool(b >= a)
        out[name] = row
    return out
