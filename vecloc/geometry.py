"""Small geometry helpers: SE(2) composition, wrapping, covariance ellipses, segment crossings."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["compose", "ellipse_xy", "line_crossings", "motion_novelty", "relative", "wrap_angle", "yaw_to_quaternion"]


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def compose(a, b) -> tuple[float, float, float]:
    """Pose a (+) b: b is expressed in a's frame."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], float(wrap_angle(a[2] + b[2])))


def relative(a, b) -> tuple[float, float, float]:
    """Pose b expressed in a's frame: a^-1 (+) b."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (c * dx + s * dy, -s * dx + c * dy, float(wrap_angle(b[2] - a[2])))


def motion_novelty(delta, distance_m: float, angle_rad: float) -> float:
    """How far a motion ``delta`` = (dx, dy, dtheta) [m, m, rad] goes towards a new view of the
    surroundings: the distance over ``distance_m`` plus the turn over ``angle_rad`` (unbounded;
    callers clip it). Scans that close together see the same walls from the same place."""
    return math.hypot(delta[0], delta[1]) / distance_m + abs(delta[2]) / angle_rad


def interpolate_pose(t_a: float, pose_a, t_b: float, pose_b, t: float) -> tuple[float, float, float]:
    """The pose at ``t`` on the straight line from ``pose_a`` (at ``t_a``) to ``pose_b`` (at
    ``t_b``), the heading the short way round; held at the ends (and ``pose_b`` if t_b <= t_a)."""
    if t_b <= t_a:
        return (float(pose_b[0]), float(pose_b[1]), float(pose_b[2]))
    u = min(1.0, max(0.0, (t - t_a) / (t_b - t_a)))
    dth = math.atan2(math.sin(pose_b[2] - pose_a[2]), math.cos(pose_b[2] - pose_a[2]))
    return (
        float(pose_a[0] + u * (pose_b[0] - pose_a[0])),
        float(pose_a[1] + u * (pose_b[1] - pose_a[1])),
        float(pose_a[2] + u * dth),
    )


def se2_log(d) -> tuple[float, float, float]:
    """The twist (vx, vy, omega) * dt whose exponential is the SE(2) increment ``d`` = (dx, dy, dtheta)."""
    dx, dy, th = (float(v) for v in d)
    if abs(th) < 1e-9:
        return (dx, dy, th)
    s, c = math.sin(th), math.cos(th)
    a, b = s / th, (1.0 - c) / th  # V = [[a, -b], [b, a]]; V^-1 = [[a, b], [-b, a]] / (a^2 + b^2)
    det = a * a + b * b
    return ((a * dx + b * dy) / det, (-b * dx + a * dy) / det, th)


def se2_exp(v) -> tuple[float, float, float]:
    """The SE(2) increment of a constant twist ``v`` = (vx, vy, omega) * dt (motion on an arc)."""
    vx, vy, th = (float(x) for x in v)
    if abs(th) < 1e-9:
        return (vx, vy, th)
    s, c = math.sin(th), math.cos(th)
    a, b = s / th, (1.0 - c) / th
    return (a * vx - b * vy, b * vx + a * vy, th)


def ellipse_xy(center_xy, cov_xy: np.ndarray, n_sigma: float = 3.0, n_points: int = 48) -> np.ndarray:
    """Points (n_points, 2) of the n-sigma ellipse of a 2x2 covariance around ``center_xy``."""
    cov = 0.5 * (np.asarray(cov_xy, np.float64) + np.asarray(cov_xy, np.float64).T)
    evals, evecs = np.linalg.eigh(cov)
    radii = n_sigma * np.sqrt(np.maximum(evals, 0.0))
    t = np.linspace(0.0, 2 * np.pi, n_points)
    circle = np.stack([np.cos(t), np.sin(t)], axis=1)
    return np.asarray(center_xy, np.float64) + (circle * radii) @ evecs.T


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(qx, qy, qz, qw) of a rotation about z."""
    return (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def line_crossings(seg: np.ndarray, i: np.ndarray, j: np.ndarray):
    """Where the lines of segments ``i`` and ``j`` cross: p + t r on i and q + w s on j.

    Returns (p, r, t, w, ok, len_i, len_j); ``ok`` is False for parallel pairs.
    """
    p, r = seg[i, 0:2], seg[i, 2:4] - seg[i, 0:2]
    q, s = seg[j, 0:2], seg[j, 2:4] - seg[j, 0:2]
    len_i, len_j = np.hypot(r[:, 0], r[:, 1]), np.hypot(s[:, 0], s[:, 1])
    denom = r[:, 0] * s[:, 1] - r[:, 1] * s[:, 0]
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[:, 0] * s[:, 1] - qp[:, 1] * s[:, 0]) / denom
        w = (qp[:, 0] * r[:, 1] - qp[:, 1] * r[:, 0]) / denom
    ok = np.abs(denom) > 1e-12 * len_i * len_j
    return p, r, t, w, ok, len_i, len_j
