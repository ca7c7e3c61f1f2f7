"""The study: an Optuna study in a database, driven by ask and tell, its trials evaluated by workers.

One driver process asks the sampler for parameter sets, hands them to the workers
(:mod:`vecloc.tuning.workers`), and tells the figures back; only the driver touches the database, so
a SQLite file serves any number of workers, local or on a Ray cluster, and the study is the same
whichever ran it (``optuna-dashboard sqlite:///FILE`` shows it).

Resuming, without a trial lost or repeated:

- the number of trials asked for counts the finished trials *in the database*: rerunning the same
  command after Ctrl-C, ``kill -9`` or a crash continues where the study stopped;
- every trial in progress carries its driver (host, pid, process start time) and a heartbeat
  (Optuna's RDB heartbeat, recorded by the driver while a worker evaluates it). On Ctrl-C the driver
  fails its trials in progress and queues each again, with the same parameters
  (:class:`optuna.storages.RetryHeartbeatStaleTrialCallback`); after ``kill -9`` the next driver on
  the same host sees the dead owner and does the same at once, and a trial whose driver ran on
  another host is taken back once its heartbeat is stale (``grace_period``);
- a finished trial is never evaluated again; a failed one is retried once, under a new number, and
  the retry names the trial it replaces (system attribute ``failed_trial``).
"""

from __future__ import annotations

import contextlib
import datetime
import logging
import math
import os
import socket
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vecloc.errors import ParameterError
from vecloc.tuning.objectives import OBJECTIVES, Objective, objective_values
from vecloc.tuning.space import SearchSpace
from vecloc.tuning.workers import TuneError

__all__ = [
    "GUARDS",
    "INSIDE_SLACK",
    "SAMPLERS",
    "RunStats",
    "StudyInfo",
    "best_trial",
    "defaults_trial",
    "done_count",
    "guard_violations",
    "make_sampler",
    "open_study",
    "param_importances",
    "pareto_front",
    "passes_guards",
    "reclaim_dead_trials",
    "run_study",
]

log = logging.getLogger("vecloc")

SAMPLERS = ("auto", "tpe", "cmaes", "nsga2", "random")
#: the figures on which a chosen set must be no worse than the defaults, on every log tuned on
#: (see :func:`guard_violations`): a set that is more accurate where it tracks but loses the robot
#: more often, or covers its error less honestly, is not a better set
GUARDS = ("lost", "inside3sigma")
#: how much lower a trial's share inside the reported 3 sigma may be than the defaults' [1]
INSIDE_SLACK = 0.01
#: seconds between heartbeats of a trial in progress; a trial of another host is taken back after
#: GRACE_S without one
HEARTBEAT_S = 10
GRACE_S = 60
#: a study remembers what it was made for; a later run must match
_ATTRS = ("vecloc_objectives", "vecloc_space", "vecloc_sampler")


@dataclass(frozen=True)
class StudyInfo:
    """What a study was made for: its objectives (names), search space (keys) and sampler."""

    objectives: tuple[str, ...]
    space: tuple[str, ...]
    sampler: str


