"""What every localization method in the comparison shares: the run record and odometry prediction.

All methods take the same inputs as the proposed localizer (:func:`vecloc.localizer.run_localizer`):
a :class:`~vecloc.vmap.VectorMap`, scans with odometry poses, an initial pose; and give, per scan,
a pose (K, 3) in the map frame, a covariance (K, 3, 3) where the method provides one, and a status.
The prediction from odometry is the same for all of them (:func:`vecloc.localizer.predict`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from vecloc.geometry import relative
from vecloc.localizer import predict
from vecloc.params import MotionParams
from vecloc.scan import Scan

__all__ = ["BaselineRun", "OdometryPredictor", "run_proposed"]


@dataclass(frozen=True, eq=False)
class BaselineRun:
    """Per-scan output of a method: ``poses`` (K, 3), ``covs`` (K, 3, 3) or None, ``status`` (K,)
    strings ("ok", "singular", "too_few_matches", "rejected", "no_convergence"), ``times_s`` (K,)
    processing time of each scan [s]."""

    method: str
    poses: np.ndarray
    covs: np.ndarray | None
    status: list[str]
    times_s: np.ndarray
    meta: dict = field(default_factory=dict)


class OdometryPredictor:
    """Dead reckoning from the last pose with the scans' odometry increments (motion model of the core)."""

    def __init__(self, motion: MotionParams, init_pose, init_cov=None) -> None:
        self.motion = motion
        self.pose = np.asarray(init_pose, np.float64).copy()
        s_xy, s_th = motion.initial_sigma_xy_m, motion.initial_sigma_theta_rad
        self.cov = np.diag([s_xy**2, s_xy**2, s_th**2]) if init_cov is None else np.asarray(init_cov, float).copy()
        self._last: tuple[float, float, float] | None = None

    def predict(self, scan: Scan) -> tuple[np.ndarray, np.ndarray]:
        if scan.odom_pose is None or self._last is None:
            return self.pose.copy(), self.cov.copy()
        return predict(self.pose, self.cov, relative(self._last, scan.odom_pose), self.motion)

    def commit(self, scan: Scan, pose, cov) -> None:
        self.pose = np.asarray(pose, np.float64).copy()
        self.cov = np.asarray(cov, np.float64).copy()
        if scan.odom_pose is not None:
            self._last = tuple(float(v) for v in scan.odom_pose)


def run_proposed(vector_map, scans: Iterable[Scan], params=None, init_pose=None) -> BaselineRun:
    """The proposed method (:func:`vecloc.localizer.run_localizer`) in the comparison's record;
    ``meta["timings_s"]`` holds the per-step times (extract, match, estimate, total) of every scan."""
    from vecloc.localizer import iter_localizer

    poses, covs, status, times = [], [], [], []
    steps: dict[str, list[float]] = {}
    for res in iter_localizer(vector_map, scans, params, init_pose):
        poses.append(res.pose)
        covs.append(res.cov)
        status.append(str(res.status))
        times.append(res.timings_s.get("total", np.nan))
        for k, v in res.timings_s.items():
            steps.setdefault(k, []).append(v)
    return BaselineRun(
        "proposed",
        np.array(poses).reshape(-1, 3),
        np.array(covs).reshape(-1, 3, 3),
        status,
        np.array(times),
        {"timings_s": {k: np.array(v) for k, v in steps.items()}},
    )
