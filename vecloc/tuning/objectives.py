"""What a parameter set is scored by: the localizer over each case, its figures, and the objectives.

:func:`run_case` runs :class:`~vecloc.localizer.Localizer` with one parameter set over one loaded
case and returns its figures (relation error of Kuemmerle et al. 2009, keyframe / truth error,
lost count, share inside the reported 3 sigma, time per scan), with the time spent inside
``Localizer.step`` apart from the rest. :func:`objective_values` turns the figures of several
cases into the values Optuna minimises or maximises.

A run that raises, diverges (non-finite poses) or exceeds its time budget is not dropped: it gets
the worst value of every objective (:data:`PENALTY`), so a sampler learns to avoid that region.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from vecloc.errors import ParameterError, VeclocError
from vecloc.tuning.cases import Case

__all__ = ["LOST_M", "OBJECTIVES", "PENALTY", "Objective", "check_objectives", "objective_values", "run_case"]

#: a truth sample farther than this from the estimate is lost [m] (as in vecloc bench real)
LOST_M = 0.5
#: a run whose relations pair up with fewer than this share of the poses they would pair with on a
#: complete trajectory has failed (poses missing: diverged, or still searching globally)
MIN_RELATION_COVERAGE = 0.9


@dataclass(frozen=True)
class Objective:
    """One objective: its name, direction, unit, what it needs (``relations`` or ``truth``), meaning."""

    name: str
    direction: str  # "minimize" or "maximize"
    unit: str
    needs: str | None
    doc: str


OBJECTIVES: dict[str, Objective] = {
    o.name: o
    for o in (
        Objective(
            "relation", "minimize", "m", "relations", "mean translational relation error (Kuemmerle et al. 2009)"
        ),
        Objective("relation_rot", "minimize", "deg", "relations", "mean rotational relation error"),
        Objective("keyframe", "minimize", "m", "truth", "mean position error against the map-frame truth (keyframes)"),
        Objective(
            "lost",
            "minimize",
            "samples",
            None,
            f"truth samples off by more than {LOST_M} m (without a truth: scans with status lost)",
        ),
        Objective("inside3sigma", "maximize", "1", "truth", "share of truth samples inside the reported 3 sigma"),
        Objective("time", "minimize", "ms/scan", None, "localizer time per scan"),
    )
}

#: the value a failed run gets, per objective (the worst the sampler should ever see)
PENALTY = {"relation": 10.0, "relation_rot": 180.0, "keyframe": 10.0, "inside3sigma": 0.0}


def check_objectives(names: Sequence[str], cases: Sequence) -> list[Objective]:
    """The objectives named, each checked against what the cases (specs or loaded) carry."""
    if not names:
        raise ParameterError("give at least one objective")
    out = []
    for n in names:
        if n not in OBJECTIVES:
            raise ParameterError(f"unknown objective {n!r}; choose from {', '.join(OBJECTIVES)}")
        o = OBJECTIVES[n]
        if o in out:
            raise ParameterError(f"objective {n!r} given twice")
        for c in cases:
            have = getattr(c, o.needs) if o.needs else True
            if o.needs == "truth" and getattr(c, "world", None) is not None:
                have = True  # a simulated world has its truth
            if have is None:
                raise ParameterError(f"objective {n!r} needs {o.needs} for every log; {c.name} has none")
        out.append(o)
    return out


def _finite(t, poses, cov, status):
    ok = np.isfinite(t) & np.isfinite(poses).all(axis=1)
    return t[ok], poses[ok], cov[ok], status[ok], int((~ok).sum())


def run_case(case: Case, params, *, budget_s: float | None = None) -> dict:
    """The localizer with ``params`` over ``case``: figures and times (see the module doc).

    ``localizer_s`` is the wall time inside ``Localizer.step``; ``run_s`` the whole call (set-up and
    scoring included). ``failed`` names why the run is penalised, when it is."""
    from vecloc.evaluation import evaluate
    from vecloc.localizer import Localizer

    t_start = time.perf_counter()
    n = case.n_scans
    t = np.empty(n)
    poses = np.full((n, 3), np.nan)
    cov = np.full((n, 3, 3), np.nan)
    status = np.empty(n, dtype=object)
    clock = time.perf_counter
    loc_s = 0.0
    failed = None
    k = 0
    try:
        loc = Localizer(case.map, params, init_pose=case.init)
        for scan in case.scans:
            t0 = clock()
            r = loc.step(scan)
            loc_s += clock() - t0
            t[k] = r.t
            poses[k] = r.pose
            cov[k] = r.cov
            status[k] = str(r.status)
            k += 1
            if budget_s is not None and loc_s > budget_s:
                failed = f"over the time budget of {budget_s:g} s after {k} of {n} scans"
                break
    except VeclocError as err:
        failed = f"{type(err).__name__}: {err}"
    t, poses, cov, status = t[:k], poses[:k], cov[:k], status[:k].astype(str)
    counts = dict(sorted(Counter(status.tolist()).items()))
    tf, pf, cf, sf, n_bad = _finite(t, poses, cov, status)
    out: dict = {
        "scans": n,
        "scans_run": k,
        "nonfinite_poses": n_bad,
        "status": counts,
        "localizer_s": loc_s,
        "time": loc_s / k * 1e3 if k else math.nan,
    }
    if failed is None and len(tf) == 0:
        failed = "no finite pose"
    if failed is None:
        ev = evaluate(
            tf,
            pf,
            est_cov=cf,
            status=sf,
            relations=case.relations,
            truth=case.truth,
            align="none",
            lost_m=LOST_M,
        )
        if ev.relations is not None:
            rel = ev.relations
            out["relation"] = float(rel.trans_error_m.mean()) if rel.n_used else math.nan
            out["relation_rot"] = float(rel.rot_error_deg.mean()) if rel.n_used else math.nan
            out["relations_used"] = rel.n_used
            if n_bad and case.relations is not None:
                # the relations a complete trajectory would use: judged on the times alone
                full = evaluate(t, np.nan_to_num(poses), relations=case.relations).relations
                assert full is not None
                if rel.n_used < MIN_RELATION_COVERAGE * full.n_used:
                    failed = f"relations cover {rel.n_used} of {full.n_used} (poses missing)"
            if rel.n_used == 0:
                failed = "no relation pairs up with the trajectory"
        if ev.absolute is not None:
            a = ev.absolute
            out["keyframe"] = float(a.position_error_m.mean()) if a.n_matched else math.nan
            # a truth sample without a pose (diverged, or still searching) is lost
            out["lost"] = int(a.lost.sum()) + (a.n_truth - a.n_matched if n_bad else 0)
            ins = a.inside_3sigma
            out["inside3sigma"] = float(ins.all(axis=1).mean()) if ins is not None and a.n_matched else 0.0
            out["truth_samples"] = a.n_truth
            if a.n_matched == 0:
                failed = "no truth sample pairs up with the trajectory"
        else:
            out["lost"] = counts.get("lost", 0)
    if failed is not None:
        out["failed"] = failed
        out |= PENALTY
        truth_n = len(case.truth[0]) if case.truth is not None else n
        out["lost"] = truth_n
    out["run_s"] = time.perf_counter() - t_start
    return out


def objective_values(per_case: Mapping[str, dict], weights: Mapping[str, float], objectives: Sequence[Objective]):
    """The value of each objective over the cases: the weighted mean of the per-case values
    (``lost``: the weighted sum; ``time``: localizer time over all scans run)."""
    values = []
    names = list(per_case)
    w = np.array([weights.get(n, 1.0) for n in names])
    for o in objectives:
        if o.name == "time":
            loc = sum(per_case[n]["localizer_s"] for n in names)
            k = sum(per_case[n]["scans_run"] for n in names)
            values.append(loc / k * 1e3 if k else math.inf)
            continue
        v = np.array([float(per_case[n].get(o.name, math.nan)) for n in names])
        if not np.isfinite(v).all():
            v = np.where(np.isfinite(v), v, PENALTY.get(o.name, 1e9))
        values.append(float((w * v).sum()) if o.name == "lost" else float((w * v).sum() / w.sum()))
    return values
