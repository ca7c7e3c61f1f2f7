"""Step 1: vector extraction from a scan (paper Sec. 2.2 and Appendix A1).

:func:`extract_vectors` is the paper's sequential least-squares segmentation: a seed of three
consecutive points is grown one point at a time, the line (theta, rho) and point variance sigma^2
being updated in O(1) from running sums (eq. 31-34), so a whole scan costs O(N).
:func:`split_and_merge` is the comparison method (Nguyen et al. 2005), with the same output.

Vectors run in scan order (counter-clockwise), so free space is on their left. Each carries its
end points (perpendicular feet of its first and last points), length, sigma, point count, the
line covariance P_Theta of (theta, rho) (Haralick) and the end-point covariances (Pfister).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from vecloc.params import SegmentationParams

__all__ = ["ScanVectors", "extract_vectors", "fit_line", "split_and_merge"]

# columns of the per-vector result table the kernels fill
_FIRST, _LAST, _THETA, _RHO, _VAR, _N, _SX, _SY, _SXX, _SYY, _SXY = range(11)
_NCOL = 11


@dataclass(frozen=True, eq=False)
class ScanVectors:
    """Directed segments extracted from one scan; all arrays have K rows. Frame: the robot's.

    ``theta_rad``/``rho_m``: the line ``x cos(theta) + y sin(theta) = rho`` of each vector;
    ``line_cov``: (K, 2, 2) covariance of (theta [rad], rho [m]); ``start_cov``/``end_cov``:
    (K, 2, 2) covariance of the end points [m^2]; ``first_index``/``last_index``: rows of the
    points array the vector was fitted to.
    """

    start_xy: np.ndarray
    end_xy: np.ndarray
    length_m: np.ndarray
    sigma_m: np.ndarray
    n_points: np.ndarray
    theta_rad: np.ndarray
    rho_m: np.ndarray
    line_cov: np.ndarray
    start_cov: np.ndarray
    end_cov: np.ndarray
    first_index: np.ndarray
    last_index: np.ndarray

    def __len__(self) -> int:
        return int(self.length_m.shape[0])

    @property
    def directions_rad(self) -> np.ndarray:
        d = self.end_xy - self.start_xy
        return np.arctan2(d[:, 1], d[:, 0])

    def transformed(self, pose_xyt) -> ScanVectors:
        """The same vectors in another frame: ``pose_xyt`` is this frame's pose in the target frame."""
        x, y, th = (float(v) for v in pose_xyt)
        c, s = np.cos(th), np.sin(th)
        rot = np.array([[c, -s], [s, c]])
        t = np.array([x, y])
        theta = self.theta_rad + th
        rho = self.rho_m + x * np.cos(theta) + y * np.sin(theta)
        return ScanVectors(
            self.start_xy @ rot.T + t,
            self.end_xy @ rot.T + t,
            self.length_m,
            self.sigma_m,
            self.n_points,
            theta,
            rho,
            self.line_cov,
            rot @ self.start_cov @ rot.T,
            rot @ self.end_cov @ rot.T,
            self.first_index,
            self.last_index,
        )

    @staticmethod
    def empty() -> ScanVectors:
        z2 = np.zeros((0, 2))
        z1 = np.zeros(0)
        z22 = np.zeros((0, 2, 2))
        zi = np.zeros(0, np.int64)
        return ScanVectors(z2, z2, z1, z1, zi, z1, z1, z22, z22, z22, zi, zi)


# -- the sequential least-squares fit (Appendix A1) -----------------------------------------------
@nb.njit(cache=True, inline="always")
def _line_from_sums(n, sx, sy, sxx, syy, sxy):
    """theta, rho (eq. 31) and the point variance sigma^2 (eq. 34) from the running sums."""
    mx = sx / n
    my = sy / n
    cxy = sxy - n * mx * my  # S^xy - n x_bar y_bar
    dyx = (syy - sxx) - n * (my * my - mx * mx)  # (S^yy - S^xx) - n (y_bar^2 - x_bar^2)
    theta = 0.5 * np.arctan2(-2.0 * cxy, dyx)
    rho = mx * np.cos(theta) + my * np.sin(theta)  # eq. 33 with theta_{n+1} (NOTES.md)
    var = (sxx + syy - n * (mx * mx + my * my) - np.sqrt(4.0 * cxy * cxy + dyx * dyx)) / (2.0 * n)
    return theta, rho, max(var, 0.0)


