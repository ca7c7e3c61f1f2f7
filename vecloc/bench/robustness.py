"""``vecloc bench robustness --out DIR``: the localizer over the wide simulated suite (issues 11, 17).

Worlds: :func:`vecloc.sim.procedural.generate_world`, 4 kinds (office, corridor, hall, open plan)
x 5 seeds = 20 floor plans, each at 15 % and 70 % obstacle ratio. The robot drives each world's
path with corner arcs of 0.65 m and at most 90 deg/s (turns in place included); the scanner is an
LMS200 (361 beams at 0.5 deg, 8 m, 1 cm range noise). The localizer runs with default parameters,
started at the true start pose.

- ``odom``: 0.3 m/s, a scan every 26.64 ms, odometry with 5, 10 and 20 % wheel noise (the three
  levels share the scans; only the odometry differs).
- ``bare``: no odometry (a bare scanner), at 10 Hz / 0.3 m/s and 37.5 Hz / 1.0 m/s.
- ``kidnap``: the ``odom`` run at 10 % noise with up to two kidnappings
  (:mod:`vecloc.sim.kidnap`: carried 2-10 m at 1 m/s, no scans and no odometry meanwhile). The
  times are counted from the put-down, the first scan after the carry. A kidnapping passes only
  if the localizer was tracking (error under 0.3 m) when the robot was lifted.

Per run: mean and max position error, mean heading error, the share of scans whose error lies
inside the reported 3 sigma (x, y, theta each and all three at once), lost scans (error > 0.5 m),
the status counts and the time of each ``Localizer.step`` (median, p99, max; wall time in a worker
process, on a machine shared with other work). Per kidnapping: the time until the first ``lost``
status and until the error is under 0.3 m for good (up to the next kidnapping or the end).

``--quick`` runs seed 0 of every kind at both ratios, 10 % odometry noise and runs cut to 2,500
scans (the bare ones are shorter anyway). A run whose localizer steps take more than 30 s in all
(10 s with ``--quick``; ``--run-budget``) is stopped, scored on the scans it did and failed. Worlds are cached on disk (a few hundred kB each,
keyed by the generator's source), runs are not.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import math
import os
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vecloc.atomic import AtomicFile
from vecloc.bench.machine import commit, machine_info
from vecloc.errors import OutputError, VeclocError

__all__ = [
    "TARGETS",
    "Group",
    "check_targets",
    "groups",
    "kidnap_metrics",
    "main",
    "run_group",
    "run_metrics",
]

SUITES = ("odom", "bare", "kidnap")
SEEDS = (0, 1, 2, 3, 4)
RATIOS = (0.15, 0.70)
NOISES = (0.05, 0.10, 0.20)
#: bare-scanner runs: (scan rate [Hz], speed [m/s])
BARE_MODES = ((10.0, 0.3), (37.5, 1.0))
#: the odometry runs: speed [m/s] and the LMS200's scan period at 0.5 deg [s]
ODOM_SPEED_MPS = 0.3
ODOM_PERIOD_S = 0.02664
KIDNAP_NOISE = 0.10
KIDNAPS_PER_RUN = 2
#: a scan is lost when its position error exceeds this [m]
LOST_M = 0.5
#: after a kidnapping the pose is back when the error stays under this [m]
RECOVERED_M = 0.3
QUICK_MAX_SCANS = 2500
#: a run stops once its localizer steps have taken this long in all (it then fails every target) [s]
RUN_BUDGET_S = 30.0
QUICK_RUN_BUDGET_S = 10.0


# -- metrics (pure) ----------------------------------------------------------------------------------
def run_metrics(truth_xyt, pose_xyt, cov, status: Sequence[str], step_s, *, lost_m: float = LOST_M) -> dict:
    """Error and consistency of one run: ``truth_xyt``, ``pose_xyt`` (K, 3) [m, m, rad], ``cov``
    (K, 3, 3) the reported covariances, ``status`` (K,) names, ``step_s`` (K,) time per scan [s]."""
    truth = np.asarray(truth_xyt, float).reshape(-1, 3)
    pose = np.asarray(pose_xyt, float).reshape(-1, 3)
    c = np.asarray(cov, float).reshape(-1, 3, 3)
    if not (truth.shape == pose.shape and c.shape[0] == truth.shape[0] == len(status) == len(step_s)):
        raise VeclocError("run_metrics: truth, poses, covariances, status and times differ in length")
    err = pose - truth
    err[:, 2] = (err[:, 2] + np.pi) % (2 * np.pi) - np.pi
    pos = np.hypot(err[:, 0], err[:, 1])
    sigma = np.sqrt(np.maximum(np.diagonal(c, axis1=1, axis2=2), 0.0))
    inside = np.abs(err) <= 3.0 * sigma
    steps_ms = np.asarray(step_s, float) * 1e3
    return {
        "scans": int(pos.shape[0]),
        "mean_position_error_m": float(pos.mean()),
        "max_position_error_m": float(pos.max()),
        "mean_heading_error_deg": float(np.degrees(np.abs(err[:, 2]).mean())),
        "inside_3sigma": {
            "x": float(inside[:, 0].mean()),
            "y": float(inside[:, 1].mean()),
            "theta": float(inside[:, 2].mean()),
            "all": float(inside.all(axis=1).mean()),
        },
        "lost_scans": int((pos > lost_m).sum()),
        "status": dict(sorted(Counter(str(s) for s in status).items())),
        "step_ms": {
            "median": float(np.median(steps_ms)),
            "p99": float(np.percentile(steps_ms, 99)),
            "max": float(steps_ms.max()),
        },
    }


def kidnap_metrics(
    times_s,
    pos_err_m,
    status: Sequence[str],
    t_put_down_s: float,
    t_end_s: float = math.inf,
    *,
    recovered_m=RECOVERED_M,
) -> dict:
    """After one kidnapping, counted from the put-down ``t_put_down_s`` up to ``t_end_s`` (the
    next lift or the end): ``time_to_lost_s``, until the first ``lost`` status, and
    ``time_to_recovered_s``, until the position error is under ``recovered_m`` and stays there;
    None when it never happens."""
    t = np.asarray(times_s, float)
    e = np.asarray(pos_err_m, float)
    win = np.flatnonzero((t >= t_put_down_s) & (t < t_end_s))
    out: dict = {"time_to_lost_s": None, "time_to_recovered_s": None}
    if win.size == 0:
        return out
    lost = [k for k in win if str(status[int(k)]) == "lost"]
    if lost:
        out["time_to_lost_s"] = float(t[lost[0]] - t_put_down_s)
    bad = win[e[win] >= recovered_m]
    if bad.size == 0:
        out["time_to_recovered_s"] = 0.0
    elif bad[-1] != win[-1]:
        out["time_to_recovered_s"] = float(t[bad[-1] + 1] - t_put_down_s)
    return out


# -- targets -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    suite: str
    key: str
    text: str
    check: Callable[[dict], bool]


def _low(r: dict) -> bool:
    return r["target_ratio"] < 0.4


def _kidnaps_ok(r: dict, key: str, limit_s: float) -> bool:
    """Every kidnapping of the run: tracked before the lift (error under 0.3 m) and ``key`` within
    ``limit_s`` of the put-down."""
    ks = r["kidnaps"]
    return bool(ks) and all(
        k.get("error_at_lift_m", 0.0) < RECOVERED_M and k[key] is not None and k[key] <= limit_s for k in ks
    )


TARGETS = (
    Target(
        "odom",
        "mean",
        "mean position error <= 1 cm (15 %) / 3 cm (70 %)",
        lambda r: r["mean_position_error_m"] <= (0.01 if _low(r) else 0.03),
    ),
    Target(
        "odom",
        "max",
        "max position error <= 10 cm (15 %) / 25 cm (70 %)",
        lambda r: r["max_position_error_m"] <= (0.10 if _low(r) else 0.25),
    ),
    Target("odom", "heading", "mean heading error <= 0.3 deg", lambda r: r["mean_heading_error_deg"] <= 0.3),
    Target(
        "odom",
        "3sigma",
        ">= 95 % of scans inside 3 sigma (x, y, theta at once)",
        lambda r: r["inside_3sigma"]["all"] >= 0.95,
    ),
    Target("odom", "lost", "no scan lost (error > 0.5 m)", lambda r: r["lost_scans"] == 0),
    Target("bare", "mean", "mean position error <= 2 cm", lambda r: r["mean_position_error_m"] <= 0.02),
    Target("bare", "lost", "no scan lost (error > 0.5 m)", lambda r: r["lost_scans"] == 0),
    Target(
        "kidnap",
        "lost_1s",
        "`lost` reported within 1 s of the put-down (tracked before the lift)",
        lambda r: _kidnaps_ok(r, "time_to_lost_s", 1.0),
    ),
    Target(
        "kidnap",
        "recovered_3s",
        "pose recovered (error < 0.3 m for good) within 3 s of the put-down (tracked before the lift)",
        lambda r: _kidnaps_ok(r, "time_to_recovered_s", 3.0),
    ),
)


def check_targets(runs: Sequence[dict]) -> list[dict]:
    """Pass or fail of every target over the runs of its suite (a run that crashed or ran out of
    time fails all)."""
    out = []
    for tg in TARGETS:
        mine = [r for r in runs if r["suite"] == tg.suite]
        if not mine:
            continue
        failed = [r["id"] for r in mine if "error" in r or "timed_out" in r or not tg.check(r)]
        out.append(
            {
                "suite": tg.suite,
                "target": tg.key,
                "text": tg.text,
                "runs": len(mine),
                "passed": len(mine) - len(failed),
                "failed_runs": failed,
                "pass": not failed,
            }
        )
    return out


# -- the runs ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Group:
    """The runs of one world: ``kind``, ``seed``, ``ratio``, and which suites, noise levels and
    scan limit."""

    kind: str
    seed: int
    ratio: float
    suites: tuple[str, ...]
    noises: tuple[float, ...] = NOISES
    max_scans: int | None = None
    cache_dir: str | None = None
    budget_s: float = math.inf

    @property
    def world_name(self) -> str:
        return f"{self.kind}-{self.seed}-{round(self.ratio * 100)}"

    @property
    def sim_seed(self) -> int:
        from vecloc.sim.procedural import KINDS

        return 10_000 * (KINDS.index(self.kind) + 1) + 100 * self.seed + round(self.ratio * 100)


def groups(
    *,
    quick: bool,
    suites: Sequence[str],
    worlds: Sequence[str] = (),
    max_scans: int | None = None,
    cache_dir=None,
    budget_s: float = RUN_BUDGET_S,
) -> list[Group]:
    """The suite's groups, the most expensive first; ``worlds`` keeps only ``KIND`` or ``KIND-SEED``
    names (all when empty)."""
    from vecloc.sim.procedural import KINDS

    seeds = (0,) if quick else SEEDS
    noises = (0.10,) if quick else NOISES
    limit = max_scans if max_scans is not None else (QUICK_MAX_SCANS if quick else None)
    out = []
    for ratio in sorted(RATIOS, reverse=True):
        for kind in KINDS:
            for seed in seeds:
                if worlds and kind not in worlds and f"{kind}-{seed}" not in worlds:
                    continue
                out.append(Group(kind, seed, ratio, tuple(suites), noises, limit, cache_dir, budget_s))
    return out


def _generator_version() -> str:
    import vecloc.sim.procedural as proc
    import vecloc.sim.raycast as ray
    import vecloc.sim.simulate as sim
    import vecloc.sim.worlds as worlds

    h = hashlib.sha1()
    for mod in (proc, ray, sim, worlds):
        h.update(Path(str(mod.__file__)).read_bytes())
    return h.hexdigest()[:12]


def _world(kind: str, seed: int, ratio: float, cache_dir: str | None):
    """The generated world, from the cache when it holds this generator's version of it."""
    from vecloc.sim.procedural import generate_world
    from vecloc.sim.worlds import LAYER_WALLS, World
    from vecloc.vmap import VectorMap

    path = None
    if cache_dir:
        path = Path(cache_dir) / f"{kind}-{seed}-{round(ratio * 1000)}-{_generator_version()}.npz"
        if path.is_file():
            try:
                with np.load(path) as z:
                    vm = VectorMap.from_segments(
                        z["map"], layer_names=(LAYER_WALLS,), meta={"source": f"vecloc.sim.procedural:{z['name']}"}
                    )
                    return World(vm, z["obstacles"], z["path"], str(z["name"]))
            except (OSError, KeyError, ValueError):
                pass  # regenerate
    world = generate_world(kind, seed, obstacle_ratio=ratio)
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with AtomicFile(path, overwrite=True, binary=True) as f:
                np.savez(
                    f.fh, map=world.map.segments, obstacles=world.obstacles_xy, path=world.path_xy, name=world.name
                )
        except (OSError, OutputError):
            pass  # the cache is an optimisation only
    return world


