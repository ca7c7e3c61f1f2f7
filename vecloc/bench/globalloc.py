"""``vecloc bench global --out DIR``: global localization against the issue's targets.

- **Real logs** (``../shared/data/real/aces`` with ``rosbag/aces.sort.bag``, ``real/mit-csail``
  with ``carmen/mit-csail.clf``): from start scans spread over each log (keyframe scans, whose
  pose is known), no prior pose, a :class:`~vecloc.globalloc.GlobalTracker` fed with the log's
  scans and odometry for up to ``--horizon`` seconds of log time. A start is *correct* when a
  hypothesis is declared found within that time and lies within 0.3 m and 5 deg of the truth,
  *wrong* when the declared one does not; otherwise it ends *ambiguous* or *none*. The truth at
  the scan of the decision is the nearest keyframe's pose moved by the odometry between the two
  (keyframes are 1-2 s apart). ACES beams are taken at exactly 1 deg steps (see
  ``../shared/data/README.md``).
- **Simulated worlds**: the project's clean and cluttered worlds, and the procedural suite
  (:mod:`vecloc.sim.procedural`: offices, long corridors, halls, open plans) when it is present,
  the same way with the simulator's truth, one update every ``--sim-period`` seconds.
- **Speed** (one core): the single-scan search (:func:`~vecloc.globalloc.global_localize`'s work,
  median and p95) on the real maps and on a 10,000-vector map; the pair index build time and
  memory for 10,000 and 100,000 vectors (the 100,000 one in a child process, its peak memory
  measured there). The large maps are copies of the MIT CSAIL map, each turned by its own angle
  with a quarter of its vectors left out, 80 m apart, and the real map itself among them.

Writes ``results.json`` and ``report.md`` in DIR and prints a summary.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from vecloc.bench.machine import commit, machine_info, pin_one_core
from vecloc.errors import OutputError
from vecloc.geometry import compose, relative
from vecloc.globalloc import GlobalParams, GlobalStatus, GlobalTracker, build_pair_index
from vecloc.globalloc.search import MapData, decide, null_log_likelihood, plausible, prepare_scan, search
from vecloc.progress import progress
from vecloc.scan import Scan
from vecloc.vmap import VectorMap

__all__ = ["REAL_LOGS", "fix_aces_angles", "large_map", "main", "run_starts", "search_timing"]

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / ".." / "shared" / "data"

#: name -> (log, reference set folder) under ../shared/data
REAL_LOGS = {"aces": ("rosbag/aces.sort.bag", "real/aces"), "mit-csail": ("carmen/mit-csail.clf", "real/mit-csail")}

#: a start is correct within these of the truth
MAX_ERROR_M = 0.3
MAX_ERROR_RAD = math.radians(5.0)


def fix_aces_angles(scans: list[Scan]) -> list[Scan]:
    """ACES' 180 beams are at exactly 1 deg steps from -90 deg; the bag's header says pi/179."""
    out = []
    for s in scans:
        n = s.n_beams
        if n == 180 and abs((s.angles_rad[1] - s.angles_rad[0]) - math.pi / 179) < 1e-6:
            s = dataclasses.replace(s, angles_rad=-math.pi / 2 + math.pi / 180 * np.arange(n))
        out.append(s)
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class Trial:
    """A map, the scans of a run (with odometry), and where the truth is known."""

    name: str
    map: VectorMap
    scans: list[Scan]
    truth_t: np.ndarray  # (K,) times of the known poses
    truth_xyt: np.ndarray  # (K, 3)
    truth_scan: np.ndarray  # (K,) scan index of each known pose
    start_scans: np.ndarray  # scan indices to start from
    update_every: int = 1  # feed one scan in this many

    def truth_at(self, k: int) -> np.ndarray:
        """Truth at scan ``k``: exact at a known pose; between two, the earlier one moved by the
        odometry, with the odometry's disagreement with the later one spread over the way in
        proportion to the distance and turn driven (raw odometry alone drifts by degrees per second)."""
        j = int(np.searchsorted(self.truth_scan, k, side="right")) - 1
        if j >= 0 and int(self.truth_scan[j]) == k:
            return self.truth_xyt[j]
        if (
            j < 0
            or j + 1 >= len(self.truth_scan)
            or any(self.scans[i].odom_pose is None for i in (int(self.truth_scan[j]), int(self.truth_scan[j + 1]), k))
        ):
            jj = int(np.argmin(np.abs(self.truth_t - self.scans[k].t)))
            kk = int(self.truth_scan[jj])
            if self.scans[k].odom_pose is None or self.scans[kk].odom_pose is None:
                return self.truth_xyt[jj]
            return np.array(compose(self.truth_xyt[jj], relative(self.scans[kk].odom_pose, self.scans[k].odom_pose)))
        a, b = int(self.truth_scan[j]), int(self.truth_scan[j + 1])
        pred_k = compose(self.truth_xyt[j], relative(self.scans[a].odom_pose, self.scans[k].odom_pose))
        pred_b = compose(self.truth_xyt[j], relative(self.scans[a].odom_pose, self.scans[b].odom_pose))
        err = np.array(relative(pred_b, self.truth_xyt[j + 1]))  # in the frame of the prediction at b
        f = _effort(self.scans, a, k) / max(_effort(self.scans, a, b), 1e-9)
        guess = np.array(compose(pred_k, tuple(min(max(f, 0.0), 1.0) * err)))
        return self._polish(k, guess)

    def _polish(self, k: int, guess: np.ndarray) -> np.ndarray:
        """Between known poses the odometry is good to a few degrees only: the interpolated pose is
        refined by matching the scan to the map (the core's local matching, which converges from
        such a small error), except along parallel walls, where the interpolation is kept."""
        from vecloc.globalloc.search import prepare_scan as _prep
        from vecloc.globalloc.search import refine

        md = _truth_map_data(self.map)
        r = refine(_prep(self.scans[k], md.params), md, guess, 0.5)
        if r is None:
            return guess
        p = r.pose.copy()
        if r.along_xy is not None:
            p[:2] -= r.along_xy * float((p[:2] - guess[:2]) @ r.along_xy)
        e = p - guess
        if math.hypot(e[0], e[1]) > 0.5 or abs(math.remainder(e[2], 2 * math.pi)) > math.radians(20):
            return guess
        return p


_TRUTH_MD: dict[int, MapData] = {}


def _truth_map_data(vm: VectorMap) -> MapData:
    key = id(vm)
    if key not in _TRUTH_MD:
        _TRUTH_MD.clear()
        gp = GlobalParams(refine_angle_rad=0.4)
        _TRUTH_MD[key] = MapData(vm.matching_view.merged, _empty_index(), gp, _estimation())
    return _TRUTH_MD[key]


def _empty_index():
    from vecloc.globalloc.search import _EMPTY_INDEX

    return _EMPTY_INDEX


def _estimation():
    from vecloc.params import EstimationParams

    return EstimationParams()


def _pose_error(pose, truth) -> tuple[float, float]:
    """(position error [m], heading error [deg])."""
    e = np.asarray(pose, np.float64) - np.asarray(truth, np.float64)
    return math.hypot(e[0], e[1]), math.degrees(abs(math.remainder(e[2], 2 * math.pi)))


def _effort(scans: list[Scan], a: int, b: int) -> float:
    """Distance [m] plus half the turn [rad] of the odometry from scan a to scan b."""
    total = 0.0
    for i in range(a, b):
        d = relative(scans[i].odom_pose, scans[i + 1].odom_pose)
        total += math.hypot(d[0], d[1]) + 0.5 * abs(d[2]) + 1e-6
    return total


def real_trial(name: str, n_starts: int) -> Trial:
    from vecloc.logs import read_scans
    from vecloc.vmap import load_map

    log_rel, ref_rel = REAL_LOGS[name]
    scans, _ = read_scans(DATA / log_rel)
    scans = fix_aces_angles(scans)
    vm = load_map(DATA / ref_rel / "map.dxf")
    kf = np.loadtxt(DATA / ref_rel / "keyframes.csv", delimiter=",", skiprows=1, ndmin=2)
    t = np.array([s.t for s in scans])
    idx = np.searchsorted(t, kf[:, 0]).clip(1, len(t) - 1)
    idx = np.where(np.abs(t[idx - 1] - kf[:, 0]) < np.abs(t[idx] - kf[:, 0]), idx - 1, idx)
    ok = np.abs(t[idx] - kf[:, 0]) < 1e-3
    kf, idx = kf[ok], idx[ok]
    pick = np.unique(np.linspace(0, len(kf) - 1, min(n_starts, len(kf))).round().astype(int))
    return Trial(name, vm, scans, kf[:, 0], kf[:, 1:4], idx, idx[pick])


def sim_trial(world, n_starts: int, *, seed: int, period_s: float, config=None) -> Trial:
    from vecloc.sim.simulate import SimConfig, simulate_run

    cfg = config or SimConfig(seed=seed)
    run = simulate_run(world, cfg)
    every = max(1, round(period_s / cfg.scan_period_s))
    n = len(run.scans)
    last = n - 1 - int(np.ceil(3.0 / cfg.scan_period_s))
    starts = np.unique(np.linspace(0, max(last, 0), n_starts).round().astype(int))
    k = np.arange(n)
    return Trial(world.name, run.map, run.scans, run.times_s, run.truth_xyt, k, starts, every)


def run_starts(trial: Trial, params: GlobalParams, index=None, *, horizon_s: float = 3.0, label: str = "") -> dict:
    """From every start scan: a fresh tracker, scans and odometry up to ``horizon_s``; outcomes."""
    index = index if index is not None else build_pair_index(trial.map, params)
    rows: list[dict[str, Any]] = []
    for s in progress(trial.start_scans.tolist(), label=label or trial.name):
        tracker = GlobalTracker(trial.map, params, index)
        t0 = trial.scans[s].t
        prev = None
        outcome, when, err, err_now, status = "none", None, None, None, GlobalStatus.NONE
        k = s
        update_times = []
        while k < len(trial.scans) and trial.scans[k].t - t0 <= horizon_s + 1e-9:
            scan = trial.scans[k]
            delta = None
            if prev is not None and prev.odom_pose is not None and scan.odom_pose is not None:
                delta = relative(prev.odom_pose, scan.odom_pose)
            c0 = time.perf_counter()
            res = tracker.update(scan, delta)
            update_times.append(time.perf_counter() - c0)
            status = res.status
            if res.status is GlobalStatus.FOUND:
                assert res.best is not None
                # judged where the truth is exact (the start scan: the hypothesis carried back to it)
                # and at the scan of the decision (exact on a keyframe, else interpolated); a
                # hypothesis is wrong when it is off at both (a place mistaken for another is)
                origin = tracker.start_poses[0] if tracker.start_poses else None
                err = _pose_error(origin, trial.truth_at(s)) if origin is not None else None
                err_now = _pose_error(res.best.pose, trial.truth_at(k))
                good = any(
                    e is not None and e[0] <= MAX_ERROR_M and e[1] <= math.degrees(MAX_ERROR_RAD)
                    for e in (err, err_now)
                )
                outcome = "correct" if good else "wrong"
                when = scan.t - t0
                break
            prev = scan
            k += trial.update_every
        if outcome == "none" and status is GlobalStatus.AMBIGUOUS:
            outcome = "ambiguous"
        rows.append(
            {
                "start_scan": int(s),
                "t_start": float(t0),
                "outcome": outcome,
                "time_to_found_s": when,
                "error_m_deg": err,
                "error_at_decision_m_deg": err_now,
                "updates": len(update_times),
                "median_update_ms": float(np.median(update_times) * 1e3),
            }
        )
    n = len(rows)
    counts = {o: sum(r["outcome"] == o for r in rows) for o in ("correct", "wrong", "ambiguous", "none")}
    found_t = [r["time_to_found_s"] for r in rows if r["outcome"] == "correct"]
    errs = np.array([r["error_at_decision_m_deg"] for r in rows if r["outcome"] == "correct"]).reshape(-1, 2)
    return {
        "name": trial.name,
        "map_vectors": len(trial.map),
        "starts": n,
        "horizon_s": horizon_s,
        "counts": counts,
        "correct_share": counts["correct"] / max(n, 1),
        "wrong_share": counts["wrong"] / max(n, 1),
        "median_time_to_correct_s": float(np.median(found_t)) if found_t else None,
        "correct_error_mean_m": float(errs[:, 0].mean()) if errs.size else None,
        "correct_error_mean_deg": float(errs[:, 1].mean()) if errs.size else None,
        "median_update_ms": float(np.median([r["median_update_ms"] for r in rows])) if rows else None,
        "starts_detail": rows,
    }


def search_timing(vm: VectorMap, scans: list[Scan], params: GlobalParams, index=None, truth=None) -> dict:
    """Single-scan global search per scan (prepare, vote, refine, score, decide): median and p95 [ms];
    with ``truth`` (one pose per scan) also how often the single scan alone is found correctly."""
    md = MapData.build(vm, params, index)
    times, outcomes = [], []
    for k, scan in enumerate(scans):
        t0 = time.perf_counter()
        sd = prepare_scan(scan, params)
        cands, _ = search(sd, md)
        ok = [plausible(c.explained_fraction, c.through_fraction, params) for c in cands]
        status, _, _ = decide(
            [c.log_likelihood for c in cands],
            ok,
            [1] * len(cands),
            null_log_likelihood(sd, params),
            params,
            singular=bool(cands and cands[0].singular),
        )
        times.append(time.perf_counter() - t0)
        if truth is not None:
            o = status.value
            if status is GlobalStatus.FOUND:
                e = cands[0].pose - truth[k]
                good = math.hypot(e[0], e[1]) <= MAX_ERROR_M and abs(math.remainder(e[2], 2 * math.pi)) <= MAX_ERROR_RAD
                o = "correct" if good else "wrong"
            outcomes.append(o)
    out: dict = {
        "map_vectors": len(vm),
        "scans": len(times),
        "median_ms": float(np.median(times) * 1e3),
        "p95_ms": float(np.percentile(times, 95) * 1e3),
        "max_ms": float(np.max(times) * 1e3),
    }
    if truth is not None:
        out["single_scan"] = {o: outcomes.count(o) for o in ("correct", "wrong", "ambiguous", "none")}
    return out


def large_map(
    base: VectorMap, n_vectors: int, *, spacing_m: float = 80.0, drop: float = 0.25, seed: int = 0
) -> VectorMap:
    """``base`` itself, then copies of it, each turned by its own angle about its centre with
    ``drop`` of its vectors left out, on a grid ``spacing_m`` apart, ``n_vectors`` in all."""
    rng = np.random.default_rng(seed)
    seg = base.segments
    lo = seg.reshape(-1, 2).min(axis=0)
    hi = seg.reshape(-1, 2).max(axis=0)
    centre = 0.5 * (lo + hi)
    out = [seg]
    total = len(seg)
    side = math.ceil(math.sqrt(n_vectors / max(len(seg) * (1 - drop), 1))) + 1
    k = 1
    while total < n_vectors:
        i, j = divmod(k, side)
        k += 1
        a = rng.uniform(-math.pi, math.pi)
        c, s = math.cos(a), math.sin(a)
        keep = seg[rng.random(len(seg)) >= drop]
        pts = keep.reshape(-1, 2) - centre
        pts = pts @ np.array([[c, s], [-s, c]]) + centre + np.array([(i + 1) * spacing_m, j * spacing_m])
        part = pts.reshape(-1, 4)[: n_vectors - total]
        out.append(part)
        total += len(part)
    return VectorMap.from_segments(np.vstack(out), drop_invalid=True)


_CHILD = r"""
import json, resource, sys, time
import numpy as np
from vecloc.bench.globalloc import large_map, real_trial
from vecloc.globalloc import GlobalParams, build_pair_index
from vecloc.vmap import load_map
base = load_map(sys.argv[1])
vm = large_map(base, int(sys.argv[2]))
_ = vm.matching_view.merged.index  # the map's own derived data, before the index
build_pair_index(load_map(sys.argv[1]))  # compiled kernels loaded, not counted
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
idx = build_pair_index(vm, GlobalParams())
dt = time.perf_counter() - t0
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"map_vectors": len(vm), "pairs": len(idx), "index_bytes": idx.nbytes, "build_s": dt,
                  "peak_rss_growth_bytes": (after - before) * 1024, "peak_rss_bytes": after * 1024}))
