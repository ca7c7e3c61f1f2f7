"""Sensor calibration from a log and a map: the laser's mount, its beam angles, the odometry's time offset.

:func:`apply_sensor_params` puts the sensor fields of :class:`~vecloc.params.SegmentationParams`
(``mount_x_m``, ``mount_y_m``, ``mount_yaw_rad``, ``beam_step_rad``, ``beam_first_rad``) on a scan;
every reader of scans that takes a parameter set applies it (``vecloc localize``, ``vecloc map build``).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from vecloc.geometry import compose, relative
from vecloc.params import SegmentationParams, _p, _Validated
from vecloc.scan import Scan, scan_points_xy
from vecloc.vmap import VectorMap

__all__ = [
    "CalibrateParams",
    "Calibration",
    "apply_sensor_params",
    "calibrate",
    "estimate_beam_step",
    "estimate_mount_and_time",
    "hand_eye",
    "register_scan",
    "sensor_params_set",
    "track_sensor",
]


def sensor_params_set(sp: SegmentationParams) -> bool:
    """Whether any sensor field differs from "as the log says"."""
    return bool(sp.beam_step_rad > 0 or sp.mount_x_m or sp.mount_y_m or sp.mount_yaw_rad)


def apply_sensor_params(scan: Scan, sp: SegmentationParams) -> Scan:
    """The scan with the beam angles and laser mount of ``sp`` (the same scan when none is set).

    With ``beam_step_rad > 0`` beam i is at ``beam_first_rad + i * beam_step_rad``; the mount
    (x, y, yaw) is composed onto the scan's own sensor offset (the log's, usually zero).
    """
    if not sensor_params_set(sp):
        return scan
    changes: dict = {}
    if sp.beam_step_rad > 0:
        changes["angles_rad"] = sp.beam_first_rad + sp.beam_step_rad * np.arange(scan.n_beams)
    if sp.mount_x_m or sp.mount_y_m or sp.mount_yaw_rad:
        changes["sensor_offset"] = compose(scan.sensor_offset, (sp.mount_x_m, sp.mount_y_m, sp.mount_yaw_rad))
    return dataclasses.replace(scan, **changes)


# -- scan-to-map registration ------------------------------------------------------------------------
@dataclass(frozen=True)
class CalibrateParams(_Validated):
    """Calibration from a log and a map (``vecloc calibrate``)."""

    icp_iterations: int = _p(10, "iterations", 1, 100, "Gauss-Newton steps of each scan's registration to the map", 1)
    max_points: int = _p(120, "points", 10, 100000, "registration uses at most this many of a scan's points", 1)
    icp_gate_m: float = _p(0.3, "m", 0.01, 5.0, "first step: points farther than this from the map are left out", 0.01)
    icp_final_gate_m: float = _p(0.08, "m", 0.005, 1.0, "last step: the gate shrinks to this", 0.005)
    max_range_m: float = _p(20.0, "m", 0.5, 1000.0, "points beyond this range are not used", 0.5)
    pair_s: float = _p(1.0, "s", 0.05, 60.0, "hand-eye: motions between scans this far apart", 0.05)
    max_time_offset_s: float = _p(0.5, "s", 0.0, 5.0, "the odometry time offset is searched in +- this", 0.01)
    beam_step_search: float = _p(
        0.012,
        "1",
        0.0,
        0.5,
        "the beam step is searched within +- this share of the log's step (0: not searched)",
        0.001,
    )
    beam_scans: int = _p(80, "scans", 5, 100000, "scans (spread over the log) that judge a beam step", 1)


@dataclass(frozen=True)
class Calibration:
    """What :func:`calibrate` found: the laser's mount in the robot frame, the beam angles and the
    odometry time offset (``motion.odom_time_offset_s``: the odometry pose for a scan at t is the one at
    t + offset), with the residuals that judged them."""

    mount_x_m: float
    mount_y_m: float
    mount_yaw_rad: float
    beam_step_rad: float
    beam_first_rad: float
    beam_step_logged_rad: float
    odom_time_offset_s: float
    scans_registered: int
    icp_rms_m: float
    hand_eye_rms_m: float
    pairs: int

    def params_dict(self) -> dict:
        """The fields of a parameter file ``vecloc localize --params`` reads."""
        seg = {"mount_x_m": self.mount_x_m, "mount_y_m": self.mount_y_m, "mount_yaw_rad": self.mount_yaw_rad}
        if abs(self.beam_step_rad - self.beam_step_logged_rad) > 1e-7:
            seg |= {"beam_step_rad": self.beam_step_rad, "beam_first_rad": self.beam_first_rad}
        return {
            "segmentation": {k: round(float(v), 7) for k, v in seg.items()},
            "motion": {"odom_time_offset_s": round(float(self.odom_time_offset_s), 4)},
        }


def _rot(th: float) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]])


def register_scan(
    points_xy: np.ndarray, seg: np.ndarray, pose0, params: CalibrateParams
) -> tuple[np.ndarray, float, int]:
    """Point-to-line registration of scan points (N, 2, sensor frame) to map segments (M, 4) from
    ``pose0``: the pose (x, y, theta), the RMS point-to-line distance [m] and the inlier count."""
    pose = np.asarray(pose0, np.float64).copy()
    if points_xy.shape[0] > params.max_points:
        points_xy = points_xy[:: math.ceil(points_xy.shape[0] / params.max_points)]
    if points_xy.shape[0] < 5 or seg.shape[0] == 0:
        return pose, math.nan, 0
    a = seg[:, 0:2]
    d = seg[:, 2:4] - a
    l2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-12)
    nrm = np.column_stack([-d[:, 1], d[:, 0]]) / np.sqrt(l2)[:, None]
    rho = np.einsum("ij,ij->i", nrm, a)
    n_it = params.icp_iterations
    rms, n_in = math.nan, 0
    for it in range(n_it):
        gate = params.icp_gate_m + (params.icp_final_gate_m - params.icp_gate_m) * min(1.0, it / max(n_it // 2, 1))
        r = _rot(pose[2])
        q = points_xy @ r.T + pose[:2]
        rel = q[:, None, :] - a[None, :, :]
        lam = np.clip(np.einsum("nmk,mk->nm", rel, d) / l2, 0.0, 1.0)
        foot = rel - lam[..., None] * d[None, :, :]
        dist2 = np.einsum("nmk,nmk->nm", foot, foot)
        j = dist2.argmin(axis=1)
        dist = np.sqrt(dist2[np.arange(q.shape[0]), j])
        ok = dist <= gate
        n_in = int(ok.sum())
        if n_in < 5:
            return pose, math.nan, n_in
        nj = nrm[j[ok]]
        res = np.einsum("ij,ij->i", nj, q[ok]) - rho[j[ok]]
        dq = (
            points_xy[ok]
            @ np.array([[-math.sin(pose[2]), -math.cos(pose[2])], [math.cos(pose[2]), -math.sin(pose[2])]]).T
        )
        jac = np.column_stack([nj, np.einsum("ij,ij->i", nj, dq)])
        w = 1.0 / np.maximum(1.0, np.abs(res) / (0.5 * gate))  # Huber
        h = jac.T @ (jac * w[:, None]) + np.diag([1e-9, 1e-9, 1e-9])
        step = -np.linalg.solve(h, jac.T @ (w * res))
        pose += step
        rms = float(np.sqrt(np.mean(res**2)))
        if np.abs(step[:2]).max() < 1e-6 and abs(step[2]) < 1e-7:
            break
    return pose, rms, n_in


def _near_segments(vm: VectorMap, pose, reach_m: float) -> np.ndarray:
    box = np.array([pose[0] - reach_m, pose[1] - reach_m, pose[0] + reach_m, pose[1] + reach_m])
    return vm.segments[vm.index.query_box(box)]


def track_sensor(
    vm: VectorMap, scans: Iterable[Scan], init_pose, params: CalibrateParams, sp: SegmentationParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[Scan]]:
    """Register every scan to the map in turn (predicted by the odometry increment): scan times (K,),
    sensor poses (K, 3), odometry poses (K, 3; NaN without), per-scan RMS (K,), and up to
    ``params.beam_scans`` scans spread over the log, kept for judging the beam angles."""
    t, poses, odom, rms, kept = [], [], [], [], []
    pose = np.asarray(init_pose, np.float64)
    prev_odom = None
    every = 1
    for k, scan in enumerate(scans):
        scan = apply_sensor_params(scan, sp)
        o = scan.odom_pose
        if o is not None and prev_odom is not None:
            pose = np.asarray(compose(pose, relative(prev_odom, o)))
        prev_odom = o
        pts = scan_points_xy(scan, sp.min_range_m, min(sp.max_range_m, params.max_range_m))
        reg, r, n_in = register_scan(pts, _near_segments(vm, pose, params.max_range_m), pose, params)
        if math.isfinite(r) and n_in >= 0.5 * min(pts.shape[0], params.max_points):
            pose = reg
        else:
            r = math.nan  # too little of the scan on the map: keep the prediction, leave the scan out
        t.append(float(scan.t))
        poses.append(pose.copy())
        odom.append(o if o is not None else (math.nan,) * 3)
        rms.append(r)
        if k % every == 0:
            kept.append(scan)
            if len(kept) >= 2 * params.beam_scans:
                kept = kept[::2]
                every *= 2
    return (
        np.asarray(t),
        np.asarray(poses).reshape(-1, 3),
        np.asarray(odom, float).reshape(-1, 3),
        np.asarray(rms),
        kept,
    )


def _beam_cost(kept: list[Scan], kept_poses: np.ndarray, vm: VectorMap, step: float, first: float, params, sp) -> float:
    """Mean squared point-to-line distance of the kept scans registered with beam step ``step``."""
    sp2 = dataclasses.replace(sp, beam_step_rad=step, beam_first_rad=first)
    total, n = 0.0, 0
    for scan, pose in zip(kept, kept_poses):
        s = apply_sensor_params(scan, sp2)
        pts = scan_points_xy(s, sp.min_range_m, min(sp.max_range_m, params.max_range_m))
        _, r, m = register_scan(pts, _near_segments(vm, pose, params.max_range_m), pose, params)
        if math.isfinite(r):
            total += r * r * m
            n += m
    return total / max(n, 1)


def estimate_beam_step(vm: VectorMap, kept: list[Scan], kept_poses: np.ndarray, params, sp) -> tuple[float, float]:
    """The beam step that fits the map best (the first angle kept), searched around the log's step."""
    a = kept[0].angles_rad
    logged = float((a[-1] - a[0]) / (a.shape[0] - 1))
    first = float(a[0])
    if params.beam_step_search <= 0:
        return logged, first
    ratios = np.linspace(-params.beam_step_search, params.beam_step_search, 13)
    costs = np.array([_beam_cost(kept, kept_poses, vm, logged * (1 + r), first, params, sp) for r in ratios])
    k = int(np.argmin(costs))
    lo, hi = ratios[max(k - 1, 0)], ratios[min(k + 1, ratios.size - 1)]
    fine = np.linspace(lo, hi, 9)
    fcost = np.array([_beam_cost(kept, kept_poses, vm, logged * (1 + r), first, params, sp) for r in fine])
    j = int(np.argmin(fcost))
    r = fine[j]
    if 0 < j < fine.size - 1:  # parabola through the three best
        y0, y1, y2 = fcost[j - 1], fcost[j], fcost[j + 1]
        den = y0 - 2 * y1 + y2
        if den > 0:
            r = fine[j] + 0.5 * (y0 - y2) / den * (fine[1] - fine[0])
    return logged * (1 + float(r)), first


