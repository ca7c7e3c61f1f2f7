"""``vecloc bench real --out DIR``: the localizer on the real logs that have a reference map.

For every reference set ``<data>/real/NAME/`` (``map.dxf``, ``keyframes.csv``, ``init.txt``) with
its raw log and relation file (aces: ``rosbag/aces.sort.bag``, ``rosbag/aces.relations``;
mit-csail: ``carmen/mit-csail.clf``, ``carmen/mit-csail.relations``), three trajectories are scored
with :func:`vecloc.evaluation.evaluate`:

- ``tracker``: :class:`~vecloc.localizer.Localizer` with default parameters, from ``init.txt``;
- ``tracker_no_odometry``: the same log with every scan's odometry removed (issue 17);
- ``raw_odometry``: the log's odometry, aligned by its pose at the first keyframe (the floor).

Figures: relation error of Kuemmerle et al. 2009 (mean/std, m and deg), keyframe error (mean,
median, p95, max, lost > 0.5 m, share inside the reported 3 sigma), status counts, per-scan time
(median, p99, max, on one core), and the time windows where a run struggles. Writes
``DIR/results.json``, ``DIR/report.md`` and ``DIR/figures/*.png``; prints a summary.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vecloc.atomic import AtomicFile
from vecloc.bench.machine import commit, machine_info, pin_one_core
from vecloc.errors import EstimationError, LogError, OutputError
from vecloc.evaluation import (
    AbsoluteErrors,
    Evaluation,
    absolute_errors,
    bad_windows,
    evaluate,
    json_clean,
    merge_windows,
)
from vecloc.io.trajectory import Trajectory, odometry_trajectory, read_relations, read_trajectory

__all__ = ["KNOWN_SETS", "ReferenceSet", "find_reference_sets", "finite_rows", "main", "run_tracker", "struggles"]

#: log and relation file of each reference set, relative to the data folder
KNOWN_SETS = {
    "aces": ("rosbag/aces.sort.bag", "rosbag/aces.relations"),
    "mit-csail": ("carmen/mit-csail.clf", "carmen/mit-csail.relations"),
}
RUNS = ("tracker", "tracker_no_odometry", "raw_odometry")
#: a keyframe error above this starts a "struggle" window [m]
STRUGGLE_ERROR_M = 0.2
#: statuses that start a struggle window when they last at least STRUGGLE_STATUS_S
STRUGGLE_STATUSES = ("lost", "rejected")
STRUGGLE_STATUS_S = 2.0
#: struggle windows closer than this are joined [s]
STRUGGLE_GAP_S = 2.0
LOST_M = 0.5
#: restarted runs without odometry (``--restarts``): one from the keyframe truth every this much log time [s] ...
RESTART_EVERY_S = 50.0
#: ... each this long [s]
RESTART_LENGTH_S = 120.0
#: relations are also summarised apart below and above this duration [s]
RELATION_SPLIT_S = 10.0


@dataclass(frozen=True)
class ReferenceSet:
    """One real log with its map, keyframe truth, start pose and relations."""

    name: str
    log: Path
    relations: Path
    map: Path
    keyframes: Path
    init: tuple[float, float, float]


def _read_init(path: Path) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in path.read_text().strip().split(","))
    except (OSError, ValueError) as err:
        raise LogError(f"{path}: expected X,Y,THETA (m, m, rad)") from err
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise LogError(f"{path}: expected X,Y,THETA (m, m, rad)")
    return vals  # type: ignore[return-value]


def find_reference_sets(data_dir: str | os.PathLike[str], names: list[str] | None = None) -> list[ReferenceSet]:
    """Every ``<data>/real/NAME/`` with a map (``map.dxf`` or ``map.json``), ``keyframes.csv``, ``init.txt``
    and a log and relation file named in :data:`KNOWN_SETS`; ``names`` picks some of them."""
    data = Path(data_dir)
    real = data / "real"
    if not real.is_dir():
        raise LogError(f"no reference sets: {real} is not a folder (give the data folder with --data)")
    sets = []
    for d in sorted(p for p in real.iterdir() if p.is_dir()):
        if names and d.name not in names:
            continue
        if d.name not in KNOWN_SETS:
            print(f"bench: {d} skipped: no log is known for it", file=sys.stderr)
            continue
        log_rel, rel_rel = KNOWN_SETS[d.name]
        files = {"log": data / log_rel, "relations": data / rel_rel}
        map_path = next((d / n for n in ("map.dxf", "map.json") if (d / n).is_file()), d / "map.dxf")
        files |= {"map": map_path, "keyframes": d / "keyframes.csv", "init": d / "init.txt"}
        missing = [str(p) for p in files.values() if not p.is_file()]
        if missing:
            raise LogError(f"reference set {d.name} is incomplete: {', '.join(missing)} missing")
        sets.append(
            ReferenceSet(
                d.name, files["log"], files["relations"], files["map"], files["keyframes"], _read_init(files["init"])
            )
        )
    if names:
        unknown = sorted(set(names) - {s.name for s in sets})
        if unknown:
            raise LogError(f"no reference set named {', '.join(unknown)} in {real}")
    if not sets:
        raise LogError(f"no usable reference set in {real}")
    return sets


def run_tracker(
    vector_map, scans, init_pose, *, label: str = "", step_times: np.ndarray | None = None
) -> tuple[Trajectory, np.ndarray]:
    """The localizer with default parameters through ``scans``; the trajectory and per-scan times [s]
    of steps 1-3 (``process_scan``). ``step_times`` (len(scans),), if given, receives the wall time
    of each whole step [s]: with the prediction (without odometry, the scan-to-scan match), the
    checks and any relocalization."""
    from vecloc.localizer import Localizer
    from vecloc.progress import progress

    # warm up (kernels compiled or loaded from the cache) so that no per-scan time includes it
    warm = Localizer(vector_map, None, init_pose=init_pose)
    for scan in scans[:30]:
        warm.step(scan)
    loc = Localizer(vector_map, None, init_pose=init_pose)
    n = len(scans)
    t = np.empty(n)
    poses = np.empty((n, 3))
    cov = np.empty((n, 3, 3))
    status = []
    times = np.empty(n)
    for k, scan in enumerate(progress(scans, label=label)):
        c0 = time.perf_counter()
        r = loc.step(scan)
        if step_times is not None:
            step_times[k] = time.perf_counter() - c0
        t[k] = r.t
        poses[k] = r.pose
        cov[k] = r.cov
        status.append(str(r.status.value if hasattr(r.status, "value") else r.status))
        times[k] = r.timings_s.get("total", float("nan"))
    return Trajectory(t, poses, cov, np.asarray(status, dtype=str), source=label), times


def restarted_runs(
    vector_map,
    scans,
    truth: Trajectory,
    *,
    every_s: float = RESTART_EVERY_S,
    length_s: float = RESTART_LENGTH_S,
    lost_m: float = LOST_M,
    label: str = "",
) -> dict:
    """The localizer without odometry started afresh from the keyframe truth every ``every_s`` of log
    time, each run ``length_s`` long: how often and how soon tracking from the scans alone is lost.

    One run over a whole log is a poor judge of tracking without odometry: after its first loss,
    what follows hangs on where a relocalization happened to land, and a small change early on moves
    every later figure. Many short runs from known poses are each a fresh trial. Returns the totals
    (keyframes, mean and median error, lost keyframes and their share, runs never lost, the median
    time to the first lost keyframe over the runs that were lost) and one row per run."""
    from vecloc.localizer import Localizer
    from vecloc.progress import progress

    bare = [dataclasses.replace(s, odom_pose=None) for s in scans]
    t_scan = np.array([s.t for s in bare])
    kt, kp = np.asarray(truth.t_s), np.asarray(truth.poses)
    if not len(bare) or not len(kt):
        raise EstimationError("restarted runs need scans and keyframes")
    # a run needs half its length of log left (a log shorter than that gets one run)
    starts = np.arange(t_scan[0], max(t_scan[-1] - 0.5 * length_s, t_scan[0] + 1e-9), every_s)
    rows, errors = [], []
    for t_a in progress(starts, label=label):
        j = int(np.searchsorted(kt, t_a))
        if j >= len(kt) or kt[j] > t_a + every_s:
            continue  # no keyframe to start from before the next start (the robot stood, or the log ends)
        k0 = int(np.argmin(np.abs(t_scan - kt[j])))
        loc = Localizer(vector_map, None, init_pose=kp[j])
        t_end = t_scan[k0] + length_s
        t, poses = [], []
        for scan in bare[k0:]:
            if scan.t > t_end:
                break
            r = loc.step(scan)
            t.append(r.t)
            poses.append(r.pose)
        t_arr, p_arr = np.asarray(t), np.asarray(poses)
        m = (kt > kt[j]) & (kt <= t_arr[-1])
        if not m.any():
            continue
        # the bench's own pairing of keyframes and estimates; a keyframe whose estimate diverged
        # (non-finite) counts as lost
        ok = np.isfinite(p_arr).all(axis=1)
        err = np.full(int(m.sum()), np.inf)
        if ok.any():
            ab = absolute_errors(t_arr[ok], p_arr[ok], kt[m], kp[m], lost_m=lost_m)
            err[np.isin(kt[m], ab.t_s)] = ab.position_error_m
        bad = np.flatnonzero(err > lost_m)
        rows.append(
            {
                "start_s": float(kt[j]),
                "keyframes": int(m.sum()),
                "mean_error_m": float(np.mean(err)),
                "lost": int(bad.size),
                "first_lost_after_s": float(kt[m][bad[0]] - kt[j]) if bad.size else None,
            }
        )
        errors.append(err)
    if not rows:
        raise EstimationError("no restarted run had a keyframe to be scored on")
    e = np.concatenate(errors)
    first = [r["first_lost_after_s"] for r in rows if r["first_lost_after_s"] is not None]
    return {
        "every_s": every_s,
        "length_s": length_s,
        "runs": len(rows),
        "keyframes": int(e.size),
        "mean_error_m": float(np.mean(e)),
        "median_error_m": float(np.median(e)),
        "lost": int((e > lost_m).sum()),
        "lost_share": float(np.mean(e > lost_m)),
        "runs_never_lost": sum(r["lost"] == 0 for r in rows),
        "first_lost_after_s_median": float(np.median(first)) if first else None,
        "rows": rows,
    }


def finite_rows(traj: Trajectory) -> tuple[Trajectory, int]:
    """``traj`` without the rows whose time or pose is not finite (a diverged run), and how many were dropped."""
    ok = np.isfinite(traj.t_s) & np.isfinite(traj.poses).all(axis=1)
    n_bad = int((~ok).sum())
    if not n_bad:
        return traj, 0
    return (
        Trajectory(
            traj.t_s[ok],
            traj.poses[ok],
            None if traj.cov is None else traj.cov[ok],
            None if traj.status is None else traj.status[ok],
            traj.source,
        ),
        n_bad,
    )


def struggles(
    ab: AbsoluteErrors,
    traj: Trajectory,
    *,
    error_m: float = STRUGGLE_ERROR_M,
    statuses: tuple[str, ...] = STRUGGLE_STATUSES,
    min_status_s: float = STRUGGLE_STATUS_S,
    gap_s: float = STRUGGLE_GAP_S,
) -> list[dict]:
    """Time windows where keyframes are off by more than ``error_m``, or the status stays in
    ``statuses`` for ``min_status_s`` or longer; with what was seen inside each."""
    w_err = bad_windows(ab.t_s, ab.position_error_m > error_m)
    w_st = np.zeros((0, 2))
    if traj.status is not None:
        w_st = bad_windows(traj.t_s, np.isin(traj.status, statuses), min_duration_s=min_status_s)
    out = []
    for t_a, t_b in merge_windows(w_err, w_st, gap_s=gap_s):
        in_kf = (ab.t_s >= t_a) & (ab.t_s <= t_b)
        in_scan = (traj.t_s >= t_a) & (traj.t_s <= t_b)
        st = Counter(traj.status[in_scan].tolist()) if traj.status is not None else Counter()
        out.append(
            {
                "start_s": float(t_a),
                "end_s": float(t_b),
                "duration_s": float(t_b - t_a),
                "keyframes": int(in_kf.sum()),
                "keyframes_over_error_m": int((ab.position_error_m[in_kf] > error_m).sum()),
                "max_keyframe_error_m": float(ab.position_error_m[in_kf].max()) if in_kf.any() else None,
                "scans": int(in_scan.sum()),
                "status": dict(st.most_common()),
            }
        )
    return out


def _time_stats(times: np.ndarray) -> dict:
    t = times[np.isfinite(times)] * 1e3
    if t.size == 0:
        return {"median_ms": None, "p99_ms": None, "max_ms": None}
    return {"median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)), "max_ms": float(t.max())}


def _score(traj: Trajectory, rel, truth: Trajectory, align: str) -> Evaluation:
    return evaluate(
        traj.t_s,
        traj.poses,
        est_cov=traj.cov,
        status=traj.status,
        relations=(rel.t1_s, rel.t2_s, rel.delta),
        truth=(truth.t_s, truth.poses),
        align=align,
        lost_m=LOST_M,
    )


def _run_set(ref: ReferenceSet, runs: tuple[str, ...], log, restarts: bool = False) -> tuple[dict, dict]:
    from vecloc.logs import read_scans
    from vecloc.vmap import load_map

    scans, stats = read_scans(ref.log)
    vm = load_map(ref.map)
    rel = read_relations(ref.relations)
    truth = read_trajectory(ref.keyframes)
    t_scans = np.array([s.t for s in scans])
    runs_out: dict[str, dict] = {}
    info = {
        "log": str(ref.log),
        "map": str(ref.map),
        "scans": len(scans),
        "bad_records_skipped": stats.skipped,
        "beams": scans[0].n_beams,
        "duration_s": float(t_scans.max() - t_scans.min()),
        "t0_s": float(t_scans.min()),
        "map_vectors": len(vm),
        "keyframes": len(truth),
        "relations": len(rel),
        "init": list(ref.init),
        "runs": runs_out,
    }
    keep: dict = {}
    for run in runs:
        t_start = time.perf_counter()
        times = None
        if run == "raw_odometry":
            traj = odometry_trajectory(scans, source=str(ref.log))
            ev = _score(traj, rel, truth, "first")
        else:
            use = scans if run == "tracker" else [dataclasses.replace(s, odom_pose=None) for s in scans]
            steps = np.full(len(use), np.nan)
            traj, times = run_tracker(vm, use, ref.init, label=f"{ref.name} {run}", step_times=steps)
            traj, n_bad = finite_rows(traj)
            if not len(traj):
                raise EstimationError(f"{ref.name} {run}: every pose is non-finite")
            ev = _score(traj, rel, truth, "none")
        s = ev.summary()
        assert ev.relations is not None
        s["relations_by_duration"] = ev.relations.by_duration(RELATION_SPLIT_S)
        if times is not None:
            s["nonfinite_poses_dropped"] = n_bad
        if traj.status is not None:
            s["status_all_scans"] = dict(sorted(Counter(traj.status.tolist()).items()))
        if times is not None:
            s["time_per_scan"] = _time_stats(times)
            s["time_per_step"] = _time_stats(steps)
        assert ev.absolute is not None
        s["struggles"] = struggles(ev.absolute, traj) if run != "raw_odometry" else []
        s["wall_time_s"] = time.perf_counter() - t_start
        runs_out[run] = s
        keep[run] = (traj, ev)
        log(f"{ref.name} {run} done in {s['wall_time_s']:.1f} s")
    if restarts:
        t_start = time.perf_counter()
        rr = restarted_runs(vm, scans, truth, label=f"{ref.name} restarted runs without odometry")
        rr["wall_time_s"] = time.perf_counter() - t_start
        info["restarts_no_odometry"] = rr
        log(f"{ref.name} restarted runs done in {rr['wall_time_s']:.1f} s")
    return info, keep


def _one_line(s: dict) -> str:
    r, a = s["relations"], s["absolute"]
    text = (
        f"relation error {_f(r['trans_error_m']['mean'], 4)} m / {_f(r['rot_error_deg']['mean'], 2)} deg; "
        f"keyframes mean {_f(a['position_error_m']['mean'], 3)} m, lost {a['lost']}/{a['matched']}"
    )
    if "inside_3sigma" in a:
        text += f", inside 3 sigma {_pct(a['inside_3sigma']['all'])}"
    if "time_per_scan" in s:
        text += f"; median {_f(s['time_per_scan']['median_ms'], 3)} ms per scan"
    if "time_per_step" in s:
        text += f" ({_f(s['time_per_step']['median_ms'], 3)} ms the whole step)"
    return text


def _restarts_line(rr: dict) -> str:
    first = rr["first_lost_after_s_median"]
    return (
        f"{rr['runs']} runs of {rr['length_s']:g} s (one every {rr['every_s']:g} s): {rr['runs_never_lost']} never "
        f"lost; keyframes lost {rr['lost']}/{rr['keyframes']} ({_pct(rr['lost_share'])}), mean error "
        f"{_f(rr['mean_error_m'], 3)} m, median {_f(rr['median_error_m'], 3)} m"
        + (f"; first loss after {first:.0f} s (median over the runs lost)" if first is not None else "")
    )


def _f(v, d: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.3g}" if abs(v) >= 1e5 else f"{v:.{d}f}"


def _pct(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v * 100:.1f} %"


# -- figures and report ----------------------------------------------------------------------------------------
def _figures(name: str, keep: dict, t0: float) -> dict:
    from vecloc.evaluation_plot import error_over_time_figure, relation_histogram_figure

    figs = {}
    floor = [("raw odometry", keep["raw_odometry"][1].absolute)] if "raw_odometry" in keep else []
    for run in ("tracker", "tracker_no_odometry"):
        if run in keep:
            traj, ev = keep[run]
            figs[f"{name}-{run}-error"] = error_over_time_figure(
                [(run, ev.absolute), *floor],
                title=f"{name}: {run.replace('_', ' ')}, keyframe error (default parameters)",
                status_track=(traj.t_s, traj.status),
                t0_s=t0,
            )
    figs[f"{name}-relations"] = relation_histogram_figure(
        [(run, ev.relations) for run, (_, ev) in keep.items()], title=f"{name}: relation errors (Kuemmerle et al. 2009)"
    )
    return figs


_STATUS_ORDER = ("ok", "singular", "too_few_matches", "rejected", "lost", "global")


def _report(res: dict) -> str:
    lines = [
        "<!-- Generated by `vecloc bench real --out DIR` (DIR/report.md, figures in DIR/figures). -->",
        "",
        "# vecloc bench real: the localizer on real logs",
        "",
        f"Machine: {res['machine']['cpu']} ({res['machine']['cores']} cores, {res['machine']['system']}, "
        f"Python {res['machine']['python']}); per-scan times on one core; load average at the start "
        f"{res['machine']['load_average_1_5_15min']}. Commit {res['commit']}. Wall time {res['wall_time_s']:.0f} s. "
        f"Data: `{res['data']}`.",
        "",
        "Runs: `tracker` = the localizer with default parameters from `init.txt`; `tracker_no_odometry` = the "
        "same log with every scan's odometry removed; `raw_odometry` = the log's odometry, put in the map "
        "frame by its pose at the first keyframe (relation errors need no alignment). Relation error: "
        "Kuemmerle et al. 2009, mean (std) of |translation| and |rotation| of delta_est^-1 (+) delta_true. "
        f"Keyframe error: against `keyframes.csv` (SLAM-corrected poses at scan times); lost = off by more "
        f"than {LOST_M} m; inside 3 sigma = |error| <= 3 sqrt(P_kk) on x, y and theta at once.",
        "",
        "## Relation error (Kuemmerle et al. 2009)",
        "",
        "| set | run | relations used | trans. mean (std) [m] | rot. mean (std) [deg] | trans.^2 mean [m^2] "
        "| rot.^2 mean [deg^2] | trans. median [m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, info in res["sets"].items():
        for run, s in info["runs"].items():
            r = s["relations"]
            lines.append(
                f"| {name} | {run} | {r['used']} / {r['relations']} | {_f(r['trans_error_m']['mean'], 4)} "
                f"({_f(r['trans_error_m']['std'], 4)}) | {_f(r['rot_error_deg']['mean'], 3)} "
                f"({_f(r['rot_error_deg']['std'], 3)}) | {_f(r['trans_error_sq_m2']['mean'], 4)} | "
                f"{_f(r['rot_error_sq_deg2']['mean'], 3)} | {_f(r['trans_error_m']['median'], 4)} |"
            )
    lines += [
        "",
        f"The mean is dominated by the few long relations (loop closures). Split at {RELATION_SPLIT_S:g} s:",
        "",
        f"| set | run | relations < {RELATION_SPLIT_S:g} s | trans. / rot. mean | relations >= {RELATION_SPLIT_S:g} s "
        "| trans. / rot. mean |",
        "|---|---|---|---|---|---|",
    ]
    for name, info in res["sets"].items():
        for run, s in info["runs"].items():
            short, long_ = s["relations_by_duration"].values()
            lines.append(
                f"| {name} | {run} | {short['relations']} | {_f(short['trans_error_m_mean'], 4)} m / "
                f"{_f(short['rot_error_deg_mean'], 3)} deg | {long_['relations']} | {_f(long_['trans_error_m_mean'], 4)} m"
                f" / {_f(long_['rot_error_deg_mean'], 3)} deg |"
            )
    lines += [
        "",
        "Targets (issue 11): <= 0.04 m and <= 1.0 deg; Cartographer's published figures: 0.0375 m / 0.37 deg "
        "(ACES), 0.0319 m / 0.37 deg (MIT CSAIL). Issue 17 (no odometry): <= 0.06 m.",
        "",
        "## Keyframe error",
        "",
        "| set | run | keyframes | mean [m] | median [m] | p95 [m] | max [m] | heading mean [deg] | lost (> 0.5 m) "
        "| first lost [s] | inside 3 sigma x / y / theta / all |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, info in res["sets"].items():
        for run, s in info["runs"].items():
            a = s["absolute"]
            p = a["position_error_m"]
            first = a["first_lost_t_s"]
            ins = a.get("inside_3sigma")
            ins_txt = " / ".join(_pct(ins[k]) for k in ("x", "y", "theta", "all")) if ins else "n/a"
            lines.append(
                f"| {name} | {run} | {a['matched']} | {_f(p['mean'], 3)} | {_f(p['median'], 3)} | {_f(p['p95'], 3)} "
                f"| {_f(p['max'], 3)} | {_f(a['heading_error_deg']['mean'], 2)} | {a['lost']} "
                f"({_pct(a['lost_share'])}) | {_f(first - info['t0_s'], 1) if first is not None else '-'} "
                f"| {ins_txt} |"
            )
    lines += [
        "",
        "Targets (issue 11): never lost; keyframe error mean <= 5 cm; >= 90 % of keyframes inside 3 sigma. "
        "Times are seconds since the log's first scan.",
        "",
        "## Status counts and per-scan time",
        "",
        "| set | run | scans | "
        + " | ".join(_STATUS_ORDER)
        + " | other | median [ms] | p99 [ms] | max [ms] | whole step: median [ms] | p99 [ms] |",
        "|---|---|---|" + "---|" * (len(_STATUS_ORDER) + 6),
    ]
    for name, info in res["sets"].items():
        for run, s in info["runs"].items():
            if "status_all_scans" not in s:
                continue
            st = s["status_all_scans"]
            other = sum(v for k, v in st.items() if k not in _STATUS_ORDER)
            tm = s.get("time_per_scan", {})
            ts = s.get("time_per_step", {})
            lines.append(
                f"| {name} | {run} | {info['scans']} | "
                + " | ".join(str(st.get(k, 0)) for k in _STATUS_ORDER)
                + f" | {other} | {_f(tm.get('median_ms'), 3)} | {_f(tm.get('p99_ms'), 3)} | {_f(tm.get('max_ms'), 3)}"
                + f" | {_f(ts.get('median_ms'), 3)} | {_f(ts.get('p99_ms'), 3)} |"
            )
    lines += [
        "",
        "Per-scan time: steps 1-3 (`process_scan`: extraction, matching, estimation, the checks); the whole "
        "step: `Localizer.step` (with the prediction, which without odometry is the scan-to-scan match, and "
        "any relocalization while lost).",
    ]
    dropped = [
        f"{name} {run}: {s['nonfinite_poses_dropped']}"
        for name, info in res["sets"].items()
        for run, s in info["runs"].items()
        if s.get("nonfinite_poses_dropped")
    ]
    if dropped:
        lines += [
            "",
            "Non-finite poses (dropped before scoring; their keyframes count as unmatched): " + "; ".join(dropped),
        ]
    with_restarts = [
        (name, info["restarts_no_odometry"]) for name, info in res["sets"].items() if "restarts_no_odometry" in info
    ]
    if with_restarts:
        lines += [
            "",
            "## Restarted runs without odometry",
            "",
            "The localizer without odometry started afresh from the keyframe truth every "
            f"{with_restarts[0][1]['every_s']:g} s of log time, each run {with_restarts[0][1]['length_s']:g} s long "
            "(`--restarts`): one run over the whole log hangs, after its first loss, on where a relocalization "
            "happened to land; these are each a fresh trial.",
            "",
            "| set | runs | never lost | keyframes | lost | mean [m] | median [m] | first loss after [s] (median) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for name, rr in with_restarts:
            first = rr["first_lost_after_s_median"]
            lines.append(
                f"| {name} | {rr['runs']} | {rr['runs_never_lost']} | {rr['keyframes']} | {rr['lost']} "
                f"({_pct(rr['lost_share'])}) | {_f(rr['mean_error_m'], 3)} | {_f(rr['median_error_m'], 3)} "
                f"| {_f(first, 0) if first is not None else '-'} |"
            )
    lines += ["", "## Where it struggles", ""]
    lines.append(
        f"Windows where keyframes are off by more than {STRUGGLE_ERROR_M} m, or the status stays "
        f"{' or '.join(STRUGGLE_STATUSES)} for {STRUGGLE_STATUS_S:g} s or more (windows less than "
        f"{STRUGGLE_GAP_S:g} s apart joined); times since the log's first scan; the statuses of the scans inside."
    )
    for name, info in res["sets"].items():
        for run in ("tracker", "tracker_no_odometry"):
            if run not in info["runs"]:
                continue
            ws = info["runs"][run]["struggles"]
            total = sum(w["duration_s"] for w in ws)
            lines += [
                "",
                f"### {name}, {run}: {len(ws)} window(s), {total:.0f} s of {info['duration_s']:.0f} s",
                "",
            ]
            if not ws:
                lines.append("None.")
                continue
            lines += [
                "| from [s] | to [s] | duration [s] | keyframes > 0.2 m / in window | max keyframe error [m] | statuses |",
                "|---|---|---|---|---|---|",
            ]
            shown = sorted(sorted(ws, key=lambda w: -w["duration_s"])[:15], key=lambda w: w["start_s"])
            for w in shown:
                st = ", ".join(f"{k} {v}" for k, v in w["status"].items())
                lines.append(
                    f"| {w['start_s'] - info['t0_s']:.1f} | {w['end_s'] - info['t0_s']:.1f} | {w['duration_s']:.1f} "
                    f"| {w['keyframes_over_error_m']} / {w['keyframes']} | {_f(w['max_keyframe_error_m'], 3)} | {st} |"
                )
            if len(ws) > len(shown):
                lines.append(f"\n({len(ws) - len(shown)} shorter window(s) in results.json.)")
    lines += ["", "## Figures", ""]
    for f in res["figures"]:
        lines.append(f"![{Path(f).stem}](figures/{Path(f).name})")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def main(args: argparse.Namespace) -> int:
    """Run the bench; ``args.out``, ``args.data`` (default ``../shared/data`` from the working folder),
    ``args.no_odometry`` (only the odometry-free runs and the raw-odometry floor), ``args.restarts`` (also
    :func:`restarted_runs`), ``args.sets``, ``args.force``."""
    t_start = time.perf_counter()
    data = Path(args.data) if getattr(args, "data", None) else Path.cwd() / ".." / "shared" / "data"
    if not data.is_dir():
        raise LogError(f"data folder {data} does not exist; give it with --data DIR")
    sets = find_reference_sets(data, getattr(args, "sets", None) or None)
    out = Path(args.out)
    force = bool(getattr(args, "force", False))
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out} is a file; give a folder")
    runs = ("tracker_no_odometry", "raw_odometry") if getattr(args, "no_odometry", False) else RUNS
    targets = [out / "results.json", out / "report.md"]
    if not force:
        clash = [p for p in targets if p.exists()]
        clash += sorted((out / "figures").glob("*.png")) if (out / "figures").is_dir() else []
        if clash:
            raise OutputError(f"{clash[0]} exists; refusing to overwrite it (use --force or another --out)")
    try:
        (out / "figures").mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create {out}: {err.strerror}") from err

    def log(msg: str) -> None:
        print(f"bench: {msg}", file=sys.stderr, flush=True)

    core, affinity = pin_one_core() if getattr(args, "pin_core", True) else (None, None)
    try:
        results: dict = {}
        figs: dict = {}
        for ref in sets:
            info, keep = _run_set(ref, runs, log, bool(getattr(args, "restarts", False)))
            results[ref.name] = info
            figs |= _figures(ref.name, keep, info["t0_s"])
    finally:
        if affinity is not None:
            os.sched_setaffinity(0, affinity)
    from vecloc.evaluation_plot import save_figures

    written = save_figures(figs, out / "figures", force=True)  # the folder was checked above
    res = {
        "machine": machine_info() | {"pinned_core": core},
        "commit": commit(),
        "data": str(data),
        "runs": list(runs),
        "lost_m": LOST_M,
        "sets": results,
        "figures": [str(p.relative_to(out)) for p in written],
    }
    res["wall_time_s"] = time.perf_counter() - t_start
    with AtomicFile(out / "results.json", overwrite=force) as fh:
        fh.fh.write(json.dumps(json_clean(res), indent=2) + "\n")
    with AtomicFile(out / "report.md", overwrite=force) as fh:
        fh.fh.write(_report(res))
    for name, info in results.items():
        for run, s in info["runs"].items():
            print(f"{name} {run}: {_one_line(s)}")
        if "restarts_no_odometry" in info:
            print(f"{name} restarted runs without odometry: {_restarts_line(info['restarts_no_odometry'])}")
    log(f"wrote {out / 'results.json'}, {out / 'report.md'} and {len(written)} figures in {res['wall_time_s']:.0f} s")
    return 0
