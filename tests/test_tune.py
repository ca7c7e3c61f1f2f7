"""vecloc tune: the search space from the specs, the parameter file, the objectives, a small study
on a short slice of a real log, resuming after kill -9, and a study run through a local Ray."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest

from vecloc.errors import ParameterError
from vecloc.params import LocalizerParams, field_specs, load_params
from vecloc.tuning import (
    CaseSpec,
    TuneConfig,
    TuneError,
    build_space,
    check_objectives,
    load_case,
    objective_values,
    params_toml,
    read_set_file,
    run_case,
    tune,
)
from vecloc.tuning.objectives import OBJECTIVES, PENALTY
from vecloc.tuning.study import INSIDE_SLACK, best_trial, done_count, guard_violations, pareto_front

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
realdata = pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is absent")
MIT_SCANS = 150
#: a trial whose localizer takes longer than this fails (sets that get lost search the map: slow)
BUDGET_S = 3.0
#: the tests' base set: no global search when lost, so a run does not depend on the CPU time it got
#: (the relocalizer paces itself by it) and scores the same in every process
BASE = LocalizerParams().replace("tracking", relocalize=False)


def _mit(max_scans: int = MIT_SCANS) -> CaseSpec:
    init = tuple(float(v) for v in (DATA / "real/mit-csail/init.txt").read_text().split(","))
    return CaseSpec(
        "mit-csail",
        log=DATA / "carmen/mit-csail.clf",
        map=DATA / "real/mit-csail/map.dxf",
        relations=DATA / "carmen/mit-csail.relations",
        truth=DATA / "real/mit-csail/keyframes.csv",
        init=init,  # type: ignore[arg-type]
        max_scans=max_scans,
    )


@pytest.fixture(scope="module")
def mit_case():
    if not DATA.is_dir():
        pytest.skip("../shared/data is absent")
    return load_case(_mit())


# -- the space ---------------------------------------------------------------------------------------------
def test_space_lies_inside_the_specs_and_holds_the_defaults():
    specs = {f"{s.stage}.{s.name}": s for s in field_specs()}
    for window in (3.0, None):
        space = build_space(window=window)
        assert len(space) >= 20
        for d in space.dimensions:
            s = specs[d.key]
            assert s.min <= d.low < d.high <= s.max, d.key
            assert d.low <= d.default <= d.high, d.key
            assert d.unit == s.unit and d.kind is s.kind
            if window is None and d.kind is not bool:
                assert (d.low, d.high) == (s.min, s.max), d.key
            if window is not None and d.default > 0 and d.kind is float:
                assert d.high <= d.default * window * (1 + 1e-12) and d.low >= d.default / window * (1 - 1e-12)


def test_space_is_conditional_and_samples_valid_sets():
    space = build_space(["estimation.consensus*", "matching.max_distance_m", "tracking.relocalize*"], window=None)
    on = space.suggest(optuna.trial.FixedTrial({"estimation.consensus_scans": 2, "estimation.consensus_m": 0.3,
                                                 "estimation.consensus_rad": 0.1, "matching.max_distance_m": 0.5,
                                                 "tracking.relocalize": False}))  # fmt: skip
    assert on["estimation.consensus_m"] == 0.3
    assert not any(k.startswith("tracking.relocalize_") for k in on)  # switched off: not sampled
    off = space.suggest(optuna.trial.FixedTrial({"estimation.consensus_scans": 0, "matching.max_distance_m": 0.5,
                                                  "tracking.relocalize": True, "tracking.relocalize_gain": 3.0,
                                                  "tracking.relocalize_period_s": 1.0, "tracking.relocalize_margin": 0.3,
                                                  "tracking.relocalize_confirm": 3, "tracking.relocalize_agree_m": 1.0,
                                                  "tracking.relocalize_after_s": 2.0,
                                                  "tracking.relocalize_cpu_share": 0.5,
                                                  "tracking.relocalize_refinement_s": 0.001,
                                                  "tracking.relocalize_local_m": 2.0,
                                                  "tracking.relocalize_local_rad": 0.4,
                                                  "tracking.relocalize_past_m": 2.0,
                                                  "tracking.relocalize_pause_s": 1.5}))  # fmt: skip
    assert "estimation.consensus_m" not in off and off["tracking.relocalize_gain"] == 3.0
    # random samples from the whole valid ranges always make a valid parameter set
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3))
    for _ in range(50):
        p = space.params(space.suggest(study.ask()))
        assert isinstance(p, LocalizerParams)
    with pytest.raises(ParameterError, match="no parameter matches"):
        build_space(["matching.nonsense"])
    with pytest.raises(ParameterError, match="must lie in"):
        build_space(["matching.max_distance_m"], bounds={"matching.max_distance_m": (0.0, 9.0)})


def test_parameter_file_reads_back_to_the_same_set(tmp_path):
    space = build_space()
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    values = space.suggest(study.ask())
    params = space.params(values)
    path = tmp_path / "best.toml"
    path.write_text(params_toml(params, tuned=values, header="a header\nsecond line"))
    assert load_params(path) == params
    text = path.read_text()
    assert text.startswith("# a header\n# second line\n")
    assert text.count("tuned, default") == len(values)


def test_set_file_paths_are_relative_to_it(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "init.txt").write_text("1.5,-2,0.25\n")
    f = tmp_path / "sub" / "set.toml"
    f.write_text(
        '[[log]]\nname = "a"\nlog = "a.clf"\nmap = "../m.dxf"\nrelations = "a.rel"\ninit = "init.txt"\nmax_scans = 10\n'
        '[[log]]\nlog = "b.clf"\nmap = "m.json"\ninit = [1, 2, 3]\nweight = 2\n'
        '[[world]]\nkind = "office"\nseed = 2\nratio = 0.7\n'
    )
    a, b, w = read_set_file(f)
    assert a.log == tmp_path / "sub" / "a.clf" and a.map == tmp_path / "sub" / ".." / "m.dxf"
    assert a.init == (1.5, -2.0, 0.25) and a.max_scans == 10 and a.truth is None
    assert b.name == "b.clf" and b.init == (1.0, 2.0, 3.0) and b.weight == 2.0
    assert w.world == ("office", 2, 0.7, 0.1)
    check_objectives(["relation"], [a])
    with pytest.raises(ParameterError, match="needs relations"):
        check_objectives(["relation"], [a, b])
    f.write_text('[[log]]\nlog = "a"\nmap = "m"\nspeed = 3\n')
    with pytest.raises(ParameterError, match="unknown key"):
        read_set_file(f)


# -- objectives --------------------------------------------------------------------------------------------
def test_objective_values_weigh_the_logs():
    per = {
        "a": {"relation": 0.02, "lost": 1, "localizer_s": 1.0, "scans_run": 100},
        "b": {"relation": 0.05, "lost": 3, "localizer_s": 3.0, "scans_run": 100},
    }
    objs = check_objectives(["relation", "lost", "time"], [])
    rel, lost, t = objective_values(per, {"a": 1.0, "b": 3.0}, objs)
    assert rel == pytest.approx((0.02 + 3 * 0.05) / 4)
    assert lost == pytest.approx(1 + 3 * 3)
    assert t == pytest.approx(4.0 / 200 * 1e3)


@realdata
def test_run_case_scores_the_defaults_and_penalises_a_failed_run(mit_case):
    from vecloc.evaluation import evaluate
    from vecloc.localizer import Localizer

    r = run_case(mit_case, LocalizerParams())
    assert r["scans_run"] == MIT_SCANS and "failed" not in r
    # the same figures as scoring the localizer's own trajectory with vecloc.evaluation
    loc = Localizer(mit_case.map, None, init_pose=mit_case.init)
    res = [loc.step(s) for s in mit_case.scans]
    ev = evaluate(np.array([x.t for x in res]), np.array([x.pose for x in res]), relations=mit_case.relations).relations
    assert r["relation"] == pytest.approx(float(ev.trans_error_m.mean()), rel=1e-9)
    assert 0.0 < r["relation"] < 0.1 and r["lost"] == 0 and 0.0 <= r["inside3sigma"] <= 1.0
    assert r["localizer_s"] <= r["run_s"]
    cut = run_case(mit_case, LocalizerParams(), budget_s=1e-6)
    assert cut["scans_run"] == 1 and "time budget" in cut["failed"]
    assert cut["relation"] == PENALTY["relation"] and cut["inside3sigma"] == 0.0
    assert cut["lost"] == len(mit_case.truth[0])


# -- a small study -----------------------------------------------------------------------------------------
@realdata
def test_small_study_beats_or_keeps_the_defaults_and_continues_from_the_database(tmp_path, mit_case):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    cfg = TuneConfig(
        cases=(_mit(),),
        storage=url,
        n_trials=6,
        workers=0,
        objectives=("relation", "lost"),
        budget_s=BUDGET_S,
        base=BASE,
    )
    seen = []
    res = tune(cfg, cases=[mit_case], on_trial=lambda t, st: seen.append(t.number))
    assert seen == list(range(6))
    assert res["study"]["complete"] == 6 and res["run"]["trials"] == 6
    study = optuna.load_study(study_name=cfg.study_name, storage=url)
    first = {t.number: (t.params, t.values) for t in study.trials}
    defaults = study.trials[0]
    assert defaults.user_attrs["defaults"] and defaults.params == build_space(base=BASE).defaults()
    # the chosen set is on the Pareto front, and no other trial dominates it
    best = res["best"]
    assert best["number"] in {p["number"] for p in res["pareto"]}
    for t in study.trials:
        assert not (t.values[0] < best["values"][0] and t.values[1] <= best["values"][1])
    assert res["figures_cases"]["mit-csail"]["defaults"]["relation"] == pytest.approx(defaults.values[0])
    assert set(res["importance"]) == {"relation", "lost"}
    for shares in res["importance"].values():
        assert all(v >= 0 for v in shares.values()) and math.isclose(sum(shares.values()), 1.0, rel_tol=1e-6)
    # the same job with more trials asked for continues: earlier trials untouched, none repeated
    res2 = tune(TuneConfig(**{**cfg.__dict__, "n_trials": 9}), cases=[mit_case])
    assert res2["run"]["trials"] == 3
    study = optuna.load_study(study_name=cfg.study_name, storage=url)
    assert done_count(study) == (9, 0, 0)
    assert {t.number: (t.params, t.values) for t in study.trials if t.number < 6} == first
    # a study made for other objectives is refused, not mixed
    with pytest.raises(TuneError, match="other settings"):
        tune(TuneConfig(**{**cfg.__dict__, "objectives": ("keyframe", "lost")}), cases=[mit_case])


def test_done_count_counts_in_the_database_as_the_trials_say(tmp_path):
    """The driver's counting queries agree with reading every trial back, in every state (an
    invalid set's failure counts as done, any other failure does not)."""
    import optuna
    from optuna.trial import TrialState

    from vecloc.tuning.study import _rdb_backend

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 's.db'}", study_name="s")
    for k in range(5):
        t = study.ask()
        t.suggest_float("x", 0.0, 1.0)
        if k < 2:
            study.tell(t, float(k))
        elif k == 2:
            t.set_user_attr("invalid", "not a valid set")
            study.tell(t, state=TrialState.FAIL)
        elif k == 3:
            study.tell(t, state=TrialState.FAIL)  # a crashed run: retried, not done
        # k == 4 stays running
    study.enqueue_trial({"x": 0.5})
    assert _rdb_backend(study) is not None
    counted = done_count(study)
    trials = study.get_trials(deepcopy=False)
    by_hand = (
        sum(
            t.state == TrialState.COMPLETE or (t.state == TrialState.FAIL and "invalid" in t.user_attrs) for t in trials
        ),
        sum(t.state == TrialState.RUNNING for t in trials),
        sum(t.state == TrialState.WAITING for t in trials),
    )
    assert counted == by_hand == (3, 1, 1)
    # another storage is counted by reading the trials back
    mem = optuna.create_study()
    mem.tell(mem.ask(), 1.0)
    assert _rdb_backend(mem) is None and done_count(mem) == (1, 0, 0)


