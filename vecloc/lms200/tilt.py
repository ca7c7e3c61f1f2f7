"""Data correction for a tilted scanner and floor-hit removal (the paper's Sec. 3.2), as an optional stage.

The paper's wheelchair carries its LMS200 1.69 m high with the scan plane pitched 25 deg down, so it
sees objects lower than the scanner. A point measured in the tilted scan plane is projected onto
the horizontal plane by foreshortening its forward coordinate::

    x_h = x_t cos(theta_s),   y_h = y_t           (Sec. 3.2; the paper names the forward axis y)

and a beam whose forward reach puts it on the floor is dropped: it meets the floor at the forward
distance F = h / tan(theta_s) (h the scanner height), so points with x_h >= F - margin are floor
hits, not walls ("scan points for which y_h is approximately F are eliminated").

Frames: vecloc's sensor frame has x forward and y to the left; the paper's equation acts on its
forward axis, which is our x. Dropped beams get range NaN and :data:`FLAG_FLOOR`; the corrected
beams keep their order, with angles and ranges recomputed from the corrected points.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from vecloc.errors import ParameterError
from vecloc.scan import FLAG_OK, Scan

__all__ = ["FLAG_FLOOR", "TiltCorrection", "TiltParams", "correct_points_xy", "correct_scan"]

#: beam flag of a floor hit removed by this stage (non-zero, so scan_points_xy drops it)
FLAG_FLOOR = 4


@dataclass(frozen=True)
class TiltParams:
    """Geometry of a tilted scanner.

    ``tilt_rad``: angle between the scan plane and the floor, [0, pi/2) (paper: 25 deg);
    ``mount_height_m``: scanner height above the floor, > 0 (paper: 1.69 m);
    ``floor_margin_m``: points within this distance before the floor line are dropped too, >= 0;
    ``remove_floor``: drop floor hits (the correction itself is always applied).
    """

    tilt_rad: float = math.radians(25.0)
    mount_height_m: float = 1.69
    floor_margin_m: float = 0.15
    remove_floor: bool = True

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tilt_rad) and 0.0 <= self.tilt_rad < math.pi / 2):
            raise ParameterError(f"tilt_rad must be in [0, pi/2), got {self.tilt_rad}")
        if not (math.isfinite(self.mount_height_m) and self.mount_height_m > 0):
            raise ParameterError(f"mount_height_m must be > 0, got {self.mount_height_m}")
        if not (math.isfinite(self.floor_margin_m) and self.floor_margin_m >= 0):
            raise ParameterError(f"floor_margin_m must be >= 0, got {self.floor_margin_m}")

    @property
    def floor_distance_m(self) -> float:
        """F = h / tan(theta_s): the forward distance where beams meet the floor (inf when level)."""
        return math.inf if self.tilt_rad == 0.0 else self.mount_height_m / math.tan(self.tilt_rad)


def correct_points_xy(points_xy: np.ndarray, params: TiltParams) -> tuple[np.ndarray, np.ndarray]:
    """Corrected points (N, 2) [m] in the horizontal plane, and the mask of floor hits (N,)."""
    p = np.asarray(points_xy, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ParameterError(f"points_xy must be (N, 2), got {p.shape}")
    out = p.copy()
    out[:, 0] *= math.cos(params.tilt_rad)  # Sec. 3.2: the forward coordinate shrinks by cos(theta_s)
    floor = np.zeros(p.shape[0], dtype=bool)
    if params.remove_floor and params.tilt_rad > 0.0:
        with np.errstate(invalid="ignore"):
            floor = out[:, 0] >= params.floor_distance_m - params.floor_margin_m
    return out, floor


def correct_scan(scan: Scan, params: TiltParams) -> Scan:
    """The scan as a level scanner at the same place would see it; floor hits flagged and NaN."""
    r = scan.ranges_m
    a = scan.angles_rad
    pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
    hp, floor = correct_points_xy(pts, params)
    finite = np.isfinite(r)
    floor &= finite
    ranges = np.where(finite, np.hypot(hp[:, 0], hp[:, 1]), r)
    angles = np.where(finite & (ranges > 0), np.arctan2(hp[:, 1], hp[:, 0]), a)
    ranges = np.where(floor, np.nan, ranges)
    flags = np.full(r.shape[0], FLAG_OK, dtype=np.uint8) if scan.flags is None else np.array(scan.flags, dtype=np.uint8)
    flags[floor & (flags == FLAG_OK)] = FLAG_FLOOR
    meta = {**scan.meta, "tilt_rad": params.tilt_rad, "floor_hits": int(floor.sum())}
    return dataclasses.replace(scan, angles_rad=angles, ranges_m=ranges, flags=flags, meta=meta)


class TiltCorrection:
    """The correction as a pipeline stage: ``stage(scan) -> scan``."""

    def __init__(self, params: TiltParams | None = None) -> None:
        self.params = params or TiltParams()

    def __call__(self, scan: Scan) -> Scan:
        return correct_scan(scan, self.params)
