"""Scan and odometry records: what every log reader and driver produces.

Angles are in the sensor frame (x forward, y left, counter-clockwise positive), ranges in metres.
NaN, inf, zero or max-range readings are ordinary input: they mark no-return beams.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba as nb
import numpy as np

from vecloc.errors import ScanError

__all__ = ["OdomRecord", "Scan", "scan_points_xy", "valid_beams"]

#: beam flags, as the LMS200 reports them
FLAG_OK = 0
FLAG_NO_RETURN = 1
FLAG_DAZZLE = 2
FLAG_FLOOR = 4  #: removed by the tilted-scanner correction (floor hit)


@dataclass(frozen=True, eq=False)
class Scan:
    """One laser scan.

    ``odom_pose`` is the robot's odometry pose (x [m], y [m], theta [rad]) at the scan's time, in
    the odometry frame, when the source provides one. ``sensor_offset`` is the sensor's pose in the
    robot frame.
    """

    t: float
    angles_rad: np.ndarray
    ranges_m: np.ndarray
    max_range_m: float = 8.0
    odom_pose: tuple[float, float, float] | None = None
    flags: np.ndarray | None = None
    sensor_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        a = np.ascontiguousarray(self.angles_rad, dtype=np.float64)
        r = np.ascontiguousarray(self.ranges_m, dtype=np.float64)
        if a.ndim != 1 or r.shape != a.shape:
            raise ScanError(f"scan angles {a.shape} and ranges {r.shape} must be 1-D of the same length")
        object.__setattr__(self, "angles_rad", a)
        object.__setattr__(self, "ranges_m", r)

    @property
    def n_beams(self) -> int:
        return int(self.ranges_m.shape[0])

    @classmethod
    def uniform(cls, t: float, ranges_m, *, start_rad: float = -np.pi / 2, step_rad: float = np.pi / 360, **kw) -> Scan:
        """A scan with evenly spaced beams (the LMS200's 180 deg at 0.5 deg: 361 beams)."""
        r = np.asarray(ranges_m, dtype=np.float64)
        return cls(t, start_rad + step_rad * np.arange(r.shape[0]), r, **kw)


@dataclass(frozen=True)
class OdomRecord:
    """An odometry reading: robot pose in the odometry frame at time ``t`` [s]."""

    t: float
    x: float
    y: float
    theta: float


def valid_beams(ranges_m: np.ndarray, min_range_m: float, max_range_m: float) -> np.ndarray:
    """Mask of beams with a usable return: finite and strictly inside (min, max)."""
    r = np.asarray(ranges_m, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.isfinite(r) & (r > min_range_m) & (r < max_range_m)


@nb.njit(cache=True)
def _points(ranges, angles, flags, use_flags, lo, hi, sx, sy, sth):
    n = ranges.shape[0]
    out = np.empty((n, 2))
    k = 0
    for i in range(n):
        r = ranges[i]
        # NaN fails both comparisons, inf fails the second: both are no-returns
        if not (r > lo and r < hi):
            continue
        if use_flags and flags[i] != 0:
            continue
        a = angles[i] + sth
        out[k, 0] = sx + r * np.cos(a)
        out[k, 1] = sy + r * np.sin(a)
        k += 1
    return out[:k]


_NO_FLAGS = np.zeros(0, np.uint8)


def scan_points_xy(scan: Scan, min_range_m: float, max_range_m: float) -> np.ndarray:
    """Cartesian points (K, 2) [m] of the valid beams, in scan order, in the robot frame."""
    hi = min(max_range_m, scan.max_range_m)
    flags = _NO_FLAGS if scan.flags is None else np.asarray(scan.flags, np.uint8)
    if flags.size and flags.shape[0] != scan.n_beams:
        raise ScanError(f"scan has {scan.n_beams} beams but {flags.shape[0]} flags")
    sx, sy, sth = scan.sensor_offset
    return _points(scan.ranges_m, scan.angles_rad, flags, flags.size > 0, min_range_m, hi, sx, sy, sth)