class _OutOfTime(Exception):
    """The run's localizer time budget is spent (raised by the interval timer)."""


@contextlib.contextmanager
def _time_limit(seconds: float):
    """Raise :class:`_OutOfTime` in this thread after ``seconds`` of wall time, even inside a
    long step; a no-op off the main thread or where there is no interval timer."""
    usable = hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()
    if not usable or not 0 < seconds < math.inf:
        yield
        return

    def expire(signum, frame):
        raise _OutOfTime

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, old)


_WARM: set[int] = set()


def _warm_up(run) -> None:
    """Once per process: a throwaway localizer over a few scans with and without odometry, so that
    loading the compiled kernels is not counted in the first run's step times."""
    from dataclasses import replace

    from vecloc.localizer import Localizer

    if os.getpid() in _WARM:
        return
    _WARM.add(os.getpid())
    for scans in (run.scans[:30], [replace(s, odom_pose=None) for s in run.scans[:30]]):
        loc = Localizer(run.map, None, init_pose=run.truth_xyt[0])
        with contextlib.suppress(Exception):
            for s in scans:
                loc.step(s)


def _localize(run, budget_s: float = math.inf) -> dict:
    """The localizer (default parameters, started at the true start pose) over a run; stops when
    its steps have taken ``budget_s`` in all (a step cut short is not scored)."""
    from vecloc.localizer import Localizer

    _warm_up(run)
    loc = Localizer(run.map, None, init_pose=run.truth_xyt[0])
    n = len(run.scans)
    pose, cov, step = np.empty((n, 3)), np.empty((n, 3, 3)), np.empty(n)
    status: list[str] = []
    clock = time.perf_counter
    spent = 0.0
    k = 0
    try:
        with _time_limit(budget_s):
            for scan in run.scans:
                t0 = clock()
                r = loc.step(scan)
                step[k] = clock() - t0
                pose[k], cov[k] = r.pose, r.cov
                status.append(str(r.status))
                spent += step[k]
                k += 1
                if spent > budget_s:
                    break
    except _OutOfTime:
        pass
    return {"pose": pose[:k], "cov": cov[:k], "status": status, "step_s": step[:k], "scans": k}