@nb.njit(cache=True, inline="always")
def _store(out, k, first, last, theta, rho, var, n, sx, sy, sxx, syy, sxy):
    out[k, _FIRST] = first
    out[k, _LAST] = last
    out[k, _THETA] = theta
    out[k, _RHO] = rho
    out[k, _VAR] = var
    out[k, _N] = n
    out[k, _SX] = sx
    out[k, _SY] = sy
    out[k, _SXX] = sxx
    out[k, _SYY] = syy
    out[k, _SXY] = sxy


@nb.njit(cache=True, inline="always")
def _normal_from_sums(n, sx, sy, sxx, syy, sxy):
    """Unit normal (nx, ny) and offset rho of the line of eq. 31, without trigonometry.

    The normal of the least-squares line is the eigenvector of the smallest eigenvalue of the
    points' scatter matrix; theta = atan2(ny, nx) is eq. 31's angle (up to the sign of the normal).
    Used inside the growth loop, where eq. 33's atan2, cos and sin per point would dominate.
    """
    mx = sx / n
    my = sy / n
    a = sxx - n * mx * mx
    c = syy - n * my * my
    b = sxy - n * mx * my
    half = 0.5 * (a - c)
    lam = 0.5 * (a + c) - np.sqrt(half * half + b * b)
    # (b, lam - a) and (lam - c, b) are both eigenvectors; take the better-conditioned one
    if abs(lam - a) > abs(lam - c):
        nx = b
        ny = lam - a
    else:
        nx = lam - c
        ny = b
    norm = np.sqrt(nx * nx + ny * ny)
    if norm == 0.0:
        # isotropic scatter (coincident points): any direction; keep the x axis
        return 1.0, 0.0, mx
    nx /= norm
    ny /= norm
    return nx, ny, mx * nx + my * ny


@nb.njit(cache=True, inline="always")
def _gap2(px, py, j, gap2, ratio2):
    """The squared gap threshold at point j: delta_d, or a share of the point's range (beams fan out)."""
    return max(gap2, ratio2 * (px[j] * px[j] + py[j] * py[j]))


@nb.njit(cache=True)
def _sequential(px, py, max_gap, max_seed_var, max_pl, min_points, min_len, out, gap_ratio=0.0):
    """Fill ``out`` (rows of _NCOL) with the vectors found; return how many."""
    n_pts = px.shape[0]
    gap2 = max_gap * max_gap
    ratio2 = gap_ratio * gap_ratio
    k = 0
    i = 0
    while i + 2 < n_pts:
        # seed: three consecutive points within the gap threshold ...
        ok = True
        for j in range(i, i + 2):
            dx = px[j + 1] - px[j]
            dy = py[j + 1] - py[j]
            if dx * dx + dy * dy > _gap2(px, py, j + 1, gap2, ratio2):
                ok = False
                break
        if not ok:
            i += 1
            continue
        n = 3.0
        sx = px[i] + px[i + 1] + px[i + 2]
        sy = py[i] + py[i + 1] + py[i + 2]
        sxx = px[i] * px[i] + px[i + 1] * px[i + 1] + px[i + 2] * px[i + 2]
        syy = py[i] * py[i] + py[i + 1] * py[i + 1] + py[i + 2] * py[i + 2]
        sxy = px[i] * py[i] + px[i + 1] * py[i + 1] + px[i + 2] * py[i + 2]
        theta, rho, var = _line_from_sums(n, sx, sy, sxx, syy, sxy)
        # ... and under the point-variance threshold
        if var > max_seed_var:
            i += 1
            continue
        nx, ny, rho = _normal_from_sums(n, sx, sy, sxx, syy, sxy)
        last = i + 2
        # grow while the next point is close to the previous one and to the line
        while last + 1 < n_pts:
            j = last + 1
            dx = px[j] - px[last]
            dy = py[j] - py[last]
            if dx * dx + dy * dy > _gap2(px, py, j, gap2, ratio2):
                break
            if abs(px[j] * nx + py[j] * ny - rho) > max_pl:
                break
            # sequential update (eq. 32-34): O(1) per point
            n += 1.0
            sx += px[j]
            sy += py[j]
            sxx += px[j] * px[j]
            syy += py[j] * py[j]
            sxy += px[j] * py[j]
            nx, ny, rho = _normal_from_sums(n, sx, sy, sxx, syy, sxy)
            last = j
        # theta, rho and sigma^2 of the final line (eq. 31, 34)
        theta, rho, var = _line_from_sums(n, sx, sy, sxx, syy, sxy)
        c = np.cos(theta)
        s = np.sin(theta)
        # end points: perpendicular feet of the first and last points
        t1 = -px[i] * s + py[i] * c
        t2 = -px[last] * s + py[last] * c
        if n >= min_points and abs(t2 - t1) >= min_len:
            _store(out, k, i, last, theta, rho, var, n, sx, sy, sxx, syy, sxy)
            k += 1
        # the next vector starts at the point that ended this one
        i = last + 1
    return k