def make_sampler(name: str, n_objectives: int, *, seed: int | None = None, n_trials: int = 100):
    """An Optuna sampler: ``auto`` is TPE for one objective and NSGA-II for several (see docs/tuning.md)."""
    import optuna

    if name not in SAMPLERS:
        raise ParameterError(f"unknown sampler {name!r}; choose from {', '.join(SAMPLERS)}")
    if name == "auto":
        name = "tpe" if n_objectives == 1 else "nsga2"
    if name == "tpe":
        # multivariate: the thresholds are coupled; group: the conditional parameters are modelled
        # apart where they are present; constant liar: trials in progress repel the next asks
        return optuna.samplers.TPESampler(multivariate=True, group=True, constant_liar=True, seed=seed)
    if name == "cmaes":
        if n_objectives != 1:
            raise ParameterError("CMA-ES optimises one objective; use nsga2 or tpe for several")
        return optuna.samplers.CmaEsSampler(
            seed=seed,
            warn_independent_sampling=False,
            independent_sampler=optuna.samplers.TPESampler(seed=seed),
        )
    if name == "nsga2":
        pop = int(min(50, max(8, n_trials // 5)))
        return optuna.samplers.NSGAIISampler(population_size=pop, seed=seed)
    return optuna.samplers.RandomSampler(seed=seed)


def quiet_optuna() -> None:
    """Optuna's notes on its experimental features (the heartbeat used with ask and tell) are not
    the user's business; its per-trial log lines neither (the progress bar shows them)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used with Study.optimize")
    warnings.filterwarnings("ignore", message="Constraints have been set, but CmaEsSampler")


def _sqlite_fast_commits(storage) -> None:
    """A SQLite study in write-ahead-log mode without a sync per commit: a trial writes some 40
    small transactions (each parameter, each attribute), which cost 10-20 ms each with a sync and
    would eat into short trials. A killed process loses nothing committed (the log is in the file
    system's cache); only a power cut may lose the last trials, which then run again."""
    from sqlalchemy import event

    def on_connect(dbapi_conn, _record) -> None:
        cur = dbapi_conn.cursor()
        cur.execute("PRAGMA journal_mode=WAL")
        cur.execute("PRAGMA synchronous=NORMAL")
        cur.close()

    event.listen(storage.engine, "connect", on_connect)
    storage.engine.dispose()  # connections opened while the tables were made: reopened with the pragmas


def _storage(url: str, *, heartbeat_s: int, grace_s: int):
    import optuna

    sqlite = url.startswith("sqlite")
    try:
        storage = optuna.storages.RDBStorage(
            url,
            engine_kwargs={"connect_args": {"timeout": 30}} if sqlite else None,
            heartbeat_interval=heartbeat_s,
            grace_period=grace_s,
            heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=3),
        )
    except Exception as err:  # SQLAlchemy's errors: a bad URL, a missing driver, a server that does not answer
        raise TuneError(f"cannot open the study database {url}: {str(err).splitlines()[0]}") from err
    if sqlite and ":memory:" not in url:
        _sqlite_fast_commits(storage)
    return storage


def open_study(
    url: str,
    name: str,
    objectives: Sequence[Objective],
    space: SearchSpace,
    *,
    sampler: str = "auto",
    seed: int | None = None,
    n_trials: int = 100,
    heartbeat_s: int = HEARTBEAT_S,
    grace_s: int = GRACE_S,
):
    """Create the study ``name`` in the database at ``url`` (any SQLAlchemy URL), or load it when it
    exists; a study made for other objectives, another space or sampler is refused."""
    import optuna

    quiet_optuna()
    storage = _storage(url, heartbeat_s=heartbeat_s, grace_s=grace_s)
    info = StudyInfo(tuple(o.name for o in objectives), tuple(space.keys), sampler)
    directions: list[Any] = [o.direction for o in objectives]
    smp = make_sampler(sampler, len(objectives), seed=seed, n_trials=n_trials)
    try:
        study = optuna.create_study(
            storage=storage, study_name=name, directions=directions, sampler=smp, load_if_exists=True
        )
    except ValueError as err:  # directions differ from the stored study's
        raise TuneError(f"study {name!r} in {url} does not match: {err}") from err
    n_before = len(study.get_trials(deepcopy=False))
    if n_before and seed is not None:
        # a resumed study must not draw the same random sets again: the seed moves on with the study
        study.sampler = make_sampler(sampler, len(objectives), seed=seed + 7919 * n_before, n_trials=n_trials)
    attrs = study.user_attrs
    stored = StudyInfo(
        tuple(attrs.get("vecloc_objectives", ())), tuple(attrs.get("vecloc_space", ())), attrs.get("vecloc_sampler", "")
    )
    if not stored.objectives:
        study.set_user_attr("vecloc_objectives", list(info.objectives))
        study.set_user_attr("vecloc_space", list(info.space))
        study.set_user_attr("vecloc_sampler", info.sampler)
        study.set_user_attr("vecloc_space_bounds", space.describe())
    elif stored != info:
        what = [
            f"{k} {', '.join(a) if isinstance(a, tuple) else a}"
            for k, a, b in zip(
                ("objectives", "space", "sampler"),
                (stored.objectives, stored.space, stored.sampler),
                (info.objectives, info.space, info.sampler),
            )
            if a != b
        ]
        raise TuneError(
            f"study {name!r} in {url} was made with other settings ({'; '.join(what)}); "
            "give the same options, another --study-name, or another --study database"
        )
    return study


# -- who runs a trial ----------------------------------------------------------------------------------
def _start_time(pid: int) -> str | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]  # field 22: start time in clock ticks since boot


def _me() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{_start_time(os.getpid()) or ''}"


def _alive(owner: str) -> bool | None:
    """Whether the driver named ``host:pid:start`` runs; None when it ran on another host."""
    try:
        host, pid_s, start = owner.rsplit(":", 2)
        pid = int(pid_s)
    except ValueError:
        return None
    if host != socket.gethostname():
        return None
    now = _start_time(pid)
    if now is None:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True
    return not start or now == start


def _fail_and_retry(study, trial_id: int) -> bool:
    import optuna
    from optuna.trial import TrialState

    storage = study._storage
    try:
        if not storage.set_trial_state_values(trial_id, state=TrialState.FAIL):
            return False
    except optuna.exceptions.UpdateFinishedTrialError:
        return False  # another driver finished or failed it first
    optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=3)(study, storage.get_trial(trial_id))
    return True


def reclaim_dead_trials(study, *, grace_s: float = GRACE_S) -> int:
    """Fail, and queue again, the trials in progress whose driver is dead: on this host by its pid,
    elsewhere by a stale heartbeat; a trial with no owner at all once it is older than ``grace_s``.
    Returns how many were taken back."""
    import optuna
    from optuna.trial import TrialState

    n = 0
    now = datetime.datetime.now()
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        owner = t.user_attrs.get("driver")
        dead = False
        if owner is not None:
            dead = _alive(owner) is False
        elif t.datetime_start is not None and (now - t.datetime_start).total_seconds() > grace_s:
            dead = True
        if dead and _fail_and_retry(study, t._trial_id):
            n += 1
    before = len(study.get_trials(deepcopy=False, states=(TrialState.FAIL,)))
    optuna.storages.fail_stale_trials(study)  # other hosts: by the heartbeat
    n += len(study.get_trials(deepcopy=False, states=(TrialState.FAIL,))) - before
    return n


def _rdb_backend(study):
    """The study's RDBStorage (under optuna's cache), or None for another storage."""
    from optuna.storages import RDBStorage

    storage = study._storage
    backend = getattr(storage, "_backend", storage)
    return backend if isinstance(backend, RDBStorage) else None


def _done_count_sql(rdb, study_id: int) -> tuple[int, int, int]:
    """:func:`done_count` as two counting queries: reading every trial back (its parameters and
    attributes decoded) grows with the study, and the driver asks once or twice per trial."""
    from optuna.storages._rdb import models
    from optuna.storages._rdb.storage import _create_scoped_session
    from optuna.trial import TrialState
    from sqlalchemy import func

    trial = models.TrialModel
    attr = models.TrialUserAttributeModel
    with _create_scoped_session(rdb.scoped_session) as session:
        counts = dict(
            session.query(trial.state, func.count(trial.trial_id))
            .filter(trial.study_id == study_id)
            .group_by(trial.state)
            .all()
        )
        invalid = (
            session.query(func.count(attr.trial_user_attribute_id))
            .join(trial, attr.trial_id == trial.trial_id)
            .filter(trial.study_id == study_id, trial.state == TrialState.FAIL, attr.key == "invalid")
            .scalar()
        )
    return (
        int(counts.get(TrialState.COMPLETE, 0)) + int(invalid or 0),
        int(counts.get(TrialState.RUNNING, 0)),
        int(counts.get(TrialState.WAITING, 0)),
    )


def done_count(study) -> tuple[int, int, int]:
    """(finished, in progress, queued) trials in the database; finished = complete, or failed as an
    invalid parameter set (never retried)."""
    from optuna.trial import TrialState

    rdb = _rdb_backend(study)
    if rdb is not None:
        # optuna's table models are not its public API: should they change, count the slow way
        with contextlib.suppress(ImportError, AttributeError):
            return _done_count_sql(rdb, study._study_id)
    done = running = waiting = 0
    for t in study.get_trials(deepcopy=False):
        if t.state == TrialState.COMPLETE or (t.state == TrialState.FAIL and "invalid" in t.user_attrs):
            done += 1
        elif t.state == TrialState.RUNNING:
            running += 1
        elif t.state == TrialState.WAITING:
            waiting += 1
    return done, running, waiting


# -- the driver loop -----------------------------------------------------------------------------------
#: a run that takes this many times the defaults' localizer time on a log is stopped, but never
#: before BUDGET_FLOOR_S [s]
BUDGET_FACTOR = 5.0
BUDGET_FLOOR_S = 5.0


def _budgets(study, factor: float) -> dict[str, float] | None:
    """Per log: ``factor`` x the defaults' localizer time there (at least BUDGET_FLOOR_S), or None
    while the defaults' trial is not done."""
    from optuna.trial import TrialState

    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        if t.user_attrs.get("defaults") and "failed" not in t.user_attrs:
            cases = t.user_attrs.get("cases") or {}
            return {n: max(BUDGET_FLOOR_S, factor * float(c.get("localizer_s", 0.0))) for n, c in cases.items()}
    return None


@dataclass
class RunStats:
    """What one run of the driver did: trials finished, wall time, and where the time went."""

    trials: int = 0
    wall_s: float = 0.0
    worker_s: float = 0.0  # sum of the trials' wall time inside the workers
    localizer_s: float = 0.0  # sum of the time inside Localizer.step
    cpu_s: float = 0.0  # sum of the trials' CPU time in the workers
    startup_s: list[float] = field(default_factory=list)  # each worker's start-up and warm-up
    first_result_s: float | None = None
    capacity: int = 1
    reclaimed: int = 0
    interrupted: bool = False
    requeued: int = 0

    def summary(self) -> dict:
        def share(num: float, den: float) -> float:
            return float(1.0 - num / den) if den > 0 else math.nan

        span = self.wall_s - (self.first_result_s or 0.0)
        return {
            "trials": self.trials,
            "wall_s": self.wall_s,
            "workers": self.capacity,
            "trials_per_min": 60.0 * self.trials / self.wall_s if self.wall_s > 0 else math.nan,
            "trials_per_min_after_first": 60.0 * (self.trials - 1) / span if self.trials > 1 and span > 0 else math.nan,
            "worker_startup_s": self.startup_s,
            "localizer_s": self.localizer_s,
            # CPU time per trial: flat from 1 to 2 workers when the workers do not slow each other
            # down (on a machine shared with other work, the wall clock also counts the others)
            "cpu_s_per_trial": self.cpu_s / self.trials if self.trials else math.nan,
            "wall_s_per_trial_in_worker": self.worker_s / self.trials if self.trials else math.nan,
            # the share of the time spent outside Localizer.step: of the trials' time inside the
            # workers (set-up, scoring), and of the workers' whole time from the start of the run
            # (start-up, loading, warm-up, sending, idle while the driver asks and tells: all of it)
            "overhead_in_worker": share(self.localizer_s, self.worker_s),
            "overhead": share(self.localizer_s, self.capacity * self.wall_s),
            "reclaimed_at_start": self.reclaimed,
            "interrupted": self.interrupted,
            "requeued_on_interrupt": self.requeued,
        }


def _attrs(result: dict, objectives: Sequence[Objective]) -> dict:
    per_case = result["cases"]
    out: dict[str, Any] = {
        "cases": {
            n: {k: v for k, v in r.items() if k in (*OBJECTIVES, "failed", "status", "scans_run", "localizer_s")}
            for n, r in per_case.items()
        },
        "localizer_s": result["localizer_s"],
        "worker_s": result["worker_s"],
        "worker_pid": result.get("pid"),
    }
    failed = {n: r["failed"] for n, r in per_case.items() if "failed" in r}
    if failed:
        out["failed"] = failed
    return out


def guard_violations(
    cases: dict, reference: dict, guards: Sequence[str] = GUARDS, *, inside_slack: float = INSIDE_SLACK
) -> dict[str, float]:
    """How much worse a trial's figures (``cases``: ``{log: figures}``) are than the reference's
    (the defaults' trial) on each guard, over the logs tuned on: ``lost`` the most samples lost
    beyond the reference's on any log, ``inside3sigma`` the largest shortfall of the share inside
    the reported 3 sigma beyond ``inside_slack``. A value <= 0 passes (Optuna's constraint
    convention); a guard a log has no figure for (no truth: no share inside 3 sigma) is not judged there."""
    out: dict[str, float] = {}
    for g in guards:
        if g not in ("lost", "inside3sigma"):
            raise ParameterError(f"unknown guard {g!r}; choose from lost, inside3sigma")
        worst = -math.inf
        for name, ref in reference.items():
            fig = cases.get(name) or {}
            a, b = fig.get(g), ref.get(g)
            if b is None or not math.isfinite(float(b)):
                continue
            if a is None or not math.isfinite(float(a)):
                worst = max(worst, math.inf)
                continue
            worst = max(worst, float(a) - float(b) if g == "lost" else float(b) - inside_slack - float(a))
        out[g] = 0.0 if worst == -math.inf else worst
    return out


def passes_guards(trial, reference, guards: Sequence[str] = GUARDS, *, inside_slack: float = INSIDE_SLACK) -> bool:
    """Whether a complete trial is no worse than the reference trial (the defaults) on every guard."""
    if reference is None or not guards or trial.number == reference.number:
        return True
    v = guard_violations(
        trial.user_attrs.get("cases") or {}, reference.user_attrs.get("cases") or {}, guards, inside_slack=inside_slack
    )
    return all(x <= 0 for x in v.values())


def defaults_trial(study):
    """The complete trial of the defaults (the first of a new study), or None while it is not done."""
    from optuna.trial import TrialState

    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        if t.user_attrs.get("defaults"):
            return t
    return None


def run_study(
    study,
    space: SearchSpace,
    workers,
    objectives: Sequence[Objective],
    n_trials: int,
    *,
    weights: dict[str, float] | None = None,
    enqueue_defaults: bool = True,
    heartbeat_s: float = HEARTBEAT_S,
    grace_s: float = GRACE_S,
    on_trial: Callable[[Any, RunStats], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    budget_factor: float | None = BUDGET_FACTOR,
    guards: Sequence[str] = GUARDS,
    inside_slack: float = INSIDE_SLACK,
) -> RunStats:
    """Run the study until ``n_trials`` trials are finished in the database (see the module doc).

    The first trial of a new study is the base parameter set (the defaults), so the report always
    compares with it. ``on_trial(frozen_trial, stats)`` is called after each trial is told;
    ``should_stop()`` ends the run early (a dashboard's Stop), trials in progress queued again.
    ``budget_factor``: once the defaults' trial is done, a run that takes this many times its
    localizer time on a log (at least BUDGET_FLOOR_S) is stopped and penalised (a set that gets lost
    searches the whole map, slowly); None: only the workers' own budget. ``guards``: each trial is
    told with its :func:`guard_violations` against the defaults' trial as constraints (Trial.set_constraint),
    which TPE and NSGA-II steer by (a trial that ends before the defaults' is told without)."""
    from optuna.trial import TrialState

    stats = RunStats(capacity=workers.capacity)
    stats.reclaimed = reclaim_dead_trials(study, grace_s=grace_s)
    if enqueue_defaults and not study.get_trials(deepcopy=False):
        study.enqueue_trial(space.defaults(), user_attrs={"defaults": True})
    weights = weights or {}
    me = _me()
    pending: dict[int, tuple[Any, float]] = {}  # trial number -> (trial, time submitted)
    budgets: dict[str, float] | None = None
    reference = None  # the defaults' trial, once complete
    t_start = time.perf_counter()
    last_beat = 0.0
    storage = study._storage
    try:
        while True:
            if should_stop is not None and should_stop():
                raise KeyboardInterrupt
            done, running, _ = done_count(study)
            foreign = running - len(pending)
            if len(pending) < workers.capacity + workers.queue and done + running < n_trials:
                trial = study.ask()
                trial.set_user_attr("driver", me)
                storage.record_heartbeat(trial._trial_id)
                values = space.suggest(trial)
                pending[trial.number] = (trial, time.perf_counter())
                if budgets is None and budget_factor is not None:
                    budgets = _budgets(study, budget_factor)
                    if budgets:
                        study.set_user_attr("vecloc_budgets_s", budgets)
                workers.submit(trial.number, values, budgets)
                continue
            if not pending:
                if done >= n_trials:
                    break
                if foreign > 0:  # other drivers' trials: wait for them, or for their heartbeat to go stale
                    time.sleep(min(2.0, heartbeat_s))
                    stats.reclaimed += reclaim_dead_trials(study, grace_s=grace_s)
                    continue
                break
            results = workers.wait(timeout_s=heartbeat_s / 2)
            now = time.perf_counter()
            if now - last_beat >= heartbeat_s / 2:
                for trial, _ in pending.values():
                    storage.record_heartbeat(trial._trial_id)
                last_beat = now
            for number, result in results:
                trial, _ = pending.pop(number)
                if stats.first_result_s is None:
                    stats.first_result_s = now - t_start
                stats.worker_s += result["worker_s"]
                stats.localizer_s += result["localizer_s"]
                stats.cpu_s += result.get("cpu_s", 0.0)
                if "startup_s" in result:
                    stats.startup_s.append(result["startup_s"])
                if "invalid" in result:
                    trial.set_user_attr("invalid", result["invalid"])
                    frozen = study.tell(trial, state=TrialState.FAIL)
                else:
                    attrs = _attrs(result, objectives)
                    for k, v in attrs.items():
                        trial.set_user_attr(k, v)
                    if guards:
                        if trial.user_attrs.get("defaults"):
                            violations = dict.fromkeys(guards, 0.0)
                        else:
                            reference = reference or defaults_trial(study)
                            ref_cases = reference.user_attrs.get("cases") or {} if reference is not None else None
                            violations = (
                                guard_violations(attrs["cases"], ref_cases, guards, inside_slack=inside_slack)
                                if ref_cases is not None
                                else {}
                            )
                        for g, v in violations.items():
                            trial.set_constraint(g, min(v, 1e9))
                    values = objective_values(result["cases"], weights, objectives)
                    frozen = study.tell(trial, values)
                stats.trials += 1
                stats.wall_s = time.perf_counter() - t_start
                if on_trial is not None:
                    on_trial(frozen, stats)
    except KeyboardInterrupt:
        stats.interrupted = True
        raise
    finally:
        workers.close()
        # trials in progress: failed and queued again, so a resumed study evaluates them once
        for trial, _ in pending.values():
            with contextlib.suppress(Exception):
                if _fail_and_retry(study, trial._trial_id):
                    stats.requeued += 1
        stats.wall_s = time.perf_counter() - t_start
    return stats


# -- results -----------------------------------------------------------------------------------------------
def best_trial(
    study, objectives: Sequence[Objective], *, guards: Sequence[str] = GUARDS, inside_slack: float = INSIDE_SLACK
):
    """The chosen trial: among the complete trials no worse than the defaults on the ``guards``
    (:func:`passes_guards`; the defaults' trial always is), the best for one objective; for several,
    the trial of their Pareto front with the best first objective (the others break ties). None
    before a trial is complete."""
    from optuna.trial import TrialState

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if not complete:
        return None
    ref = defaults_trial(study) if guards else None
    pool = [t for t in complete if passes_guards(t, ref, guards, inside_slack=inside_slack)]
    sign = [1.0 if o.direction == "minimize" else -1.0 for o in objectives]
    if len(objectives) > 1:
        pool = pareto_front(pool, sign)
    return min(pool, key=lambda t: (*(s * v for s, v in zip(sign, t.values)), t.number))


def pareto_front(trials: Sequence, sign: Sequence[float]) -> list:
    """The trials no other trial of ``trials`` dominates (``sign``: +1 minimised, -1 maximised);
    a trial with a non-finite value is never on it."""
    keys = [[s * v for s, v in zip(sign, t.values)] for t in trials]

    def dominates(a, b) -> bool:
        return all(x <= y for x, y in zip(a, b)) and any(x < y for x, y in zip(a, b))

    return [
        t
        for t, k in zip(trials, keys)
        if all(math.isfinite(x) for x in k) and not any(dominates(o, k) for o in keys if o is not k)
    ]


def _target(i: int, sign: float) -> Callable[[Any], float]:
    def target(t) -> float:
        return sign * float(t.values[i])

    return target


def param_importances(study, objectives: Sequence[Objective], *, evaluator: str = "ped-anova") -> dict:
    """Which parameters matter, per objective: ``optuna.importance.get_param_importances`` with
    PED-ANOVA (default: no extra dependency, judges by the top trials, so penalised runs do not
    dominate) or fANOVA (needs scikit-learn). Parameters sampled in only some trials (conditional
    ones) are left out by Optuna. ``{objective: {param: share}}``, or ``{"error": why}``."""
    import optuna
    from optuna.trial import TrialState

    n = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    if n < 4:
        return {"error": f"{n} complete trials: too few to judge importance"}
    ev: Any
    if evaluator == "fanova":
        ev = optuna.importance.FanovaImportanceEvaluator(seed=0)
    elif evaluator == "ped-anova":
        ev = optuna.importance.PedAnovaImportanceEvaluator()
    else:
        raise ParameterError(f"unknown importance evaluator {evaluator!r} (ped-anova, fanova)")
    out: dict = {}
    for i, o in enumerate(objectives):
        sign = 1.0 if o.direction == "minimize" else -1.0  # PED-ANOVA with a target minimises it
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                imp = optuna.importance.get_param_importances(study, evaluator=ev, target=_target(i, sign))
        except (ImportError, ValueError, RuntimeError) as err:
            return {"error": f"{type(err).__name__}: {str(err).splitlines()[0]}"}
        out[o.name] = {k: float(v) for k, v in imp.items()}
    return out