def _record(g: Group, suite: str, run, world, sim_s: float, **extra) -> dict:
    """A run's description and its metrics (or the error the localizer raised)."""
    cfg = run.config
    rec = {
        "id": "",
        "suite": suite,
        "world": world.name,
        "kind": g.kind,
        "seed": g.seed,
        "target_ratio": g.ratio,
        "obstacle_ratio": float(run.obstacle_ratio),
        "map_vectors": len(world.map),
        "path_m": float(world.path_length_m),
        "scan_rate_hz": round(1.0 / cfg.scan_period_s, 2),
        "speed_mps": cfg.speed_mps,
        "duration_s": float(run.times_s[-1] - run.times_s[0]),
        "simulate_s": sim_s,
        **extra,
    }
    try:
        est = _localize(run, g.budget_s)
    except Exception as err:  # a crashing localizer fails the run, not the bench
        rec["error"] = f"{type(err).__name__}: {err}"
        return rec
    k = est["scans"]
    rec["localize_s"] = float(est["step_s"].sum())
    if k < len(run.scans):
        rec["timed_out"] = {"after_scans": k, "of": len(run.scans), "budget_s": g.budget_s}
    if k == 0:
        rec["scans"] = 0
        return rec
    truth, times = run.truth_xyt[:k], run.times_s[:k]
    rec |= run_metrics(truth, est["pose"], est["cov"], est["status"], est["step_s"])
    if "kidnap_events" in extra:
        pos_err = np.hypot(*(est["pose"][:, :2] - truth[:, :2]).T)
        events = [ev for ev in extra["kidnap_events"] if ev["index_lift"] < k]
        ks = []
        for i, ev in enumerate(events):
            t_end = events[i + 1]["t_lift_s"] if i + 1 < len(events) else math.inf
            before = {"error_at_lift_m": float(pos_err[ev["index_lift"]])}
            ks.append(ev | before | kidnap_metrics(times, pos_err, est["status"], ev["t_put_down_s"], t_end))
        rec["kidnaps"] = ks
        del rec["kidnap_events"]
    return rec