def _interp_poses(t_src: np.ndarray, poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    th = np.unwrap(poses[:, 2])
    return np.column_stack(
        [np.interp(t, t_src, poses[:, 0]), np.interp(t, t_src, poses[:, 1]), np.interp(t, t_src, th)]
    )


def _rel_arrays(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """b in a's frame, row by row."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, np.angle(np.exp(1j * (b[:, 2] - a[:, 2])))])


def hand_eye(s_rel: np.ndarray, o_rel: np.ndarray) -> tuple[float, float, float, float]:
    """Mount (x, y, yaw) from sensor motions ``s_rel`` and robot motions ``o_rel`` (K, 3) of the same
    intervals: R_m t_s - (R_o - I) t_m = t_o, linear in (cos yaw, sin yaw, x, y); and the RMS [m]."""
    co, so = np.cos(o_rel[:, 2]), np.sin(o_rel[:, 2])
    tsx, tsy = s_rel[:, 0], s_rel[:, 1]
    z = np.zeros_like(tsx)
    rows1 = np.column_stack([tsx, -tsy, -(co - 1.0), so + z])
    rows2 = np.column_stack([tsy, tsx, -so, -(co - 1.0)])
    a = np.vstack([rows1, rows2])
    b = np.concatenate([o_rel[:, 0], o_rel[:, 1]])
    x, *_ = np.linalg.lstsq(a, b, rcond=None)
    yaw = math.atan2(x[1], x[0])
    # refit the offset with the yaw's unit rotation
    r = np.array([math.cos(yaw), math.sin(yaw)])
    b2 = b - a[:, 0:2] @ r
    m, *_ = np.linalg.lstsq(a[:, 2:4], b2, rcond=None)
    res = a[:, 0:2] @ r + a[:, 2:4] @ m - b
    return float(m[0]), float(m[1]), yaw, float(np.sqrt(np.mean(res**2)))


def estimate_mount_and_time(
    t: np.ndarray, sensor: np.ndarray, odom: np.ndarray, ok: np.ndarray, params: CalibrateParams
) -> tuple[float, float, float, float, float, int]:
    """Mount (x, y, yaw), odometry time offset [s], hand-eye RMS [m] and the pairs used."""
    from vecloc.errors import EstimationError

    good = ok & np.isfinite(odom).all(axis=1)
    if good.sum() < 10:
        raise EstimationError("too few scans registered to the map with odometry to calibrate")
    ti = np.flatnonzero(good)
    tt = t[ti]
    j = np.searchsorted(tt, tt + params.pair_s)
    valid = j < tt.size
    i_idx, j_idx = ti[valid], ti[j[valid]]
    keep = np.abs(t[j_idx] - t[i_idx] - params.pair_s) < 0.5 * params.pair_s
    i_idx, j_idx = i_idx[keep], j_idx[keep]
    if i_idx.size < 10:
        raise EstimationError("too few scan pairs to calibrate (a longer log?)")
    s_rel = _rel_arrays(sensor[i_idx], sensor[j_idx])
    og = odom[good]
    tg = t[good]

    def cost(dt: float) -> tuple[float, tuple]:
        oi = _interp_poses(tg, og, t[i_idx] + dt)
        oj = _interp_poses(tg, og, t[j_idx] + dt)
        o_rel = _rel_arrays(oi, oj)
        mx, my, yaw, rms = hand_eye(s_rel, o_rel)
        rot = np.angle(np.exp(1j * (s_rel[:, 2] - o_rel[:, 2])))
        return float(np.mean(rot**2)) + rms * rms, (mx, my, yaw, rms)

    span = params.max_time_offset_s
    grid = np.arange(-span, span + 1e-9, 0.005)
    costs = np.array([cost(float(d))[0] for d in grid])
    k = int(np.argmin(costs))
    dt = float(grid[k])
    if 0 < k < grid.size - 1:
        y0, y1, y2 = costs[k - 1], costs[k], costs[k + 1]
        den = y0 - 2 * y1 + y2
        if den > 0:
            dt += 0.5 * (y0 - y2) / den * 0.005
    _, (mx, my, yaw, rms) = cost(dt)
    return mx, my, yaw, dt, rms, int(i_idx.size)


def calibrate(
    vm: VectorMap,
    open_scans,
    init_pose,
    params: CalibrateParams | None = None,
    segmentation: SegmentationParams | None = None,
) -> Calibration:
    """Calibrate from a log (``open_scans()`` returns a fresh iterable of its scans each time it is
    called: the log is read once, twice when the beam step changes) and a map.

    1. every scan is registered to the map (:func:`register_scan`, point to line), predicted by the
       odometry increment: the laser's poses in the map frame;
    2. the beam step that fits the map best (the first beam's angle is the log's; a rotation of all
       beams is the mount yaw, the two cannot be told apart) on scans spread over the log;
    3. hand-eye calibration of the laser's motions against the odometry's over ``pair_s``
       (:func:`hand_eye`), for every odometry time offset in +- ``max_time_offset_s``: the offset
       whose motions agree best, and the mount (yaw from the direction of travel, offset from turns).
    """
    p = params or CalibrateParams()
    sp = segmentation or SegmentationParams()
    t, sensor, odom, rms, kept = track_sensor(vm, open_scans(), init_pose, p, sp)
    logged_a = kept[0].angles_rad
    logged = float((logged_a[-1] - logged_a[0]) / (logged_a.shape[0] - 1))
    idx = np.searchsorted(t, [float(s.t) for s in kept]).clip(0, t.size - 1)
    step, first = estimate_beam_step(vm, kept, sensor[idx], p, sp)
    if abs(step - logged) > 1e-6:
        sp_new = dataclasses.replace(sp, beam_step_rad=step, beam_first_rad=first)
        t, sensor, odom, rms, _ = track_sensor(vm, open_scans(), init_pose, p, sp_new)
    ok = np.isfinite(rms)
    mx, my, yaw, dt, he_rms, pairs = estimate_mount_and_time(t, sensor, odom, ok, p)
    return Calibration(
        mount_x_m=mx,
        mount_y_m=my,
        mount_yaw_rad=yaw,
        beam_step_rad=step,
        beam_first_rad=first,
        beam_step_logged_rad=logged,
        odom_time_offset_s=dt,
        scans_registered=int(ok.sum()),
        icp_rms_m=float(np.nanmedian(rms)),
        hand_eye_rms_m=he_rms,
        pairs=pairs,
    )