def test_guard_violations_compare_every_log_with_the_defaults():
    ref = {"a": {"lost": 2, "inside3sigma": 0.93}, "b": {"lost": 0, "inside3sigma": 0.90, "relation": 0.03}}
    same = guard_violations(ref, ref)
    assert same["lost"] == 0 and same["inside3sigma"] == pytest.approx(-INSIDE_SLACK)
    # one log losing 3 more samples, the other 5 points less inside 3 sigma: the worst log counts
    worse = {"a": {"lost": 5, "inside3sigma": 0.95}, "b": {"lost": 0, "inside3sigma": 0.85}}
    v = guard_violations(worse, ref)
    assert v["lost"] == 3 and v["inside3sigma"] == pytest.approx(0.05 - INSIDE_SLACK)
    # a log without truth has no share inside 3 sigma: not judged on it; a trial without the figure fails
    assert guard_violations({"a": {"lost": 0}}, {"a": {"lost": 0}})["inside3sigma"] == 0
    assert guard_violations({"a": {"lost": 0}}, ref)["inside3sigma"] == math.inf
    with pytest.raises(ParameterError, match="unknown guard"):
        guard_violations(ref, ref, ("relation",))


def _told(study, number, relation, lost, inside, **attrs):
    from optuna.distributions import FloatDistribution

    t = optuna.trial.create_trial(
        params={"x": float(number)},
        distributions={"x": FloatDistribution(0, 10)},
        values=[relation, lost],
        user_attrs={"cases": {"log": {"relation": relation, "lost": lost, "inside3sigma": inside}}, **attrs},
    )
    study.add_trial(t)


