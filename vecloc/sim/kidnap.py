"""Simulated runs changed after the fact: a kidnapped robot, and a bare scanner without odometry.

Kidnapping (the "kidnapped robot" problem): at a known time the robot is lifted, carried 2-10 m
ahead along its path and put down. While it is carried its wheels do not turn, so the odometry
stands still, and the scanner gives nothing usable (no scans are recorded); after it is put down
the odometry goes on from the reading it stopped at, while the truth goes on from the new place.
:func:`kidnap` cuts the carried stretch out of a :func:`~vecloc.sim.simulate.simulate_run` run
(the scans taken at the new place are the run's own), re-times the scans after it (carried at
``carry_speed_mps``) and re-anchors their odometry; each event records its times and the poses
before and after.

:func:`without_odometry` drops the odometry from every scan (``odom_pose = None``), as a bare
scanner records it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from vecloc.sim.simulate import SimError, SimRun

__all__ = ["Kidnap", "KidnapRun", "kidnap", "random_kidnaps", "without_odometry"]

#: carried distances a kidnapping may have [m]
KIDNAP_DISTANCE_M = (2.0, 10.0)


@dataclass(frozen=True)
class Kidnap:
    """One kidnapping: the last scan before the lift and the first after the put-down (times [s]
    and indices in the kidnapped run), the true poses there (x [m], y [m], theta [rad]) and the
    straight-line distance carried [m]."""

    t_lift_s: float
    t_put_down_s: float
    index_lift: int
    index_put_down: int
    pose_lift: tuple[float, float, float]
    pose_put_down: tuple[float, float, float]
    distance_m: float


@dataclass(frozen=True, eq=False)
class KidnapRun:
    """A run with kidnappings: ``run`` (scans, truth and times with the carried stretches cut
    out) and ``kidnaps`` in time order."""

    run: SimRun
    kidnaps: tuple[Kidnap, ...]


def _se2(p) -> np.ndarray:
    x, y, th = (float(v) for v in p)
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def _pose(p) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


def _xyt(m: np.ndarray) -> tuple[float, float, float]:
    return (float(m[0, 2]), float(m[1, 2]), math.atan2(m[1, 0], m[0, 0]))


def kidnap(run: SimRun, events: Sequence[tuple[float, float]], *, carry_speed_mps: float = 1.0) -> KidnapRun:
    """Kidnap the robot of ``run``: each event ``(t_lift_s, distance_m)`` lifts it after the last
    scan at or before ``t_lift_s`` (the run's own time) and puts it down at the first scan of the
    run at least ``distance_m`` (2-10 m, straight line) from there, ``distance / carry_speed_mps``
    later. Events must not overlap; the odometry must be present."""
    if not carry_speed_mps > 0:
        raise SimError(f"carry speed {carry_speed_mps!r} m/s must be positive")
    if any(s.odom_pose is None for s in run.scans):
        raise SimError("a kidnapping needs a run with odometry")
    times = run.times_s
    xy = run.truth_xyt[:, :2]
    odom = run.odom_xyt
    n = len(run.scans)
    cuts: list[tuple[int, int, float]] = []  # (lift index, put-down index, carried distance) in the run
    last = 0
    for t_lift, dist in sorted(events):
        lo, hi = KIDNAP_DISTANCE_M
        if not lo <= dist <= hi:
            raise SimError(f"a kidnapping carries the robot {lo:g}-{hi:g} m, not {dist!r} m")
        i = int(np.searchsorted(times, t_lift, side="right")) - 1
        if i < max(last, 1):
            raise SimError(f"kidnapping at {t_lift:g} s: before the start or within the previous carry")
        far = np.flatnonzero(np.hypot(*(xy[i + 1 :] - xy[i]).T) >= dist)
        if far.size == 0 or i + 1 + far[0] >= n - 1:
            raise SimError(f"kidnapping at {t_lift:g} s: the path does not go {dist:g} m further")
        j = i + 1 + int(far[0])
        cuts.append((i, j, float(np.hypot(*(xy[j] - xy[i])))))
        last = j
    # times: each carry takes distance / speed (at least one scan period)
    keep = np.ones(n, bool)
    new_t = times.astype(float).copy()
    for i, j, dist in cuts:
        keep[i + 1 : j] = False
        new_t[j:] += new_t[i] + max(dist / carry_speed_mps, run.config.scan_period_s) - new_t[j]
    # odometry: at each put-down it reads what it read at the lift, and goes on from there
    odom_m = [_se2(p) for p in odom]
    put_down = {j: i for i, j, _ in cuts}
    frames = np.empty((n, 3, 3))
    frame = np.eye(3)
    for k in range(n):
        if k in put_down:
            i = put_down[k]
            frame = frames[i] @ odom_m[i] @ np.linalg.inv(odom_m[k])
        frames[k] = frame
    idx = np.flatnonzero(keep)
    pos = np.full(n, -1)
    pos[idx] = np.arange(idx.size)
    first = cuts[0][1] if cuts else n

    def odom_at(k: int):
        return run.scans[k].odom_pose if k < first else _xyt(frames[k] @ odom_m[k])

    scans = [replace(run.scans[k], t=float(new_t[k]), odom_pose=odom_at(int(k))) for k in idx]
    wheel_true, wheel_read = [], []
    for a, b in itertools.pairwise(idx):
        carried = b != a + 1  # the wheels did not turn
        wheel_true.append(np.zeros(2) if carried else run.wheel_true_m[a])
        wheel_read.append(np.zeros(2) if carried else run.wheel_read_m[a])
    hits = run.hit_ids[idx] if run.hit_ids.size else run.hit_ids
    n_valid = int((hits >= 0).sum())
    ratio = float((hits >= run.n_map).sum() / n_valid) if n_valid else run.obstacle_ratio
    out = replace(
        run,
        scans=scans,
        truth_xyt=run.truth_xyt[idx],
        times_s=new_t[idx],
        obstacle_ratio=ratio,
        wheel_true_m=np.asarray(wheel_true).reshape(-1, 2),
        wheel_read_m=np.asarray(wheel_read).reshape(-1, 2),
        hit_ids=hits,
    )
    kid = tuple(
        Kidnap(
            t_lift_s=float(new_t[i]),
            t_put_down_s=float(new_t[j]),
            index_lift=int(pos[i]),
            index_put_down=int(pos[j]),
            pose_lift=_pose(run.truth_xyt[i]),
            pose_put_down=_pose(run.truth_xyt[j]),
            distance_m=dist,
        )
        for i, j, dist in cuts
    )
    return KidnapRun(out, kid)


def random_kidnaps(
    run: SimRun, seed: int, *, count: int = 1, margin_before_s: float = 10.0, margin_after_s: float = 20.0
) -> list[tuple[float, float]]:
    """Up to ``count`` kidnapping events ``(t_lift_s, distance_m)`` for :func:`kidnap`, drawn from
    ``seed``: distances 2-10 m (shorter where the path does not get that far in time), lifts spread
    over the run, at least ``margin_before_s`` after the start or the previous put-down, and each
    put-down leaving ``margin_after_s`` of the run."""
    rng = np.random.default_rng(seed)
    times, xy = run.times_s, run.truth_xyt[:, :2]
    last_ok = times[-1] - margin_after_s  # the latest put-down
    out: list[tuple[float, float]] = []
    t_free = times[0] + margin_before_s
    for k in range(count):
        span = (last_ok - t_free) / (count - k)
        for _attempt in range(20):
            if span <= 0:
                break
            t_lift = float(t_free + rng.uniform(0.1, 0.6) * span)
            dist = float(rng.uniform(KIDNAP_DISTANCE_M[0], KIDNAP_DISTANCE_M[1] - 0.1))
            i = int(np.searchsorted(times, t_lift, side="right")) - 1
            reach = np.hypot(*(xy[i + 1 :] - xy[i]).T)
            ok = times[i + 1 :] <= last_ok
            if i < 1 or not ok.any() or reach[ok].max() < KIDNAP_DISTANCE_M[0]:
                continue
            dist = min(dist, float(reach[ok].max()))
            j = i + 1 + int(np.flatnonzero(reach >= dist)[0])
            out.append((t_lift, dist))
            t_free = float(times[j] + margin_before_s)
            break
    return out


def without_odometry(run: SimRun) -> SimRun:
    """``run`` as a bare scanner records it: every scan's ``odom_pose`` is None, no wheel readings."""
    scans = [replace(s, odom_pose=None) for s in run.scans]
    return replace(run, scans=scans, wheel_read_m=np.zeros((0, 2)))
