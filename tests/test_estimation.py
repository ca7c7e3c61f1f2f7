import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares

from vecloc.errors import EstimationError
from vecloc.estimation import estimate_pose, pose_cost
from vecloc.params import EstimationParams


def _pairs(rng, n, true, p0, noise, parallel=False):
    """Map segments, and scan end points placed by a predicted pose that is off by ``true``."""
    ms = rng.uniform(-6, 6, (n, 2))
    if parallel:
        d = np.tile([[1.0, 0.2]], (n, 1)) * rng.choice([-1.0, 1.0], (n, 1)) * rng.uniform(1, 4, (n, 1))
    else:
        d = rng.uniform(-3, 3, (n, 2))
    me = ms + d
    lam = np.sort(rng.uniform(0, 1, (n, 2)), axis=1)
    q = ms[:, None, :] + lam[..., None] * d[:, None, :]
    c, s = math.cos(true[2]), math.sin(true[2])
    rot = np.array([[c, -s], [s, c]])
    # the correction moves r' to R r' + T: so the scan points sit at R^T (q - p0 - T) + p0
    rel = (q - p0 - true[:2]) @ rot + rng.normal(0, noise, q.shape)
    scan = rel + p0
    cov = np.tile(np.eye(2) * max(noise, 1e-4) ** 2, (n, 1, 1))
    w = rng.uniform(1, 10, n)
    return scan, cov, w, ms, me, rel


def _brute(rel, ms, me, w, p0, starts, singular=False):
    """Numerical minimum of eq. 9 by least squares on sqrt(w) v_kj (parameters: tx, ty, phi; or,
    when all vectors are parallel, the offset t along their common normal and phi)."""
    d = me - ms
    ln = np.hypot(d[:, 0], d[:, 1])
    nrm = np.stack([-d[:, 1] / ln, d[:, 0] / ln], axis=1)
    rho = np.einsum("ij,ij->i", ms - p0, nrm)
    n0 = nrm[0]

    def full(x):
        return np.array([x[0] * n0[0], x[0] * n0[1], x[1]]) if singular else x

    def resid(x):
        tx, ty, phi = full(x)
        c, s = math.cos(phi), math.sin(phi)
        qx = c * rel[..., 0] - s * rel[..., 1] + tx
        qy = s * rel[..., 0] + c * rel[..., 1] + ty
        v = nrm[:, None, 0] * qx + nrm[:, None, 1] * qy - rho[:, None]
        return (np.sqrt(w)[:, None] * v).ravel()

    best = None
    for x0 in starts:
        x0 = np.array([x0[:2] @ n0, x0[2]]) if singular else np.asarray(x0, float)
        r = least_squares(resid, x0, method="trf", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        if best is None or r.cost < best.cost:
            best = r
    return full(best.x), 2 * best.cost, (nrm, rho)


def _starts(true):
    # independent starts: the true correction, and a grid over the rotation (eq. 9 is not convex in phi)
    return [np.zeros(3), true, *(np.array([0.0, 0.0, phi]) for phi in np.linspace(-0.6, 0.6, 13))]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 100_000), n=st.integers(2, 12))
def test_closed_form_equals_brute_force(seed, n):
    rng = np.random.default_rng(seed)
    true = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)])
    p0 = rng.uniform(-50, 50, 2)
    scan, cov, w, ms, me, rel = _pairs(rng, n, true, p0, noise=0.01)
    est = estimate_pose((*p0, 0.4), scan[:, 0], scan[:, 1], cov, cov, w, ms, me)
    # nonsingular for random directions (guard the rare nearly parallel draw)
    d = me - ms
    ang = np.arctan2(d[:, 1], d[:, 0])
    if np.ptp(np.mod(ang, np.pi)) < 0.05:
        return
    assert est.ok and not est.singular
    x, fun, (nrm, rho) = _brute(rel, ms, me, w, p0, _starts(true))
    assert pose_cost(est.correction, rel, nrm, rho, w) <= fun * (1 + 1e-9) + 1e-15
    if n >= 3:  # with two pairs (4 residuals, 3 unknowns) the minimum can be too flat to pin to 1e-6
        np.testing.assert_allclose(est.correction, x, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 100_000), n=st.integers(1, 8))
