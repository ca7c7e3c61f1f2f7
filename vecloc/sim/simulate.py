"""A differential-drive robot with a SICK LMS200 driving a path through a simulated world.

Motion: the waypoint polyline is smoothed with circular arcs at its corners and driven at constant
speed; the true pose at each scan time lies on that curve, heading along its tangent. With a turn
rate limit (``max_turn_rate_radps > 0``) the robot slows down on arcs it would otherwise turn
faster on, and turns in place, at the limit, at corners it cannot round (a reversal, or every
corner with ``turn_radius_m = 0``); without one (the default) it drives as before.

Odometry (the paper's Sec. 3.1 model): between two scans each wheel turns through
``d_r = ds + dtheta b / 2`` and ``d_l = ds - dtheta b / 2`` (b = wheel base); the encoders read
``d + N(0, (f d)^2)`` with ``f = odom_noise_frac`` (10 %). The read increments are integrated as
exact arcs, so noise-free odometry reproduces the truth and the first odometry pose is the true
start pose (map and odometry frames coincide at the start).

Sensor: 180 deg at 0.25/0.5/1 deg, 8/32/80 m modes, Gaussian range noise quantised to the mode's
resolution (mm; cm in the 80 m mode), random no-return beams, and beams beyond the range without a
return. No-return beams are NaN. With ``tilt_deg > 0`` the scan plane is pitched down (paper
Sec. 3.2): a beam at scan angle a travels horizontally ``r sqrt(cos^2 a cos^2 ts + sin^2 a)`` at the
heading ``atan2(sin a, cos a cos ts)`` and reaches the floor at ``r = h / (cos a sin ts)``.

The obstacle ratio is the paper's: the share of valid returns that hit objects absent from the map.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from vecloc.errors import VeclocError
from vecloc.scan import Scan
from vecloc.sim.raycast import raycast
from vecloc.sim.worlds import World
from vecloc.vmap import VectorMap

__all__ = [
    "FLOOR_HIT",
    "SimConfig",
    "SimError",
    "SimRun",
    "lms200_config",
    "simulate_run",
    "with_odometry_noise",
]

#: hit id of a beam that reached the floor (tilted scanner)
FLOOR_HIT = -2

#: LMS200 scan period [s] for each angular resolution at 180 deg (0.5 and 0.25 deg are interlaced)
LMS200_PERIOD_S = {1.0: 0.01332, 0.5: 0.02664, 0.25: 0.05328}


class SimError(VeclocError, ValueError):
    """A simulation setting is outside what the simulated sensor or robot supports."""


@dataclass(frozen=True)
class SimConfig:
    """Robot, odometry and LMS200 settings of a simulated run (units in the names)."""

    speed_mps: float = 0.3
    scan_period_s: float = 0.02664
    fov_deg: float = 180.0
    angular_res_deg: float = 0.5
    range_mode_m: float = 8.0
    range_noise_m: float = 0.01
    range_resolution_m: float | None = None  # None: the mode's (1 mm; 1 cm in the 80 m mode)
    dropout_prob: float = 0.002
    wheel_base_m: float = 0.5
    odom_noise_frac: float = 0.1
    turn_radius_m: float = 0.6
    tilt_deg: float = 0.0
    sensor_height_m: float = 1.69
    seed: int = 0
    max_turn_rate_radps: float = 0.0  # 0: no limit (arcs at full speed; a corner it cannot round is a jump)

    def __post_init__(self) -> None:
        if self.angular_res_deg not in (0.25, 0.5, 1.0):
            raise SimError(f"the LMS200 scans at 0.25, 0.5 or 1 deg, not {self.angular_res_deg}")
        if self.range_mode_m not in (8.0, 32.0, 80.0):
            raise SimError(f"the LMS200 range modes are 8, 32 and 80 m, not {self.range_mode_m}")
        if self.fov_deg not in (100.0, 180.0):
            raise SimError(f"the LMS200 field of view is 100 or 180 deg, not {self.fov_deg}")
        checks = {
            "speed_mps": 0 < self.speed_mps <= 5,
            "scan_period_s": 0 < self.scan_period_s <= 1,
            "range_noise_m": 0 <= self.range_noise_m <= 1,
            "dropout_prob": 0 <= self.dropout_prob < 1,
            "wheel_base_m": 0 < self.wheel_base_m <= 5,
            "odom_noise_frac": 0 <= self.odom_noise_frac <= 1,
            "turn_radius_m": 0 <= self.turn_radius_m <= 10,
            "tilt_deg": 0 <= self.tilt_deg < 90,
            "sensor_height_m": 0 < self.sensor_height_m <= 10,
            "max_turn_rate_radps": 0 <= self.max_turn_rate_radps <= 20,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise SimError(f"SimConfig.{bad[0]} = {getattr(self, bad[0])!r} is out of range")

    @property
    def n_beams(self) -> int:
        return round(self.fov_deg / self.angular_res_deg) + 1

    @property
    def angles_rad(self) -> np.ndarray:
        half = math.radians(self.fov_deg) / 2
        return -half + math.radians(self.angular_res_deg) * np.arange(self.n_beams)

    @property
    def resolution_m(self) -> float:
        if self.range_resolution_m is not None:
            return float(self.range_resolution_m)
        return 0.01 if self.range_mode_m == 80.0 else 0.001


def lms200_config(angular_res_deg: float = 0.5, range_mode_m: float = 8.0, **kw) -> SimConfig:
    """A :class:`SimConfig` with the LMS200's scan period for the chosen angular resolution."""
    return SimConfig(
        angular_res_deg=angular_res_deg,
        range_mode_m=range_mode_m,
        scan_period_s=LMS200_PERIOD_S[float(angular_res_deg)],
        **kw,
    )


