"""``vecloc bench tune --out DIR``: how fast ``vecloc tune`` runs trials, and whether its sets generalize.

- ``throughput``: the same sequence of parameter sets (a seeded random sampler over the default
  space, global search when lost switched off) on the MIT CSAIL log (1,988 scans, about a second a trial), run by 1 and 2 local worker
  processes and by 1 and 2 Ray actors on a local Ray; trials per minute over the whole run (start-up
  included) and after the first result, and the share of the workers' time spent outside
  ``Localizer.step`` (start-up, loading, warm-up, sending, scoring, idle while the driver asks).
- ``real``: tuned on aces (its first 3,000 of 7,374 scans) with its relations (objective: relation
  error), the chosen set scored on mit-csail; and the reverse (tuned on the whole mit-csail log,
  scored on the whole aces log). Figures of the defaults and of the chosen set on both logs.
- ``sim``: tuned on four worlds of the simulated suite (``vecloc bench robustness``: one of each
  kind, seeds 0), scored on four others (seeds 1), 1,500 scans each, objective: keyframe (truth)
  error.

The machine is shared: the load average is recorded before and after each measurement. Writes
``DIR/results.json``, ``DIR/report.md`` and the studies (``DIR/studies/*.db``); prints a summary.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from vecloc.atomic import AtomicFile
from vecloc.bench.machine import commit, machine_info
from vecloc.errors import LogError, OutputError
from vecloc.evaluation import json_clean
from vecloc.params import LocalizerParams

__all__ = ["TARGETS", "main"]

PARTS = ("throughput", "real", "sim")
TARGETS = {
    "local_speedup": 1.8,  # trials/min with 2 local workers over 1
    "ray_speedup": 1.6,  # with 2 Ray actors over 1
    "overhead": 0.10,  # share of the workers' time outside the localizer
}
#: throughput runs: no global search when lost, so that a trial's cost is the tracking's, not the
#: relocalizer's (which paces itself by the log's duration and would make the trials' costs differ by 30x)
THROUGHPUT_BASE = LocalizerParams().replace("tracking", relocalize=False)
#: aces is tuned on its first scans (a trial on the whole log takes 10-50 s here); it is held out whole
ACES_TUNE_SCANS = 3000
#: quality studies: a run 2.5 times slower than the defaults' is stopped (a set that gets lost)
QUALITY_BUDGET_FACTOR = 2.5
SIM_SCANS = 1500
SIM_TUNE = (("office", 0, 0.15), ("corridor", 0, 0.70), ("hall", 0, 0.15), ("openplan", 0, 0.70))
SIM_TEST = (("office", 1, 0.70), ("corridor", 1, 0.15), ("hall", 1, 0.70), ("openplan", 1, 0.15))


def _load() -> list[float]:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return []


def _log(msg: str) -> None:
    print(f"bench: {msg}", file=sys.stderr, flush=True)


def _ref(data: Path, name: str, max_scans: int | None = None):
    from vecloc.bench.real import find_reference_sets
    from vecloc.tuning import CaseSpec

    ref = find_reference_sets(data, [name])[0]
    return CaseSpec(
        name, log=ref.log, map=ref.map, relations=ref.relations, truth=ref.keyframes, init=ref.init, max_scans=max_scans
    )


def _fresh(path: Path) -> str:
    for p in (path, path.with_name(path.name + "-wal"), path.with_name(path.name + "-shm")):
        p.unlink(missing_ok=True)
    return f"sqlite:///{path}"


def _throughput(data: Path, studies: Path, n_trials: int, *, ray_too: bool, repeats: int = 2) -> dict:
    """Each back-end ``repeats`` times, alternating 1 and 2 workers (a load that comes and goes on the
    shared machine then hits both); the best run of each counts, as timeit takes the fastest."""
    from vecloc.tuning import TuneConfig, load_case, tune
    from vecloc.tuning.workers import ray_connect

    spec = _ref(data, "mit-csail")
    case = load_case(spec)
    tries: dict[str, list[dict]] = {}
    errors: dict[str, str] = {}
    backends = ["local"] + (["ray"] if ray_too else [])
    for backend in backends:
        if backend == "ray":
            try:
                ray_connect("local", num_cpus=2)
            except Exception as err:  # Ray missing or not starting: the local figures stand alone
                errors["ray-1"] = errors["ray-2"] = str(err)
                continue
        for rep in range(repeats):
            for k in (1, 2):
                name = f"{backend}-{k}"
                cfg = TuneConfig(
                    cases=(spec,),
                    storage=_fresh(studies / f"throughput-{name}.db"),
                    study_name=name,
                    n_trials=n_trials,
                    sampler="random",  # the same sets in the same order for every back-end
                    seed=1,
                    workers=k,
                    ray="local" if backend == "ray" else None,
                    base=THROUGHPUT_BASE,
                )
                load_before = _load()
                _log(f"throughput: {name} ({rep + 1}/{repeats}), {n_trials} trials on mit-csail (load {load_before})")
                res = tune(cfg, cases=[case])
                r = res["run"] | {"load_before": load_before, "load_after": _load()}
                tries.setdefault(name, []).append(r)
                _log(
                    f"throughput: {name}: {r['trials_per_min']:.1f} trials/min "
                    f"({r['trials_per_min_after_first']:.1f} after the first), overhead {100 * r['overhead']:.1f} %"
                )
    if ray_too:
        import contextlib

        with contextlib.suppress(Exception):
            import ray

            ray.shutdown()
    runs: dict[str, dict] = {n: {"error": e} for n, e in errors.items()}
    for name, rs in tries.items():
        best = max(rs, key=lambda r: r["trials_per_min"])
        runs[name] = best | {"all_trials_per_min": [r["trials_per_min"] for r in rs]}

    def ratio(a: str, b: str, key: str) -> float:
        ra, rb = runs.get(a, {}), runs.get(b, {})
        if key not in ra or key not in rb or not rb[key]:
            return math.nan
        return ra[key] / rb[key]

    return {
        "log": str(spec.log),
        "trials": n_trials,
        "repeats": repeats,
        "runs": runs,
        "local_speedup": ratio("local-2", "local-1", "trials_per_min"),
        "local_speedup_after_first": ratio("local-2", "local-1", "trials_per_min_after_first"),
        "ray_speedup": ratio("ray-2", "ray-1", "trials_per_min"),
        "ray_speedup_after_first": ratio("ray-2", "ray-1", "trials_per_min_after_first"),
        # CPU time per trial with 1 worker over that with 2: 1.0 when two workers do not slow each
        # other down; the wall-clock speed-up can then only fall short for want of free cores
        "local_cpu_ratio": ratio("local-1", "local-2", "cpu_s_per_trial"),
        "ray_cpu_ratio": ratio("ray-1", "ray-2", "cpu_s_per_trial"),
    }


def _quality(cfg_cases, holdout, studies: Path, name: str, n_trials: int, objective: str) -> dict:
    from vecloc.tuning import TuneConfig, tune

    cfg = TuneConfig(
        cases=tuple(cfg_cases),
        holdout=tuple(holdout),
        storage=_fresh(studies / f"{name}.db"),
        study_name=name,
        n_trials=n_trials,
        objectives=(objective,),
        workers=2,
        seed=0,
        budget_factor=QUALITY_BUDGET_FACTOR,
    )
    load_before = _load()
    _log(f"{name}: {n_trials} trials on {', '.join(c.name for c in cfg_cases)} (load {load_before})")
    res = tune(cfg, log=_log)
    out: dict[str, Any] = {
        k: res.get(k) for k in ("study", "run", "best", "importance", "figures_cases", "figures_holdout")
    }
    out["load_before"], out["load_after"] = load_before, _load()
    out["objective"] = objective

    def mean(figs: dict, label: str) -> float:
        v = [f[label][objective] for f in figs.values() if label in f and objective in f[label]]
        return float(sum(v) / len(v)) if v else math.nan

    fc, fh = res.get("figures_cases") or {}, res.get("figures_holdout") or {}
    out["tuned_defaults"], out["tuned_chosen"] = mean(fc, "defaults"), mean(fc, "chosen")
    out["held_defaults"], out["held_chosen"] = mean(fh, "defaults"), mean(fh, "chosen")
    out["better_on_tuned"] = out["tuned_chosen"] < out["tuned_defaults"]
    out["no_worse_held_out"] = out["held_chosen"] <= out["held_defaults"]
    _log(
        f"{name}: tuned {out['tuned_defaults']:.4f} -> {out['tuned_chosen']:.4f}, held out "
        f"{out['held_defaults']:.4f} -> {out['held_chosen']:.4f} ({objective})"
    )
    return out


def _mark(ok) -> str:
    return "met" if ok is True else ("missed" if ok is False else "n/a")


def _f(v, d: int = 4) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{d}f}"


def _report(res: dict) -> str:
    m = res["machine"]
    lines = [
        "<!-- Generated by `vecloc bench tune --out DIR`. -->",
        "",
        "# vecloc bench tune",
        "",
        f"Machine: {m['cpu']} ({m['cores']} cores, shared with other work), Python {m['python']}; "
        f"commit {res['commit']}; wall time {res['wall_time_s']:.0f} s. Load averages (1, 5, 15 min) "
        "are given per measurement: the figures are only as steady as the machine was.",
    ]
    tp = res.get("throughput")
    if tp:
        lines += [
            "",
            "## Throughput and overhead",
            "",
            f"The same {tp['trials']} parameter sets (seeded random sampler, default space; global search when "
            f"lost switched off, so every trial costs about the same) on `{tp['log']}`; each back-end run "
            f"{tp.get('repeats', 1)} times, 1 and 2 workers in turn, the fastest run shown (all runs' trials/min "
            "in the last column).",
            "",
            "| back-end | trials | wall [s] | trials/min | after the first | start-up per worker [s] | outside the "
            "localizer: of the workers' time / inside the trials | CPU / wall per trial in a worker [s] | load before -> after "
            "| all runs [trials/min] |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, r in tp["runs"].items():
            if "error" in r:
                lines.append(f"| {name} | {r['error']} | | | | | | | | |")
                continue
            st = ", ".join(f"{v:.1f}" for v in r["worker_startup_s"])
            lines.append(
                f"| {name} | {r['trials']} | {r['wall_s']:.1f} | {r['trials_per_min']:.1f} | "
                f"{r['trials_per_min_after_first']:.1f} | {st} | {100 * r['overhead']:.1f} % / "
                f"{100 * r['overhead_in_worker']:.2f} % | {_f(r.get('cpu_s_per_trial'), 2)} / "
                f"{_f(r.get('wall_s_per_trial_in_worker'), 2)} | {r['load_before']} -> {r['load_after']} | "
                + ", ".join(f"{v:.1f}" for v in r.get("all_trials_per_min", []))
                + " |"
            )
        lines += [
            "",
            f"Speed-up with 2 local workers: {_f(tp['local_speedup'], 2)}x ({_f(tp['local_speedup_after_first'], 2)}x "
            f"after the first result; target >= {TARGETS['local_speedup']}x). With 2 Ray actors: "
            f"{_f(tp['ray_speedup'], 2)}x ({_f(tp['ray_speedup_after_first'], 2)}x; target >= {TARGETS['ray_speedup']}x). "
            f"CPU time per trial, 1 worker over 2: {_f(tp.get('local_cpu_ratio'), 2)} (local), "
            f"{_f(tp.get('ray_cpu_ratio'), 2)} (Ray): 1.0 means the two workers do not slow each other down, so a "
            "speed-up short of 2x is the other work on the machine taking the second core.",
        ]
    for key, title in (
        ("aces_to_mit", "Tuned on aces, held out: mit-csail"),
        ("mit_to_aces", "Tuned on mit-csail, held out: aces"),
        ("sim", "Simulated suite: tuned on four worlds, held out: four others"),
    ):
        q = res.get(key)
        if not q:
            continue
        run = q.get("run") or {}
        lines += [
            "",
            f"## {title}",
            "",
            f"Objective {q['objective']}; {q['study']['finished']} trials, {run.get('wall_s', 0):.0f} s on "
            f"{run.get('workers', '?')} workers; chosen trial {q['best']['number'] if q['best'] else '-'}; load "
            f"{q['load_before']} -> {q['load_after']}.",
            "",
            "| log | | defaults | chosen |",
            "|---|---|---|---|",
        ]
        for group, figs in (("tuned on", q.get("figures_cases") or {}), ("held out", q.get("figures_holdout") or {})):
            for name, by in figs.items():
                for k in ("relation", "keyframe", "lost", "inside3sigma"):
                    if k in by.get("defaults", {}):
                        d, c = by["defaults"][k], by.get("chosen", {}).get(k)
                        lines.append(f"| {name} ({group}) | {k} | {_f(d)} | {_f(c)} |")
        imp = q.get("importance") or {}
        if imp and "error" not in imp:
            top = sorted(next(iter(imp.values())).items(), key=lambda kv: -kv[1])[:5]
            lines += ["", "Most important: " + ", ".join(f"`{k}` {v:.2f}" for k, v in top) + "."]
    lines += ["", "## Targets", "", "| target | figure | |", "|---|---|---|"]
    for t in res["targets"]:
        lines.append(f"| {t['target']} | {t['figure']} | {_mark(t['met'])} |")
    return "\n".join(lines) + "\n"


def _targets(res: dict) -> list[dict]:
    out = []
    tp = res.get("throughput")
    if tp:
        out.append(
            {
                "target": f"2 local workers >= {TARGETS['local_speedup']}x the trials/min of 1",
                "figure": f"{_f(tp['local_speedup'], 2)}x ({_f(tp['local_speedup_after_first'], 2)}x after the first)",
                "met": None
                if math.isnan(tp["local_speedup"])
                else bool(tp["local_speedup"] >= TARGETS["local_speedup"]),
            }
        )
        out.append(
            {
                "target": f"2 Ray actors >= {TARGETS['ray_speedup']}x the trials/min of 1",
                "figure": f"{_f(tp['ray_speedup'], 2)}x ({_f(tp['ray_speedup_after_first'], 2)}x after the first)",
                "met": None if math.isnan(tp["ray_speedup"]) else bool(tp["ray_speedup"] >= TARGETS["ray_speedup"]),
            }
        )
        worst = max((r["overhead"] for r in tp["runs"].values() if "overhead" in r), default=math.nan)
        out.append(
            {
                "target": f"time outside the localizer <= {100 * TARGETS['overhead']:.0f} % (worst back-end)",
                "figure": f"{100 * worst:.1f} %",
                "met": None if math.isnan(worst) else bool(worst <= TARGETS["overhead"]),
            }
        )
    for key, label in (("aces_to_mit", "aces -> mit-csail"), ("mit_to_aces", "mit-csail -> aces"), ("sim", "sim")):
        q = res.get(key)
        if not q:
            continue
        out.append(
            {
                "target": f"{label}: better on the log(s) tuned on",
                "figure": f"{_f(q['tuned_defaults'])} -> {_f(q['tuned_chosen'])} ({q['objective']})",
                "met": bool(q["better_on_tuned"]),
            }
        )
        out.append(
            {
                "target": f"{label}: held out no worse than the defaults",
                "figure": f"{_f(q['held_defaults'])} -> {_f(q['held_chosen'])} ({q['objective']})",
                "met": bool(q["no_worse_held_out"]),
            }
        )
    return out


def main(args: argparse.Namespace) -> int:
    """``args``: out, data, parts, trials, sim_trials, throughput_trials, no_ray, force."""
    from vecloc.tuning import world_spec

    t_start = time.perf_counter()
    data = Path(args.data) if getattr(args, "data", None) else Path.cwd() / ".." / "shared" / "data"
    parts = tuple(getattr(args, "parts", None) or PARTS)
    if any(p in parts for p in ("throughput", "real")) and not data.is_dir():
        raise LogError(f"data folder {data} does not exist; give it with --data DIR")
    out = Path(args.out)
    force = bool(getattr(args, "force", False))
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file; give a folder")
    for p in (out / "results.json", out / "report.md"):
        if p.exists() and not force:
            raise OutputError(f"{p} exists; refusing to overwrite it (use --force or another --out)")
    studies = out / "studies"
    try:
        studies.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create {out}: {err.strerror}") from err
    res: dict = {"machine": machine_info(), "commit": commit(), "parts": list(parts), "targets_def": TARGETS}
    if "throughput" in parts:
        res["throughput"] = _throughput(
            data,
            studies,
            int(args.throughput_trials),
            ray_too=not getattr(args, "no_ray", False),
            repeats=int(getattr(args, "repeats", 2)),
        )
    if "real" in parts:
        aces_part, aces, mit = _ref(data, "aces", ACES_TUNE_SCANS), _ref(data, "aces"), _ref(data, "mit-csail")
        n = int(args.trials)
        res["aces_to_mit"] = _quality([aces_part], [mit], studies, "aces-to-mit", n, "relation")
        res["mit_to_aces"] = _quality([mit], [aces], studies, "mit-to-aces", n, "relation")
    if "sim" in parts:
        tune_w = [world_spec(k, s, r, max_scans=SIM_SCANS) for k, s, r in SIM_TUNE]
        test_w = [world_spec(k, s, r, max_scans=SIM_SCANS) for k, s, r in SIM_TEST]
        res["sim"] = _quality(tune_w, test_w, studies, "sim-half", int(args.sim_trials), "keyframe")
    res["wall_time_s"] = time.perf_counter() - t_start
    res["targets"] = _targets(res)
    with AtomicFile(out / "results.json", overwrite=force) as fh:
        fh.fh.write(json.dumps(json_clean(res), indent=2, default=str) + "\n")
    with AtomicFile(out / "report.md", overwrite=force) as fh:
        fh.fh.write(_report(res))
    for t in res["targets"]:
        print(f"{t['target']}: {t['figure']} ({_mark(t['met'])})")
    _log(f"wrote {out / 'results.json'} and {out / 'report.md'} in {res['wall_time_s']:.0f} s")
    return 0