@example(seed=59319, n=4)  # the root's polish once took whole turns: the correction read 829 rad
@example(seed=1319, n=1)  # one pair: a flat minimum (the rotation is not pinned)
def test_singular_case_equals_brute_force_across_the_vectors(seed, n):
    rng = np.random.default_rng(seed)
    true = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2)])
    p0 = rng.uniform(-20, 20, 2)
    scan, cov, w, ms, me, rel = _pairs(rng, n, true, p0, noise=0.005, parallel=True)
    est = estimate_pose((*p0, 0.0), scan[:, 0], scan[:, 1], cov, cov, w, ms, me)
    assert est.ok and est.singular
    x, fun, (nrm, rho) = _brute(rel, ms, me, w, p0, _starts(true), singular=True)
    # same minimum cost, same rotation, same offset across the vectors
    assert pose_cost(est.correction, rel, nrm, rho, w) <= fun * (1 + 1e-6) + 1e-15
    n_dir = est.observable[0, :2]
    assert abs(n_dir @ nrm[0]) == pytest.approx(1.0, abs=1e-9)
    if n >= 2:  # one pair (2 residuals): the minimum can be too flat to pin to 1e-6 (seed 1319 lands
        # the brute force 0.07 rad away at the same cost, on the code before and after the wrap)
        assert est.correction[2] == pytest.approx(x[2], abs=1e-6)
        assert n_dir @ est.correction[:2] == pytest.approx(n_dir @ x[:2], abs=1e-6)
    # eq. 28: T is the perpendicular foot, nothing along the vectors
    along = np.array([-n_dir[1], n_dir[0]])
    assert abs(along @ est.correction[:2]) < 1e-9


def test_known_pose_in_same_pose_out():
    rng = np.random.default_rng(7)
    true = np.array([0.12, -0.08, 0.05])
    p0 = np.array([105.0, -40.0])
    scan, cov, w, ms, me, _ = _pairs(rng, 8, true, p0, noise=0.0)
    est = estimate_pose((*p0, 1.0), scan[:, 0], scan[:, 1], cov, cov, w, ms, me)
    np.testing.assert_allclose(est.correction, true, atol=1e-9)
    np.testing.assert_allclose(est.pose, [p0[0] + true[0], p0[1] + true[1], 1.0 + true[2]], atol=1e-9)
    assert est.residual_rms_m.max() < 1e-9


def test_more_noise_more_error_and_covariance_tracks_it():
    true = np.array([0.1, 0.05, -0.03])
    p0 = np.array([3.0, 4.0])
    errs = {}
    sig = {}
    exact_map = EstimationParams(map_sigma_m=0.0)
    for noise in (0.001, 0.01, 0.05):
        e, s = [], []
        for seed in range(60):
            rng = np.random.default_rng(seed)
            scan, cov, w, ms, me, _ = _pairs(rng, 6, true, p0, noise=noise)
            est = estimate_pose((*p0, 0.0), scan[:, 0], scan[:, 1], cov, cov, w, ms, me, exact_map)
            e.append(est.correction - true)
            s.append(np.sqrt(np.diag(est.cov)))
        errs[noise] = np.sqrt(np.mean(np.square(e), axis=0))
        sig[noise] = np.median(s, axis=0)
    assert (errs[0.001] < errs[0.01]).all() and (errs[0.01] < errs[0.05]).all()
    # the reported sigma scales with the noise and is of the size of the actual error
    for noise in errs:
        ratio = errs[noise] / sig[noise]
        assert (ratio > 0.2).all() and (ratio < 3.0).all(), (noise, ratio)


def test_rotation_is_never_flipped_by_pi():
    # one long vector and a short one: a spurious root with cos(phi) < 0 must not be taken
    rng = np.random.default_rng(3)
    for seed in range(50):
        rng = np.random.default_rng(seed)
        true = np.array([0.05, 0.02, rng.uniform(-0.3, 0.3)])
        scan, cov, w, ms, me, _ = _pairs(rng, 2, true, np.zeros(2), noise=0.02)
        est = estimate_pose((0.0, 0.0, 0.0), scan[:, 0], scan[:, 1], cov, cov, w, ms, me)
        assert abs(est.correction[2]) < math.pi / 2