@dataclass(frozen=True, eq=False)
class SimRun:
    """A simulated run: scans (with noisy odometry poses), true poses (K, 3) and times (K,) at the
    scans, the obstacle ratio, and the map. ``wheel_true_m``/``wheel_read_m`` (K - 1, 2) are the
    right/left wheel travel between consecutive scans, true and as the encoders read it;
    ``hit_ids`` (K, N) the segment each beam hit (world segment rows, -1 none, -2 floor)."""

    scans: list[Scan]
    truth_xyt: np.ndarray
    times_s: np.ndarray
    obstacle_ratio: float
    map: VectorMap
    world_name: str = ""
    config: SimConfig = field(default_factory=SimConfig)
    wheel_true_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    wheel_read_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    hit_ids: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int32))
    n_map: int = 0

    @property
    def odom_xyt(self) -> np.ndarray:
        """(K, 3) odometry poses of the scans."""
        return np.array([s.odom_pose for s in self.scans], float).reshape(-1, 3)


# -- the path -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Piece:
    kind: str  # "line", "arc" or "turn" (in place)
    s0: float  # arc length at its start [m]
    length: float
    p0: tuple[float, float]
    heading0: float
    curvature: float  # 1/m, signed (left turns positive)
    turn_rad: float = 0.0  # heading change of a turn in place, signed


#: corners whose rounding radius would be below this are turned in place (``in_place_turns``) [m]
_MIN_ARC_RADIUS_M = 1e-3


def _smooth_path(path_xy: np.ndarray, radius_m: float, *, in_place_turns: bool = False) -> list[_Piece]:
    """Lines and circular arcs: each inner corner of the polyline is rounded with ``radius_m``
    (smaller where the legs are short). With ``in_place_turns`` a corner that cannot be rounded
    (radius under 1 mm: a reversal, or ``radius_m = 0``) is a turn in place at its vertex."""
    p = np.asarray(path_xy, float)
    keep = np.r_[True, np.hypot(*np.diff(p, axis=0).T) > 1e-9]
    p = p[keep]
    if p.shape[0] < 2:
        raise SimError("the path needs two distinct waypoints")
    legs = np.diff(p, axis=0)
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    heads = np.arctan2(legs[:, 1], legs[:, 0])
    n = len(legs)
    # tangent length cut from each side of every inner corner
    cut = np.zeros(n + 1)
    turn = np.zeros(n + 1)
    rad = np.zeros(n + 1)
    for i in range(1, n):
        dth = math.atan2(math.sin(heads[i] - heads[i - 1]), math.cos(heads[i] - heads[i - 1]))
        if abs(dth) < 1e-9:
            continue
        r = radius_m
        t = r * math.tan(abs(dth) / 2)
        limit = 0.5 * min(lengths[i - 1], lengths[i])
        if t > limit:
            t, r = limit, limit / math.tan(abs(dth) / 2)
        if in_place_turns and r < _MIN_ARC_RADIUS_M:
            t, r = 0.0, 0.0
        cut[i], turn[i], rad[i] = t, dth, r
    pieces: list[_Piece] = []
    s = 0.0
    for i in range(n):
        u = legs[i] / lengths[i]
        a = p[i] + cut[i] * u
        ln = lengths[i] - cut[i] - cut[i + 1]
        if ln > 1e-12:
            pieces.append(_Piece("line", s, ln, (a[0], a[1]), heads[i], 0.0))
            s += ln
        if i + 1 < n and turn[i + 1] != 0.0:
            b = p[i + 1] - cut[i + 1] * u
            arc = rad[i + 1] * abs(turn[i + 1])
            if in_place_turns and rad[i + 1] == 0.0:
                pieces.append(_Piece("turn", s, 0.0, (b[0], b[1]), heads[i], 0.0, float(turn[i + 1])))
            elif arc > 1e-12:
                pieces.append(_Piece("arc", s, arc, (b[0], b[1]), heads[i], math.copysign(1 / rad[i + 1], turn[i + 1])))
                s += arc
    return pieces


