"""Ray casting of a 2-D laser scan against line segments (compiled, brute force over segments).

A beam from the sensor at ``(x, y)`` with world direction ``theta + angle`` hits segment
``p -> q`` where ``o + t d = p + u (q - p)`` with ``t > 0`` and ``0 <= u <= 1``:
``t = ((p - o) x e) / (d x e)``, ``u = ((p - o) x d) / (d x e)``, ``e = q - p`` (2-D cross products).
The nearest hit within ``max_range_m`` wins; beams without one get ``inf`` and hit id -1.
"""

from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ["raycast"]

_EPS = 1e-12


@nb.njit(cache=True, fastmath=False)
def _cast(ox: float, oy: float, world_angles: np.ndarray, seg: np.ndarray, max_range: float):
    n = world_angles.shape[0]
    m = seg.shape[0]
    ranges = np.full(n, np.inf)
    ids = np.full(n, -1, np.int64)
    # segments wholly out of reach are skipped once, not once per beam
    near = np.empty(m, np.int64)
    k = 0
    for j in range(m):
        x1, y1, x2, y2 = seg[j, 0], seg[j, 1], seg[j, 2], seg[j, 3]
        ex, ey = x2 - x1, y2 - y1
        ll = ex * ex + ey * ey
        u = 0.0
        if ll > 0.0:
            u = ((ox - x1) * ex + (oy - y1) * ey) / ll
            u = min(1.0, max(0.0, u))
        dx, dy = x1 + u * ex - ox, y1 + u * ey - oy
        if dx * dx + dy * dy <= max_range * max_range:
            near[k] = j
            k += 1
    for i in range(n):
        dxr = np.cos(world_angles[i])
        dyr = np.sin(world_angles[i])
        best = max_range
        best_id = -1
        for kk in range(k):
            j = near[kk]
            x1, y1 = seg[j, 0], seg[j, 1]
            ex, ey = seg[j, 2] - x1, seg[j, 3] - y1
            den = dxr * ey - dyr * ex
            if abs(den) < _EPS:
                continue  # beam parallel to the segment
            px, py = x1 - ox, y1 - oy
            t = (px * ey - py * ex) / den
            if t <= 1e-9 or t > best:
                continue
            u = (px * dyr - py * dxr) / den
            if u < 0.0 or u > 1.0:
                continue
            best = t
            best_id = j
        if best_id >= 0:
            ranges[i] = best
            ids[i] = best_id
    return ranges, ids


def raycast(
    pose_xyt, angles_rad: np.ndarray, segments: np.ndarray, max_range_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact ranges [m] and hit segment ids of beams cast from a sensor pose.

    ``pose_xyt`` = (x [m], y [m], theta [rad]) of the sensor in the segments' frame; ``angles_rad``
    (N,) beam angles in the sensor frame; ``segments`` (M, 4) ``x1, y1, x2, y2``. Returns
    ``ranges_m`` (N,) with ``inf`` where nothing is hit within ``max_range_m``, and ``hit_ids`` (N,)
    int64, the row of the segment hit or -1.
    """
    x, y, th = (float(v) for v in pose_xyt)
    a = np.ascontiguousarray(np.asarray(angles_rad, np.float64).reshape(-1) + th)
    seg = np.ascontiguousarray(np.asarray(segments, np.float64).reshape(-1, 4))
    if seg.shape[0] == 0:
        return np.full(a.shape[0], np.inf), np.full(a.shape[0], -1, np.int64)
    return _cast(x, y, a, seg, float(max_range_m))