def run_group(g: Group) -> dict:
    """Every run of one world for the group's suites: ``runs`` (records), and the time taken to
    generate the world (``world_s``) and to simulate its runs (``simulate_s``)."""
    from vecloc.sim.kidnap import kidnap, random_kidnaps, without_odometry
    from vecloc.sim.procedural import suite_config
    from vecloc.sim.simulate import simulate_run, with_odometry_noise

    clock = time.perf_counter
    t0 = clock()
    world = _world(g.kind, g.seed, g.ratio, g.cache_dir)
    timing = {"world": world.name, "world_s": clock() - t0, "simulate_s": 0.0}
    out = []
    if "odom" in g.suites or "kidnap" in g.suites:
        t0 = clock()
        cfg = suite_config(speed_mps=ODOM_SPEED_MPS, scan_period_s=ODOM_PERIOD_S, odom_noise_frac=0.1, seed=g.sim_seed)
        base = simulate_run(world, cfg, max_scans=g.max_scans)
        sim_s = clock() - t0  # shared by the odom and kidnap runs
        timing["simulate_s"] += sim_s
        if "odom" in g.suites:
            for noise in g.noises:
                run = with_odometry_noise(base, noise)
                out.append(_record(g, "odom", run, world, sim_s, odom_noise=noise))
                out[-1]["id"] = f"{world.name}/odom{round(noise * 100)}"
        if "kidnap" in g.suites:
            run = with_odometry_noise(base, KIDNAP_NOISE)
            events = random_kidnaps(run, g.sim_seed, count=KIDNAPS_PER_RUN)
            kr = kidnap(run, events)
            evs = [
                {
                    "t_lift_s": k.t_lift_s,
                    "t_put_down_s": k.t_put_down_s,
                    "index_lift": k.index_lift,
                    "distance_m": k.distance_m,
                    "pose_put_down": list(k.pose_put_down),
                }
                for k in kr.kidnaps
            ]
            out.append(_record(g, "kidnap", kr.run, world, sim_s, odom_noise=KIDNAP_NOISE, kidnap_events=evs))
            out[-1]["id"] = f"{world.name}/kidnap"
    if "bare" in g.suites:
        for hz, speed in BARE_MODES:
            t0 = clock()
            cfg = suite_config(speed_mps=speed, scan_period_s=1.0 / hz, seed=g.sim_seed + 1)
            run = without_odometry(simulate_run(world, cfg, max_scans=g.max_scans))
            sim_s = clock() - t0
            timing["simulate_s"] += sim_s
            out.append(_record(g, "bare", run, world, sim_s, odom_noise=None))
            out[-1]["id"] = f"{world.name}/bare{hz:g}Hz"
    timing["localize_s"] = float(sum(r.get("localize_s", 0.0) for r in out))
    return timing | {"runs": out}