def _pose_on(pieces: list[_Piece], s: float) -> tuple[float, float, float]:
    """Pose (x, y, heading) at arc length ``s`` along the smoothed path."""
    pc = pieces[-1]
    for q in pieces:
        if s <= q.s0 + q.length:
            pc = q
            break
    d = min(max(s - pc.s0, 0.0), pc.length)
    x0, y0 = pc.p0
    h0 = pc.heading0
    k = pc.curvature
    if k == 0.0:
        return (x0 + d * math.cos(h0), y0 + d * math.sin(h0), h0)
    h = h0 + k * d
    return (x0 + (math.sin(h) - math.sin(h0)) / k, y0 - (math.cos(h) - math.cos(h0)) / k, h)


def _timed_poses(pieces: list[_Piece], cfg: SimConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scan times (K,), arc length (K,) and poses (K, 3) when the turn rate is limited: lines at
    ``speed_mps``, arcs at ``min(speed_mps, max_turn_rate_radps * radius)``, turns in place at the limit."""
    rate = cfg.max_turn_rate_radps
    dur = []
    for q in pieces:
        if q.kind == "turn":
            dur.append(abs(q.turn_rad) / rate)
        elif q.kind == "arc":
            dur.append(q.length / min(cfg.speed_mps, rate / abs(q.curvature)))
        else:
            dur.append(q.length / cfg.speed_mps)
    ends = np.cumsum(dur)
    starts = ends - np.asarray(dur)
    n = math.floor(ends[-1] / cfg.scan_period_s) + 1
    times = cfg.scan_period_s * np.arange(n)
    idx = np.minimum(np.searchsorted(ends, times, side="left"), len(pieces) - 1)
    s_along = np.empty(n)
    poses = np.empty((n, 3))
    for k, (t, i) in enumerate(zip(times, idx)):
        q = pieces[i]
        f = min(max((t - starts[i]) / dur[i], 0.0), 1.0) if dur[i] > 0 else 1.0
        if q.kind == "turn":
            s_along[k] = q.s0
            poses[k] = (q.p0[0], q.p0[1], q.heading0 + f * q.turn_rad)
        else:
            s_along[k] = q.s0 + f * q.length
            poses[k] = _pose_on([q], float(s_along[k]))
    return times, s_along, poses


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def _integrate_arc(pose: tuple[float, float, float], ds: float, dth: float) -> tuple[float, float, float]:
    """Pose after driving ``ds`` along an arc turning ``dth`` (exact for constant wheel speeds)."""
    x, y, th = pose
    if abs(dth) < 1e-12:
        return (x + ds * math.cos(th), y + ds * math.sin(th), th)
    r = ds / dth
    return (x + r * (math.sin(th + dth) - math.sin(th)), y - r * (math.cos(th + dth) - math.cos(th)), _wrap(th + dth))


def _read_odometry(start_xyt, wheel_true: np.ndarray, cfg: SimConfig, rng: np.random.Generator):
    """Wheel travel as the encoders read it (``odom_noise_frac`` of each wheel's travel) and the
    odometry poses integrated from it, starting at ``start_xyt``."""
    b = cfg.wheel_base_m
    noise = rng.standard_normal(wheel_true.shape)
    wheel_read = wheel_true + cfg.odom_noise_frac * np.abs(wheel_true) * noise
    x0, y0, th0 = (float(v) for v in start_xyt)
    odom = [(x0, y0, th0)]
    for dr, dl in wheel_read:
        odom.append(_integrate_arc(odom[-1], (dr + dl) / 2, (dr - dl) / b))
    return wheel_read, odom


def with_odometry_noise(run: SimRun, odom_noise_frac: float) -> SimRun:
    """``run`` with its odometry read at another wheel noise: the run :func:`simulate_run` makes
    with that ``odom_noise_frac`` and the same seed (same scans and truth), without casting the
    scans again."""
    cfg = replace(run.config, odom_noise_frac=float(odom_noise_frac))
    rng_odom = np.random.default_rng(np.random.SeedSequence(cfg.seed).spawn(2)[0])
    wheel_read, odom = _read_odometry(run.truth_xyt[0], run.wheel_true_m, cfg, rng_odom)
    scans = [replace(s, odom_pose=o) for s, o in zip(run.scans, odom, strict=True)]
    return replace(run, scans=scans, config=cfg, wheel_read_m=wheel_read)


# -- the sensor ---------------------------------------------------------------------------------------
def _beam_geometry(cfg: SimConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Horizontal heading of each beam, horizontal travel per metre of range, floor range [m]."""
    a = cfg.angles_rad
    ts = math.radians(cfg.tilt_deg)
    if ts == 0.0:
        return a, np.ones_like(a), np.full_like(a, np.inf)
    heading = np.arctan2(np.sin(a), np.cos(a) * math.cos(ts))
    horiz = np.sqrt((np.cos(a) * math.cos(ts)) ** 2 + np.sin(a) ** 2)
    down = np.cos(a) * math.sin(ts)
    with np.errstate(divide="ignore"):
        floor = np.where(down > 1e-9, cfg.sensor_height_m / np.maximum(down, 1e-300), np.inf)
    return heading, horiz, floor


def simulate_run(world: World, config: SimConfig | None = None, *, max_scans: int | None = None) -> SimRun:
    """Drive ``world.path_xy`` at ``config.speed_mps`` and scan every ``config.scan_period_s``.

    Deterministic for ``config.seed``; ``max_scans`` truncates the run (its scans equal the first
    ones of the full run).
    """
    cfg = config or SimConfig()
    limited = cfg.max_turn_rate_radps > 0
    pieces = _smooth_path(world.path_xy, cfg.turn_radius_m, in_place_turns=limited)
    if limited:
        times, s_along, truth = _timed_poses(pieces, cfg)
        n = times.shape[0] if max_scans is None else max(1, min(times.shape[0], int(max_scans)))
        times, s_along, truth = times[:n], s_along[:n], truth[:n]
    else:
        total = pieces[-1].s0 + pieces[-1].length
        n = math.floor(total / (cfg.speed_mps * cfg.scan_period_s)) + 1
        if max_scans is not None:
            n = max(1, min(n, int(max_scans)))
        times = cfg.scan_period_s * np.arange(n)
        s_along = np.minimum(cfg.speed_mps * times, total)
        truth = np.array([_pose_on(pieces, float(s)) for s in s_along])
    truth[:, 2] = np.arctan2(np.sin(truth[:, 2]), np.cos(truth[:, 2]))

    # independent streams: odometry and sensor noise do not shift when one of them changes
    ss = np.random.SeedSequence(cfg.seed)
    rng_odom, rng_scan = (np.random.default_rng(c) for c in ss.spawn(2))

    # odometry: wheel travel per step, read with 10 % noise, integrated as arcs
    b = cfg.wheel_base_m
    ds = np.diff(s_along)
    dth = np.array([_wrap(t1 - t0) for t0, t1 in zip(truth[:-1, 2], truth[1:, 2])])
    wheel_true = np.column_stack([ds + dth * b / 2, ds - dth * b / 2])
    wheel_read, odom = _read_odometry(truth[0], wheel_true, cfg, rng_odom)

    # scans
    segs = world.segments_xy
    n_map = world.n_map
    heading, horiz, floor_r = _beam_geometry(cfg)
    angles = cfg.angles_rad
    rmax = cfg.range_mode_m
    res = cfg.resolution_m
    scans: list[Scan] = []
    hits_all = np.empty((n, angles.shape[0]), np.int32)
    n_valid = 0
    n_obstacle = 0
    meta = {"simulated": world.name}
    if cfg.tilt_deg > 0:
        meta |= {"tilt_rad": math.radians(cfg.tilt_deg), "sensor_height_m": cfg.sensor_height_m}
    for k in range(n):
        d_h, ids = raycast(truth[k], heading, segs, rmax)
        r = d_h / horiz
        floor = floor_r < r
        r = np.where(floor, floor_r, r)
        ids = np.where(floor, FLOOR_HIT, ids)
        ids = np.where(r < rmax, ids, -1)
        meas = r + cfg.range_noise_m * rng_scan.standard_normal(r.shape)
        meas = np.round(meas / res) * res
        drop = rng_scan.random(r.shape) < cfg.dropout_prob
        ok = (ids != -1) & ~drop & (meas > 0) & (meas < rmax)
        meas = np.where(ok, meas, np.nan)
        ids = np.where(ok, ids, -1)
        hits_all[k] = ids
        walls = ids >= 0
        n_valid += int(walls.sum())
        n_obstacle += int((ids >= n_map).sum())
        scans.append(
            Scan(
                float(times[k]),
                angles,
                meas,
                max_range_m=rmax,
                odom_pose=odom[k],
                meta=meta,
            )
        )
    ratio = n_obstacle / n_valid if n_valid else 0.0
    return SimRun(
        scans=scans,
        truth_xyt=truth,
        times_s=times,
        obstacle_ratio=float(ratio),
        map=world.map,
        world_name=world.name,
        config=cfg,
        wheel_true_m=wheel_true,
        wheel_read_m=wheel_read,
        hit_ids=hits_all,
        n_map=n_map,
    )