def test_chosen_set_is_no_worse_than_the_defaults_on_the_guards():
    objs = check_objectives(["relation", "lost"], [])
    study = optuna.create_study(directions=["minimize", "minimize"])
    _told(study, 0, 0.035, 0, 0.93, defaults=True)
    _told(study, 1, 0.030, 5, 0.95)  # most accurate, but loses the robot 5 times
    _told(study, 2, 0.031, 0, 0.90)  # covers its error less honestly than the defaults
    _told(study, 3, 0.033, 0, 0.925)  # within the slack of the share inside 3 sigma
    _told(study, 4, 0.034, 0, 0.99)
    one = objs[:1]
    assert best_trial(study, one).number == 3
    assert best_trial(study, one, guards=()).number == 1
    assert best_trial(study, one, guards=("lost",)).number == 2
    # two objectives: the front of the trials that pass, best first objective
    assert best_trial(study, objs).number == 3
    front = pareto_front(study.trials, [1.0, 1.0])
    assert {t.number for t in front} == {1, 2}  # trial 2 (0.031, 0) dominates 3 and 4 without the guards
    # nothing passes but the defaults: the defaults are chosen
    study2 = optuna.create_study(directions=["minimize", "minimize"])
    _told(study2, 0, 0.035, 0, 0.93, defaults=True)
    _told(study2, 1, 0.020, 1, 0.97)
    assert best_trial(study2, one).user_attrs.get("defaults")


