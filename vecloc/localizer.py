"""The localizer: odometry prediction, then the paper's three steps on each scan.

:func:`process_scan` is pure: given a scan, a map, parameters and the predicted pose with its
covariance, it extracts vectors (step 1), matches them (step 2), estimates the pose (step 3) and
fuses it with the prediction. :class:`Localizer` is the thin stateful wrapper that keeps the
last pose, covariance and odometry reading.

The fusion is a Kalman update restricted to what the scan observes: in the singular case (all
matched vectors parallel: a plain corridor) only the offset across the vectors and the heading are
corrected, and the covariance along the corridor keeps growing with odometry until a door,
corner or cross wall is matched.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from enum import StrEnum

import numba as nb
import numpy as np

from vecloc.errors import EstimationError
from vecloc.estimation import NO_END_VAR, PoseEstimate, _prepare, _result, _solve, estimate_pose
from vecloc.extraction import ScanVectors, extract_vectors
from vecloc.geometry import compose, interpolate_pose, motion_novelty, relative, se2_exp, se2_log, wrap_angle
from vecloc.matching import Matches, _match, candidate_box, explained_fraction_in, match_points
from vecloc.params import EstimationParams, LocalizerParams, MatchingParams, MotionParams
from vecloc.scan import Scan, scan_points_xy
from vecloc.vmap import VectorMap

__all__ = [
    "Localizer",
    "Status",
    "StepResult",
    "iter_localizer",
    "predict",
    "process_scan",
    "run_localizer",
    "scan_view_share",
]


#: scan points tested for the health score (a subsample: the share is what matters)
_HEALTH_POINTS = 48
#: far relocalizations are checked against the scans of the path before (Localizer._anchors):
#: one kept per this much odometry motion [m, rad], at most this many
_ANCHOR_STEP_M = 0.1
_ANCHOR_STEP_RAD = 0.1
_ANCHORS = 128


@dataclass(frozen=True, eq=False)
class _Anchor:
    """A scan the tracker was healthy on: its time, points (robot frame), odometry, explained share."""

    t: float
    points_xy: np.ndarray
    odom: tuple[float, float, float]
    explained: float


def _moved(a, b) -> bool:
    """Whether odometry went from ``a`` to ``b`` by an anchor's step or more (in position or heading)."""
    return math.hypot(b[0] - a[0], b[1] - a[1]) >= _ANCHOR_STEP_M or abs(wrap_angle(b[2] - a[2])) >= _ANCHOR_STEP_RAD


#: scan points the point fallback pairs with the map, at most (a subsample)
_POINT_PAIRS_MAX = 120
#: heading hypotheses on each side of the prediction, at most
_MAX_HEADING_STEPS = 4
_ZERO_OFFSET = np.zeros(1)


class Status(StrEnum):
    """What a scan did to the pose."""

    OK = "ok"  #: full correction (x, y, theta)
    SINGULAR = "singular"  #: all matched vectors parallel: corrected across them and in heading only
    TOO_FEW_MATCHES = "too_few_matches"  #: prediction kept
    REJECTED = "rejected"  #: a correction was found but failed a check; prediction kept
    LOST = "lost"  #: the pose is not known any more (the tracker searches for it)
    GLOBAL = "global"  #: no pose yet: global localization is gathering evidence


@dataclass(frozen=True, eq=False)
class StepResult:
    """Everything one scan produced, for the caller, the dashboard and the logs."""

    t: float
    pose: np.ndarray  # (3,) x [m], y [m], theta [rad], map frame
    cov: np.ndarray  # (3, 3)
    predicted_pose: np.ndarray
    predicted_cov: np.ndarray
    status: Status
    points_xy: np.ndarray  # (P, 2) valid scan points, robot frame
    vectors: ScanVectors  # robot frame
    matches: Matches  # scan_index into ``vectors``, map_index into the map
    candidate_box: np.ndarray  # psi_G (xmin, ymin, xmax, ymax), map frame
    estimate: PoseEstimate | None
    reason: str = ""
    timings_s: dict[str, float] = field(default_factory=dict)
    explained: float = math.nan  # share of the scan's points the map explains at ``pose`` (the health)
    from_points: bool = False  # the estimate came from the scan's points (too few vectors), not its vectors
    view_share: float = 1.0  # the share of one independent view the estimate counted for (process_scan)

    @property
    def n_scan_vectors(self) -> int:
        return len(self.vectors)

    @property
    def n_matches(self) -> int:
        return len(self.matches)


def predict(pose, cov, delta, params: MotionParams) -> tuple[np.ndarray, np.ndarray]:
    """Move ``pose`` by an odometry increment ``delta`` = (dx, dy, dtheta) in the robot frame.

    The noise grows with the distance and the turn of the increment (std-devs per metre and per
    radian, see :class:`MotionParams`), along the motion, sideways and in heading.
    """
    new, f, q = _motion_parts(pose, delta, params)
    return new, _propagated(cov, f, q)


def _propagated(cov, f, q) -> np.ndarray:
    """``f cov f^T + q``, symmetrized: a covariance carried through a motion's Jacobian ``f``."""
    new_cov = f @ np.asarray(cov, np.float64) @ f.T + q
    return 0.5 * (new_cov + new_cov.T)


def _motion_parts(pose, delta, params: MotionParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`predict`'s moved pose, its Jacobian with respect to the pose, and the motion's noise."""
    x, y, th = (float(v) for v in pose)
    dx, dy, dth = (float(v) for v in delta)
    c, s = math.cos(th), math.sin(th)
    new = np.array([x + c * dx - s * dy, y + s * dx + c * dy, float(wrap_angle(th + dth))])
    ds = math.hypot(dx, dy)
    adth = abs(dth)
    var_along = (params.trans_per_trans * ds) ** 2 + (params.trans_per_rot * adth) ** 2
    var_side = (params.lateral_per_trans * ds) ** 2
    var_rot = (params.rot_per_rot * adth) ** 2 + (params.rot_per_trans * ds) ** 2
    f = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
    # rot diag(var_along, var_side, var_rot) rot^T, written out
    cc, ss, cs = c * c, s * s, c * s * (var_along - var_side)
    q = np.array(
        [
            [cc * var_along + ss * var_side, cs, 0.0],
            [cs, ss * var_along + cc * var_side, 0.0],
            [0.0, 0.0, var_rot],
        ]
    )
    return new, f, q


def _weights(vectors: ScanVectors, min_sigma_m: float) -> np.ndarray:
    # eq. 9: a vector weighs N_k l_k / sigma_k
    return vectors.n_points * vectors.length_m / np.maximum(vectors.sigma_m, min_sigma_m)


@nb.njit(cache=True)
def _mat_mul(a, b):
    """``a @ b`` for the small matrices of :func:`_fuse` (a loop: BLAS costs more at this size)."""
    out = np.zeros((a.shape[0], b.shape[1]))
    for i in range(a.shape[0]):
        for j in range(b.shape[1]):
            acc = 0.0
            for m in range(a.shape[1]):
                acc += a[i, m] * b[m, j]
            out[i, j] = acc
    return out


@nb.njit(cache=True)
def _sym_pinv(s):
    """The pseudo-inverse of a small symmetric positive semi-definite matrix: its inverse in closed
    form when well conditioned, numpy's ``pinv`` otherwise."""
    k = s.shape[0]
    tr = 0.0
    for i in range(k):
        tr += abs(s[i, i])
    out = np.empty((k, k))
    if k == 1:
        if s[0, 0] > 1e-300:
            out[0, 0] = 1.0 / s[0, 0]
            return out
    elif k == 2:
        det = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
        if det > 1e-10 * tr * tr:
            out[0, 0], out[1, 1] = s[1, 1] / det, s[0, 0] / det
            out[0, 1], out[1, 0] = -s[0, 1] / det, -s[1, 0] / det
            return out
    elif k == 3:
        c00 = s[1, 1] * s[2, 2] - s[1, 2] * s[2, 1]
        c01 = s[1, 2] * s[2, 0] - s[1, 0] * s[2, 2]
        c02 = s[1, 0] * s[2, 1] - s[1, 1] * s[2, 0]
        det = s[0, 0] * c00 + s[0, 1] * c01 + s[0, 2] * c02
        if det > 1e-10 * tr * tr * tr:
            out[0, 0] = c00 / det
            out[1, 0] = c01 / det
            out[2, 0] = c02 / det
            out[0, 1] = (s[0, 2] * s[2, 1] - s[0, 1] * s[2, 2]) / det
            out[1, 1] = (s[0, 0] * s[2, 2] - s[0, 2] * s[2, 0]) / det
            out[2, 1] = (s[0, 1] * s[2, 0] - s[0, 0] * s[2, 1]) / det
            out[0, 2] = (s[0, 1] * s[1, 2] - s[0, 2] * s[1, 1]) / det
            out[1, 2] = (s[0, 2] * s[1, 0] - s[0, 0] * s[1, 2]) / det
            out[2, 2] = (s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]) / det
            return out
    return np.linalg.pinv(s)


@nb.njit(cache=True)
def _fuse(pose_pred, cov_pred, est_pose, est_cov, obs):
    """Kalman update with the observed part y = L xi of the correction xi (L = ``obs``, k x 3).

    Returns the fused pose, its covariance (Joseph form) and the innovation's Mahalanobis distance.
    """
    xi = est_pose - pose_pred
    xi[2] = math.atan2(math.sin(xi[2]), math.cos(xi[2]))
    obs_t = np.ascontiguousarray(obs.T)
    y = _mat_mul(obs, xi.reshape(3, 1))
    r = _mat_mul(_mat_mul(obs, est_cov), obs_t)
    s = _mat_mul(_mat_mul(obs, cov_pred), obs_t) + r
    s_inv = _sym_pinv(0.5 * (s + s.T))
    d2 = _mat_mul(_mat_mul(y.T, s_inv), y)[0, 0]
    k = _mat_mul(_mat_mul(cov_pred, obs_t), s_inv)
    pose = pose_pred + _mat_mul(k, y)[:, 0]
    pose[2] = math.atan2(math.sin(pose[2]), math.cos(pose[2]))
    ikl = np.eye(3) - _mat_mul(k, obs)
    cov = _mat_mul(_mat_mul(ikl, cov_pred), np.ascontiguousarray(ikl.T)) + _mat_mul(
        _mat_mul(k, r), np.ascontiguousarray(k.T)
    )
    return pose, 0.5 * (cov + cov.T), math.sqrt(max(d2, 0.0))


def _gates(cov_pred, mp: MatchingParams) -> tuple[float, float, tuple[float, float, float]]:
    """The direction gate [rad], the heading variance [rad^2] the distance gate widens with, and
    how much the candidate region grows (x [m], y [m], phi [rad]), all from the predicted pose
    uncertainty (``matching.gate_sigma`` std-devs; 0: the fixed gates)."""
    k = mp.gate_sigma
    if k <= 0:
        return mp.max_angle_rad, 0.0, (0.0, 0.0, 0.0)
    var_theta = max(float(cov_pred[2, 2]), 0.0)
    sig_theta = math.sqrt(var_theta)
    angle = min(mp.max_angle_rad + k * sig_theta, max(mp.max_angle_cap_rad, mp.max_angle_rad))
    grow = (
        k * math.sqrt(max(float(cov_pred[0, 0]), 0.0)),
        k * math.sqrt(max(float(cov_pred[1, 1]), 0.0)),
        k * sig_theta,
    )
    return angle, var_theta, grow


@nb.njit(cache=True)
def _max_range2(points) -> float:
    best = 0.0
    for i in range(points.shape[0]):
        best = max(best, points[i, 0] * points[i, 0] + points[i, 1] * points[i, 1])
    return best