# -- split and merge (the comparison method) -------------------------------------------------------
@nb.njit(cache=True, inline="always")
def _run_sums(px, py, a, b):
    """n, sum x, sum y, sum x^2, sum y^2, sum xy of points a..b (batch, for split and merge)."""
    sx = 0.0
    sy = 0.0
    sxx = 0.0
    syy = 0.0
    sxy = 0.0
    for j in range(a, b + 1):
        sx += px[j]
        sy += py[j]
        sxx += px[j] * px[j]
        syy += py[j] * py[j]
        sxy += px[j] * py[j]
    return float(b - a + 1), sx, sy, sxx, syy, sxy


@nb.njit(cache=True)
def _fit_run(px, py, a, b, out, k):
    n, sx, sy, sxx, syy, sxy = _run_sums(px, py, a, b)
    theta, rho, var = _line_from_sums(n, sx, sy, sxx, syy, sxy)
    _store(out, k, a, b, theta, rho, var, n, sx, sy, sxx, syy, sxy)


@nb.njit(cache=True)
def _max_residual(px, py, a, b):
    n, sx, sy, sxx, syy, sxy = _run_sums(px, py, a, b)
    theta, rho, _ = _line_from_sums(n, sx, sy, sxx, syy, sxy)
    c = np.cos(theta)
    s = np.sin(theta)
    worst = 0.0
    for j in range(a, b + 1):
        worst = max(worst, abs(px[j] * c + py[j] * s - rho))
    return worst


@nb.njit(cache=True)
def _split_merge(px, py, max_gap, split_tol, merge_rad, min_points, min_len, out, gap_ratio=0.0):
    n_pts = px.shape[0]
    gap2 = max_gap * max_gap
    ratio2 = gap_ratio * gap_ratio
    runs = np.empty((n_pts + 1, 2), np.int64)
    n_runs = 0
    stack = np.empty((n_pts + 1, 2), np.int64)
    # 1. break the scan at gaps
    a = 0
    for j in range(1, n_pts + 1):
        brk = j == n_pts
        if not brk:
            dx = px[j] - px[j - 1]
            dy = py[j] - py[j - 1]
            brk = dx * dx + dy * dy > _gap2(px, py, j, gap2, ratio2)
        if brk:
            # 2. split each piece recursively at the point farthest from its chord
            top = 0
            stack[0, 0] = a
            stack[0, 1] = j - 1
            top = 1
            while top > 0:
                top -= 1
                lo = stack[top, 0]
                hi = stack[top, 1]
                if hi - lo + 1 < 3:
                    continue
                ex = px[hi] - px[lo]
                ey = py[hi] - py[lo]
                norm = np.sqrt(ex * ex + ey * ey)
                best = -1.0
                arg = lo
                for q in range(lo + 1, hi):
                    d = abs((px[q] - px[lo]) * ey - (py[q] - py[lo]) * ex) / max(norm, 1e-12)
                    if d > best:
                        best = d
                        arg = q
                if best > split_tol:
                    # push the right half first so that runs come out in scan order
                    stack[top, 0] = arg
                    stack[top, 1] = hi
                    top += 1
                    stack[top, 0] = lo
                    stack[top, 1] = arg
                    top += 1
                else:
                    runs[n_runs, 0] = lo
                    runs[n_runs, 1] = hi
                    n_runs += 1
            a = j
    # 3. fit each run, then merge neighbours that share a point and a direction
    k = 0
    for r in range(n_runs):
        lo = runs[r, 0]
        hi = runs[r, 1]
        if hi - lo + 1 < 4:
            continue  # a split artefact: too short to carry a direction
        if k > 0 and out[k - 1, _LAST] >= lo - 3:
            _fit_run(px, py, lo, hi, out, k)
            d = np.arctan2(np.sin(out[k, _THETA] - out[k - 1, _THETA]), np.cos(out[k, _THETA] - out[k - 1, _THETA]))
            # theta is defined modulo pi
            if d > np.pi / 2:
                d -= np.pi
            elif d < -np.pi / 2:
                d += np.pi
            a0 = int(out[k - 1, _FIRST])
            if abs(d) < merge_rad or _max_residual(px, py, a0, hi) <= split_tol:
                _fit_run(px, py, a0, hi, out, k - 1)
                continue
            k += 1
        else:
            _fit_run(px, py, lo, hi, out, k)
            k += 1
    # 4. drop the short ones; split points are shared by both neighbours, so drop the overlap
    m = 0
    for r in range(k):
        a0 = int(out[r, _FIRST])
        b0 = int(out[r, _LAST])
        if m > 0 and a0 <= int(out[m - 1, _LAST]):
            a0 = int(out[m - 1, _LAST]) + 1
            if b0 - a0 + 1 < 2:
                continue
            _fit_run(px, py, a0, b0, out, r)
        c = np.cos(out[r, _THETA])
        s = np.sin(out[r, _THETA])
        t1 = -px[a0] * s + py[a0] * c
        t2 = -px[b0] * s + py[b0] * c
        if out[r, _N] >= min_points and abs(t2 - t1) >= min_len:
            for col in range(_NCOL):
                out[m, col] = out[r, col]
            m += 1
    return m


