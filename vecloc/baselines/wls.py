"""WLS baseline: Borges & Aldon's weighted least-squares pose estimator with line and point features.

G. A. Borges and M.-J. Aldon, "Optimal mobile robot pose estimation using geometrical maps",
IEEE Trans. Robotics and Automation 18(1):87-94, 2002. Features are *infinite lines* in normal
form (psi, r): x cos(psi) + y sin(psi) = r, r >= 0, with their covariance, and *points* (corners:
the intersection of two adjacent extracted lines), with the covariance propagated from the lines.
The map gives the same features: the line of every map segment and every map vertex where two
segments meet at a corner. For a pose U = (x, y, theta) the predicted robot-frame features are

    line:   r = s (R - x cos(Psi) - y sin(Psi)),  psi = Psi - theta (+ pi when s = -1, so r >= 0)
    point:  p = Rot(-theta) (P - (x, y))

and U minimises the weighted cost J(z, U) = sum_i nu_i^T S_i^-1 nu_i, nu_i = z_i - h_i(U), by
Gauss-Newton; the estimate's covariance is (sum H_i^T S_i^-1 H_i)^-1. Matching is nearest
neighbour under a chi-square gate on the Mahalanobis distance, at the predicted pose, then again
at the first estimate.

Lines are extracted by split-and-merge (:func:`vecloc.extraction.split_and_merge`, the line
extractor of the comparison), independently of the proposed sequential method. With
``use_prior`` the odometry prediction enters J as one more measurement of U (its covariance from
the same motion model as the proposed localizer), so both methods combine scan and odometry the
same way and a corridor (lines only in one direction) keeps the prediction along it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from vecloc.baselines.common import BaselineRun, OdometryPredictor
from vecloc.extraction import ScanVectors, split_and_merge
from vecloc.geometry import wrap_angle
from vecloc.params import MotionParams, SegmentationParams
from vecloc.scan import Scan, scan_points_xy
from vecloc.vmap import VectorMap

__all__ = ["MapFeatures", "ScanFeatures", "WLSParams", "map_features", "run_wls", "scan_features", "wls_estimate"]


@dataclass(frozen=True)
class WLSParams:
    """Settings of the WLS baseline."""

    segmentation: SegmentationParams = field(default_factory=SegmentationParams)
    corner_min_angle_rad: float = math.radians(30.0)  # two lines meeting at less than this are no corner
    corner_max_gap_m: float = 0.15  # end of one line to the start of the next
    gate_chi2: float = 9.21  # 2 dof, 99 %
    map_sigma_m: float = 0.01  # map feature position std-dev
    min_line_sigma_rad: float = 1e-4  # floors of the line covariance (numerical safety)
    min_line_sigma_m: float = 1e-4
    min_features: int = 2
    iterations: int = 6
    use_prior: bool = True
    max_correction_m: float = 1.0
    max_correction_rad: float = 0.35


@dataclass(frozen=True, eq=False)
class ScanFeatures:
    """Robot-frame features of one scan: lines (L, 2) (psi, r) with (L, 2, 2) covariance, points
    (P, 2) with (P, 2, 2) covariance."""

    lines: np.ndarray
    line_cov: np.ndarray
    points: np.ndarray
    point_cov: np.ndarray


@dataclass(frozen=True, eq=False)
class MapFeatures:
    """Map-frame features: lines (M, 2) (Psi, R) of the map segments (rows = map vectors), the
    segments (M, 4) for visibility, corner points (C, 2)."""

    lines: np.ndarray
    segments: np.ndarray
    points: np.ndarray


def map_features(
    vm: VectorMap, *, corner_min_angle_rad: float = math.radians(30.0), tol_m: float = 1e-6
) -> MapFeatures:
    """Lines of all map vectors and the vertices where one vector ends and another starts at a corner."""
    seg = vm.segments
    psi = vm.normal_theta_rad.copy()
    r = vm.start_xy[:, 0] * np.cos(psi) + vm.start_xy[:, 1] * np.sin(psi)
    # normal form with R >= 0 about the map origin
    neg = r < 0
    psi[neg] += np.pi
    r[neg] = -r[neg]
    lines = np.column_stack([wrap_angle(psi), r])
    pts = []
    if len(vm):
        d = vm.end_xy[:, None, :] - vm.start_xy[None, :, :]
        ii, jj = np.nonzero(np.hypot(d[..., 0], d[..., 1]) < tol_m)
        for i, j in zip(ii, jj):
            turn = abs(float(wrap_angle(vm.directions_rad[j] - vm.directions_rad[i])))
            if i != j and corner_min_angle_rad <= turn <= math.pi - corner_min_angle_rad:
                pts.append(vm.end_xy[i])
    points = np.unique(np.round(np.array(pts).reshape(-1, 2), 9), axis=0)
    return MapFeatures(lines, seg, points)


def _normal_form(theta: np.ndarray, rho: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(psi, r) with r >= 0 and the matching covariance (flipping the line negates cov(theta, rho))."""
    theta = theta.copy()
    rho = rho.copy()
    cov = cov.copy()
    neg = rho < 0
    theta[neg] += np.pi
    rho[neg] = -rho[neg]
    cov[neg, 0, 1] *= -1
    cov[neg, 1, 0] *= -1
    return np.column_stack([wrap_angle(theta), rho]), cov