@nb.njit(cache=True)
def _end_range2_quantile(start_xy, end_xy, q) -> float:
    """The ``q`` quantile (lower element) of the squared ranges of the vectors' end points."""
    n = start_xy.shape[0]
    r2 = np.empty(2 * n)
    for i in range(n):
        r2[i] = start_xy[i, 0] * start_xy[i, 0] + start_xy[i, 1] * start_xy[i, 1]
        r2[n + i] = end_xy[i, 0] * end_xy[i, 0] + end_xy[i, 1] * end_xy[i, 1]
    r2.sort()
    return r2[int(q * (2 * n - 1))]


def _reach_m(points: np.ndarray, max_range_m: float) -> float:
    """How far this scan sees: its farthest valid point (the candidate region need not reach
    further than the returns; an 80 m scanner indoors sees 10-30 m)."""
    if points.shape[0] == 0:
        return min(max_range_m, 1.0)
    return min(max_range_m, math.sqrt(_max_range2(points)) + 0.5)


@functools.lru_cache(maxsize=8)
def _model_cov(ep: EstimationParams) -> np.ndarray:
    """The model error's covariance (read-only: one array per parameter set)."""
    cov = np.diag([ep.model_sigma_xy_m**2, ep.model_sigma_xy_m**2, ep.model_sigma_theta_rad**2])
    cov.flags.writeable = False
    return cov


def _with_cov(est: PoseEstimate, cov: np.ndarray) -> PoseEstimate:
    """``est`` with another covariance (``dataclasses.replace`` costs more than the whole estimate)."""
    return PoseEstimate(
        est.pose, est.correction, cov, est.observable, est.singular, est.ok, est.residual_rms_m, est.cost, est.n_roots
    )


def _major_axis(cov) -> np.ndarray:
    """The unit direction (2,) of the largest variance of the position block of ``cov`` (the
    eigenvector of :func:`_max_var_xy`'s eigenvalue; x for a round one)."""
    a, b, d = float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1])
    ang = 0.5 * math.atan2(2.0 * b, a - d)
    return np.array([math.cos(ang), math.sin(ang)])


def _max_var_xy(cov) -> float:
    """The largest eigenvalue of the position block of ``cov`` (3 x 3 or 2 x 2), at least 0."""
    a, b, d = float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1])
    return max(0.5 * (a + d) + math.hypot(0.5 * (a - d), b), 0.0)


def scan_view_share(prev_pose, pose_pred, ep: EstimationParams) -> float:
    """How much of one independent view of the map a scan taken at ``pose_pred`` adds to the one
    taken at ``prev_pose``: the distance moved over ``estimation.view_distance_m`` plus the turn
    over ``estimation.view_angle_rad``, within [``estimation.view_min_share``, 1].

    Scans a few millimetres apart see the same walls from the same place: the errors of their
    estimates (the map's own, a pairing that is a little off, a box's corner) are the same, and a
    filter that fuses each as news grows confident of them. The AMCL counterpart is its update
    distance (``update_min_d``), which skips such scans; here each counts for its share. The global
    tracker weighs its evidence by the same measure (:func:`vecloc.geometry.motion_novelty`)."""
    if ep.view_distance_m <= 0:
        return 1.0
    if not (np.isfinite(prev_pose).all() and np.isfinite(pose_pred).all()):
        return 1.0
    delta = relative(prev_pose, pose_pred)
    return min(max(motion_novelty(delta, ep.view_distance_m, ep.view_angle_rad), ep.view_min_share), 1.0)


def _position_scaled(cov: np.ndarray, factor: float) -> np.ndarray:
    """``cov`` with its position part (x, y rows and columns) scaled by ``factor`` (the variances
    by ``factor``, the correlations with the heading by its square root)."""
    r = math.sqrt(factor)
    s = np.array([r, r, 1.0])
    return cov * s[:, None] * s[None, :]