# -- covariances and the vector table --------------------------------------------------------------
@nb.njit(cache=True)
def _finish(px, py, tab, k, range_var, start_xy, end_xy, length, sigma, line_cov, start_cov, end_cov):
    for v in range(k):
        a = int(tab[v, _FIRST])
        b = int(tab[v, _LAST])
        theta = tab[v, _THETA]
        rho = tab[v, _RHO]
        n = tab[v, _N]
        c = np.cos(theta)
        s = np.sin(theta)
        t1 = -px[a] * s + py[a] * c
        t2 = -px[b] * s + py[b] * c
        start_xy[v, 0] = rho * c - t1 * s
        start_xy[v, 1] = rho * s + t1 * c
        end_xy[v, 0] = rho * c - t2 * s
        end_xy[v, 1] = rho * s + t2 * c
        length[v] = abs(t2 - t1)
        sigma[v] = np.sqrt(tab[v, _VAR])
        # Haralick: isotropic point noise sigma_p^2 (the fit's unbiased variance, floored by the
        # sensor's), along-line coordinates t with mean t_bar and scatter S_tt
        var_p = max(tab[v, _VAR] * n / max(n - 2.0, 1.0), range_var)
        t_bar = (-tab[v, _SX] * s + tab[v, _SY] * c) / n
        stt = s * s * tab[v, _SXX] - 2.0 * s * c * tab[v, _SXY] + c * c * tab[v, _SYY] - n * t_bar * t_bar
        stt = max(stt, 1e-12)
        var_th = var_p / stt
        cov_thr = var_p * t_bar / stt
        var_rho = var_p * (1.0 / n + t_bar * t_bar / stt)
        line_cov[v, 0, 0] = var_th
        line_cov[v, 0, 1] = cov_thr
        line_cov[v, 1, 0] = cov_thr
        line_cov[v, 1, 1] = var_rho
        # Pfister: end point r = rho n + t n_perp; across the line d = d_rho - t d_theta, along it
        # d = rho d_theta + d_t with d_t the uncertainty of where the vector really ends (half
        # the spacing to the neighbouring point, plus the point noise)
        for e in range(2):
            t = t1 if e == 0 else t2
            j = a if e == 0 else b
            jn = a + 1 if e == 0 else b - 1
            dx = px[j] - px[jn]
            dy = py[j] - py[jn]
            var_t = 0.25 * (dx * dx + dy * dy) + var_p
            v_perp = var_p * (1.0 / n + (t - t_bar) * (t - t_bar) / stt)
            v_along = rho * rho * var_th + var_t
            c_pa = rho * cov_thr - t * rho * var_th
            # rotate from (n, n_perp) to (x, y): columns n = (c, s), n_perp = (-s, c)
            p00 = c * c * v_perp - 2.0 * c * s * c_pa + s * s * v_along
            p11 = s * s * v_perp + 2.0 * c * s * c_pa + c * c * v_along
            p01 = c * s * v_perp + (c * c - s * s) * c_pa - c * s * v_along
            if e == 0:
                start_cov[v, 0, 0] = p00
                start_cov[v, 0, 1] = p01
                start_cov[v, 1, 0] = p01
                start_cov[v, 1, 1] = p11
            else:
                end_cov[v, 0, 0] = p00
                end_cov[v, 0, 1] = p01
                end_cov[v, 1, 0] = p01
                end_cov[v, 1, 1] = p11