def _intersection(l1, l2, c1, c2) -> tuple[np.ndarray, np.ndarray] | None:
    """Intersection of two normal-form lines and its covariance (first-order propagation)."""
    a = np.array([[math.cos(l1[0]), math.sin(l1[0])], [math.cos(l2[0]), math.sin(l2[0])]])
    det = np.linalg.det(a)
    if abs(det) < 1e-6:
        return None
    ainv = np.linalg.inv(a)
    p = ainv @ np.array([l1[1], l2[1]])
    # dp = A^-1 (db - dA p): d/dtheta_k of row k is (-sin, cos)
    j = np.zeros((2, 4))
    for k, (th, col) in enumerate(((l1[0], 0), (l2[0], 2))):
        e = np.zeros(2)
        e[k] = 1.0
        j[:, col] = -ainv @ e * (-math.sin(th) * p[0] + math.cos(th) * p[1])
        j[:, col + 1] = ainv @ e
    big = np.zeros((4, 4))
    big[:2, :2] = c1
    big[2:, 2:] = c2
    return p, j @ big @ j.T


def scan_features(points_xy: np.ndarray, params: WLSParams) -> ScanFeatures:
    """Lines (split-and-merge) and corners of consecutive lines, robot frame."""
    vec: ScanVectors = split_and_merge(points_xy, params.segmentation)
    if len(vec) == 0:
        z = np.zeros((0, 2))
        return ScanFeatures(z, np.zeros((0, 2, 2)), z, np.zeros((0, 2, 2)))
    cov = vec.line_cov.copy()
    cov[:, 0, 0] = np.maximum(cov[:, 0, 0], params.min_line_sigma_rad**2)
    cov[:, 1, 1] = np.maximum(cov[:, 1, 1], params.min_line_sigma_m**2)
    lines, cov = _normal_form(vec.theta_rad, vec.rho_m, cov)
    pts, pcov = [], []
    for i in range(len(vec) - 1):
        gap = float(np.hypot(*(vec.start_xy[i + 1] - vec.end_xy[i])))
        turn = abs(float(wrap_angle(vec.directions_rad[i + 1] - vec.directions_rad[i])))
        if gap > params.corner_max_gap_m or not (
            params.corner_min_angle_rad <= turn <= math.pi - params.corner_min_angle_rad
        ):
            continue
        out = _intersection(lines[i], lines[i + 1], cov[i], cov[i + 1])
        if out is not None:
            pts.append(out[0])
            pcov.append(out[1])
    return ScanFeatures(lines, cov, np.array(pts).reshape(-1, 2), np.array(pcov).reshape(-1, 2, 2))


