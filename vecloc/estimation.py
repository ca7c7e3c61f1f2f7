"""Step 3: pose estimation from matched vector pairs (paper Sec. 2.4, eq. 9-29).

Everything is expressed about the odometry-predicted robot position p0, with axes parallel to
the map (NOTES.md): a scan end point r' (map frame, relative to p0) is moved to R(phi) r' + T,
and the corrected pose is (p0 + T, theta0 + phi). The cost (eq. 9, 12)

    E(Phi, T) = sum_k N_k l_k / sigma_k sum_j (Theta_k^T (Delta_kj Phi + T) - rho'_k)^2

is minimised in closed form: T = C^-1 (V - B Phi) (eq. 18) turns it into a quadratic in
Phi = (cos phi, sin phi) on the unit circle (eq. 19), whose stationary points are the roots of a
quartic in sin phi (eq. 22-23). When all matched vectors are parallel C is singular (eq. 24-28):
the same construction with the pseudo-inverse of C keeps the odometry prediction along the
vectors (the minimum-norm T, eq. 28) and corrects only across them and in heading.
The covariance follows eq. 29 (implicit function theorem on h = dE/d(x, y, phi)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from vecloc.errors import EstimationError
from vecloc.params import EstimationParams

__all__ = ["PoseEstimate", "estimate_pairs", "estimate_pose", "pose_cost"]


@dataclass(frozen=True, eq=False)
class PoseEstimate:
    """The correction found by :func:`estimate_pose`.

    ``pose``: corrected (x [m], y [m], theta [rad]) in the map frame. ``correction``: (dx, dy, dphi)
    from the predicted pose. ``cov``: (3, 3) covariance of the pose (eq. 29); in the singular case
    it is zero along the unobserved direction, which ``observable`` (k, 3) excludes: the rows span
    the directions the scan constrains (3 rows, or 2 when singular). ``residual_rms_m``: per pair,
    RMS of the two end-point residuals v_kj. ``cost``: E at the optimum (eq. 9, eta = 1).
    """

    pose: np.ndarray
    correction: np.ndarray
    cov: np.ndarray
    observable: np.ndarray
    singular: bool
    ok: bool
    residual_rms_m: np.ndarray
    cost: float
    n_roots: int


@nb.njit(cache=True)
def _horner(c, n, x):
    """The polynomial c[0] x^(n-1) + ... + c[n-1] at x."""
    y = c[0]
    for i in range(1, n):
        y = y * x + c[i]
    return y


@nb.njit(cache=True)
def _root_in(c, dc, n, a, b, fa):
    """The root of a polynomial ``c`` (``n`` coefficients; ``dc``: its derivative's) monotone on
    [a, b], whose values at a and b differ in sign (safeguarded Newton: a step that leaves the
    bracket is a bisection)."""
    x = 0.5 * (a + b)
    for _ in range(100):
        f = _horner(c, n, x)
        if f == 0.0:
            return x
        if (f < 0.0) == (fa < 0.0):
            a, fa = x, f
        else:
            b = x
        df = _horner(dc, n - 1, x)
        nx = x - f / df if df != 0.0 else 0.5 * (a + b)
        if not (a < nx < b):
            nx = 0.5 * (a + b)
        if abs(nx - x) <= 4e-16 * max(1.0, abs(x)):
            return nx
        x = nx
    return x


@nb.njit(cache=True)
def _quartic_roots_in(c3, c2, c1, c0, lo, hi, out):
    """The real roots in [lo, hi] of x^4 + c3 x^3 + c2 x^2 + c1 x + c0, into ``out`` (at least 8
    long); returns their count. Real arithmetic only: each derivative's roots split [lo, hi] into
    stretches where the next polynomial up is monotone, and a stretch whose ends differ in sign
    holds one root, found by safeguarded Newton. A double root (the polynomial touches zero at a root of its
    derivative) is kept when the value there is within rounding of zero. Replaces the companion
    matrix's eigenvalues (LAPACK on a 4 x 4 complex matrix), which cost about ten times more."""
    polys = np.zeros((4, 5))  # row d: the d-th derivative, highest power first
    polys[0, 0], polys[0, 1], polys[0, 2], polys[0, 3], polys[0, 4] = 1.0, c3, c2, c1, c0
    for d in range(1, 4):
        deg = 4 - d + 1
        for i in range(deg):
            polys[d, i] = polys[d - 1, i] * (deg - i)
    scale = 1.0 + abs(c3) + abs(c2) + abs(c1) + abs(c0)
    pts = np.empty(6)
    roots = np.empty(8)  # a root in each of 4 stretches and a touching one at each of 3 ends
    # the third derivative (24 x + 6 c3) has one root
    n_r = 0
    r = -polys[3, 1] / polys[3, 0]
    if lo < r < hi:
        roots[0] = r
        n_r = 1
    for d in range(2, -1, -1):
        n = 4 - d + 1  # coefficients of this derivative
        pts[0] = lo
        for i in range(n_r):
            pts[i + 1] = roots[i]
        pts[n_r + 1] = hi
        n_p = n_r + 2
        n_new = 0
        tol = 1e-12 * scale if d == 0 else 0.0
        f_prev = _horner(polys[d], n, pts[0])
        if f_prev == 0.0:
            roots[n_new] = pts[0]
            n_new += 1
        for k in range(1, n_p):
            f = _horner(polys[d], n, pts[k])
            if f == 0.0 or (k < n_p - 1 and d == 0 and abs(f) <= tol):
                if n_new == 0 or roots[n_new - 1] < pts[k]:
                    roots[n_new] = pts[k]
                    n_new += 1
            elif f_prev != 0.0 and (f < 0.0) != (f_prev < 0.0):
                roots[n_new] = _root_in(polys[d], polys[d + 1], n, pts[k - 1], pts[k], f_prev)
                n_new += 1
            f_prev = f
        n_r = n_new
    for i in range(n_r):
        out[i] = roots[i]
    return n_r


@nb.njit(cache=True)
def _solve(rel, nrm, rho, w, pcov, singular_ratio, map_var, tt, end_var):
    """rel: (N, 2, 2) end points relative to p0; nrm: (N, 2) map unit normals; rho: (N,) map
    offsets relative to p0; w: (N,) weights; pcov: (N, 2, 2, 2) end-point covariances.

    ``map_var`` [m^2]: the variance of every map line's offset (the whole line moved). ``end_var``
    (N, 2) [m^2], or (0, 2) for none: the variances across the map vector of its own two end points,
    independent (a reference that is itself a scan vector, its direction as uncertain as its
    points); ``tt`` (N, 2): where along the map vector (0 at its start, 1 at its end) each scan end
    point lies, which weighs the two."""
    n_pairs = rel.shape[0]
    a = np.zeros((2, 2))
    b = np.zeros((2, 2))
    cm = np.zeros((2, 2))
    u = np.zeros(2)
    v = np.zeros(2)
    tau = 0.0
    # eq. 13 (the factor 2 of C, V and tau is the sum over the two end points j)
    for k in range(n_pairs):
        nx = nrm[k, 0]
        ny = nrm[k, 1]
        for j in range(2):
            x = rel[k, j, 0]
            y = rel[k, j, 1]
            # Theta_k^T Delta_kj = (nx x + ny y, -nx y + ny x)
            g0 = nx * x + ny * y
            g1 = -nx * y + ny * x
            a[0, 0] += w[k] * g0 * g0
            a[0, 1] += w[k] * g0 * g1
            a[1, 1] += w[k] * g1 * g1
            b[0, 0] += w[k] * nx * g0
            b[0, 1] += w[k] * nx * g1
            b[1, 0] += w[k] * ny * g0
            b[1, 1] += w[k] * ny * g1
            cm[0, 0] += w[k] * nx * nx
            cm[0, 1] += w[k] * nx * ny
            cm[1, 1] += w[k] * ny * ny
            u[0] += w[k] * rho[k] * g0
            u[1] += w[k] * rho[k] * g1
            v[0] += w[k] * rho[k] * nx
            v[1] += w[k] * rho[k] * ny
            tau += w[k] * rho[k] * rho[k]
    a[1, 0] = a[0, 1]
    cm[1, 0] = cm[0, 1]
    # eigen-decomposition of the symmetric 2x2 C
    tr = cm[0, 0] + cm[1, 1]
    det = cm[0, 0] * cm[1, 1] - cm[0, 1] * cm[0, 1]
    disc = math.sqrt(max(tr * tr / 4.0 - det, 0.0))
    lmax = tr / 2.0 + disc
    lmin = tr / 2.0 - disc
    cinv = np.zeros((2, 2))
    singular = lmin <= singular_ratio * lmax
    # unit eigenvector of lmax: the common normal of the vectors when singular
    if abs(cm[0, 1]) > 1e-300 * max(lmax, 1e-300):
        ex = lmax - cm[1, 1]
        ey = cm[0, 1]
    elif cm[0, 0] >= cm[1, 1]:
        ex = 1.0
        ey = 0.0
    else:
        ex = 0.0
        ey = 1.0
    en = math.hypot(ex, ey)
    ex /= en
    ey /= en
    if singular:
        # pseudo-inverse: T only across the vectors (eq. 27-28, minimum-norm T)
        cinv[0, 0] = ex * ex / lmax
        cinv[0, 1] = ex * ey / lmax
        cinv[1, 1] = ey * ey / lmax
        cinv[1, 0] = cinv[0, 1]
    else:
        cinv[0, 0] = cm[1, 1] / det
        cinv[1, 1] = cm[0, 0] / det
        cinv[0, 1] = -cm[0, 1] / det
        cinv[1, 0] = -cm[0, 1] / det
    # eq. 19: P = A - B^T C^-1 B, W = B^T C^-1 V - U
    btc = b.T @ cinv
    p = a - btc @ b
    wv = btc @ v - u
    p1 = p[0, 0]
    p2 = p[1, 1]
    p3 = 0.5 * (p[0, 1] + p[1, 0])
    w1 = wv[0]
    w2 = wv[1]
    # eq. 23: the quartic in sin(phi)
    k4 = (p1 - p2) ** 2 + 4.0 * p3 * p3
    k3 = -2.0 * (p1 - p2) * w2 + 4.0 * p3 * w1
    k2 = w1 * w1 + w2 * w2 - k4
    k1 = 2.0 * (p1 - p2) * w2 - 2.0 * p3 * w1
    k0 = p3 * p3 - w2 * w2
    scale = max(abs(k4), abs(k3), abs(k2), abs(k1), abs(k0), 1e-300)
    cands = np.empty(9)
    n_c = 0
    if abs(k4) > 1e-12 * scale:
        n_c = _quartic_roots_in(k3 / k4, k2 / k4, k1 / k4, k0 / k4, -1.0 - 1e-9, 1.0 + 1e-9, cands)
        for ci in range(n_c):
            cands[ci] = math.asin(min(1.0, max(-1.0, cands[ci])))
    # P isotropic (k4 = 0): the cost on the circle is 2 W^T Phi, minimised by Phi = -W / |W|
    if math.hypot(w1, w2) > 0.0:
        cands[n_c] = math.atan2(-w2, -w1)
        n_c += 1
    best_phi = 0.0
    best_cost = np.inf
    n_valid = 0
    for ci in range(n_c):
        phi = cands[ci]
        # only |phi| < pi/2 (cos phi > 0): the squared quartic's other roots flip the pose by pi
        if math.cos(phi) <= 0.0:
            continue
        # polish on eq. 22 with Newton steps (the quartic's roots lose digits when squared)
        for _ in range(3):
            c = math.cos(phi)
            s = math.sin(phi)
            f = p3 * (c * c - s * s) + (p2 - p1) * c * s + w2 * c - w1 * s
            df = -4.0 * p3 * c * s + (p2 - p1) * (c * c - s * s) - w2 * s - w1 * c
            if df == 0.0:
                break
            phi -= f / df
        # a flat stretch (df near 0) can throw a step by whole turns: the angle, not the count
        phi = math.atan2(math.sin(phi), math.cos(phi))
        c = math.cos(phi)
        s = math.sin(phi)
        f = p3 * (c * c - s * s) + (p2 - p1) * c * s + w2 * c - w1 * s
        if c <= 0.0 or abs(f) > 1e-6 * (abs(p1) + abs(p2) + abs(p3) + abs(w1) + abs(w2) + 1e-300):
            continue
        n_valid += 1
        cost = p1 * c * c + 2.0 * p3 * c * s + p2 * s * s + 2.0 * (w1 * c + w2 * s)
        if cost < best_cost:
            best_cost = cost
            best_phi = phi
    c = math.cos(best_phi)
    s = math.sin(best_phi)
    # eq. 18: T = C^-1 (V - B Phi)
    r0 = v[0] - (b[0, 0] * c + b[0, 1] * s)
    r1 = v[1] - (b[1, 0] * c + b[1, 1] * s)
    tx = cinv[0, 0] * r0 + cinv[0, 1] * r1
    ty = cinv[1, 0] * r0 + cinv[1, 1] * r1

    # -- residuals and eq. 29 ------------------------------------------------------------------
    res_rms = np.empty(n_pairs)
    h = np.zeros((3, 3))
    sig_r = np.zeros((3, 3))
    sig_m = np.zeros((3, 3))
    jj_w2 = np.zeros((3, 3))
    e_tot = 0.0
    w_tot = 0.0
    for k in range(n_pairs):
        nx = nrm[k, 0]
        ny = nrm[k, 1]
        wk = w[k]
        ss = 0.0
        g2 = 0.0  # the third component of the sum of the two end points' Jacobians
        j2_0 = 0.0  # each end point's alone (for end_var)
        j2_1 = 0.0
        for j in range(2):
            x = rel[k, j, 0]
            y = rel[k, j, 1]
            rx = c * x - s * y
            ry = s * x + c * y
            vk = nx * (rx + tx) + ny * (ry + ty) - rho[k]
            ss += vk * vk
            # the Jacobian of v_kj in (x, y, phi)
            j0 = nx
            j1 = ny
            j2 = -nx * ry + ny * rx
            g2 += j2
            if j == 0:
                j2_0 = j2
            else:
                j2_1 = j2
            jv = (j0, j1, j2)
            for i1 in range(3):
                for i2 in range(3):
                    jj = jv[i1] * jv[i2]
                    h[i1, i2] += 2.0 * wk * jj
                    jj_w2[i1, i2] += 4.0 * wk * wk * jj
            h[2, 2] += 2.0 * wk * vk * (-(nx * rx + ny * ry))
            # dh/dr (3 x 2): 2 w (J dv/dr + e3 v dJ3/dr), dv/dr = n^T R, dJ3/dr = n^T R'
            dvx = nx * c + ny * s
            dvy = -nx * s + ny * c
            d3x = -nx * s + ny * c
            d3y = -nx * c - ny * s
            gr00 = 2.0 * wk * j0 * dvx
            gr01 = 2.0 * wk * j0 * dvy
            gr10 = 2.0 * wk * j1 * dvx
            gr11 = 2.0 * wk * j1 * dvy
            gr20 = 2.0 * wk * j2 * dvx + 2.0 * wk * vk * d3x
            gr21 = 2.0 * wk * j2 * dvy + 2.0 * wk * vk * d3y
            # sig_r += gr P gr^T
            p00 = pcov[k, j, 0, 0]
            p01 = pcov[k, j, 0, 1]
            p10 = pcov[k, j, 1, 0]
            p11 = pcov[k, j, 1, 1]
            g0 = (gr00, gr10, gr20)
            g1 = (gr01, gr11, gr21)
            for i1 in range(3):
                a0 = g0[i1] * p00 + g1[i1] * p10
                a1 = g0[i1] * p01 + g1[i1] * p11
                for i2 in range(3):
                    sig_r[i1, i2] += a0 * g0[i2] + a1 * g1[i2]
        # the map vector's offset rho_k moves both end points' residuals: d h / d rho = -2 w sum_j J_j
        gv = (-4.0 * wk * nx, -4.0 * wk * ny, -2.0 * wk * g2)
        for i1 in range(3):
            for i2 in range(3):
                sig_m[i1, i2] += map_var * gv[i1] * gv[i2]
        if end_var.shape[0] > 0:
            # the map vector's end points a and b, each off across it: the line at a scan end point
            # a fraction t along moves by (1 - t) of a's error and t of b's
            for e in range(2):
                ve = end_var[k, e]
                if not ve > 0.0:
                    continue
                f0 = (1.0 - tt[k, 0]) if e == 0 else tt[k, 0]
                f1 = (1.0 - tt[k, 1]) if e == 0 else tt[k, 1]
                ge = (
                    -2.0 * wk * (f0 + f1) * nx,
                    -2.0 * wk * (f0 + f1) * ny,
                    -2.0 * wk * (f0 * j2_0 + f1 * j2_1),
                )
                for i1 in range(3):
                    for i2 in range(3):
                        sig_m[i1, i2] += ve * ge[i1] * ge[i2]
        res_rms[k] = math.sqrt(ss / 2.0)
        e_tot += w[k] * ss
        w_tot += 2.0 * w[k]
    # P_v: the sample variance of the residuals (weighted, with the 3 fitted parameters removed)
    dof = 2.0 * n_pairs - 3.0
    s2 = e_tot / w_tot * (2.0 * n_pairs) / dof if dof > 0.0 and w_tot > 0.0 else 0.0
    sig = sig_r + sig_m + s2 * jj_w2
    # (dh/dx)^-1 restricted to the observed directions
    evals, evecs = np.linalg.eigh(h)
    hinv = np.zeros((3, 3))
    top = max(evals[2], 1e-300)
    for i in range(3):
        if evals[i] > 1e-9 * top:
            hinv += np.outer(evecs[:, i], evecs[:, i]) / evals[i]
    cov = hinv @ sig @ hinv.T
    cov = 0.5 * (cov + cov.T)
    return tx, ty, best_phi, cov, singular, ex, ey, res_rms, tau + best_cost, n_valid, best_cost


@nb.njit(cache=True)
def _prepare(pose, s_start, s_end, s_scov, s_ecov, w_all, scan_idx, m_start, m_end, map_idx, m_end_var):
    """Pairs from robot-frame scan vectors placed at ``pose``: rel (N,2,2) about the pose's
    position, map normals (N,2), offsets rho (N,), covariances (N,2,2,2) in the map frame, and for
    :func:`_solve`'s ``end_var`` the map vectors' end-point variances ``m_end_var`` (M, 2) of the
    pairs with the scan end points' places along them (both (0, 2) when ``m_end_var`` is)."""
    n = scan_idx.shape[0]
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    rel = np.empty((n, 2, 2))
    nrm = np.empty((n, 2))
    rho = np.empty(n)
    w = np.empty(n)
    pcov = np.empty((n, 2, 2, 2))
    for k in range(n):
        i = scan_idx[k]
        m = map_idx[k]
        rel[k, 0, 0] = c * s_start[i, 0] - s * s_start[i, 1]
        rel[k, 0, 1] = s * s_start[i, 0] + c * s_start[i, 1]
        rel[k, 1, 0] = c * s_end[i, 0] - s * s_end[i, 1]
        rel[k, 1, 1] = s * s_end[i, 0] + c * s_end[i, 1]
        dx = m_end[m, 0] - m_start[m, 0]
        dy = m_end[m, 1] - m_start[m, 1]
        ln = math.hypot(dx, dy)
        nrm[k, 0] = -dy / ln
        nrm[k, 1] = dx / ln
        rho[k] = (m_start[m, 0] - pose[0]) * nrm[k, 0] + (m_start[m, 1] - pose[1]) * nrm[k, 1]
        w[k] = w_all[i]
        for j in range(2):
            src = s_scov[i] if j == 0 else s_ecov[i]
            # R P R^T
            a00 = c * src[0, 0] - s * src[1, 0]
            a01 = c * src[0, 1] - s * src[1, 1]
            a10 = s * src[0, 0] + c * src[1, 0]
            a11 = s * src[0, 1] + c * src[1, 1]
            pcov[k, j, 0, 0] = a00 * c - a01 * s
            pcov[k, j, 0, 1] = a00 * s + a01 * c
            pcov[k, j, 1, 0] = a10 * c - a11 * s
            pcov[k, j, 1, 1] = a10 * s + a11 * c
    n_e = n if m_end_var.shape[0] > 0 else 0
    tt = np.zeros((n_e, 2))
    end_var = np.zeros((n_e, 2))
    for k in range(n_e):
        m = map_idx[k]
        dx = m_end[m, 0] - m_start[m, 0]
        dy = m_end[m, 1] - m_start[m, 1]
        l2 = dx * dx + dy * dy
        end_var[k, 0] = m_end_var[m, 0]
        end_var[k, 1] = m_end_var[m, 1]
        for j in range(2):
            px = pose[0] + rel[k, j, 0] - m_start[m, 0]
            py = pose[1] + rel[k, j, 1] - m_start[m, 1]
            tt[k, j] = (px * dx + py * dy) / l2
    return rel, nrm, rho, w, pcov, tt, end_var


#: no per-end-point map variances (a map: its error is the line's offset, ``map_sigma_m``)
NO_END_VAR = np.zeros((0, 2))
NO_END_VAR.flags.writeable = False


_OBS_FULL = np.eye(3)
_OBS_FULL.flags.writeable = False


def _result(pose_pred, out) -> PoseEstimate:
    tx, ty, phi, cov, singular, ex, ey, res, cost, n_roots, _ = out
    x0, y0, th0 = float(pose_pred[0]), float(pose_pred[1]), float(pose_pred[2])
    observable = np.array([[ex, ey, 0.0], [0.0, 0.0, 1.0]]) if singular else _OBS_FULL
    corr = np.array([tx, ty, phi])
    pose = np.array([x0 + tx, y0 + ty, math.atan2(math.sin(th0 + phi), math.cos(th0 + phi))])
    finite = math.isfinite(tx) and math.isfinite(ty) and math.isfinite(phi) and math.isfinite(float(cov.sum()))
    ok = bool(n_roots > 0 and finite)
    return PoseEstimate(pose, corr, cov, observable, bool(singular), ok, res, float(cost), int(n_roots))


def estimate_pairs(
    pose_pred: np.ndarray,
    vectors,
    weights: np.ndarray,
    scan_index: np.ndarray,
    vm,
    map_index: np.ndarray,
    params: EstimationParams,
) -> PoseEstimate:
    """:func:`estimate_pose` for robot-frame scan vectors placed at ``pose_pred`` (the localizer's path)."""
    rel, nrm, rho, w, pcov, tt, end_var = _prepare(
        pose_pred,
        vectors.start_xy,
        vectors.end_xy,
        vectors.start_cov,
        vectors.end_cov,
        weights,
        scan_index,
        vm.start_xy,
        vm.end_xy,
        map_index,
        NO_END_VAR,
    )
    sol = _solve(rel, nrm, rho, w, pcov, params.singular_ratio, params.map_sigma_m**2, tt, end_var)
    return _result(pose_pred, sol)


def estimate_pose(
    pose_pred,
    scan_start_xy: np.ndarray,
    scan_end_xy: np.ndarray,
    start_cov: np.ndarray,
    end_cov: np.ndarray,
    weights: np.ndarray,
    map_start_xy: np.ndarray,
    map_end_xy: np.ndarray,
    params: EstimationParams | None = None,
) -> PoseEstimate:
    """Closed-form pose from N matched pairs.

    ``scan_start_xy``/``scan_end_xy`` (N, 2): end points of the matched scan vectors in the map
    frame, placed by the predicted pose ``pose_pred`` = (x, y, theta); ``start_cov``/``end_cov``
    (N, 2, 2) their covariances (map frame); ``weights`` (N,) = N_k l_k / sigma_k;
    ``map_start_xy``/``map_end_xy`` (N, 2): the matched map vectors.
    """
    p = params or EstimationParams()
    rs = np.asarray(scan_start_xy, np.float64)
    n = rs.shape[0] if rs.ndim == 2 else -1
    shapes = (
        (scan_end_xy, (n, 2)),
        (map_start_xy, (n, 2)),
        (map_end_xy, (n, 2)),
        (weights, (n,)),
        (start_cov, (n, 2, 2)),
        (end_cov, (n, 2, 2)),
    )
    if n < 1 or rs.shape != (n, 2) or any(np.shape(x) != s for x, s in shapes):
        raise EstimationError("estimate_pose needs N >= 1 pairs with arrays of shapes (N,2), (N,2,2) and (N,)")
    x0, y0, th0 = (float(v) for v in pose_pred)
    p0 = np.array([x0, y0])
    rel = np.empty((n, 2, 2))
    rel[:, 0] = rs - p0
    rel[:, 1] = np.asarray(scan_end_xy, np.float64) - p0
    d = np.asarray(map_end_xy, np.float64) - np.asarray(map_start_xy, np.float64)
    length = np.hypot(d[:, 0], d[:, 1])
    if not (np.isfinite(rel).all() and np.isfinite(d).all() and (length > 0).all()):
        raise EstimationError("estimate_pose got non-finite points or a zero-length map vector")
    # the map line's normal (to the vector's left) and its offset from p0 (eq. 10)
    nrm = np.empty((n, 2))
    nrm[:, 0] = -d[:, 1] / length
    nrm[:, 1] = d[:, 0] / length
    rho = np.einsum("ij,ij->i", np.asarray(map_start_xy, np.float64) - p0, nrm)
    pcov = np.empty((n, 2, 2, 2))
    pcov[:, 0] = start_cov
    pcov[:, 1] = end_cov
    w = np.ascontiguousarray(weights, np.float64)
    out = _solve(rel, nrm, rho, w, pcov, p.singular_ratio, p.map_sigma_m**2, NO_END_VAR, NO_END_VAR)
    return _result(np.array([x0, y0, th0]), out)


def pose_cost(correction, rel_xy: np.ndarray, nrm: np.ndarray, rho: np.ndarray, w: np.ndarray) -> float:
    """eq. 9 (eta = 1) for a correction (tx, ty, phi): for tests and tools.

    ``rel_xy`` (N, 2, 2) end points relative to p0, ``nrm`` (N, 2) map normals, ``rho`` (N,) map
    offsets relative to p0, ``w`` (N,) weights.
    """
    tx, ty, phi = correction
    c, s = math.cos(phi), math.sin(phi)
    x = rel_xy[..., 0]
    y = rel_xy[..., 1]
    qx = c * x - s * y + tx
    qy = s * x + c * y + ty
    v = nrm[:, None, 0] * qx + nrm[:, None, 1] * qy - rho[:, None]
    return float((w[:, None] * v * v).sum())
