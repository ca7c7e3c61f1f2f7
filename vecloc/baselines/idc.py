"""IDC baseline: Lu & Milios' Iterative Dual Correspondence against a virtual scan of the map.

F. Lu and E. Milios, "Robot pose estimation in unknown environments by matching 2D range scans",
J. Intelligent and Robotic Systems 18:249-275, 1997. For map-based localization the reference
scan is a *virtual* scan ray-cast from the map at the odometry-predicted pose (as the vector
matching paper does for its comparison); the new scan is registered to it, starting from the
identity (the predicted pose).

Each iteration t, with the new scan's points q_i = R(omega) p_i + T in the reference frame:

1. closest-point rule: q_i's partner is the closest point of the reference scan's polyline
   (consecutive reference points on the same surface are joined), within D(t);
2. matching-range-point rule: in polar coordinates (rho_i, phi_i) about the reference origin, the
   partner is the reference point with angle in [phi_i - B(t), phi_i + B(t)] whose range is nearest
   rho_i (interpolated along the polyline), within D(t);
3. each rule's correspondences give a closed-form least-squares rigid motion
   (omega = atan2(S_xy' - S_yx', S_xx' + S_yy'), T = mean(p') - R(omega) mean(p));
   the rotation is taken from rule 2 and the translation from rule 1 (given that rotation);
4. B(t) and D(t) shrink exponentially (B0 e^-alpha t, floored); stop when the increment is tiny.

Covariance: the least-squares covariance of the final closest-point fit, s^2 (J^T J)^-1 with
J_i = [I, dR/domega p_i] (the usual estimate for point-to-point registration).
The reference scan is cast finer than the new scan (``ref_oversample``) so that its polyline
follows the map closely.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable
from dataclasses import dataclass

import numba as nb
import numpy as np

from vecloc.baselines.common import BaselineRun, OdometryPredictor
from vecloc.geometry import wrap_angle
from vecloc.params import MotionParams
from vecloc.scan import Scan, scan_points_xy
from vecloc.sim.raycast import raycast
from vecloc.vmap import VectorMap

__all__ = ["IDCParams", "IDCResult", "idc_match", "run_idc", "virtual_scan"]


@dataclass(frozen=True)
class IDCParams:
    """Settings of IDC. The windows shrink per iteration; the start values suit tracking, where the
    predicted pose is within centimetres (tuned on both simulated worlds: larger ones do worse)."""

    window0_rad: float = math.radians(1.5)  # B(0): matching-range-point angular window
    window_min_rad: float = math.radians(0.5)
    dist0_m: float = 0.1  # D(0): largest correspondence distance
    dist_min_m: float = 0.03
    shrink_per_iter: float = 0.25  # alpha in B0 e^-alpha t
    max_iterations: int = 30
    tol_m: float = 1e-4
    tol_rad: float = 1e-5
    min_pairs: int = 20
    ref_oversample: int = 4
    min_range_m: float = 0.05
    max_range_m: float = 7.9


@dataclass(frozen=True, eq=False)
class IDCResult:
    """Registration of a new scan to a reference: ``omega`` [rad], ``t_xy`` [m] move the new scan's
    points into the reference frame; ``cov`` (3, 3) over (tx, ty, omega)."""

    omega: float
    t_xy: np.ndarray
    cov: np.ndarray
    n_pairs: int
    iterations: int
    converged: bool


def virtual_scan(vm: VectorMap, pose_xyt, fov_min_rad: float, fov_max_rad: float, step_rad: float, max_range_m: float):
    """Reference scan ray-cast from the map: angles (M,), ranges (M,) [inf: no hit], hit ids (M,)."""
    n = math.floor((fov_max_rad - fov_min_rad) / step_rad) + 1
    angles = fov_min_rad + step_rad * np.arange(n)
    r, ids = raycast(pose_xyt, angles, vm.segments, max_range_m)
    return angles, r, ids


@nb.njit(cache=True)
def _rigid_ls(px, py, qx, qy):
    """Least squares rotation and translation moving points p onto q (Lu & Milios, eq. for 2-D)."""
    n = px.shape[0]
    mpx, mpy, mqx, mqy = px.mean(), py.mean(), qx.mean(), qy.mean()
    sxx = syy = sxy = syx = 0.0
    for i in range(n):
        ax, ay = px[i] - mpx, py[i] - mpy
        bx, by = qx[i] - mqx, qy[i] - mqy
        sxx += ax * bx
        syy += ay * by
        sxy += ax * by
        syx += ay * bx
    om = math.atan2(sxy - syx, sxx + syy)
    return om, mpx, mpy, mqx, mqy


@nb.njit(cache=True)
def _closest_point(qx, qy, ref_a0, ref_step, ref_r, ref_x, ref_y, ref_id, dmax, outx, outy, ok):
    n = qx.shape[0]
    m = ref_r.shape[0]
    for i in range(n):
        ok[i] = False
        rho = math.hypot(qx[i], qy[i])
        phi = math.atan2(qy[i], qx[i])
        if rho <= 1e-9:
            continue
        # points within dmax of q lie within asin(dmax / rho) of its bearing
        half = math.asin(min(1.0, dmax / rho)) if rho > dmax else math.pi
        j0 = max(0, math.floor((phi - half - ref_a0) / ref_step) - 1)
        j1 = min(m - 1, math.ceil((phi + half - ref_a0) / ref_step) + 1)
        best = dmax * dmax
        bx = 0.0
        by = 0.0
        found = False
        for j in range(j0, j1 + 1):
            if not math.isfinite(ref_r[j]):
                continue
            # the reference point itself
            dx, dy = qx[i] - ref_x[j], qy[i] - ref_y[j]
            d2 = dx * dx + dy * dy
            if d2 < best:
                best, bx, by, found = d2, ref_x[j], ref_y[j], True
            # the polyline segment to the next point on the same surface
            if j + 1 < m and ref_id[j + 1] == ref_id[j] and math.isfinite(ref_r[j + 1]):
                ex, ey = ref_x[j + 1] - ref_x[j], ref_y[j + 1] - ref_y[j]
                ll = ex * ex + ey * ey
                if ll > 0.0:
                    u = ((qx[i] - ref_x[j]) * ex + (qy[i] - ref_y[j]) * ey) / ll
                    if 0.0 < u < 1.0:
                        cx, cy = ref_x[j] + u * ex, ref_y[j] + u * ey
                        dx, dy = qx[i] - cx, qy[i] - cy
                        d2 = dx * dx + dy * dy
                        if d2 < best:
                            best, bx, by, found = d2, cx, cy, True
        if found:
            outx[i], outy[i], ok[i] = bx, by, True


@nb.njit(cache=True)
def _matching_range(qx, qy, ref_a0, ref_step, ref_r, ref_id, window, dmax, outx, outy, ok):
    n = qx.shape[0]
    m = ref_r.shape[0]
    for i in range(n):
        ok[i] = False
        rho = math.hypot(qx[i], qy[i])
        phi = math.atan2(qy[i], qx[i])
        j0 = max(0, math.floor((phi - window - ref_a0) / ref_step))
        j1 = min(m - 1, math.ceil((phi + window - ref_a0) / ref_step))
        best = dmax
        best_da = 1e9
        ba = 0.0
        br = 0.0
        found = False
        for j in range(j0, j1 + 1):
            rj = ref_r[j]
            if not math.isfinite(rj):
                continue
            aj = ref_a0 + j * ref_step
            if abs(aj - phi) > window:
                continue
            dr = abs(rj - rho)
            da = abs(aj - phi)
            if dr < best or (dr == best and da < best_da):
                best, best_da, ba, br, found = dr, da, aj, rj, True
            # the interpolated range on the segment to the next point of the same surface
            if j + 1 <= j1 and ref_id[j + 1] == ref_id[j] and math.isfinite(ref_r[j + 1]):
                r2 = ref_r[j + 1]
                if (rj - rho) * (r2 - rho) < 0.0:
                    u = (rho - rj) / (r2 - rj)
                    au = aj + u * ref_step
                    dau = abs(au - phi)
                    if dau <= window and (best > 0.0 or dau < best_da):
                        best, best_da, ba, br, found = 0.0, dau, au, rho, True
        if found:
            outx[i], outy[i], ok[i] = br * math.cos(ba), br * math.sin(ba), True


def idc_match(
    points_xy: np.ndarray, ref_angles: np.ndarray, ref_ranges: np.ndarray, ref_ids: np.ndarray, params: IDCParams
) -> IDCResult:
    """Register new-scan points (N, 2) to a reference scan given in polar form (uniform angles)."""
    p = np.ascontiguousarray(points_xy, np.float64).reshape(-1, 2)
    ref_r = np.ascontiguousarray(ref_ranges, np.float64)
    ref_x = np.where(np.isfinite(ref_r), ref_r * np.cos(ref_angles), np.nan)
    ref_y = np.where(np.isfinite(ref_r), ref_r * np.sin(ref_angles), np.nan)
    ref_id = np.ascontiguousarray(ref_ids, np.int64)
    a0 = float(ref_angles[0])
    step = float(ref_angles[1] - ref_angles[0]) if ref_angles.shape[0] > 1 else 1.0
    n = p.shape[0]
    cpx, cpy, cpok = np.empty(n), np.empty(n), np.zeros(n, np.bool_)
    mrx, mry, mrok = np.empty(n), np.empty(n), np.zeros(n, np.bool_)
    om, t = 0.0, np.zeros(2)
    converged = False
    it = 0
    for it in range(1, params.max_iterations + 1):
        decay = math.exp(-params.shrink_per_iter * (it - 1))
        window = max(params.window_min_rad, params.window0_rad * decay)
        dmax = max(params.dist_min_m, params.dist0_m * decay)
        c, s = math.cos(om), math.sin(om)
        qx = c * p[:, 0] - s * p[:, 1] + t[0]
        qy = s * p[:, 0] + c * p[:, 1] + t[1]
        _closest_point(qx, qy, a0, step, ref_r, ref_x, ref_y, ref_id, dmax, cpx, cpy, cpok)
        _matching_range(qx, qy, a0, step, ref_r, ref_id, window, dmax, mrx, mry, mrok)
        if cpok.sum() < params.min_pairs or mrok.sum() < params.min_pairs:
            break
        # rule 2 gives the rotation, rule 1 the translation (given that rotation)
        d_om, *_ = _rigid_ls(qx[mrok], qy[mrok], mrx[mrok], mry[mrok])
        _, mpx, mpy, mqx, mqy = _rigid_ls(qx[cpok], qy[cpok], cpx[cpok], cpy[cpok])
        cd, sd = math.cos(d_om), math.sin(d_om)
        dt = np.array([mqx - (cd * mpx - sd * mpy), mqy - (sd * mpx + cd * mpy)])
        # compose the increment with the current estimate: q' = R(d_om) q + dt
        t = np.array([cd * t[0] - sd * t[1], sd * t[0] + cd * t[1]]) + dt
        om = om + d_om
        if abs(d_om) < params.tol_rad and math.hypot(*dt) < params.tol_m and window <= params.window_min_rad * 1.01:
            converged = True
            break
    # covariance of the final closest-point fit
    c, s = math.cos(om), math.sin(om)
    qx = c * p[:, 0] - s * p[:, 1] + t[0]
    qy = s * p[:, 0] + c * p[:, 1] + t[1]
    _closest_point(qx, qy, a0, step, ref_r, ref_x, ref_y, ref_id, params.dist_min_m, cpx, cpy, cpok)
    k = int(cpok.sum())
    cov = np.full((3, 3), np.nan)
    if k >= 3:
        res = np.column_stack([qx[cpok] - cpx[cpok], qy[cpok] - cpy[cpok]])
        s2 = float((res**2).sum()) / max(2 * k - 3, 1)
        j = np.zeros((2 * k, 3))
        j[0::2, 0] = 1.0
        j[1::2, 1] = 1.0
        j[0::2, 2] = -(qy[cpok] - t[1])  # d(R p)/d omega = (-y, x) of the rotated point
        j[1::2, 2] = qx[cpok] - t[0]
        jtj = j.T @ j
        if np.linalg.cond(jtj) < 1e12:
            cov = s2 * np.linalg.inv(jtj)
    return IDCResult(float(wrap_angle(om)), t, cov, k, it, converged)


def run_idc(
    vector_map: VectorMap,
    scans: Iterable[Scan],
    params: IDCParams | None = None,
    init_pose=None,
    *,
    motion: MotionParams | None = None,
) -> BaselineRun:
    """Localize with IDC: predict from odometry, cast the virtual scan there, register, take the
    registered pose (Lu & Milios use odometry only as the starting point). A scan that does not
    give enough correspondences keeps the prediction."""
    prm = params or IDCParams()
    motion = motion or MotionParams()
    poses, covs, status, times = [], [], [], []
    pred: OdometryPredictor | None = None
    for scan in scans:
        t0 = time.perf_counter()
        if pred is None:
            start = init_pose if init_pose is not None else scan.odom_pose
            pred = OdometryPredictor(motion, start)
        pose_pred, cov_pred = pred.predict(scan)
        pts = scan_points_xy(scan, prm.min_range_m, prm.max_range_m)
        a = scan.angles_rad
        step = float(np.median(np.diff(a))) / prm.ref_oversample if a.size > 1 else math.radians(0.125)
        margin = prm.window0_rad + 0.2
        ref_a, ref_r, ref_id = virtual_scan(
            vector_map, pose_pred, float(a.min()) - margin, float(a.max()) + margin, step, prm.max_range_m + 0.5
        )
        pose, cov, st = pose_pred, cov_pred, "too_few_matches"
        if pts.shape[0] >= prm.min_pairs:
            res = idc_match(pts, ref_a, ref_r, ref_id, prm)
            if res.n_pairs >= prm.min_pairs:
                c, s = math.cos(pose_pred[2]), math.sin(pose_pred[2])
                pose = np.array(
                    [
                        pose_pred[0] + c * res.t_xy[0] - s * res.t_xy[1],
                        pose_pred[1] + s * res.t_xy[0] + c * res.t_xy[1],
                        float(wrap_angle(pose_pred[2] + res.omega)),
                    ]
                )
                g = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                cov = g @ res.cov @ g.T if np.isfinite(res.cov).all() else cov_pred
                st = "ok" if res.converged else "no_convergence"
        pred.commit(scan, pose, cov)
        poses.append(pose)
        covs.append(cov)
        status.append(st)
        times.append(time.perf_counter() - t0)
    return BaselineRun("idc", np.array(poses).reshape(-1, 3), np.array(covs).reshape(-1, 3, 3), status, np.array(times))