# -- report --------------------------------------------------------------------------------------------
def _pct(v: float) -> str:
    return f"{v * 100:.1f}"


def _fails(r: dict) -> str:
    if "error" in r:
        return "crashed: " + r["error"]
    if "mean_position_error_m" not in r:
        return "all (out of time before its first scan)"
    bad = [t.key for t in TARGETS if t.suite == r["suite"] and not t.check(r)]
    if "timed_out" in r:
        to = r["timed_out"]
        bad.insert(0, f"all (out of time after {to['after_scans']} of {to['of']} scans)")
    return ", ".join(bad) if bad else "pass"


def _status_text(st: dict) -> str:
    return " ".join(f"{k} {v}" for k, v in st.items())


def _table(runs: list[dict], suite: str) -> list[str]:
    head = "| run | obstacle ratio | scans | mean [mm] | max [mm] | heading [deg] | inside 3 sigma x / y / theta / all [%] "
    head += "| lost | status | step median / p99 / max [ms] |"
    if suite == "kidnap":
        head += " kidnaps: distance [m], error at the lift [m], to lost [s], to recovered [s] |"
    head += " fails |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for r in runs:
        if "error" in r or r["scans"] == 0:
            lines.append(
                f"| {r['id']} | {_pct(r['obstacle_ratio'])} % | | | | | | | | |"
                + (" |" if suite == "kidnap" else "")
                + f" {_fails(r)} |"
            )
            continue
        ins, st = r["inside_3sigma"], r["step_ms"]
        row = (
            f"| {r['id']} | {_pct(r['obstacle_ratio'])} % | {r['scans']} | {r['mean_position_error_m'] * 1e3:.1f} | "
            f"{r['max_position_error_m'] * 1e3:.0f} | {r['mean_heading_error_deg']:.3f} | "
            f"{_pct(ins['x'])} / {_pct(ins['y'])} / {_pct(ins['theta'])} / {_pct(ins['all'])} | {r['lost_scans']} | "
            f"{_status_text(r['status'])} | {st['median']:.3f} / {st['p99']:.3f} / {st['max']:.1f} |"
        )
        if suite == "kidnap":
            ks = "; ".join(
                f"{k['distance_m']:.1f}, {k['error_at_lift_m']:.2f}, "
                f"{'-' if k['time_to_lost_s'] is None else format(k['time_to_lost_s'], '.2f')}, "
                f"{'-' if k['time_to_recovered_s'] is None else format(k['time_to_recovered_s'], '.2f')}"
                for k in r["kidnaps"]
            )
            row += f" {ks or 'none fitted'} |"
        lines.append(row + f" {_fails(r)} |")
    return lines