def test_bad_shapes_raise():
    with pytest.raises(EstimationError, match="shapes"):
        estimate_pose(
            (0, 0, 0),
            np.zeros((2, 2)),
            np.zeros((3, 2)),
            np.zeros((2, 2, 2)),
            np.zeros((2, 2, 2)),
            np.ones(2),
            np.zeros((2, 2)),
            np.ones((2, 2)),
        )
    with pytest.raises(EstimationError, match="zero-length"):
        z = np.zeros((1, 2))
        estimate_pose((0, 0, 0), z, z + 1, np.zeros((1, 2, 2)), np.zeros((1, 2, 2)), np.ones(1), z, z)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(-1.5, 1.5), min_size=4, max_size=4),
    st.booleans(),
)
@example([0.3, 0.3, -0.7, 1.2], True)  # a double root inside
@example([0.999999, -0.5, 0.2, 1.4], False)  # a root at the edge of the interval
def test_the_quartic_real_roots_are_all_found(roots, double):
    """The quartic's real roots in [-1, 1] (sin phi), found in real arithmetic, are those of the
    polynomial: every root of a monic quartic with well separated real roots, and a double root."""
    from vecloc.estimation import _quartic_roots_in

    r = np.array(roots, float)
    if double:
        r[1] = r[0]
    distinct = np.sort(r[1:] if double else r)
    if np.min(np.diff(distinct)) < 1e-3:  # nearly repeated roots (a triple one): ill-conditioned
        return
    c = np.poly(r)
    out = np.empty(8)
    n = _quartic_roots_in(c[1], c[2], c[3], c[4], -1.0 - 1e-9, 1.0 + 1e-9, out)  # as the estimate asks
    found = np.sort(out[:n])
    want = np.unique(np.round(r[(r >= -1.0) & (r <= 1.0)], 12))
    # every true root in the interval is found (a double root to the square root of rounding) ...
    for x in want:
        assert np.min(np.abs(found - x)) < (1e-6 if double else 1e-9), (x, found)
    # ... and nothing else: each reported root is a root
    for x in found:
        assert np.min(np.abs(r - x)) < (1e-6 if double else 1e-9), (x, r)


def test_the_quartic_without_real_roots_in_the_interval_has_none():
    from vecloc.estimation import _quartic_roots_in

    out = np.empty(8)
    # (x^2 + 1)(x^2 + 4): no real roots; (x - 2)(x + 3)(x^2 + 1): real roots outside [-1, 1]
    for r in ([1j, -1j, 2j, -2j], [2.0, -3.0, 1j, -1j]):
        c = np.real(np.poly(r))
        assert _quartic_roots_in(c[1], c[2], c[3], c[4], -1.0, 1.0, out) == 0


def test_a_reference_vectors_end_point_errors_are_in_the_covariance():
    """Scan-to-scan matching pairs scan vectors with another scan's vectors, whose end points are as
    noisy as the sensor. In a corridor (two long walls along x) with one short vector at 12 deg,
    only that vector fixes x, and its direction is poorly known: the covariance reported with the
    reference's end-point variances matches the (robust) spread of the estimate over noisy references;
    without them (the map's model: only the line's offset) it is several times too small."""
    from vecloc.estimation import NO_END_VAR, _prepare, _solve

    rng = np.random.default_rng(3)
    ang = math.radians(12.0)
    short_a = np.array([2.0, 0.5])
    short_b = short_a + 0.25 * np.array([math.cos(ang), math.sin(ang)])
    # the reference: the walls y = -1 (free side up) and y = +1 (free side down), and the short vector
    m_start = np.array([[-4.0, -1.0], [4.0, 1.0], short_a])
    m_end = np.array([[4.0, -1.0], [-4.0, 1.0], short_b])
    s_start, s_end = m_start.copy(), m_end.copy()  # the scan: the same, from the same pose
    sig = 0.01
    tiny = np.tile(np.eye(2) * 1e-10, (3, 1, 1))
    w = np.array([1.0, 1.0, 1.0])
    idx = np.arange(3)
    nvar = np.full((3, 2), sig**2)
    pose = np.zeros(3)

    def solve(m_s, m_e, end_var):
        rel, nrm, rho, ww, pcov, tt, ev = _prepare(pose, s_start, s_end, tiny, tiny, w, idx, m_s, m_e, idx, end_var)
        out = _solve(rel, nrm, rho, ww, pcov, 1e-6, 0.0, tt, ev)
        return np.array(out[:3]), out[3]

    est = []
    for _ in range(400):
        m_s, m_e = m_start.copy(), m_end.copy()
        for arr in (m_s, m_e):
            d = m_end - m_start
            n = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.hypot(d[:, 0], d[:, 1])[:, None]
            arr += n * rng.normal(0.0, sig, (3, 1))
        est.append(solve(m_s, m_e, nvar)[0])
    x = np.array(est)[:, 0]
    spread = (1.4826 * np.median(np.abs(x - np.median(x)))) ** 2  # robust: a few solves are far off
    _, cov_with = solve(m_start, m_end, nvar)
    _, cov_without = solve(m_start, m_end, NO_END_VAR)
    assert 0.6 < cov_with[0, 0] / spread < 1.6
    assert cov_without[0, 0] < 0.2 * spread
    assert np.all(np.linalg.eigvalsh(cov_with - cov_without) > -1e-12)