@realdata
def test_study_tells_the_guards_as_constraints(tmp_path, mit_case):
    cfg = TuneConfig(
        cases=(_mit(),),
        storage=f"sqlite:///{tmp_path / 'study.db'}",
        n_trials=5,
        workers=0,
        objectives=("relation",),
        budget_s=BUDGET_S,
        base=BASE,
    )
    res = tune(cfg, cases=[mit_case])
    study = optuna.load_study(study_name=cfg.study_name, storage=cfg.storage)
    ref = study.trials[0]
    assert ref.user_attrs["defaults"] and ref.constraints == {"lost": 0.0, "inside3sigma": 0.0}
    passing = 0
    for t in study.trials[1:]:
        v = guard_violations(t.user_attrs["cases"], ref.user_attrs["cases"])
        assert t.constraints == pytest.approx(v)
        passing += all(x <= 0 for x in v.values())
    assert res["study"]["passing_guards"] == passing + 1
    from vecloc.tuning import report_md

    assert f"{passing + 1} of {res['study']['complete']} complete trials pass" in report_md(res)
    chosen = res["figures_cases"]["mit-csail"]["chosen"]
    d = res["figures_cases"]["mit-csail"]["defaults"]
    assert chosen["lost"] <= d["lost"] and chosen["inside3sigma"] >= d["inside3sigma"] - INSIDE_SLACK
    assert chosen["relation"] <= d["relation"]