def _suite_summary(runs: list[dict]) -> str:
    ok = [r for r in runs if "mean_position_error_m" in r]
    if not ok:
        return "no run finished"
    mean = np.array([r["mean_position_error_m"] for r in ok])
    step = np.array([r["step_ms"]["median"] for r in ok])
    return (
        f"{len(runs)} runs, {sum(r['scans'] for r in ok)} scans: mean position error median {np.median(mean) * 1e3:.1f} mm, "
        f"worst {mean.max() * 1e3:.1f} mm; max error worst {max(r['max_position_error_m'] for r in ok):.2f} m; "
        f"lost scans {sum(r['lost_scans'] for r in ok)} in {sum(r['lost_scans'] > 0 for r in ok)} runs; "
        f"inside 3 sigma (all) worst {min(r['inside_3sigma']['all'] for r in ok) * 100:.1f} %; "
        f"step median {np.median(step):.3f} ms (worst run {step.max():.3f} ms)"
    )


def report_md(res: dict) -> str:
    """The report: the targets' pass/fail, then a table per suite."""
    m = res["machine"]
    lines = [
        "# vecloc bench robustness: the wide simulated suite",
        "",
        f"`{res['command']}`. Machine: {m['cpu']} ({m['cores']} cores, Python {m['python']}, numpy {m['numpy']}); "
        f"load average at the start {m['load_average_1_5_15min']} on a shared machine; {res['workers']} worker "
        f"process(es). Commit {res['commit']}. Wall time {res['wall_time_s']:.0f} s; in the workers: world generation "
        f"{res['cpu_s']['world_s']:.0f} s, simulation {res['cpu_s']['simulate_s']:.0f} s, localizer "
        f"{res['cpu_s']['localize_s']:.0f} s. A run stops after {res['run_budget_s']:.0f} s of localizer time "
        "(and fails every target).",
        "",
        "Worlds from `vecloc.sim.procedural` (office, corridor, hall, open plan; seeds "
        f"{', '.join(str(s) for s in res['seeds'])}), each at 15 % and 70 % obstacle ratio; LMS200 at 0.5 deg, 8 m, "
        "1 cm noise; corner arcs 0.65 m, turns (in place too) at most 90 deg/s; the localizer with default parameters "
        "from the true start pose. odom: 0.3 m/s, 37.5 Hz, wheel noise "
        f"{', '.join(f'{n * 100:g} %' for n in res['noises'])}; bare: no odometry, 10 Hz / 0.3 m/s and "
        "37.5 Hz / 1.0 m/s; kidnap: the 10 % run carried 2-10 m (no scans, odometry frozen), times from the put-down."
        + (f" Runs cut to {res['max_scans']} scans." if res["max_scans"] else ""),
        "",
        "## Targets",
        "",
        "| suite | target | passed | failing runs |",
        "|---|---|---|---|",
    ]
    for t in res["targets"]:
        failing = ", ".join(t["failed_runs"][:8]) + (
            f" and {len(t['failed_runs']) - 8} more" if len(t["failed_runs"]) > 8 else ""
        )
        lines.append(
            f"| {t['suite']} | {t['text']} | {'PASS' if t['pass'] else 'FAIL'} {t['passed']}/{t['runs']} | {failing} |"
        )
    for suite in SUITES:
        runs = [r for r in res["runs"] if r["suite"] == suite]
        if not runs:
            continue
        lines += ["", f"## {suite}", "", _suite_summary(runs), "", *_table(runs, suite)]
    return "\n".join(lines) + "\n"