def _checked(points_xy: np.ndarray) -> np.ndarray:
    pts = np.asarray(points_xy, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        from vecloc.errors import ScanError

        raise ScanError(f"points_xy must have shape (N, 2), got {pts.shape}")
    return pts


@nb.njit(cache=True)
def _finite_xy(pts):
    """The x and y of the finite points (N, 2): non-finite points are no-returns, dropped (the gap
    test then sees the real spacing)."""
    keep = 0
    for i in range(pts.shape[0]):
        if math.isfinite(pts[i, 0]) and math.isfinite(pts[i, 1]):
            keep += 1
    px = np.empty(keep)
    py = np.empty(keep)
    m = 0
    for i in range(pts.shape[0]):
        if math.isfinite(pts[i, 0]) and math.isfinite(pts[i, 1]):
            px[m] = pts[i, 0]
            py[m] = pts[i, 1]
            m += 1
    return px, py


@nb.njit(cache=True)
def _vectors(px, py, tab, k, range_var):
    """The fields of :class:`ScanVectors`, in order, from the first ``k`` rows of the table."""
    start_xy = np.empty((k, 2))
    end_xy = np.empty((k, 2))
    length = np.empty(k)
    sigma = np.empty(k)
    line_cov = np.empty((k, 2, 2))
    start_cov = np.empty((k, 2, 2))
    end_cov = np.empty((k, 2, 2))
    _finish(px, py, tab, k, range_var, start_xy, end_xy, length, sigma, line_cov, start_cov, end_cov)
    n_points = np.empty(k, np.int64)
    theta = np.empty(k)
    rho = np.empty(k)
    first = np.empty(k, np.int64)
    last = np.empty(k, np.int64)
    for v in range(k):
        n_points[v] = np.int64(tab[v, _N])
        theta[v] = tab[v, _THETA]
        rho[v] = tab[v, _RHO]
        first[v] = np.int64(tab[v, _FIRST])
        last[v] = np.int64(tab[v, _LAST])
    return start_xy, end_xy, length, sigma, n_points, theta, rho, line_cov, start_cov, end_cov, first, last


def _to_scan_vectors(fields) -> ScanVectors:
    return ScanVectors.empty() if fields[0].shape[0] == 0 else ScanVectors(*fields)


@nb.njit(cache=True)
def _extract(pts, max_gap, max_seed_var, max_pl, min_points, min_len, gap_ratio, range_var):
    """:func:`extract_vectors` in one compiled call: the per-call overhead of its steps was half the time."""
    px, py = _finite_xy(pts)
    tab = np.empty((max(px.shape[0] // 3, 1), _NCOL))
    k = _sequential(px, py, max_gap, max_seed_var, max_pl, min_points, min_len, tab, gap_ratio)
    return _vectors(px, py, tab, k, range_var)


def extract_vectors(points_xy: np.ndarray, params: SegmentationParams | None = None) -> ScanVectors:
    """Sequential least-squares segmentation of scan points (N, 2) [m], in scan order."""
    p = params or SegmentationParams()
    fields = _extract(
        _checked(points_xy),
        p.max_gap_m,
        p.max_seed_sigma_m**2,
        p.max_point_line_m,
        p.min_points,
        p.min_length_m,
        p.max_gap_ratio,
        p.range_sigma_m**2,
    )
    return _to_scan_vectors(fields)


def split_and_merge(points_xy: np.ndarray, params: SegmentationParams | None = None) -> ScanVectors:
    """Split-and-merge segmentation (the paper's comparison method), same output as :func:`extract_vectors`."""
    p = params or SegmentationParams()
    px, py = _finite_xy(_checked(points_xy))
    tab = np.empty((max(px.shape[0], 1), _NCOL))
    k = _split_merge(
        px,
        py,
        p.max_gap_m,
        p.split_merge_split_m,
        p.split_merge_merge_rad,
        p.min_points,
        p.min_length_m,
        tab,
        p.max_gap_ratio,
    )
    return _to_scan_vectors(_vectors(px, py, tab, k, p.range_sigma_m**2))


def fit_line(points_xy: np.ndarray) -> tuple[float, float, float]:
    """Batch total-least-squares line of points (N, 2): (theta [rad], rho [m], point variance [m^2])."""
    pts = np.asarray(points_xy, np.float64)
    mean = pts.mean(axis=0)
    _, sv, vt = np.linalg.svd(pts - mean, full_matrices=False)
    normal = vt[-1]
    theta = float(np.arctan2(normal[1], normal[0]))
    rho = float(mean @ normal)
    return theta, rho, float(sv[-1] ** 2 / pts.shape[0])