# -- resume after kill -9 ----------------------------------------------------------------------------------
@realdata
def test_resume_after_kill_9_loses_and_repeats_no_trial(tmp_path):
    n = 8
    cmd = [
        sys.executable, "-m", "vecloc.cli", "tune",
        "--map", str(DATA / "real/mit-csail/map.dxf"), "--log", str(DATA / "carmen/mit-csail.clf"),
        "--relations", str(DATA / "carmen/mit-csail.relations"),
        f"--init={(DATA / 'real/mit-csail/init.txt').read_text().strip()}",
        "--max-scans", "1200", "--trials", str(n), "--workers", "1", "--trial-budget", str(BUDGET_S),
        "--params", str(tmp_path / "base.toml"), "--out", str(tmp_path / "best.toml"),
    ]  # fmt: skip
    (tmp_path / "base.toml").write_text("[tracking]\nrelocalize = false\n")
    url = f"sqlite:///{tmp_path / 'best.study.db'}"
    # stderr to a file, not a pipe: the progress bar would fill an unread pipe and stall the study
    err = (tmp_path / "stderr.txt").open("w")
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=err)
    study = None
    deadline = time.monotonic() + 180  # a clean clone compiles the kernels first
    try:
        while time.monotonic() < deadline:
            time.sleep(0.2)
            if proc.poll() is not None:
                pytest.fail(f"tune ended (exit {proc.returncode}) before it was killed: "
                            + (tmp_path / "stderr.txt").read_text()[-2000:])  # fmt: skip
            if (tmp_path / "best.study.db").exists():
                try:
                    study = optuna.load_study(study_name="vecloc-tune", storage=url)
                    done, running, _ = done_count(study)
                except Exception:
                    continue  # the database is being created
                if done >= 2 and running:
                    break
        else:
            pytest.fail("the study did not get going in 180 s")
        os.kill(proc.pid, signal.SIGKILL)  # no clean-up runs: the trial in progress stays RUNNING
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
        err.close()
    before = {t.number: (t.params, t.values) for t in study.get_trials() if t.state.name == "COMPLETE"}
    running = [t for t in study.get_trials() if t.state.name == "RUNNING"]
    assert len(before) >= 2 and 1 <= len(running) <= 2  # the trial in progress and the one queued
    assert not (tmp_path / "best.toml").exists()
    # the worker process ends by itself once its driver is gone
    worker = study.get_trials()[0].user_attrs.get("worker_pid")
    if worker:
        for _ in range(50):
            try:
                os.kill(worker, 0)
            except ProcessLookupError:
                break
            time.sleep(0.1)
        else:
            pytest.fail(f"worker {worker} outlived its killed driver")
    again = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    study = optuna.load_study(study_name="vecloc-tune", storage=url)
    trials = study.get_trials()
    complete = [t for t in trials if t.state.name == "COMPLETE"]
    failed = [t for t in trials if t.state.name == "FAIL"]
    assert len(complete) == n  # counted from the database: none lost
    assert {t.number: (t.params, t.values) for t in complete if t.number in before} == before  # none redone
    assert sorted(t.number for t in failed) == sorted(t.number for t in running)
    for r in running:  # each trial the kill interrupted: run again once, with the same set
        retries = [t for t in complete if t.system_attrs.get("failed_trial") == r.number]
        # the same set: every value the killed trial had drawn (a kill while it was still drawing
        # leaves the rest undrawn in the database)
        assert len(retries) == 1 and all(retries[0].params.get(k) == v for k, v in r.params.items())
    assert len({tuple(sorted(t.params.items())) for t in complete}) == n  # no set evaluated twice
    assert load_params(tmp_path / "best.toml").tracking.relocalize is False  # the base set's value kept
    assert "trials" in again.stdout and "wrote" in again.stdout


# -- Ray -----------------------------------------------------------------------------------------------------
@realdata
def test_study_through_a_local_ray_cluster(tmp_path, mit_case):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=256 * 2**20, log_to_driver=False)
    try:
        url = f"sqlite:///{tmp_path / 'ray.db'}"
        cfg = TuneConfig(cases=(_mit(),), storage=url, n_trials=4, workers=2, ray="auto", budget_s=BUDGET_S, base=BASE)
        res = tune(cfg, cases=[mit_case])
    finally:
        ray.shutdown()
    assert res["run"]["workers"] == 2 and res["study"]["complete"] == 4
    study = optuna.load_study(study_name=cfg.study_name, storage=url)
    pids = {t.user_attrs["worker_pid"] for t in study.trials}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2  # evaluated by the Ray actors
    # the actors score exactly as this process does
    d = study.trials[0]
    assert d.user_attrs["defaults"]
    assert d.values[0] == pytest.approx(run_case(mit_case, BASE)["relation"], rel=1e-9)


def test_cli_errors_are_one_line(tmp_path):
    from vecloc.cli import main

    assert main(["tune", "--log", "x.clf", "--trials", "3", "--out", str(tmp_path / "b.toml")]) == 1
    (tmp_path / "b.toml").write_text("")
    assert main(["tune", "--set", "s.toml", "--trials", "3", "--out", str(tmp_path / "b.toml")]) == 1
    assert OBJECTIVES["inside3sigma"].direction == "maximize"