def _predict_lines(mf_lines: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Robot-frame (psi, r) of map lines at pose u, and their Jacobians (M, 2, 3)."""
    x, y, th = u
    cp, sp = np.cos(mf_lines[:, 0]), np.sin(mf_lines[:, 0])
    r = mf_lines[:, 1] - x * cp - y * sp
    s = np.where(r < 0, -1.0, 1.0)
    psi = wrap_angle(mf_lines[:, 0] - th + np.where(s < 0, np.pi, 0.0))
    h = np.column_stack([psi, s * r])
    jac = np.zeros((mf_lines.shape[0], 2, 3))
    jac[:, 0, 2] = -1.0
    jac[:, 1, 0] = -s * cp
    jac[:, 1, 1] = -s * sp
    return h, jac


def _predict_points(mf_points: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x, y, th = u
    c, s = math.cos(th), math.sin(th)
    d = mf_points - np.array([x, y])
    h = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    jac = np.zeros((mf_points.shape[0], 2, 3))
    jac[:, 0, 0], jac[:, 0, 1] = -c, -s
    jac[:, 1, 0], jac[:, 1, 1] = s, -c
    jac[:, 0, 2] = -s * d[:, 0] + c * d[:, 1]
    jac[:, 1, 2] = -c * d[:, 0] - s * d[:, 1]
    return h, jac


def _nearest(z, zcov, h, jac, pcov, visible, gate, angular: bool, extra_var: np.ndarray):
    """For each observed feature, the visible map feature of least Mahalanobis distance under the gate."""
    out = np.full(z.shape[0], -1, np.int64)
    if z.shape[0] == 0 or not visible.any():
        return out
    idx = np.flatnonzero(visible)
    hp = jac[idx] @ pcov @ np.transpose(jac[idx], (0, 2, 1))  # (V, 2, 2)
    for i in range(z.shape[0]):
        nu = z[i] - h[idx]
        if angular:
            nu[:, 0] = wrap_angle(nu[:, 0])
        s = hp + zcov[i] + extra_var
        det = s[:, 0, 0] * s[:, 1, 1] - s[:, 0, 1] * s[:, 1, 0]
        d2 = (s[:, 1, 1] * nu[:, 0] ** 2 - 2 * s[:, 0, 1] * nu[:, 0] * nu[:, 1] + s[:, 0, 0] * nu[:, 1] ** 2) / det
        k = int(np.argmin(d2))
        if d2[k] <= gate:
            out[i] = idx[k]
    return out


def _visible(mf: MapFeatures, u, max_range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Map lines whose segment and corners that lie within the sensor's range of position u."""
    p = np.asarray(u[:2])
    a, b = mf.segments[:, :2], mf.segments[:, 2:]
    e = b - a
    ll = np.maximum((e * e).sum(axis=1), 1e-12)
    t = np.clip(((p - a) * e).sum(axis=1) / ll, 0.0, 1.0)
    dl = np.hypot(*(a + t[:, None] * e - p).T)
    dp = np.hypot(*(mf.points - p).T) if mf.points.shape[0] else np.zeros(0)
    return dl <= max_range_m, dp <= max_range_m


def wls_estimate(
    feats: ScanFeatures,
    mf: MapFeatures,
    pose_pred: np.ndarray,
    cov_pred: np.ndarray,
    params: WLSParams,
    max_range_m: float,
) -> tuple[np.ndarray, np.ndarray, int, str]:
    """One scan: match at the prediction, Gauss-Newton on J (plus the prior), match again at the
    estimate and solve once more. Returns pose, covariance, number of matched features, status."""
    u0 = np.asarray(pose_pred, np.float64)
    map_var_l = np.diag([0.0, params.map_sigma_m**2])
    map_var_p = np.eye(2) * params.map_sigma_m**2
    vis_l, vis_p = _visible(mf, u0, max_range_m + 0.5)
    u, cov, n_feat = u0.copy(), cov_pred, 0
    pcov = cov_pred
    for _ in range(2):  # match at the prediction, then at the first estimate
        hl, jl = _predict_lines(mf.lines, u)
        ml = _nearest(feats.lines, feats.line_cov, hl, jl, pcov, vis_l, params.gate_chi2, True, map_var_l)
        if mf.points.shape[0] and feats.points.shape[0]:
            hp, jp = _predict_points(mf.points, u)
            mp = _nearest(feats.points, feats.point_cov, hp, jp, pcov, vis_p, params.gate_chi2, False, map_var_p)
        else:
            mp = np.full(feats.points.shape[0], -1, np.int64)
        li, pi = np.flatnonzero(ml >= 0), np.flatnonzero(mp >= 0)
        n_feat = li.size + pi.size
        if n_feat < params.min_features:
            return u0, cov_pred, n_feat, "too_few_matches"
        w_l = np.linalg.inv(feats.line_cov[li] + map_var_l)
        w_p = np.linalg.inv(feats.point_cov[pi] + map_var_p) if pi.size else np.zeros((0, 2, 2))
        prior_info = np.linalg.inv(cov_pred) if params.use_prior else np.zeros((3, 3))
        u = u0.copy()
        info = prior_info
        for _it in range(params.iterations):
            hl, jl = _predict_lines(mf.lines[ml[li]], u)
            nu_l = feats.lines[li] - hl
            nu_l[:, 0] = wrap_angle(nu_l[:, 0])
            jt_w = np.transpose(jl, (0, 2, 1)) @ w_l
            info = prior_info + (jt_w @ jl).sum(axis=0)
            grad = (jt_w @ nu_l[:, :, None]).sum(axis=0)[:, 0]
            if pi.size:
                hp, jp = _predict_points(mf.points[mp[pi]], u)
                nu_p = feats.points[pi] - hp
                jt_wp = np.transpose(jp, (0, 2, 1)) @ w_p
                info = info + (jt_wp @ jp).sum(axis=0)
                grad = grad + (jt_wp @ nu_p[:, :, None]).sum(axis=0)[:, 0]
            d_prior = np.array([u0[0] - u[0], u0[1] - u[1], float(wrap_angle(u0[2] - u[2]))])
            grad = grad + prior_info @ d_prior
            if np.linalg.cond(info) > 1e12:
                return u0, cov_pred, n_feat, "singular"
            step = np.linalg.solve(info, grad)
            u = u + step
            u[2] = float(wrap_angle(u[2]))
            if np.abs(step[:2]).max() < 1e-7 and abs(step[2]) < 1e-8:
                break
        cov = np.linalg.inv(info)
        pcov = cov
    corr = u - u0
    if math.hypot(corr[0], corr[1]) > params.max_correction_m or abs(wrap_angle(corr[2])) > params.max_correction_rad:
        return u0, cov_pred, n_feat, "rejected"
    return u, 0.5 * (cov + cov.T), n_feat, "ok"


def run_wls(
    vector_map: VectorMap,
    scans: Iterable[Scan],
    params: WLSParams | None = None,
    init_pose=None,
    *,
    motion: MotionParams | None = None,
) -> BaselineRun:
    """Localize with the WLS estimator, scan after scan, from ``init_pose`` (or the first odometry pose)."""
    prm = params or WLSParams()
    motion = motion or MotionParams()
    mf = map_features(vector_map, corner_min_angle_rad=prm.corner_min_angle_rad)
    sp = prm.segmentation
    poses, covs, status, times = [], [], [], []
    pred: OdometryPredictor | None = None
    for scan in scans:
        t0 = time.perf_counter()
        if pred is None:
            pred = OdometryPredictor(motion, init_pose if init_pose is not None else scan.odom_pose)
        pose_pred, cov_pred = pred.predict(scan)
        pts = scan_points_xy(scan, sp.min_range_m, sp.max_range_m)
        feats = scan_features(pts, prm)
        pose, cov, _, st = wls_estimate(feats, mf, pose_pred, cov_pred, prm, min(sp.max_range_m, scan.max_range_m))
        pred.commit(scan, pose, cov)
        poses.append(pose)
        covs.append(cov)
        status.append(st)
        times.append(time.perf_counter() - t0)
    return BaselineRun("wls", np.array(poses).reshape(-1, 3), np.array(covs).reshape(-1, 3, 3), status, np.array(times))