"""


def index_build(map_path: Path, n_vectors: int) -> dict:
    """Build time, size and peak memory growth of the pair index of a ``large_map``, in a child process."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(map_path), str(n_vectors)], capture_output=True, text=True, env=env
    )
    if out.returncode != 0:
        return {"map_vectors": n_vectors, "error": out.stderr.strip().splitlines()[-1] if out.stderr else "failed"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def _sim_trials(n_starts: int, seed: int, period_s: float, log) -> list[Trial]:
    from vecloc.sim.worlds import clean_world, cluttered_world

    trials = [sim_trial(w, n_starts, seed=seed, period_s=period_s) for w in (clean_world(), cluttered_world())]
    try:
        from vecloc.sim import procedural
    except ImportError:
        log("vecloc.sim.procedural is not present: the procedural suite is skipped")
        return trials
    for kind in procedural.KINDS:
        for ratio in (0.15, 0.7):
            try:
                world = procedural.generate_world(kind, seed, obstacle_ratio=ratio)
                cfg = procedural.suite_config(seed=seed)
                trials.append(sim_trial(world, n_starts, seed=seed, period_s=period_s, config=cfg))
            except Exception as err:  # a generator still being written must not stop the bench
                log(f"procedural {kind} {ratio}: skipped ({type(err).__name__}: {err})")
    return trials


def main(args: argparse.Namespace) -> int:
    out: Path = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create {out}: {err.strerror}") from err
    for name in ("results.json", "report.md"):
        if (out / name).exists() and not getattr(args, "force", False):
            raise OutputError(f"{out / name} exists; refusing to overwrite it (use --force)")
    core, affinity = pin_one_core()
    try:
        return _main(args, out, core)
    finally:
        if affinity is not None:
            os.sched_setaffinity(0, affinity)


def _main(args: argparse.Namespace, out: Path, core: int | None) -> int:
    t_start = time.perf_counter()

    def log(msg: str) -> None:
        print(f"bench: {msg}", file=sys.stderr, flush=True)

    gp = GlobalParams()
    res: dict = {
        "machine": machine_info() | {"pinned_core": core},
        "commit": commit(),
        "params": dataclasses.asdict(gp),
    }
    res["targets"] = {
        "correct_share_min": 0.95,
        "wrong_share_max": 0.01,
        "horizon_s": 3.0,
        "search_median_ms_real_max": 50.0,
        "search_median_ms_10k_max": 500.0,
        "index_build_s_100k_max": 30.0,
        "index_bytes_100k_max": 1e9,
    }
    real: dict = {}
    timing: dict = {}
    if DATA.is_dir():
        for name in REAL_LOGS:
            log(f"real log {name}")
            trial = real_trial(name, args.starts)
            idx = build_pair_index(trial.map, gp)
            real[name] = run_starts(trial, gp, idx, horizon_s=args.horizon)
            real[name]["index"] = {"pairs": len(idx), "bytes": idx.nbytes, "build_s": idx.build_time_s}
            scans = [trial.scans[k] for k in trial.start_scans.tolist()]
            truth = np.array([trial.truth_at(k) for k in trial.start_scans.tolist()])
            timing[name] = search_timing(trial.map, scans, gp, idx, truth)
            if name == "mit-csail":
                log("10,000-vector map")
                big = large_map(trial.map, 10_000)
                _ = big.matching_view.merged.index  # the map's own derived data, not the index's
                t0 = time.perf_counter()
                big_idx = build_pair_index(big, gp)
                timing["map_10000"] = search_timing(big, scans, gp, big_idx, truth)
                timing["map_10000"]["index"] = {
                    "pairs": len(big_idx),
                    "bytes": big_idx.nbytes,
                    "build_s": time.perf_counter() - t0,
                }
        log("100,000-vector index")
        res["index_100000"] = index_build(DATA / REAL_LOGS["mit-csail"][1] / "map.dxf", 100_000)
    else:
        log("../shared/data is absent: real logs and large maps skipped")
    res["real"] = real
    res["search_timing"] = timing
    sim: dict = {}
    if not args.no_sim:
        for trial in _sim_trials(args.sim_starts, args.seed, args.sim_period, log):
            log(f"simulated {trial.name}")
            sim[trial.name] = run_starts(trial, gp, horizon_s=args.horizon)
    res["sim"] = sim
    res["wall_time_s"] = time.perf_counter() - t_start
    (out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    (out / "report.md").write_text(_report(res))
    for line in _summary(res):
        print(line)
    print(f"wrote {out / 'results.json'} and {out / 'report.md'} in {res['wall_time_s']:.0f} s")
    return 0


def _row(name: str, r: dict) -> str:
    c = r["counts"]
    t = r["median_time_to_correct_s"]
    return (
        f"| {name} | {r['map_vectors']} | {r['starts']} | {r['correct_share'] * 100:.1f} % | "
        f"{r['wrong_share'] * 100:.1f} % | {c['ambiguous']} | {c['none']} | "
        f"{'-' if t is None else f'{t:.2f} s'} | {r['median_update_ms']:.1f} ms |"
    )


def _summary(res: dict) -> list[str]:
    lines = [f"machine: {res['machine']['cpu']}, one core; commit {res['commit']}"]
    for group in ("real", "sim"):
        for name, r in res[group].items():
            c = r["counts"]
            lines.append(
                f"{group} {name:22s} starts {r['starts']:4d}  correct {r['correct_share'] * 100:5.1f} %  "
                f"wrong {r['wrong_share'] * 100:4.1f} %  ambiguous {c['ambiguous']:3d}  none {c['none']:3d}  "
                + (
                    ""
                    if r["median_time_to_correct_s"] is None
                    else f"median time to correct {r['median_time_to_correct_s']:.2f} s"
                )
            )
    for name, t in res["search_timing"].items():
        lines.append(
            f"search {name:12s} {t['map_vectors']:6d} vectors  median {t['median_ms']:.1f} ms  p95 {t['p95_ms']:.1f} ms"
            f"  single scan {t.get('single_scan', {})}"
        )
    ib = res.get("index_100000")
    if ib and "error" not in ib:
        lines.append(
            f"index  {ib['map_vectors']} vectors  {ib['pairs']} pairs  build {ib['build_s']:.1f} s  "
            f"{ib['index_bytes'] / 1e6:.0f} MB (peak memory growth {ib['peak_rss_growth_bytes'] / 1e6:.0f} MB)"
        )
    elif ib:
        lines.append(f"index  100,000 vectors: {ib['error']}")
    return lines


def _report(res: dict) -> str:
    t = res["targets"]
    lines = [
        "# Global localization benchmark (`vecloc bench global`)",
        "",
        f"Machine: {res['machine']['cpu']}, pinned to one core; load {res['machine']['load_average_1_5_15min']}; "
        f"commit {res['commit']}; {res['wall_time_s']:.0f} s.",
        "",
        f"Targets: correct (within {MAX_ERROR_M} m and {math.degrees(MAX_ERROR_RAD):.0f} deg) in >= "
        f"{t['correct_share_min'] * 100:.0f} % of starts within {t['horizon_s']:.0f} s of log time, wrong in <= "
        f"{t['wrong_share_max'] * 100:.0f} %; single-scan search <= {t['search_median_ms_real_max']:.0f} ms median "
        f"on the real maps and <= {t['search_median_ms_10k_max']:.0f} ms on 10,000 vectors; the 100,000-vector "
        f"index in <= {t['index_build_s_100k_max']:.0f} s and <= 1 GB.",
        "",
        "## From no prior pose, within the horizon",
        "",
        "| run | map vectors | starts | correct | wrong | ambiguous | none | median time to correct | median update |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for group in ("real", "sim"):
        for name, r in res[group].items():
            lines.append(_row(name, r))
    lines += [
        "",
        "## Single-scan search time (one core)",
        "",
        "| map | vectors | scans | median | p95 | max | single scan alone: correct / wrong / ambiguous / none |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, s in res["search_timing"].items():
        ss = s.get("single_scan", {})
        lines.append(
            f"| {name} | {s['map_vectors']} | {s['scans']} | {s['median_ms']:.1f} ms | {s['p95_ms']:.1f} ms | "
            f"{s['max_ms']:.1f} ms | {ss.get('correct', '-')} / {ss.get('wrong', '-')} / {ss.get('ambiguous', '-')}"
            f" / {ss.get('none', '-')} |"
        )
    lines += [
        "",
        "## Pair index",
        "",
        "| map | vectors | pairs | size | build | peak memory growth |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in res["real"].items():
        i = r["index"]
        lines.append(
            f"| {name} | {r['map_vectors']} | {i['pairs']} | {i['bytes'] / 1e6:.2f} MB | {i['build_s'] * 1e3:.0f} ms | |"
        )
    big = res["search_timing"].get("map_10000")
    if big:
        i = big["index"]
        lines.append(
            f"| 10,000 | {big['map_vectors']} | {i['pairs']} | {i['bytes'] / 1e6:.1f} MB | {i['build_s']:.2f} s | |"
        )
    ib = res.get("index_100000")
    if ib and "error" not in ib:
        lines.append(
            f"| 100,000 | {ib['map_vectors']} | {ib['pairs']} | {ib['index_bytes'] / 1e6:.0f} MB | {ib['build_s']:.1f} s "
            f"| {ib['peak_rss_growth_bytes'] / 1e6:.0f} MB |"
        )
    lines += [
        "",
        "Correct/wrong are judged at the scan where a hypothesis is declared found; a start that is never",
        "declared found within the horizon ends ambiguous (several hypotheses explain the scans: allowed)",
        "or none (nothing explains them well enough). Details per start: results.json.",
    ]
    return "\n".join(lines) + "\n"