@nb.njit(cache=True)
def _floor_cov(cov: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """``cov`` raised to at least the floor (x, y: ``floor[0, 0]`` in every direction; theta:
    ``floor[2, 2]``), the correlations scaled along: ``S cov S^T`` with S scaling the position's
    principal axes and the heading. Per axis of the map instead, a covariance long along a corridor
    at 28 deg to the x axis was widened across it, and the next fix across the walls took that back
    from its length: the variance along the corridor stayed at 2.6 cm while the pose drifted 8 cm."""
    a = cov[0, 0]
    b = cov[0, 1]
    c = cov[1, 1]
    half = 0.5 * (a - c)
    r = math.sqrt(half * half + b * b)
    lam1 = max(0.5 * (a + c) + r, 1e-300)
    lam2 = max(0.5 * (a + c) - r, 1e-300)
    ang = 0.5 * math.atan2(2.0 * b, a - c)  # the major axis (0 for a round one)
    co = math.cos(ang)
    si = math.sin(ang)
    f_xy = floor[0, 0]
    s1 = math.sqrt(max(lam1, f_xy) / lam1)
    s2 = math.sqrt(max(lam2, f_xy) / lam2)
    sm = np.zeros((3, 3))
    # V diag(s1, s2) V^T, V = [[co, -si], [si, co]]
    sm[0, 0] = co * co * s1 + si * si * s2
    sm[0, 1] = co * si * (s1 - s2)
    sm[1, 0] = sm[0, 1]
    sm[1, 1] = si * si * s1 + co * co * s2
    v = max(cov[2, 2], 1e-300)
    sm[2, 2] = math.sqrt(max(v, floor[2, 2]) / v)
    out = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for k in range(3):
                for m in range(3):
                    acc += sm[i, k] * cov[k, m] * sm[j, m]
            out[i, j] = acc
    return out


@nb.njit(cache=True)
def _heading_peak(s_start, s_end, pose_theta, cand, m_dir, m_len, spread, kernel):
    """The heading offset in [-spread, spread] [rad] on which the most scan-vector length agrees
    with candidate map directions (a kernel vote of every scan / map direction pair; vectors
    shorter than one kernel width of direction noise do not vote)."""
    n_s = s_start.shape[0]
    s_dir = np.empty((n_s, 2))
    s_len = np.empty(n_s)
    for i in range(n_s):
        dx = s_end[i, 0] - s_start[i, 0]
        dy = s_end[i, 1] - s_start[i, 1]
        n = np.hypot(dx, dy)
        s_len[i] = n
        n = max(n, 1e-12)
        s_dir[i, 0] = dx / n
        s_dir[i, 1] = dy / n
    n_bins = 2 * math.ceil(spread / (kernel / 2.0)) + 1
    res = 2.0 * spread / (n_bins - 1)
    votes = np.zeros(n_bins)
    m_ang = np.empty(cand.shape[0])
    for p in range(cand.shape[0]):
        m_ang[p] = math.atan2(m_dir[cand[p], 1], m_dir[cand[p], 0])
    for i in range(s_dir.shape[0]):
        if s_len[i] < 0.3:
            continue
        a = math.atan2(s_dir[i, 1], s_dir[i, 0]) + pose_theta
        for p in range(cand.shape[0]):
            j = cand[p]
            d = m_ang[p] - a
            while d > math.pi:  # wrapped without trigonometry (|d| < 3 pi)
                d -= 2.0 * math.pi
            while d < -math.pi:
                d += 2.0 * math.pi
            if abs(d) > spread + 2.0 * kernel:
                continue
            wgt = s_len[i] * min(m_len[j], s_len[i])
            lo = max(0, int((d - 2.0 * kernel + spread) / res))
            hi = min(n_bins - 1, int((d + 2.0 * kernel + spread) / res) + 1)
            for b in range(lo, hi + 1):
                u = (-spread + b * res - d) / (2.0 * kernel)
                if u * u < 1.0:
                    votes[b] += wgt * (1.0 - u * u) ** 2  # biweight kernel, zero beyond 2 kernels
    best = 0
    for b in range(n_bins):
        if votes[b] > votes[best]:
            best = b
    return -spread + best * res


def _heading_offsets(vectors: ScanVectors, var_theta: float, mp: MatchingParams, pose_pred, mm, cand):
    """Heading hypotheses [rad] about the prediction, and the heading variance left within each.

    While gate_sigma std-devs of heading move the scan's far end points (90th percentile of range,
    at most ``matching.heading_search_range_m``) by less than the distance gate, one hypothesis with
    a gate widened by the heading term suffices.
    Beyond that, one wide gate would pair clutter with walls: the heading the scan's and the map's
    vector directions agree on best (a vote within the uncertainty) becomes a second hypothesis,
    and both are matched with a gate as tight as one distance gate of end-point motion.
    """
    k = mp.gate_sigma
    if k <= 0 or var_theta <= 0 or len(vectors) == 0:
        return _ZERO_OFFSET, var_theta
    if k * math.sqrt(var_theta) <= mp.max_distance_m / mp.heading_search_range_m:
        return _ZERO_OFFSET, var_theta  # within one gate even at the farthest range judged
    r_far = min(
        math.sqrt(max(_end_range2_quantile(vectors.start_xy, vectors.end_xy, 0.9), 1e-6)), mp.heading_search_range_m
    )
    spread = min(k * math.sqrt(var_theta), max(mp.max_angle_cap_rad, mp.max_angle_rad))
    step = mp.max_distance_m / r_far
    if spread <= step:
        return _ZERO_OFFSET, var_theta
    peak = _heading_peak(
        vectors.start_xy,
        vectors.end_xy,
        float(pose_pred[2]),
        cand,
        mm.unit_directions,
        mm.lengths_m,
        spread,
        step / 2.0,
    )
    left = (step / 2.0) ** 2 / k**2
    if abs(peak) < step / 2.0:
        return _ZERO_OFFSET, left
    return np.array([0.0, peak]), left


@nb.njit(cache=True)
def _shift_peak(p_map, sx, sy, ux, uy, cand, m_start, m_dir, m_len, spread, kernel, min_cos):
    """The shift along (ux, uy) in [-spread, spread] [m] on which the most scan points (map frame, the
    sensor at (sx, sy)) land on candidate map vectors across that direction (normal within
    acos(min_cos) of it) facing the sensor: a kernel vote of every point / map vector pair. Walls
    along the direction score every shift alike and do not vote. Returns the peak and its votes."""
    n_bins = 2 * math.ceil(spread / (kernel / 2.0)) + 1
    res = 2.0 * spread / (n_bins - 1)
    votes = np.zeros(n_bins)
    for p in range(cand.shape[0]):
        j = cand[p]
        dx, dy = m_dir[j, 0], m_dir[j, 1]
        nx, ny = -dy, dx  # the free side is on the vector's left
        nu = nx * ux + ny * uy
        if abs(nu) < min_cos:
            continue
        ax, ay = m_start[j, 0], m_start[j, 1]
        for i in range(p_map.shape[0]):
            s = -((p_map[i, 0] - ax) * nx + (p_map[i, 1] - ay) * ny) / nu
            if abs(s) > spread + 2.0 * kernel:
                continue
            t = (p_map[i, 0] + s * ux - ax) * dx + (p_map[i, 1] + s * uy - ay) * dy
            if t < -kernel or t > m_len[j] + kernel:
                continue
            if (sx + s * ux - ax) * nx + (sy + s * uy - ay) * ny <= 0.0:
                continue  # the sensor there would be behind the wall
            lo = max(0, int((s - 2.0 * kernel + spread) / res))
            hi = min(n_bins - 1, int((s + 2.0 * kernel + spread) / res) + 1)
            for b in range(lo, hi + 1):
                v = (-spread + b * res - s) / (2.0 * kernel)
                if v * v < 1.0:
                    votes[b] += (1.0 - v * v) ** 2  # biweight kernel, zero beyond 2 kernels
    best = 0
    for b in range(n_bins):
        if votes[b] > votes[best]:
            best = b
    return -spread + best * res, votes[best]


def _position_offsets(points, cov_pred, mp: MatchingParams, ep: EstimationParams, pose_pred, mm, cand):
    """Position hypotheses about the prediction along the major axis of its uncertainty: the shifts
    [m], the axis, and the covariance each is matched with.

    While gate_sigma std-devs along that axis stay within two distance gates, one hypothesis with a
    gate widened by them suffices. Beyond that (a bare scanner that drove down a plain corridor and
    stood still: the scans could not tell), one wide gate pairs the scan's walls with the nearest
    map walls, often the wrong ones: the shift on which the scan's points and the map's walls across
    the axis agree best (a vote within the uncertainty, at most ``matching.position_search_cap_m``)
    becomes a second hypothesis, matched with a gate as tight as one distance gate (the prediction
    keeps its wide one: the search only adds an alternative, which must explain more of the scan).
    """
    k = mp.gate_sigma
    u = _major_axis(cov_pred)
    if k <= 0 or mp.position_search_cap_m <= 0 or points.shape[0] < max(ep.along_min_points, 1):
        return _ZERO_OFFSET, u, cov_pred
    var_u = _max_var_xy(cov_pred)
    step = mp.max_distance_m
    if k * math.sqrt(var_u) <= 2.0 * step:
        return _ZERO_OFFSET, u, cov_pred
    spread = min(k * math.sqrt(var_u), mp.position_search_cap_m)
    pts = points[:: max(1, points.shape[0] // (2 * _POINT_PAIRS_MAX))]
    p_map = np.ascontiguousarray(_to_map(pts, pose_pred))
    peak, votes = _shift_peak(
        p_map, float(pose_pred[0]), float(pose_pred[1]), float(u[0]), float(u[1]), cand, mm.start_xy,
        mm.unit_directions, mm.lengths_m, spread, step / 2.0, float(ep.along_min_cos),
    )  # fmt: skip
    if abs(peak) < step / 2.0 or votes < ep.along_min_points:
        return _ZERO_OFFSET, u, cov_pred  # nothing across the axis says otherwise: the one wide gate
    left = (step / 2.0) ** 2 / k**2
    cov_h = np.asarray(cov_pred, np.float64).copy()
    cov_h[:2, :2] -= (var_u - left) * np.outer(u, u)
    return np.array([0.0, peak]), u, cov_h


def _points_estimate(points, pose_pred, cov_pred, mm, cand, params: LocalizerParams) -> PoseEstimate | None:
    """Steps 2-3 with the scan's points instead of its vectors: each point paired with the nearest
    map vector facing the sensor (a first gate grown with the predicted uncertainty, then
    ``matching.refine_distance_m``), and the same closed form (eq. 9-29) with each point as a
    vector of zero length. None with fewer than ``estimation.point_fallback_pairs`` pairs, or when
    fewer than ``estimation.point_fallback_share`` of the points pair up at the end."""
    sp, mp, ep = params.segmentation, params.matching, params.estimation
    pts = points[:: max(1, points.shape[0] // _POINT_PAIRS_MAX)]
    if pts.shape[0] < ep.point_fallback_pairs:
        return None
    k = mp.gate_sigma
    r_med = float(np.median(np.sqrt((pts**2).sum(1))))
    sig_xy = math.sqrt(_max_var_xy(cov_pred))
    gate = min(
        mp.max_distance_m + k * (sig_xy + r_med * math.sqrt(max(float(cov_pred[2, 2]), 0.0))), mp.max_distance_cap_m
    )
    pose = np.asarray(pose_pred, np.float64)
    var = sp.range_sigma_m**2
    est = None
    for gate_m in (gate, max(mp.refine_distance_m, sp.range_sigma_m * 3.0), max(mp.refine_distance_m, 0.03)):
        m = match_points(pts, pose, mm, cand, gate_m)
        if len(m) < ep.point_fallback_pairs:
            return None
        c, s = math.cos(pose[2]), math.sin(pose[2])
        p = pts[m.scan_index]
        placed = np.column_stack([pose[0] + c * p[:, 0] - s * p[:, 1], pose[1] + s * p[:, 0] + c * p[:, 1]])
        pcov = np.broadcast_to(np.eye(2) * var, (len(m), 2, 2)).copy()
        w = np.full(len(m), 1.0 / sp.range_sigma_m)
        try:
            e = estimate_pose(pose, placed, placed, pcov, pcov, w, mm.start_xy[m.map_index], mm.end_xy[m.map_index], ep)
        except EstimationError:
            return None
        if not e.ok:
            return None
        est, pose = e, e.pose
    # only where the map explains most of the scan: in clutter, points of objects pair with walls
    if len(m) < ep.point_fallback_share * pts.shape[0]:
        return None
    return est


def _spans_pieces(vectors: ScanVectors, matches: Matches, mm) -> bool:
    """Whether every matched scan vector is longer than the map vector it is paired with."""
    if len(matches) == 0:
        return False
    return bool((vectors.length_m[matches.scan_index] > mm.lengths_m[matches.map_index]).all())


def _along_from_points(points, est: PoseEstimate, cov_pred, mm, cand, params: LocalizerParams) -> PoseEstimate | None:
    """A singular estimate (all matched vectors parallel: a corridor) fixed along the walls by the
    scan's points on map walls across them: a far end wall too far for a vector of its own, a door
    jamb. Each such point gives the shift along the walls that puts it on its wall; the median of
    at least ``estimation.along_min_points`` agreeing shifts, as one more observed direction (its
    variance ``estimation.along_sigma_m`` squared: the wall's own error in the map, not divided
    by the point count).
    None when too few points agree."""
    sp, mp, ep = params.segmentation, params.matching, params.estimation
    n_min = ep.along_min_points
    if n_min <= 0 or points.shape[0] < n_min:
        return None
    nx, ny = float(est.observable[0, 0]), float(est.observable[0, 1])
    u = np.array([-ny, nx])
    sig_u = math.sqrt(max(float(u @ cov_pred[:2, :2] @ u), 0.0))
    tol = max(3.0 * math.hypot(sp.range_sigma_m, ep.map_sigma_m), 0.05)
    # the gate is the prediction's own uncertainty along the walls: wider, and clutter across the
    # corridor (boxes, people) pairs with the walls across it
    first = min(tol + mp.gate_sigma * sig_u, mp.max_distance_cap_m)
    pose = np.asarray(est.pose, np.float64).copy()
    pts = points[:: max(1, points.shape[0] // (4 * _POINT_PAIRS_MAX))]
    for gate_m in (first, max(mp.refine_distance_m, tol)):
        m = match_points(pts, pose, mm, cand, gate_m)
        if len(m) < n_min:
            return None
        d = mm.unit_directions[m.map_index]
        nrm = np.column_stack([-d[:, 1], d[:, 0]])
        nu = nrm @ u
        across = np.abs(nu) >= ep.along_min_cos
        if across.sum() < n_min:
            return None
        c, s = math.cos(pose[2]), math.sin(pose[2])
        p = pts[m.scan_index[across]]
        q = np.column_stack([pose[0] + c * p[:, 0] - s * p[:, 1], pose[1] + s * p[:, 0] + c * p[:, 1]])
        dist = ((q - mm.start_xy[m.map_index[across]]) * nrm[across]).sum(1)
        shift = -dist / nu[across]
        med = float(np.median(shift))
        inl = np.abs(shift - med) <= tol
        # most of the points across agree on the shift (clutter scatters it)
        if int(inl.sum()) < max(n_min, 0.5 * inl.size):
            return None
        pose[:2] += float(np.mean(shift[inl])) * u
    cov = np.asarray(est.cov, np.float64).copy()
    cov[:2, :2] += ep.along_sigma_m**2 * np.outer(u, u)
    obs = np.vstack([est.observable, [u[0], u[1], 0.0]])
    return dataclasses.replace(
        est, pose=pose, correction=pose - (est.pose - est.correction), cov=cov, observable=obs, singular=False
    )


def _to_map(points_xy: np.ndarray, pose) -> np.ndarray:
    """Points (K, 2) in the robot frame placed in the map frame at ``pose`` (x, y, theta)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return points_xy @ np.array([[c, s], [-s, c]]) + np.asarray(pose[:2], np.float64)


@nb.njit(cache=True)
def _shift_scores(pa, pb, seg, gate, radius, step):
    """Scores of the shifts ``s`` = -gate, -gate + step, ..., gate along a line: for each point of
    this scan (coordinates ``pa`` along the line, ``pb`` across it), the best kernel value
    max(0, 1 - d^2 / radius^2) of its distance d, shifted by s, to the last scan's surfaces
    (``seg`` (M, 4): a0, b0, a1, b1, segments between neighbouring points), summed over the points.

    Distances to segments, not to points: the beams' footprints on a wall move with the sensor, so
    matching points to points would favour no motion along the wall (the bias of point-to-point ICP)."""
    n_bins = 2 * int(gate / step + 0.5) + 1
    half = n_bins // 2
    score = np.zeros(n_bins)
    best = np.zeros(n_bins)
    r2 = radius * radius
    for i in range(pa.shape[0]):
        best[:] = 0.0
        for j in range(seg.shape[0]):
            a0, b0, a1, b1 = seg[j, 0], seg[j, 1], seg[j, 2], seg[j, 3]
            if min(b0, b1) > pb[i] + radius or max(b0, b1) < pb[i] - radius:
                continue
            lo_s = min(a0, a1) - radius - pa[i]
            hi_s = max(a0, a1) + radius - pa[i]
            if hi_s < -gate or lo_s > gate:
                continue
            k0 = max(math.ceil(lo_s / step) + half, 0)
            k1 = min(math.floor(hi_s / step) + half, n_bins - 1)
            da, db = a1 - a0, b1 - b0
            ll = da * da + db * db
            y = pb[i] - b0
            for k in range(k0, k1 + 1):
                x = pa[i] + (k - half) * step - a0
                t = 0.0 if ll <= 0.0 else min(max((x * da + y * db) / ll, 0.0), 1.0)
                ex, ey = x - t * da, y - t * db
                v = 1.0 - (ex * ex + ey * ey) / r2
                if v > best[k]:
                    best[k] = v
        for k in range(n_bins):
            score[k] += best[k]
    return score


@nb.njit(cache=True)
def _along_shift_nb(p_now, seg_xy, ux, uy, gate_m, radius_m, n_min):
    pa = p_now[:, 0] * ux + p_now[:, 1] * uy
    pb = -p_now[:, 0] * uy + p_now[:, 1] * ux
    seg = np.empty_like(seg_xy)
    for c in (0, 2):
        seg[:, c] = seg_xy[:, c] * ux + seg_xy[:, c + 1] * uy
        seg[:, c + 1] = -seg_xy[:, c] * uy + seg_xy[:, c + 1] * ux
    step = radius_m / 4.0
    score = _shift_scores(pa, pb, seg, gate_m, radius_m, step)
    base = np.median(score)
    b = int(np.argmax(score))
    peak = score[b] - base
    if peak < n_min:
        return 0.0, 0.0, -1.0  # too weak
    half = score.size // 2
    # the peak's support: the shifts around it scoring at least half of it
    lo = b
    while lo > 0 and score[lo - 1] - base >= 0.5 * peak:
        lo -= 1
    hi = b
    while hi < score.size - 1 and score[hi + 1] - base >= 0.5 * peak:
        hi += 1
    if lo == 0 or hi == score.size - 1:
        return 0.0, 0.0, -1.0  # the peak runs into the edge of the gate
    margin = int(radius_m / step + 0.5)
    for k in range(score.size):
        if (k < lo - margin or k > hi + margin) and score[k] - base >= 0.7 * peak:
            return 0.0, 0.0, -1.0  # a repeated structure: another shift nearly as good
    y0, y1, y2 = score[b - 1], score[b], score[b + 1]
    den = y0 - 2.0 * y1 + y2
    s_best = (b - half) * step
    if den < 0.0:
        s_best += 0.5 * (y0 - y2) / den * step
    # its error, measured on the real logs against their tracked poses: about 12 radii / peak for
    # a sharp peak, and a broad one (few surfaces across, or none sharp) is as uncertain as it is wide
    sigma = max(12.0 * radius_m / peak, 0.5 * ((hi - lo + 1) * step - 1.41 * radius_m))
    return s_best, sigma**2, peak


@nb.njit(cache=True)
def _polyline_segments(points, linked, tol):
    """Segments (M, 4) of the polyline through ordered ``points`` where ``linked[i]`` joins point i
    to i + 1, each run of points that stays within ``tol`` of its chord merged into one segment."""
    n = points.shape[0]
    out = np.empty((max(n - 1, 0), 4))
    m = 0
    i = 0
    while i < n - 1:
        if not linked[i]:
            i += 1
            continue
        k = i + 1
        while k < n - 1 and linked[k]:
            # can the chord i -> k + 1 take point k + 1 with every point between within tol?
            dx, dy = points[k + 1, 0] - points[i, 0], points[k + 1, 1] - points[i, 1]
            ln = math.hypot(dx, dy)
            if ln <= 0.0:
                break
            fits = True
            for q in range(i + 1, k + 1):
                if abs((points[q, 0] - points[i, 0]) * dy - (points[q, 1] - points[i, 1]) * dx) > tol * ln:
                    fits = False
                    break
            if not fits:
                break
            k += 1
        out[m, 0], out[m, 1], out[m, 2], out[m, 3] = points[i, 0], points[i, 1], points[k, 0], points[k, 1]
        m += 1
        i = k
    return out[:m]


@nb.njit(cache=True)
def _linked(points, max_gap, gap_ratio):
    """Which neighbouring robot-frame points lie on one surface: the segmentation's gap rule (a gap
    of at most ``max_gap`` or ``gap_ratio`` times the nearer point's range from the sensor)."""
    n = points.shape[0]
    out = np.empty(max(n - 1, 0), np.bool_)
    for i in range(n - 1):
        gap = math.hypot(points[i + 1, 0] - points[i, 0], points[i + 1, 1] - points[i, 1])
        near = min(math.hypot(points[i, 0], points[i, 1]), math.hypot(points[i + 1, 0], points[i + 1, 1]))
        out[i] = gap <= max(max_gap, gap_ratio * near)
    return out


def _scan_surfaces(points: np.ndarray, sp, pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Segments (M, 4) x0, y0, x1, y1 along the scan's surfaces, placed at ``pose``: neighbouring
    points (robot frame, ordered) on one surface by the segmentation's gap rule joined, straight runs
    merged (within the range noise)."""
    if points.shape[0] < 2:
        return np.zeros((0, 4))
    pts = np.ascontiguousarray(points, dtype=np.float64)
    linked = _linked(pts, float(sp.max_gap_m), float(sp.max_gap_ratio))
    return _polyline_segments(np.ascontiguousarray(_to_map(pts, pose)), linked, 2.0 * sp.range_sigma_m)


def _densely_sampled(points: np.ndarray, sp) -> np.ndarray:
    """Which ordered scan points have both neighbours within half the segmentation's gap rule: on a
    surface sampled densely enough that the last scan, taken a little elsewhere, sampled it into
    segments too (where the beams fan out beyond that, the sampled stretch moves with the sensor)."""
    k = points.shape[0]
    ok = np.zeros(k, dtype=bool)
    if k < 3:
        return ok
    gap = np.hypot(*np.diff(points, axis=0).T)
    rng = np.hypot(points[1:-1, 0], points[1:-1, 1])
    lim = 0.5 * np.maximum(sp.max_gap_m, sp.max_gap_ratio * rng)
    ok[1:-1] = (gap[:-1] <= lim) & (gap[1:] <= lim)
    return ok


class _LastScan:
    """What scan-to-scan matching keeps of the last scan: its surfaces (map frame) and its view.

    Computed when first read: most scans fix their motion from their vectors and never look."""

    def __init__(self, points: np.ndarray, pose: np.ndarray, sp) -> None:
        self._points = points  # (K, 2) robot frame, ordered, at least 2
        self.pose = pose  # (3,) where it was taken
        self._sp = sp

    @functools.cached_property
    def surfaces(self) -> np.ndarray:
        """(M, 4) segments x0, y0, x1, y1, :func:`_scan_surfaces`."""
        return _scan_surfaces(self._points, self._sp, self.pose)

    @functools.cached_property
    def bearing_rad(self) -> tuple[float, float]:
        """The bearings of its first and last valid points (robot frame)."""
        bearing = np.arctan2(self._points[:, 1], self._points[:, 0])
        return (float(bearing.min()), float(bearing.max()))

    @functools.cached_property
    def reach_m(self) -> float:
        """Its largest range."""
        return math.sqrt(_max_range2(np.ascontiguousarray(self._points, np.float64)))


def _in_view(p_map: np.ndarray, last: _LastScan, margin_m: float) -> np.ndarray:
    """Which points (map frame) the last scan saw the place of, ``margin_m`` inside its field of
    view and range: a point outside it would score low for some shifts only because the view moved
    with the sensor (the edges of the view would favour no motion)."""
    c, s = math.cos(last.pose[2]), math.sin(last.pose[2])
    d = p_map - last.pose[:2]
    x, y = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
    r = np.hypot(x, y)
    b = np.arctan2(y, x)
    m = margin_m / np.maximum(r, 1e-9)
    return (r <= last.reach_m - margin_m) & (b >= last.bearing_rad[0] + m) & (b <= last.bearing_rad[1] - m)


def _along_shift(p_now, q_prev, u, gate_m, radius_m, n_min) -> tuple[float, float, float] | None:
    """1-D correlative scan matching (Olson 2009, along one direction): the shift along ``u`` that
    lays this scan's points (map frame) best on the last scan's surfaces ``q_prev`` ((M, 4)
    segments x0, y0, x1, y1 between its neighbouring points, :func:`_scan_surfaces`), within
    +-``gate_m``.

    Points on walls along ``u`` score the same for every shift; what decides is everything else
    the two scans both see: door jambs, wall ends, boxes, an end wall, mapped or not. The peak must
    stand ``n_min`` points above the median score, and no shift further than the kernel
    away may come within 70 % of it (a repeated structure). Returns (shift, its variance, the peak
    in points) or None."""
    p_now = np.ascontiguousarray(p_now, dtype=np.float64)
    shift, var, peak = _along_shift_nb(
        p_now, np.ascontiguousarray(q_prev, dtype=np.float64), float(u[0]), float(u[1]), float(gate_m),
        float(radius_m), float(n_min),
    )  # fmt: skip
    return None if peak < 0.0 else (shift, var, peak)


@nb.njit(cache=True)
def _nonzero_pairs(out_map, out_d2):
    """The matched pairs of a :func:`vecloc.matching._match` output: scan ids, map ids, dist^2."""
    n = 0
    for i in range(out_map.shape[0]):
        if out_map[i] >= 0:
            n += 1
    si = np.empty(n, np.int64)
    mi = np.empty(n, np.int64)
    d2 = np.empty(n)
    k = 0
    for i in range(out_map.shape[0]):
        if out_map[i] >= 0:
            si[k], mi[k], d2[k] = i, out_map[i], out_d2[i]
            k += 1
    return si, mi, d2


@nb.njit(cache=True)
def _solve_at(pose, s_start, s_end, s_scov, s_ecov, w_all, si, m_start, m_end, mi, singular_ratio, map_var, m_ev):
    rel, nrm, rho, w, pcov, tt, ev = _prepare(pose, s_start, s_end, s_scov, s_ecov, w_all, si, m_start, m_end, mi, m_ev)
    return _solve(rel, nrm, rho, w, pcov, singular_ratio, map_var, tt, ev)


@nb.njit(cache=True)
def _pose_after(base, sol):
    """The pose a solution about ``base`` corrects to (its heading wrapped, as ``PoseEstimate.pose``)."""
    th = base[2] + sol[2]
    return np.array([base[0] + sol[0], base[1] + sol[1], math.atan2(math.sin(th), math.cos(th))])


@nb.njit(cache=True)
def _solved_ok(sol) -> bool:
    tx, ty, phi, cov = sol[0], sol[1], sol[2], sol[3]
    return sol[9] > 0 and np.isfinite(cov).all() and math.isfinite(tx) and math.isfinite(ty) and math.isfinite(phi)


@nb.njit(cache=True)
def _associate_nb(
    pose_h, s_start, s_end, s_scov, s_ecov, w_all, cand, m_start, m_end, m_dir, max_angle, max_d2, cov_xy,
    var_theta, k2, cap_d2, refine_angle, refine_d2, min_matches, singular_ratio, map_var, max_residual, m_ev,
):  # fmt: skip
    """:func:`_associate` in one compiled call (the same steps, in the same order)."""
    n_s = s_start.shape[0]
    out_map = np.empty(n_s, np.int64)
    out_d2 = np.empty(n_s)
    _match(pose_h, s_start, s_end, cand, m_start, m_end, m_dir, max_angle, max_d2, cov_xy, var_theta, k2, cap_d2,
           out_map, out_d2)  # fmt: skip
    si, mi, d2 = _nonzero_pairs(out_map, out_d2)
    base = pose_h.copy()
    if si.shape[0] < max(min_matches, 1):
        none = (0.0, 0.0, 0.0, np.zeros((3, 3)), False, 1.0, 0.0, np.zeros(0), 0.0, 0, 0.0)
        return False, si, mi, d2, base, none
    sol = _solve_at(base, s_start, s_end, s_scov, s_ecov, w_all, si, m_start, m_end, mi, singular_ratio, map_var, m_ev)
    ok = _solved_ok(sol)
    if ok and refine_d2 > 0.0:
        est_pose = _pose_after(base, sol)
        _match(est_pose, s_start, s_end, cand, m_start, m_end, m_dir, refine_angle, refine_d2, cov_xy, 0.0, 0.0,
               np.inf, out_map, out_d2)  # fmt: skip
        si2, mi2, d22 = _nonzero_pairs(out_map, out_d2)
        if si2.shape[0] >= min_matches:
            sol2 = _solve_at(est_pose, s_start, s_end, s_scov, s_ecov, w_all, si2, m_start, m_end, mi2, singular_ratio,
                             map_var, m_ev)  # fmt: skip
            if _solved_ok(sol2):
                sol, si, mi, d2, base = sol2, si2, mi2, d22, est_pose
    if ok:
        keep = ~(sol[7] > max_residual)  # (not <=: a NaN residual is kept, as estimate_pairs' callers do)
        n_kept = int(keep.sum())
        if n_kept < keep.shape[0] and n_kept >= min_matches:
            est_pose = _pose_after(base, sol)
            si3 = si[keep]
            mi3 = mi[keep]
            d23 = d2[keep]
            sol3 = _solve_at(est_pose, s_start, s_end, s_scov, s_ecov, w_all, si3, m_start, m_end, mi3, singular_ratio,
                             map_var, m_ev)  # fmt: skip
            if _solved_ok(sol3):
                sol, si, mi, d2, base = sol3, si3, mi3, d23, est_pose
    return True, si, mi, d2, base, sol


def _associate(vectors, w, pose_h, mm, cand, max_angle, cov_pred, var_theta, mp: MatchingParams, ep: EstimationParams):
    """Step 2 at ``pose_h``, then step 3: the closed-form estimate, a second matching pass at the
    estimate with a tighter gate, and a last estimate without pairs whose residual is implausible.

    Returns the matches and the estimate (None with fewer than ``estimation.min_matches`` pairs).
    One compiled call (:func:`_associate_nb`): the per-call overhead of the steps was most of a scan's time.
    """
    n_cand = int(cand.shape[0])
    if len(vectors) == 0:
        return Matches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), n_cand), None
    cap = max(mp.max_distance_cap_m, mp.max_distance_m)
    found, si, mi, d2, base, sol = _associate_nb(
        np.asarray(pose_h, np.float64), vectors.start_xy, vectors.end_xy, vectors.start_cov, vectors.end_cov,
        np.asarray(w, np.float64), cand, mm.start_xy, mm.end_xy, mm.unit_directions, float(max_angle),
        mp.max_distance_m**2, np.asarray(cov_pred[:2, :2], np.float64), float(var_theta), mp.gate_sigma**2, cap**2,
        float(mp.max_angle_rad), mp.refine_distance_m**2 if mp.refine_distance_m > 0 else 0.0, int(ep.min_matches),
        float(ep.singular_ratio), ep.map_sigma_m**2, float(ep.max_residual_m),
        getattr(mm, "end_normal_var", NO_END_VAR),
    )  # fmt: skip
    matches = Matches(si, mi, d2, n_cand)
    if not found:
        return matches, None
    return matches, _result(base, sol)


def process_scan(
    scan: Scan,
    vm: VectorMap,
    params: LocalizerParams,
    pose_pred,
    cov_pred,
    *,
    extracted=None,
    view_share: float = 1.0,
) -> StepResult:
    """Steps 1-3 on one scan at a predicted pose; never raises on a bad scan (it reports a status).

    The gates of step 2 (direction, distance, candidate region) grow with the predicted pose
    uncertainty, so a tracker whose prediction has drifted still finds its walls; the estimate's
    covariance (eq. 29) is inflated by the model error the sensor model does not know about
    (``estimation.model_sigma_*``) and the fused covariance never falls below it. ``view_share``
    (0, 1] is how much of one independent view of the map the scan adds: the
    estimate's position covariance is divided by it before the fusion (:func:`scan_view_share`).
    """
    t0 = time.perf_counter()
    pose_pred = np.asarray(pose_pred, np.float64)
    cov_pred = np.asarray(cov_pred, np.float64)
    share = min(max(float(view_share), 1e-6), 1.0) if math.isfinite(view_share) else 1.0
    sp, mp, ep = params.segmentation, params.matching, params.estimation
    # Step 1: vector extraction (robot frame)
    if extracted is None:
        points = scan_points_xy(scan, sp.min_range_m, sp.max_range_m)
        vectors = extract_vectors(points, sp)
    else:  # step 1 already done on this scan with these parameters (the motion from the scans)
        points, vectors = extracted
    t1 = time.perf_counter()
    # Step 2: the candidate region psi_G at the predicted pose, then matching in the map frame
    max_angle, var_theta, grow = _gates(cov_pred, mp)
    a = scan.angles_rad
    off = scan.sensor_offset[2]
    fov = (float(a[0]) + off, float(a[-1]) + off) if a.size else (-math.pi / 2, math.pi / 2)
    box = candidate_box(
        pose_pred,
        mp,
        max_range_m=_reach_m(points, min(sp.max_range_m, scan.max_range_m)),
        fov_min_rad=min(fov),
        fov_max_rad=max(fov),
        grow_x_m=grow[0],
        grow_y_m=grow[1],
        grow_phi_rad=grow[2],
    )
    view = vm.matching_view  # touching collinear map vectors merged (built once per map)
    mm = view.merged
    cand = mm.index.query_box(box)
    w = _weights(vectors, ep.min_sigma_m)
    dist_m = params.tracking.explain_distance_m
    # Steps 2-3 at each heading hypothesis (one unless the heading is too uncertain for one gate);
    # the one whose estimate explains the most of the scan wins
    best: tuple[float, Matches, PoseEstimate | None] | None = None
    offsets, var_theta_left = _heading_offsets(vectors, var_theta, mp, pose_pred, mm, cand)
    shifts, u_shift, cov_h = (
        _position_offsets(points, cov_pred, mp, ep, pose_pred, mm, cand)
        if len(vectors)
        else (_ZERO_OFFSET, None, cov_pred)
    )
    n_hyp = len(offsets) * len(shifts)
    stride = max(1, points.shape[0] // _HEALTH_POINTS)
    for dth, ds in itertools.product(offsets, shifts):
        pose_h = pose_pred + np.array([0.0, 0.0, dth])
        if ds != 0.0:
            pose_h[:2] += ds * u_shift
        # the prediction keeps its one wide gate; a shifted hypothesis is matched tightly
        cov_m = cov_pred if ds == 0.0 else cov_h
        m_h, est_h = _associate(vectors, w, pose_h, mm, cand, max_angle, cov_m, var_theta_left, mp, ep)
        score = -1.0
        if est_h is not None and est_h.ok:
            # how much of the whole scan the map explains there: a turned or shifted hypothesis must
            # beat the prediction by the tolerance, and parallel pairs alone (a corridor) are too
            # easily clutter
            score = 1.0 if n_hyp == 1 else explained_fraction_in(points[::stride], est_h.pose, mm, box, dist_m)
            if dth != 0.0 or ds != 0.0:
                score -= params.tracking.explain_tolerance
                if est_h.singular:
                    score = -1.0
        if best is None or score > best[0]:
            best = (score, m_h, est_h)
        if score >= 1.0 - params.tracking.explain_tolerance:
            break  # another hypothesis would have to explain more than the whole scan to win
    assert best is not None
    _, matches, est = best
    t2 = time.perf_counter()

    def result(status: Status, pose, cov, est, reason="", health=None) -> StepResult:
        # report matches against the caller's map: the original piece nearest each scan vector
        shown = matches
        if mm is not vm and len(matches):
            mid = 0.5 * (vectors.start_xy[matches.scan_index] + vectors.end_xy[matches.scan_index])
            mid_map = _to_map(mid, pose)
            shown = Matches(
                matches.scan_index,
                view.original_index(matches.map_index, mid_map),
                matches.distance2_m2,
                matches.n_candidates,
            )
        if health is None:
            health = explained_fraction_in(points[::stride], pose, mm, box, params.tracking.explain_distance_m)
        t3 = time.perf_counter()
        timings = {"extract": t1 - t0, "match": t2 - t1, "estimate": t3 - t2, "total": t3 - t0}
        return StepResult(
            scan.t, pose, cov, pose_pred, cov_pred, status, points, vectors, shown, box, est, reason, timings, health,
            from_points, share,
        )  # fmt: skip

    from_points = False
    if (
        ep.point_fallback_pairs > 0
        and len(vectors) <= ep.point_fallback_max_vectors
        and (est is None or _spans_pieces(vectors, matches, mm))
    ):
        # too few vectors (pillars, far walls out of range): the scan's points against the map vectors;
        # also when every pair's scan vector is longer than its map vector: a chord across several pieces
        # of a polygonal pillar or a curved wall points another way than any one of them
        est_p = _points_estimate(points, pose_pred, cov_pred, mm, cand, params)
        if est_p is not None:
            est, from_points = est_p, True
    if est is None:
        return result(Status.TOO_FEW_MATCHES, pose_pred, cov_pred, None, f"{len(matches)} match(es)")
    if not est.ok:
        return result(Status.REJECTED, pose_pred, cov_pred, est, "no valid root")
    # a scan's share of a view divides what its matches say; the fix along parallel walls from the
    # points across them carries the map wall's own error, counted once per scan already
    if share < 1.0:
        est = _with_cov(est, _position_scaled(est.cov, 1.0 / share))
    if est.singular and not from_points:
        est = _along_from_points(points, est, cov_pred, mm, cand, params) or est
    model = _model_cov(ep)
    est = _with_cov(est, est.cov + model)
    corr = est.pose - pose_pred
    k = ep.gate_sigma
    lim_m = max(ep.max_correction_m, k * math.sqrt(_max_var_xy(cov_pred)))
    lim_rad = max(ep.max_correction_rad, k * math.sqrt(max(float(cov_pred[2, 2]), 0.0)))
    if math.hypot(corr[0], corr[1]) > lim_m or abs(wrap_angle(corr[2])) > lim_rad:
        return result(Status.REJECTED, pose_pred, cov_pred, est, "correction too large")
    pose, cov, d = _fuse(pose_pred, cov_pred, est.pose, est.cov, est.observable)
    gate = ep.point_fallback_gate_sigma if from_points and ep.point_fallback_gate_sigma > 0 else ep.gate_sigma
    if gate > 0 and d > gate:
        return result(Status.REJECTED, pose_pred, cov_pred, est, f"innovation {d:.1f} sigma")
    # the map must explain the scan at the corrected pose at least as well as at the prediction:
    # wrong pairs (a cabinet's face matched to the wall behind it) move the scan off its walls
    tol = params.tracking.explain_tolerance
    pts = points[::stride]
    e_new = explained_fraction_in(pts, pose, mm, box, params.tracking.explain_distance_m)
    if tol < 1.0 and e_new < explained_fraction_in(pts, pose_pred, mm, box, params.tracking.explain_distance_m) - tol:
        return result(Status.REJECTED, pose_pred, cov_pred, est, "the map explains the scan worse there")
    cov = _floor_cov(cov, model)
    reason = f"from {est.residual_rms_m.size} scan points (too few vectors)" if from_points else ""
    return result(Status.SINGULAR if est.singular else Status.OK, pose, cov, est, reason, health=e_new)


@functools.lru_cache(maxsize=8)
def _scan_match_params(ep: EstimationParams) -> EstimationParams:
    """Step 3's parameters for scan-to-scan matching: the other scan's vectors carry their error in
    their end points (``_Segments.end_normal_var``), not as a map line's offset."""
    return dataclasses.replace(ep, map_sigma_m=0.0)


def _end_normal_var(v: ScanVectors) -> np.ndarray:
    """(M, 2) [m^2]: the variance of each scan vector's start and end point across the vector: a
    scan vector used as the reference of another scan's (scan-to-scan matching) is a line only as
    well known as its end points, and a short one's direction is poorly known."""
    d = v.end_xy - v.start_xy
    ln = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-300)
    n = np.stack([-d[:, 1] / ln, d[:, 0] / ln], axis=1)
    out = np.empty((len(ln), 2))
    out[:, 0] = np.einsum("ki,kij,kj->k", n, v.start_cov, n)
    out[:, 1] = np.einsum("ki,kij,kj->k", n, v.end_cov, n)
    return out


@dataclass(frozen=True, eq=False)
class _Segments:
    """Directed segments with what matching and estimation read of a map (the last scan's vectors)."""

    start_xy: np.ndarray
    end_xy: np.ndarray
    #: (M, 2) [m^2] each segment's start and end point variance across it (see estimation._solve)
    end_normal_var: np.ndarray = dataclasses.field(default_factory=lambda: NO_END_VAR)

    @functools.cached_property
    def lengths_m(self) -> np.ndarray:
        d = self.end_xy - self.start_xy
        return np.hypot(d[:, 0], d[:, 1])

    @functools.cached_property
    def unit_directions(self) -> np.ndarray:
        d = self.end_xy - self.start_xy
        return np.ascontiguousarray(d / np.maximum(self.lengths_m, 1e-300)[:, None])


#: statuses whose pose came from the scan (a correction was accepted)
_ACCEPTED = (Status.OK, Status.SINGULAR)


@dataclass(frozen=True)
class _Pending:
    """A correction the checks refused, kept to see whether the next scans agree with it."""

    pose: np.ndarray  # the scan's estimate (map frame)
    observable: np.ndarray  # (k, 3) the directions it observed
    count: float  # consecutive scans that agreed so far, in views (each its share of one)


@dataclass(frozen=True, eq=False)
class _Reference:
    """Laser odometry's reference scan: its vectors (robot frame) with the pose they are placed
    at, its surfaces and view, its pose and covariance, and its odometry pose."""

    vectors: tuple
    last_scan: _LastScan | None
    pose: np.ndarray
    cov: np.ndarray
    odom: tuple[float, float, float]


class _Twists:
    """The last ``n`` body-frame velocities (vx [m/s], vy [m/s], omega [rad/s]) with their times."""

    def __init__(self, n: int) -> None:
        self._t = np.empty(n)
        self._v = np.empty((n, 3))
        self._n = 0  # filled
        self._next = 0  # the place the next one goes

    def __len__(self) -> int:
        return self._n

    def clear(self) -> None:
        self._n = self._next = 0

    def append(self, t: float, v) -> None:
        self._t[self._next] = t
        self._v[self._next] = v
        self._next = (self._next + 1) % self._t.shape[0]
        self._n = min(self._n + 1, self._t.shape[0])

    def median_within(self, t_last: float, window_s: float) -> np.ndarray | None:
        """The median (per component) of the velocities no more than ``window_s`` before ``t_last``;
        None if there are none."""
        recent = self._v[: self._n][t_last - self._t[: self._n] <= window_s]
        k = recent.shape[0]
        if k == 0:
            return None
        srt = np.sort(recent, axis=0)
        return srt[k // 2] if k % 2 else 0.5 * (srt[k // 2 - 1] + srt[k // 2])


class Localizer:
    """The thin stateful tracker around :func:`process_scan`.

    It keeps the pose, its covariance, the odometry of the last scans and two small pieces of
    tracking state: a refused correction that the next scans may confirm (consensus: when several
    consecutive scans agree, the prediction was wrong, not the scans), and whether the pose is
    lost (the health of the last scans). Each :meth:`step` reads as: predict, steps 1-3, confirm,
    judge the health.
    """

    def __init__(
        self,
        vector_map: VectorMap,
        params: LocalizerParams | None = None,
        init_pose=None,
        init_cov=None,
        *,
        relocalizer=None,
    ) -> None:
        """``init_pose`` (x, y, theta), or None: the first scan's odometry pose, or ``"global"``:
        no pose, global localization finds it (:meth:`start_global`). ``relocalizer``: the global
        localizer used to start and to recover when lost (a :class:`vecloc.globalloc.GlobalTracker`,
        built for the map when first needed if not given)."""
        self.map = vector_map
        self.params = params or LocalizerParams()
        self.pose: np.ndarray | None = None
        self.cov = np.zeros((3, 3))
        self.lost = False
        self._odom_hist: deque[tuple[float, tuple[float, float, float]]] = deque(maxlen=64)
        self._last_odom: tuple[float, float, float] | None = None  # odometry used for the last scan
        self._odom_now: tuple[float, float, float] | None = None  # odometry used for the scan in progress
        self._last_t: float | None = None  # time of the last estimate
        self._pending: _Pending | None = None
        self._last_accept_t: float | None = None
        self._lost_since: float | None = None  # when the pose was last found lost
        self._last_full_t: float | None = None  # the last correction fixed in every direction
        self._jumped = False  # the pose was reset during the scan in progress
        self._typical_explained = math.nan  # running mean of the explained share over accepted scans
        # the last scan's vectors (robot frame) and its pose: placed in the map frame only when a
        # scan without odometry needs them
        self._prev_vectors: tuple[ScanVectors, np.ndarray] | None = None
        self._last_scan: _LastScan | None = None  # the last scan's surfaces and view, for scan-to-scan matching
        self._extracted: tuple[Scan, np.ndarray, ScanVectors] | None = None  # step 1 of the scan in progress
        self._twists = _Twists(128)  # (t, body velocity) without odometry
        # without odometry: when the scans last measured the motion in every direction (None: not
        # since the start), and whether they did for the scan in progress
        self._motion_seen_t: float | None = None
        self._motion_full = False
        self._unmatched_since: float | None = None  # since when the map has corrected no scan
        self._lo_ref: _Reference | None = None  # laser odometry's reference scan
        self._relocalizer = relocalizer
        self.searching = False  # no pose yet: global localization is gathering evidence
        self._reloc_running = False
        self._reloc_odom: tuple[float, float, float] | None = None
        self._reloc_t: float | None = None
        self._reloc_best: tuple[np.ndarray, np.ndarray] | None = None  # (winner, tracked pose) last search
        self._reloc_count = 0  # consecutive searches that agreed on the winner
        self._reloc_cost_s = 0.0  # the modelled CPU time of the last global search
        # scans the tracker was healthy on, one per ~0.1 m or 0.1 rad of odometry (the path a far
        # relocalization must also explain): (time, points in the robot frame, odometry, explained)
        self._anchors: deque[_Anchor] = deque(maxlen=_ANCHORS)
        self._pause_t: float | None = None  # the first scan after the last pause in the scans
        if isinstance(init_pose, str):
            if init_pose != "global":
                raise EstimationError(f"init_pose must be a pose, None or 'global', got {init_pose!r}")
            self.start_global()
        elif init_pose is not None:
            self.reset(init_pose, init_cov)

    def reset(self, pose, cov=None) -> None:
        """Start again from ``pose`` (x, y, theta); the next scan's odometry becomes the reference."""
        mp = self.params.motion
        self.pose = np.asarray(pose, np.float64).copy()
        default = np.diag([mp.initial_sigma_xy_m**2, mp.initial_sigma_xy_m**2, mp.initial_sigma_theta_rad**2])
        self.cov = np.asarray(cov, np.float64).copy() if cov is not None else default
        self.lost = False
        self._last_odom = None
        self._last_t = None
        self._pending = None
        self._last_accept_t = None
        self._lost_since = None
        self._last_full_t = None
        self._typical_explained = math.nan
        self._prev_vectors = None
        self._last_scan = None
        self._lo_ref = None
        self._unmatched_since = None
        self._twists.clear()
        self._motion_seen_t = None
        self._jumped = True  # the pose was set, not moved: no velocity from it

    def start_global(self) -> None:
        """Forget the pose: the next scans go to global localization until one hypothesis wins
        (status ``global`` until then)."""
        self.pose = None
        self.cov = np.zeros((3, 3))
        self.lost = False
        self.searching = True
        self._last_odom = None
        self._last_t = None
        self._stop_relocalizing()

    def set_map(self, vector_map: VectorMap) -> None:
        if vector_map is not self.map:
            self._relocalizer = None
        self.map = vector_map

    def set_params(self, params: LocalizerParams) -> None:
        self.params = params

    def _predict_constant_velocity(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """No odometry: keep the body-frame velocity of the last scans (see :meth:`step`) for ``t - t_last``.

        Returns the pose, the propagated covariance of the last pose, and the motion's own noise.
        """
        assert self.pose is not None
        mp = self.params.motion
        if self._last_t is None:
            return self.pose.copy(), self.cov.copy(), np.zeros((3, 3))
        dt = min(max(t - self._last_t, 0.0), mp.no_odom_horizon_s)
        delta = (0.0, 0.0, 0.0)
        # the median body-frame velocity of the last scans: one map correction (a jump of the
        # pose, not a motion of the robot) does not set the speed
        tw = self._twists.median_within(self._last_t, mp.no_odom_velocity_window_s)
        if tw is not None:
            delta = se2_exp((tw[0] * dt, tw[1] * dt, tw[2] * dt))
        pose, f, q = _motion_parts(self.pose, delta, mp)
        cov = _propagated(self.cov, f, q)  # predict()'s, less the motion's own noise below
        # the velocity itself is uncertain: the noise grows with time, moving or not (the same
        # std-dev along and across: round, whatever the heading). While the scans do not measure the
        # motion in every direction (a plain corridor), the velocity's error along it stays the same
        # from scan to scan: the position's std-dev grows with the time since they last did, not
        # with its square root (scan by scan independent errors)
        since = self._last_t - (self._motion_seen_t if self._motion_seen_t is not None else self._last_t)
        since = max(since, 0.0)
        v_xy = mp.no_odom_speed_sigma_mps**2 * ((since + dt) ** 2 - since**2)
        q_v = np.diag([v_xy, v_xy, (mp.no_odom_turn_sigma_radps * dt) ** 2])
        return pose, cov - q, q + q_v

    def _motion_from_scans(self, scan: Scan, pose_cv, q_cv, ref=None) -> tuple[np.ndarray, np.ndarray]:
        """Scan-to-scan matching: the motion since the last scan, from this scan's vectors matched
        to the last scan's (placed at the last estimate), fused with the constant-velocity guess.

        Where the two scans only see parallel walls (a plain corridor) the motion along them stays
        the constant-velocity guess, with its growing noise. Returns the pose and the motion's noise.
        ``ref`` = (vectors and pose, surfaces) of another reference scan than the last one.
        """
        prev_vectors, last_scan = (self._prev_vectors, self._last_scan) if ref is None else ref
        if prev_vectors is None or len(prev_vectors[0]) < self.params.estimation.min_matches:
            return pose_cv, q_cv
        # the reference's vectors as map segments: only their end points are read
        prev_v, prev_pose = prev_vectors
        sp, mp, ep = self.params.segmentation, self.params.matching, self.params.estimation
        points = scan_points_xy(scan, sp.min_range_m, sp.max_range_m)
        vectors = extract_vectors(points, sp)
        self._extracted = (scan, points, vectors)
        if len(vectors) < ep.min_matches:
            return pose_cv, q_cv
        segs = _Segments(
            _to_map(prev_v.start_xy, prev_pose), _to_map(prev_v.end_xy, prev_pose), _end_normal_var(prev_v)
        )
        cand = np.arange(len(prev_v), dtype=np.int64)
        ep_s = _scan_match_params(ep)
        w = _weights(vectors, ep.min_sigma_m)
        max_angle, var_theta, _ = _gates(q_cv, mp)
        offsets, var_left = _heading_offsets(vectors, var_theta, mp, pose_cv, segs, cand)
        total = int(vectors.n_points.sum())
        best: tuple[int, PoseEstimate, int] | None = None  # (matched points, estimate, pairs)
        for dth in offsets:
            pose_h = pose_cv + np.array([0.0, 0.0, dth])
            m_h, est_h = _associate(vectors, w, pose_h, segs, cand, max_angle, q_cv, var_left, mp, ep_s)
            if est_h is None or not est_h.ok:
                continue
            score = int(vectors.n_points[m_h.scan_index].sum())
            if best is None or score > best[0]:
                best = (score, est_h, len(m_h))
            if score >= total:
                break  # every vector matched: no other heading can match more of them
        if best is None:
            return self._along_between_scans(points, pose_cv, q_cv, last_scan, open_=True)
        est = best[1]
        mo = self.params.motion
        if ref is not None and est.singular and best[2] <= ep.min_matches:
            # laser odometry (the wheels' odometry is the prior): a fix from parallel vectors only
            # needs more than the fewest pairs. Two scans' few parallel vectors pair easily with the
            # wrong one, and the fix then turns the heading: on ACES, 2 pairs 10.7 deg off the
            # odometry in a stretch the map lacks, half of that taken
            return self._along_between_scans(points, pose_cv, q_cv, last_scan, open_=True)
        floor = np.diag([mo.scan_match_sigma_xy_m**2] * 2 + [mo.scan_match_sigma_theta_rad**2])
        pose, q, d = _fuse(pose_cv, q_cv, est.pose, est.cov + floor, est.observable)
        if ep.gate_sigma > 0 and d > ep.gate_sigma:
            pose, q = pose_cv, q_cv
        elif est.observable.shape[0] == 3:
            self._motion_full = True
        return self._along_between_scans(points, pose, q, last_scan, open_=est.observable.shape[0] < 3)

    def _along_between_scans(self, points, pose, q, last_scan, *, open_: bool) -> tuple[np.ndarray, np.ndarray]:
        """Where the vectors leave the motion open in one direction (parallel walls only: a plain
        corridor), the motion along it from the points on surfaces across it that both scans see
        (:func:`_along_shift`), fused as one more observed direction."""
        sp, mo = self.params.segmentation, self.params.motion
        if last_scan is None or mo.scan_along_min_points <= 0:
            return pose, q
        # the kernel's radius: two scans sample a surface at different places, a beam spacing
        # apart, and far rough surfaces scatter by 3-5 cm at 10 m in the real logs
        tol = max(5.0 * sp.range_sigma_m, 0.05)
        sig_u = math.sqrt(_max_var_xy(q))
        u = _major_axis(q)
        if not open_ and sig_u * math.sqrt(mo.scan_along_min_points) <= tol:
            return pose, q  # the vectors fixed the motion better than the points could tell
        gate = min(max(self.params.matching.gate_sigma * sig_u, 2.0 * tol), self.params.matching.max_distance_cap_m)
        p_now = _to_map(points[_densely_sampled(points, sp)], pose)
        p_now = p_now[_in_view(p_now, last_scan, gate + tol)]
        if p_now.shape[0] < mo.scan_along_min_points:
            return pose, q
        found = _along_shift(p_now, last_scan.surfaces, u, gate, tol, mo.scan_along_min_points)
        if found is None:
            return pose, q
        shift, var, _ = found
        obs = np.array([[u[0], u[1], 0.0]])
        r = (var + mo.scan_match_sigma_xy_m**2) * np.eye(3)
        target = pose.copy()
        target[:2] += shift * u
        fused, q2, d = _fuse(pose, q, target, r, obs)
        if self.params.estimation.gate_sigma > 0 and d > self.params.estimation.gate_sigma:
            return pose, q
        self._motion_full = True
        return fused, q2

    def _remember_points(self, points, pose) -> None:
        """The scan's surfaces (:func:`_scan_surfaces`) in the map frame at ``pose`` and its view, for
        the next scan."""
        if not np.isfinite(pose).all() or points.shape[0] < 2:
            self._last_scan = None
            return
        self._last_scan = _LastScan(points, np.asarray(pose, np.float64).copy(), self.params.segmentation)

    def _update_laser_odometry(self, res: StepResult) -> None:
        """With odometry, once the map has corrected no scan for ``motion.scan_match_after_s``: the
        reference scan of laser odometry, renewed once the robot has moved
        ``motion.scan_match_keyframe_m`` or turned ``scan_match_keyframe_rad`` from it (a reference
        per scan would add up one match error per scan)."""
        mo = self.params.motion
        if res.status in _ACCEPTED:
            self._unmatched_since = None
        elif self._unmatched_since is None:
            self._unmatched_since = float(res.t)
        since = self._unmatched_since
        odom = self._odom_now
        on = (
            mo.scan_match_when_unmatched
            and odom is not None
            and since is not None
            and float(res.t) - since >= mo.scan_match_after_s
            and self._prev_vectors is not None
            and np.isfinite(res.pose).all()
        )
        if not on:
            self._lo_ref = None
            return
        ref = self._lo_ref
        if ref is not None:
            d = relative(ref.pose, res.pose)
            if math.hypot(d[0], d[1]) < mo.scan_match_keyframe_m and abs(d[2]) < mo.scan_match_keyframe_rad:
                return
        self._remember_points(res.points_xy, res.pose)
        self._lo_ref = _Reference(
            self._prev_vectors, self._last_scan, res.pose.copy(), res.cov.copy(), tuple(float(v) for v in odom)
        )

    def _odom_at(self, scan: Scan) -> tuple[float, float, float] | None:
        """The scan's odometry pose, shifted by ``motion.odom_time_offset_s`` along the recent odometry."""
        if scan.odom_pose is None:
            return None
        here = (float(scan.odom_pose[0]), float(scan.odom_pose[1]), float(scan.odom_pose[2]))
        self._odom_hist.append((float(scan.t), here))
        offset = self.params.motion.odom_time_offset_s
        if offset == 0.0 or len(self._odom_hist) < 2:
            return here
        return _interp_odom(self._odom_hist, float(scan.t) + offset)

    def predict_for(self, scan: Scan) -> tuple[np.ndarray, np.ndarray]:
        """The pose and covariance predicted for ``scan`` from its odometry.

        The state is unchanged, except that a localizer without an initial pose starts at the
        scan's odometry pose (map and odometry frames coincide at the start).
        """
        if self.pose is None:
            if scan.odom_pose is None:
                raise EstimationError("the localizer has no initial pose and the scan has no odometry")
            self.reset(scan.odom_pose)
        assert self.pose is not None
        odom = self._odom_now = self._odom_at(scan)
        if odom is None:
            # no odometry (a bare scanner, or a cable that came loose): the motion from the scans
            pose_cv, cov_prev, q_cv = self._predict_constant_velocity(scan.t)
            pose, q = self._motion_from_scans(scan, pose_cv, q_cv)
            return pose, cov_prev + q
        if self._last_odom is None:
            return self.pose.copy(), self.cov.copy()
        ref = self._lo_ref
        if ref is not None:
            # the map has corrected no scan for a while: the odometry since the reference scan is
            # refined by matching this scan to it (laser odometry), so that the odometry's drift
            # does not add up while the map says nothing
            pose_o, f, q_o = _motion_parts(ref.pose, relative(ref.odom, odom), self.params.motion)
            pose, q = self._motion_from_scans(scan, pose_o, q_o, (ref.vectors, ref.last_scan))
            return pose, _propagated(ref.cov, f, q)
        return predict(self.pose, self.cov, relative(self._last_odom, odom), self.params.motion)

    def step(self, scan: Scan) -> StepResult:
        """Predict from the scan's odometry, correct with the scan, confirm, judge the health;
        when lost, look for the pose with global localization."""
        if self.searching:
            return self._step_global(scan)
        prev_pose, prev_t = (None if self.pose is None else self.pose.copy()), self._last_t
        pause = self.params.tracking.relocalize_pause_s
        if prev_t is not None and float(scan.t) - prev_t > pause:
            self._pause_t = float(scan.t)
        self._motion_full = False
        pose_pred, cov_pred = self.predict_for(scan)
        done = self._extracted
        self._extracted = None
        extracted = (done[1], done[2]) if done is not None and done[0] is scan else None
        # with odometry, scans close together are not independent views (without it the prediction
        # comes from the scans themselves, and their own match already says how far they moved)
        share = 1.0
        if scan.odom_pose is not None and prev_pose is not None:
            share = scan_view_share(prev_pose, pose_pred, self.params.estimation)
        res = process_scan(scan, self.map, self.params, pose_pred, cov_pred, extracted=extracted, view_share=share)
        res = self._confirm(res)
        res = self._judge(res)
        if self.lost and self.params.tracking.relocalize:
            res = self._relocalize(scan, res)
        elif self._reloc_running:
            self._stop_relocalizing()
        self.pose, self.cov = res.pose.copy(), res.cov.copy()
        self._last_t = float(scan.t)
        self._prev_vectors = (res.vectors, np.array(res.pose, np.float64)) if len(res.vectors) else None
        if scan.odom_pose is None:
            self._remember_points(res.points_xy, res.pose)
        self._update_laser_odometry(res)
        jumped, self._jumped = self._jumped, False
        if scan.odom_pose is None and not jumped and prev_pose is not None and prev_t is not None and scan.t > prev_t:
            # the velocity is the motion between the two estimates when the map fixed this one in
            # every direction; otherwise the motion the scans measured (the prediction): a singular
            # correction (across parallel walls only) moves the estimate sideways, not the robot, and
            # a run of them along a wall the map has a little off would become a drift
            src = res.pose if res.status is Status.OK else pose_pred
            if np.isfinite(src).all() and np.isfinite(prev_pose).all():
                inc = se2_log(relative(prev_pose, src))
                self._twists.append(float(scan.t), np.asarray(inc) / (float(scan.t) - prev_t))
                if res.status is Status.OK or self._motion_full:
                    self._motion_seen_t = float(scan.t)
        if scan.odom_pose is None and self._motion_seen_t is None and prev_t is None:
            self._motion_seen_t = float(scan.t)  # the velocity is unknown from the first scan on
        if self._odom_now is not None:
            self._last_odom = self._odom_now
        return res

    def _confirm(self, res: StepResult) -> StepResult:
        """Consensus: a correction refused by the checks wins when consecutive scans agree on it.

        Each refused estimate is carried to the next scan by the same motion as the prediction;
        when ``estimation.consensus_scans`` consecutive estimates agree (within
        ``estimation.consensus_m`` / ``consensus_rad`` in the directions they observe), the
        prediction is taken to be wrong: the estimate is fused as if the prediction's covariance
        held the disagreement, and the tracker follows the scans.
        """
        ep = self.params.estimation
        est = res.estimate
        if res.status is not Status.REJECTED or est is None or not est.ok or ep.consensus_scans == 0:
            self._pending = None
            return res
        count = res.view_share  # views, not scans: scans a few mm apart agree on the same mistake
        prev = self._pending
        if prev is not None and self.pose is not None:
            # the previous refused estimate, moved by this scan's predicted motion
            moved = np.asarray(compose(prev.pose, relative(self.pose, res.predicted_pose)))
            diff = est.pose - moved
            diff[2] = wrap_angle(diff[2])
            obs = est.observable
            d_xy = np.linalg.norm(obs[:, :2] @ diff[:2])
            if d_xy <= ep.consensus_m and abs(diff[2]) <= ep.consensus_rad:
                count = prev.count + res.view_share
        self._pending = _Pending(est.pose.copy(), est.observable.copy(), count)
        if count < ep.consensus_scans - 1e-9:
            return res
        # the scans agree: accept only if the map explains this scan better at the estimate
        view = self.map.matching_view.merged
        box = res.candidate_box
        pts = res.points_xy[:: max(1, res.points_xy.shape[0] // _HEALTH_POINTS)]
        d = self.params.tracking.explain_distance_m
        at_est = explained_fraction_in(pts, est.pose, view, box, d)
        if not at_est > explained_fraction_in(pts, res.predicted_pose, view, box, d):
            return res
        self._pending = None
        xi = est.pose - res.predicted_pose
        xi[2] = wrap_angle(xi[2])
        proj = est.observable.T @ est.observable
        widened = res.predicted_cov + proj @ np.outer(xi, xi) @ proj
        pose, cov, _ = _fuse(res.predicted_pose, widened, est.pose, est.cov, est.observable)
        cov = _floor_cov(cov, _model_cov(ep))
        status = Status.SINGULAR if est.singular else Status.OK
        reason = f"consensus of {count:.3g} views ({res.reason})"
        return dataclasses.replace(res, pose=pose, cov=cov, status=status, reason=reason, explained=at_est)

    def _too_uncertain(self, cov) -> bool:
        tp = self.params.tracking
        sig_xy = math.sqrt(_max_var_xy(cov))
        return sig_xy > tp.lost_sigma_xy_m or math.sqrt(max(float(cov[2, 2]), 0.0)) > tp.lost_sigma_theta_rad

    def _judge(self, res: StepResult) -> StepResult:
        """The health: the share of the scan the map explains, over its typical value on recent
        accepted scans. Lost when the pose is too uncertain, or when no correction was accepted for
        ``tracking.lost_after_s`` while the health stayed under ``tracking.lost_min_health`` (and the
        explained share under ``tracking.lost_max_explained``)."""
        tp = self.params.tracking
        # a lost tracker is found again by its vectors: a fit of a few points at a wrong pose (a
        # kidnapped robot's odometry) is easily good, and would stop or delay the search for the pose
        accepted = res.status in _ACCEPTED and not (self.lost and res.from_points)
        if accepted or self._last_accept_t is None:
            self._last_accept_t = res.t
        if res.status is Status.OK:
            self._last_full_t = res.t
        typical = self._typical_explained
        health = res.explained / typical if typical > 0 else math.nan
        if accepted and math.isfinite(res.explained) and not (health < tp.lost_min_health):
            a = 1.0 / tp.health_window_scans
            self._typical_explained = res.explained if not typical > 0 else (1 - a) * typical + a * res.explained
        too_uncertain = self._too_uncertain(res.cov)
        unexplained = (
            not accepted
            and res.t - self._last_accept_t >= tp.lost_after_s
            and res.n_scan_vectors >= self.params.estimation.min_matches
            and health < tp.lost_min_health
            and res.explained < tp.lost_max_explained
        )
        if accepted and not too_uncertain and not (health < tp.lost_min_health):
            self.lost = False
            self._remember_anchor(res)
        elif too_uncertain or unexplained:
            if not self.lost:
                # lost since the last accepted correction (unexplained) or since now (too uncertain:
                # corrections along parallel walls go on being accepted)
                self._lost_since = self._last_accept_t if unexplained else res.t
            self.lost = True
        if self.lost and not accepted:
            why = "pose too uncertain" if too_uncertain else "the map explains too little of the scans"
            return dataclasses.replace(res, status=Status.LOST, reason=f"{why}; {res.reason}".rstrip("; "))
        return res

    # -- global localization: the start from nothing, and the way back when lost ------------------
    def _global_tracker(self):
        if self._relocalizer is None:
            from vecloc.globalloc import GlobalTracker  # the core's global localizer (its own module)

            self._relocalizer = GlobalTracker(
                self.map, segmentation=self.params.segmentation, estimation=self.params.estimation
            )
        return self._relocalizer

    def _stop_relocalizing(self) -> None:
        if self._reloc_running and self._relocalizer is not None:
            self._relocalizer.reset()
        self._reloc_running = False
        self._reloc_odom = None
        self._reloc_t = None
        self._reloc_best = None
        self._reloc_count = 0

    def _global_update(self, scan: Scan, odom, poses=()):
        """One scan of evidence for the global localizer, with the odometry since its last one."""
        delta = None if odom is None or self._reloc_odom is None else relative(self._reloc_odom, odom)
        tracker = self._global_tracker()
        result = tracker.update(scan, delta, poses=poses)
        # its cost counted in refinements, not measured: the pacing, and so every pose, is the same
        # on any machine and under any load (replays are reproducible)
        self._reloc_cost_s = tracker.last_refinements * self.params.tracking.relocalize_refinement_s
        self._reloc_running = True
        self._reloc_odom = odom
        self._reloc_t = float(scan.t)
        return result

    def _adopt(self, hyp, t: float, odom) -> np.ndarray:
        """Take a global hypothesis as the pose; returns its covariance (floored)."""
        cov = _floor_cov(np.asarray(hyp.cov, np.float64), _model_cov(self.params.estimation))
        self.reset(hyp.pose, cov)
        self._last_odom = odom
        self._last_accept_t = t
        self._stop_relocalizing()
        return cov

    def _remember_anchor(self, res: StepResult) -> None:
        odom = self._odom_now
        if odom is None or self.params.tracking.relocalize_past_m <= 0 or not math.isfinite(res.explained):
            return
        if self._anchors and not _moved(self._anchors[-1].odom, odom):
            return
        pts = res.points_xy[:: max(1, res.points_xy.shape[0] // _HEALTH_POINTS)]
        self._anchors.append(_Anchor(float(res.t), pts, odom, float(res.explained)))

    def _explains_the_way_there(self, pose) -> bool:
        """Whether a far relocalization to ``pose`` agrees with the path the robot came along.

        With odometry, ``pose`` carried back along it to the scans the tracker was healthy on over
        the last ``tracking.relocalize_past_m`` of the path must explain them at least
        ``tracking.lost_min_health`` times as well as the tracker did. A look-alike (a corridor seen
        from its other end, a room's twin) explains the scan of now but not the way there. A robot
        carried away comes with a pause in the scans (``tracking.relocalize_pause_s``): the path
        before it says nothing, and only the scans since count. So does odometry that has not moved
        since the last of those scans: a robot carried while the scans went on comes with odometry
        that stood still. With less than a metre of path to judge by, the winner is not held back."""
        tp = self.params.tracking
        odom = self._odom_now
        if tp.relocalize_past_m <= 0 or odom is None or not self._anchors:
            return True
        if not _moved(self._anchors[-1].odom, odom):
            return True
        pause = self._pause_t
        got = own = 0.0
        path, prev, n = 0.0, odom, 0
        for a in reversed(self._anchors):
            if pause is not None and a.t < pause:
                break
            path += math.hypot(a.odom[0] - prev[0], a.odom[1] - prev[1])
            prev = a.odom
            if path > tp.relocalize_past_m:
                break
            got += self._explained_at(a.points_xy, compose(pose, relative(odom, a.odom)))
            own += a.explained
            n += 1
        if n < 2 or path < 1.0:
            return True
        return got >= tp.lost_min_health * own

    def _explained_at(self, points_xy: np.ndarray, pose) -> float:
        """Share of the scan the map explains at ``pose`` (map vectors within the scan's reach)."""
        view = self.map.matching_view.merged
        r = _reach_m(points_xy, 1e9)
        box = np.array([pose[0] - r, pose[1] - r, pose[0] + r, pose[1] + r])
        pts = points_xy[:: max(1, points_xy.shape[0] // _HEALTH_POINTS)]
        e = explained_fraction_in(pts, pose, view, box, self.params.tracking.explain_distance_m)
        return 0.0 if math.isnan(e) else e

    def _step_global(self, scan: Scan) -> StepResult:
        """A scan while the pose is unknown: evidence for global localization, status ``global``
        until one hypothesis wins (that scan is ``ok``, at the winner)."""
        t0 = time.perf_counter()
        sp = self.params.segmentation
        odom = self._odom_at(scan)
        g = self._global_update(scan, odom)
        points = scan_points_xy(scan, sp.min_range_m, sp.max_range_m)
        vectors = extract_vectors(points, sp)
        none = Matches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), 0)
        best = g.best
        if g.status.value == "found" and best is not None:
            self.searching = False
            cov = self._adopt(best, float(scan.t), odom)
            self._last_t = float(scan.t)
            self._prev_vectors = (vectors, np.array(best.pose, np.float64)) if len(vectors) else None
            if scan.odom_pose is None:
                self._remember_points(points, np.asarray(best.pose, np.float64))
            status, pose, reason = (
                Status.OK,
                np.asarray(best.pose, np.float64).copy(),
                f"global localization: {g.reason}",
            )
        else:
            pose = np.full(3, np.nan) if best is None else np.asarray(best.pose, np.float64).copy()
            cov = np.full((3, 3), np.nan) if best is None else np.asarray(best.cov, np.float64).copy()
            status = Status.GLOBAL
            reason = f"global localization: {g.status.value}, {len(g.hypotheses)} hypotheses; {g.reason}"
        dt = time.perf_counter() - t0
        timings = {"extract": 0.0, "match": 0.0, "estimate": dt, "total": dt}
        return StepResult(
            scan.t, pose, cov, pose, cov, status, points, vectors, none, np.zeros(4), None, reason, timings
        )

    def _relocalize(self, scan: Scan, res: StepResult) -> StepResult:
        """Lost: global localization on the scans (every ``tracking.relocalize_period_s``) while the
        tracker goes on; a hypothesis that clearly wins becomes the pose."""
        tp = self.params.tracking
        # at most every relocalize_period_s of log time, and (live or replayed) never more than
        # tracking.relocalize_cpu_share of the time: a costly search waits longer for the next
        wait = max(tp.relocalize_period_s, self._reloc_cost_s / max(tp.relocalize_cpu_share, 1e-3))
        if self._reloc_t is not None and res.t - self._reloc_t < wait:
            return res
        # without odometry the tracker's own motion (from the scans) carries the hypotheses when
        # the pose is lost for being too uncertain (it drifts along a corridor, its increments
        # between two searches are good); not when the map explains too little of the scans (in
        # clutter a wrong place that explains more would be carried consistently and win)
        odom = self._odom_now
        uncertain = self._too_uncertain(res.cov)
        if odom is None and uncertain:
            odom = tuple(float(v) for v in res.pose)
        # the tracked pose is one of the hypotheses: a winner must beat it on the same scans
        g = self._global_update(scan, odom, poses=(res.pose,))
        best = g.best
        # a lost alarm can be false (a stretch the map lacks, people in front of the scanner): the
        # winner must explain the scans clearly better than the tracked pose does, on consecutive
        # searches, and only once the tracker has been lost for tracking.relocalize_after_s
        ok = g.status.value == "found" and best is not None
        # the winner must be fixed in every direction by its own matches (not a corridor's parallel walls)
        ok = ok and not best.singular and best.n_matches > self.params.estimation.min_matches
        if ok:
            here = self._explained_at(res.points_xy, res.pose)
            there = self._explained_at(res.points_xy, best.pose)
            ok = there >= max(tp.relocalize_gain * here, here + tp.relocalize_margin)
        prev = self._reloc_best
        if ok and prev is not None:
            moved = np.asarray(compose(prev[0], relative(prev[1], res.pose)))
            d = best.pose - moved
            agree = math.hypot(d[0], d[1]) <= tp.relocalize_agree_m and abs(wrap_angle(d[2])) <= 0.1
            self._reloc_count = self._reloc_count + 1 if agree else 1
        else:
            self._reloc_count = 1 if ok else 0
        self._reloc_best = (np.asarray(best.pose, np.float64).copy(), res.pose.copy()) if ok else None
        # how long lost: since the last accepted correction, except when the pose is too uncertain:
        # then corrections along parallel walls only go on being accepted (a corridor looks the
        # same metres further on), and it counts from when the pose was found lost
        since = self._last_accept_t
        if uncertain:
            since = self._lost_since
            if self._last_full_t is not None and (since is None or self._last_full_t > since):
                since = self._last_full_t
        lost_for = res.t - (since if since is not None else res.t)
        if not ok or self._reloc_count < tp.relocalize_confirm or lost_for < tp.relocalize_after_s:
            return res
        d = best.pose - res.pose
        if (
            tp.relocalize_local_m > 0
            and not uncertain
            and (math.hypot(d[0], d[1]) > tp.relocalize_local_m or abs(wrap_angle(d[2])) > tp.relocalize_local_rad)
        ):
            # a jump far from a tracked pose that is not uncertain (lost because the map explains too
            # little: clutter, a stretch the map lacks): such a robot is far more often near its
            # tracked pose than carried away, so the winner must also beat every pose near the
            # tracked one by the same rule as the tracked pose itself. (A pose lost for being too
            # uncertain, drifting along a corridor without odometry, can be metres off: not checked.)
            near = self._global_tracker().refine_near(scan, res.pose, tp.relocalize_local_m, 0.5)
            if near is not None:
                local = self._explained_at(res.points_xy, near.pose)
                if there < max(tp.relocalize_gain * local, local + tp.relocalize_margin):
                    self._reloc_count = 0
                    self._reloc_best = None
                    return res
            if not self._explains_the_way_there(best.pose):
                self._reloc_count = 0
                self._reloc_best = None
                return res
        cov = self._adopt(best, res.t, self._odom_now)
        pose = np.asarray(best.pose, np.float64).copy()
        self._typical_explained = best.explained_fraction if best.explained_fraction > 0 else math.nan
        status = Status.SINGULAR if best.singular else Status.OK
        return dataclasses.replace(res, pose=pose, cov=cov, status=status, reason=f"relocalized: {g.reason}")


def _interp_odom(hist, t: float) -> tuple[float, float, float]:
    """Odometry pose at ``t`` from a time-ordered history (held at its ends)."""
    if t <= hist[0][0]:
        return hist[0][1]
    if t >= hist[-1][0]:
        return hist[-1][1]
    for (ta, a), (tb, b) in itertools.pairwise(hist):
        if ta <= t <= tb:
            return interpolate_pose(ta, a, tb, b, t)
    return hist[-1][1]


def iter_localizer(
    vector_map: VectorMap, scans: Iterable[Scan], params: LocalizerParams | None = None, init_pose=None
) -> Iterator[StepResult]:
    """Step through scans lazily; starts from ``init_pose`` or the first scan's odometry pose."""
    loc = Localizer(vector_map, params, init_pose)
    for scan in scans:
        yield loc.step(scan)


def run_localizer(
    vector_map: VectorMap, scans: Iterable[Scan], params: LocalizerParams | None = None, init_pose=None
) -> list[StepResult]:
    """All results of :func:`iter_localizer`, as a list."""
    return list(iter_localizer(vector_map, scans, params, init_pose))
