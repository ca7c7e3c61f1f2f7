"""Automatic threshold tuning: an Optuna study over the localizer's parameter specs, scored on real
logs (relations, keyframes) or simulated worlds, run by local worker processes or on a Ray cluster.

- :mod:`vecloc.tuning.space`: the parameter specs as a (conditional) search space;
- :mod:`vecloc.tuning.cases`: the logs and worlds a set is scored on, and set files;
- :mod:`vecloc.tuning.objectives`: one run's figures and the objectives;
- :mod:`vecloc.tuning.workers`: where trials run (this process, worker processes, Ray actors);
- :mod:`vecloc.tuning.study`: the study in its database, the driver loop, resuming, importance;
- :mod:`vecloc.tuning.run`: :func:`tune`, one call for a whole job; :mod:`vecloc.tuning.report`.

See docs/tuning.md.
"""

from vecloc.tuning.cases import Case, CaseSpec, load_case, load_cases, read_set_file, world_spec
from vecloc.tuning.objectives import OBJECTIVES, Objective, check_objectives, objective_values, run_case
from vecloc.tuning.report import params_toml, report_md, write_params_toml
from vecloc.tuning.run import TuneConfig, default_objectives, evaluate_sets, study_summary, tune
from vecloc.tuning.space import DEFAULT_SPACE, DEFAULT_WINDOW, Dimension, SearchSpace, apply_values, build_space
from vecloc.tuning.study import (
    best_trial,
    done_count,
    open_study,
    param_importances,
    pareto_front,
    reclaim_dead_trials,
    run_study,
)
from vecloc.tuning.workers import TuneError, evaluate, make_workers

__all__ = [
    "DEFAULT_SPACE",
    "DEFAULT_WINDOW",
    "OBJECTIVES",
    "Case",
    "CaseSpec",
    "Dimension",
    "Objective",
    "SearchSpace",
    "TuneConfig",
    "TuneError",
    "apply_values",
    "best_trial",
    "build_space",
    "check_objectives",
    "default_objectives",
    "done_count",
    "evaluate",
    "evaluate_sets",
    "load_case",
    "load_cases",
    "make_workers",
    "objective_values",
    "open_study",
    "param_importances",
    "params_toml",
    "pareto_front",
    "read_set_file",
    "reclaim_dead_trials",
    "report_md",
    "run_case",
    "run_study",
    "study_summary",
    "tune",
    "world_spec",
    "write_params_toml",
]