# -- command -------------------------------------------------------------------------------------------
def default_cache_dir() -> Path:
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "vecloc" / "worlds"


def main(args: argparse.Namespace) -> int:
    """``args``: out, quick, workers, suite, force, and optionally worlds, max_scans, run_budget_s,
    no_cache, cache_dir."""
    t_start = time.perf_counter()
    out = Path(args.out)
    targets = (out / "results.json", out / "report.md")
    for p in targets:
        if p.exists() and not args.force:
            raise OutputError(f"{p} exists; refusing to overwrite it (use --force)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"cannot create {out}: {err.strerror}") from err
    workers = int(args.workers)
    if workers < 1:
        raise VeclocError(f"--workers must be at least 1, not {workers}")
    suites = SUITES if args.suite == "all" else (args.suite,)
    cache = None if getattr(args, "no_cache", False) else str(getattr(args, "cache_dir", None) or default_cache_dir())
    worlds = tuple(getattr(args, "worlds", None) or ())
    budget = float(getattr(args, "run_budget_s", None) or (QUICK_RUN_BUDGET_S if args.quick else RUN_BUDGET_S))
    if not budget > 0:
        raise VeclocError(f"--run-budget must be positive, not {budget:g}")
    jobs = groups(
        quick=args.quick,
        suites=suites,
        worlds=worlds,
        max_scans=getattr(args, "max_scans", None),
        cache_dir=cache,
        budget_s=budget,
    )
    if not jobs:
        raise VeclocError(f"no world matches {', '.join(worlds)}")
    from vecloc.progress import progress

    machine = machine_info()
    done: list[dict] = []
    label = f"robustness ({len(jobs)} worlds)"
    if workers == 1:
        for g in progress(jobs, label=label):
            done.append(run_group(g))
    else:
        pool = ProcessPoolExecutor(max_workers=workers)
        try:
            futures = [pool.submit(run_group, g) for g in jobs]
            for fut in progress(as_completed(futures), total=len(futures), label=label):
                done.append(fut.result())
        except BaseException:  # interrupted or failed: stop the workers too, not only this process
            for proc in list(getattr(pool, "_processes", {}).values()):
                proc.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()
    runs = [r for d in done for r in d["runs"]]
    timing = {k: float(sum(d[k] for d in done)) for k in ("world_s", "simulate_s", "localize_s")}
    order = {s: i for i, s in enumerate(SUITES)}
    runs.sort(key=lambda r: (order[r["suite"]], r["kind"], r["seed"], r["target_ratio"], r["id"]))
    res: dict = {
        "command": "vecloc bench robustness "
        + " ".join(sys.argv[3:] if sys.argv[1:3] == ["bench", "robustness"] else []),
        "mode": "quick" if args.quick else "full",
        "machine": machine,
        "commit": commit(),
        "workers": workers,
        "suites": list(suites),
        "seeds": sorted({g.seed for g in jobs}),
        "noises": list(jobs[0].noises),
        "max_scans": jobs[0].max_scans,
        "run_budget_s": budget,
        "cpu_s": timing,
        "targets": check_targets(runs),
        "runs": runs,
    }
    res["wall_time_s"] = time.perf_counter() - t_start
    with AtomicFile(targets[0], overwrite=args.force) as f:
        f.fh.write(json.dumps(res, indent=1) + "\n")
    with AtomicFile(targets[1], overwrite=args.force) as f:
        f.fh.write(report_md(res))
    _print_summary(res)
    print(f"wrote {targets[0]} and {targets[1]}")
    return 0


def _print_summary(res: dict) -> None:
    cpu = res["cpu_s"]
    print(
        f"robustness ({res['mode']}): {len(res['runs'])} runs in {res['wall_time_s']:.0f} s, commit {res['commit']}; "
        f"in the workers: worlds {cpu['world_s']:.0f} s, simulation {cpu['simulate_s']:.0f} s, "
        f"localizer {cpu['localize_s']:.0f} s"
    )
    out_of_time = [r["id"] for r in res["runs"] if "timed_out" in r]
    if out_of_time:
        print(
            f"  {len(out_of_time)} runs stopped after {res['run_budget_s']:.0f} s of localizer time: {', '.join(out_of_time)}"
        )
    for suite in SUITES:
        runs = [r for r in res["runs"] if r["suite"] == suite]
        if runs:
            print(f"  {suite:6s} {_suite_summary(runs)}")
            if suite == "kidnap":
                ks = [k for r in runs for k in r.get("kidnaps", [])]
                lost = [k["time_to_lost_s"] for k in ks if k["time_to_lost_s"] is not None]
                rec = [k["time_to_recovered_s"] for k in ks if k["time_to_recovered_s"] is not None]
                print(
                    f"         {len(ks)} kidnappings: lost reported in {len(lost)} (median {np.median(lost) if lost else float('nan'):.2f} s), "
                    f"recovered in {len(rec)} (median {np.median(rec) if rec else float('nan'):.2f} s)"
                )
    for t in res["targets"]:
        print(f"  {'PASS' if t['pass'] else 'FAIL'} {t['suite']:6s} {t['text']}: {t['passed']}/{t['runs']}")
