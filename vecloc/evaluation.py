"""Trajectory metrics: pure functions over arrays (poses in, numbers out), like evo's ``core``.

- :func:`relation_errors`: the relation metric of Kuemmerle et al. 2009, "On measuring the
  accuracy of SLAM algorithms" (Autonomous Robots 27(4)): for each relation (t1, t2, delta*) the
  estimated relative pose delta = x(t1)^-1 (+) x(t2) is compared with the true one, e = delta^-1
  (+) delta*, and the absolute translational |e_xy| [m] and rotational |e_theta| [deg] errors are
  averaged (mean and std of the errors and of their squares, the paper's Tables). It needs no
  alignment: the estimate's frame cancels in delta.
- :func:`absolute_errors`: the error of a map-frame estimate against a map-frame truth sampled
  at (some of) the same times: mean, median, p95, max of the position error, heading error, lost
  count and the share of samples inside the estimate's reported 3 sigma.
- :func:`align_first_pose`, :func:`align_se2`, :func:`transform_poses`: put a trajectory in another
  frame (raw odometry against a map-frame truth) by its first pose or by the SE(2) least-squares
  fit (Umeyama 1991 without scale, evo's ``--align``).
- :func:`associate`, :func:`bad_windows`, :func:`merge_windows`: timestamp association and the
  time windows where a run does badly.

Poses are (N, 3) arrays ``x [m], y [m], theta [rad]``; times are seconds. Nothing here reads a
file or draws (``vecloc.io.trajectory`` reads, ``vecloc.evaluation_plot`` draws).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from vecloc.errors import VeclocError

__all__ = [
    "ALIGNMENTS",
    "AbsoluteErrors",
    "Evaluation",
    "EvaluationError",
    "RelationErrors",
    "absolute_errors",
    "align_first_pose",
    "align_se2",
    "associate",
    "bad_windows",
    "evaluate",
    "json_clean",
    "merge_windows",
    "relation_errors",
    "relative_poses",
    "transform_covariances",
    "transform_poses",
]

#: default tolerance when pairing a time with the nearest pose [s] (evo's --t_max_diff)
DEFAULT_MAX_DT_S = 0.01
#: a sample farther than this from the truth counts as lost [m]
DEFAULT_LOST_M = 0.5


class EvaluationError(VeclocError, ValueError):
    """Arrays of the wrong shape, or too little data to compute a metric or an alignment."""


# -- helpers ----------------------------------------------------------------------------------------------
def _wrap(a):
    return (np.asarray(a, np.float64) + np.pi) % (2 * np.pi) - np.pi


def _times(name: str, t) -> np.ndarray:
    a = np.asarray(t, np.float64)
    if a.ndim != 1:
        raise EvaluationError(f"{name} must be 1-D (N,), got shape {a.shape}")
    if not np.isfinite(a).all():
        raise EvaluationError(f"{name} holds non-finite times")
    return a


def _poses(name: str, p, n: int) -> np.ndarray:
    a = np.asarray(p, np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] != n:
        raise EvaluationError(f"{name} must be ({n}, 3) [x, y, theta], got shape {a.shape}")
    if not np.isfinite(a).all():
        raise EvaluationError(f"{name} holds non-finite values")
    return a


def _stats(v: np.ndarray) -> dict[str, float]:
    """mean, std, median, p95, max of a 1-D array (NaN when empty)."""
    if v.size == 0:
        nan = float("nan")
        return {"mean": nan, "std": nan, "median": nan, "p95": nan, "max": nan}
    return {
        "mean": float(v.mean()),
        "std": float(v.std()),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
    }


def relative_poses(a, b) -> np.ndarray:
    """Poses b expressed in the frames of poses a, row by row: a^-1 (+) b, (K, 3)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, _wrap(b[:, 2] - a[:, 2])])


def associate(est_t_s, ref_t_s, *, max_dt_s: float = DEFAULT_MAX_DT_S) -> np.ndarray:
    """For each reference time, the index of the nearest estimate time, or -1 if none is within ``max_dt_s``.

    ``est_t_s`` need not be sorted (a log whose clock runs backwards keeps its order); ties go to
    the earlier estimate.
    """
    est = _times("est_t_s", est_t_s)
    ref = _times("ref_t_s", ref_t_s)
    if not max_dt_s >= 0:
        raise EvaluationError(f"max_dt_s must be >= 0, got {max_dt_s}")
    out = np.full(ref.shape[0], -1, np.int64)
    if est.size == 0 or ref.size == 0:
        return out
    order = np.argsort(est, kind="stable")
    s = est[order]
    hi = np.clip(np.searchsorted(s, ref, side="left"), 0, s.size - 1)
    lo = np.clip(hi - 1, 0, s.size - 1)
    take_lo = np.abs(s[lo] - ref) <= np.abs(s[hi] - ref)
    k = np.where(take_lo, lo, hi)
    ok = np.abs(s[k] - ref) <= max_dt_s
    out[ok] = order[k[ok]]
    return out


# -- relation metric (Kuemmerle et al. 2009) ------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class RelationErrors:
    """Per-relation errors of one trajectory and their statistics.

    ``index`` are the rows of the relation arrays that were used (both times found within
    ``max_dt_s``); ``errors`` (K, 3) is e = delta_est^-1 (+) delta_true per used relation, so
    ``trans_error_m`` = |e_xy| = |t_true - t_est| and ``rot_error_deg`` = |wrap(theta_true - theta_est)|.
    """

    t1_s: np.ndarray  # (K,)
    t2_s: np.ndarray  # (K,)
    index: np.ndarray  # (K,) rows of the input relations
    est_index1: np.ndarray  # (K,) estimate paired with t1
    est_index2: np.ndarray  # (K,) estimate paired with t2
    errors: np.ndarray  # (K, 3) [m, m, rad]
    trans_error_m: np.ndarray  # (K,)
    rot_error_deg: np.ndarray  # (K,)
    n_relations: int
    n_skipped: int
    max_dt_s: float

    @property
    def n_used(self) -> int:
        return int(self.index.shape[0])

    def summary(self) -> dict:
        """The paper's figures: mean and std of |trans| [m], |rot| [deg] and of their squares [m^2, deg^2]."""
        t, r = self.trans_error_m, self.rot_error_deg
        nan = float("nan")

        def ms(v):
            return (float(v.mean()), float(v.std())) if v.size else (nan, nan)

        (tm, ts), (t2m, t2s), (rm, rs), (r2m, r2s) = ms(t), ms(t * t), ms(r), ms(r * r)
        return {
            "relations": self.n_relations,
            "used": self.n_used,
            "skipped": self.n_skipped,
            "max_dt_s": self.max_dt_s,
            "trans_error_m": {"mean": tm, "std": ts, "median": float(np.median(t)) if t.size else nan},
            "trans_error_sq_m2": {"mean": t2m, "std": t2s},
            "rot_error_deg": {"mean": rm, "std": rs, "median": float(np.median(r)) if r.size else nan},
            "rot_error_sq_deg2": {"mean": r2m, "std": r2s},
        }

    def by_duration(self, split_s: float) -> dict:
        """Mean errors of the relations shorter than ``split_s`` and of the others (a long relation,
        a loop closure, weighs as much as a short one in the plain mean and usually dominates it)."""
        d = self.t2_s - self.t1_s
        out = {}
        for key, m in ((f"shorter_than_{split_s:g}s", d < split_s), (f"{split_s:g}s_or_longer", d >= split_s)):
            n = int(m.sum())
            out[key] = {
                "relations": n,
                "trans_error_m_mean": float(self.trans_error_m[m].mean()) if n else float("nan"),
                "rot_error_deg_mean": float(self.rot_error_deg[m].mean()) if n else float("nan"),
            }
        return out


def relation_errors(
    est_t_s,
    est_poses,
    rel_t1_s,
    rel_t2_s,
    rel_delta,
    *,
    max_dt_s: float = DEFAULT_MAX_DT_S,
) -> RelationErrors:
    """Relation errors of a trajectory (Kuemmerle et al. 2009, eq. 1-2 in SE(2)).

    ``rel_delta`` (M, 3) [dx m, dy m, dtheta rad] is the true pose at ``rel_t2_s`` expressed in the
    frame of the pose at ``rel_t1_s`` (the convention of the Freiburg ``.relations`` files, checked
    against the raw odometry of aces and mit-csail, see docs/evaluation.md). Each time is paired
    with the nearest estimate within ``max_dt_s``; relations with a time left unpaired are skipped
    and counted. Needs no alignment: any rigid change of the estimate's frame cancels.
    """
    t = _times("est_t_s", est_t_s)
    p = _poses("est_poses", est_poses, t.shape[0])
    t1 = _times("rel_t1_s", rel_t1_s)
    t2 = _times("rel_t2_s", rel_t2_s)
    if t2.shape != t1.shape:
        raise EvaluationError(f"rel_t1_s {t1.shape} and rel_t2_s {t2.shape} differ in length")
    d_true = _poses("rel_delta", rel_delta, t1.shape[0])
    i1 = associate(t, t1, max_dt_s=max_dt_s)
    i2 = associate(t, t2, max_dt_s=max_dt_s)
    used = np.flatnonzero((i1 >= 0) & (i2 >= 0))
    # delta_ij = x_i^-1 (+) x_j (eq. 1), e = delta_ij^-1 (+) delta*_ij (the paper's delta (-) delta*)
    d_est = relative_poses(p[i1[used]], p[i2[used]])
    err = relative_poses(d_est, d_true[used])
    return RelationErrors(
        t1_s=t1[used],
        t2_s=t2[used],
        index=used,
        est_index1=i1[used],
        est_index2=i2[used],
        errors=err,
        trans_error_m=np.hypot(err[:, 0], err[:, 1]),
        rot_error_deg=np.degrees(np.abs(err[:, 2])),
        n_relations=int(t1.shape[0]),
        n_skipped=int(t1.shape[0] - used.shape[0]),
        max_dt_s=float(max_dt_s),
    )


# -- absolute error against a map-frame truth ----------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class AbsoluteErrors:
    """Errors ``est - truth`` at the truth's times that have an estimate within ``max_dt_s``.

    ``sigma`` (K, 3) is the estimate's reported standard deviation (x [m], y [m], theta [rad])
    when a covariance was given; ``inside_3sigma`` (K, 3) says per axis whether |error| <= 3 sigma.
    """

    t_s: np.ndarray  # (K,) truth times
    truth_index: np.ndarray  # (K,)
    est_index: np.ndarray  # (K,)
    errors: np.ndarray  # (K, 3) est - truth [m, m, rad], theta wrapped
    position_error_m: np.ndarray  # (K,)
    heading_error_deg: np.ndarray  # (K,) absolute
    sigma: np.ndarray | None  # (K, 3)
    inside_3sigma: np.ndarray | None  # (K, 3) bool
    status: np.ndarray | None  # (K,) str
    n_truth: int
    n_unmatched: int
    lost_m: float
    max_dt_s: float

    @property
    def n_matched(self) -> int:
        return int(self.t_s.shape[0])

    @property
    def lost(self) -> np.ndarray:
        """(K,) bool: position error above ``lost_m``."""
        return self.position_error_m > self.lost_m

    def summary(self) -> dict:
        pos = _stats(self.position_error_m)
        pos.pop("std")
        head = _stats(self.heading_error_deg)
        head.pop("std")
        out: dict = {
            "truth_samples": self.n_truth,
            "matched": self.n_matched,
            "unmatched": self.n_unmatched,
            "max_dt_s": self.max_dt_s,
            "position_error_m": pos,
            "heading_error_deg": head,
            "lost_m": self.lost_m,
            "lost": int(self.lost.sum()),
            "lost_share": float(self.lost.mean()) if self.n_matched else float("nan"),
            "first_lost_t_s": float(self.t_s[self.lost][0]) if self.lost.any() else None,
        }
        if self.inside_3sigma is not None:
            ins = self.inside_3sigma
            share = ins.mean(axis=0) if self.n_matched else np.full(3, np.nan)
            out["inside_3sigma"] = {
                "x": float(share[0]),
                "y": float(share[1]),
                "theta": float(share[2]),
                "all": float(ins.all(axis=1).mean()) if self.n_matched else float("nan"),
            }
        if self.status is not None:
            out["status"] = dict(sorted(Counter(self.status.tolist()).items()))
        return out


def absolute_errors(
    est_t_s,
    est_poses,
    truth_t_s,
    truth_poses,
    est_cov=None,
    status=None,
    *,
    lost_m: float = DEFAULT_LOST_M,
    max_dt_s: float = DEFAULT_MAX_DT_S,
) -> AbsoluteErrors:
    """Position and heading error of a map-frame estimate against a map-frame truth.

    Each truth time (e.g. a keyframe, taken at a scan's time) is paired with the nearest estimate
    within ``max_dt_s``; truth samples without one are counted in ``n_unmatched``. ``est_cov``
    (N, 3, 3) gives the share of samples inside 3 sigma per axis (|e_k| <= 3 sqrt(P_kk)) and on
    all three at once; ``status`` (N,) is carried to the matched samples.
    """
    t = _times("est_t_s", est_t_s)
    p = _poses("est_poses", est_poses, t.shape[0])
    tt = _times("truth_t_s", truth_t_s)
    pt = _poses("truth_poses", truth_poses, tt.shape[0])
    if not lost_m > 0:
        raise EvaluationError(f"lost_m must be > 0, got {lost_m}")
    idx = associate(t, tt, max_dt_s=max_dt_s)
    ti = np.flatnonzero(idx >= 0)
    ei = idx[ti]
    err = p[ei] - pt[ti]
    err[:, 2] = _wrap(err[:, 2])
    sigma = inside = None
    if est_cov is not None:
        cov = np.asarray(est_cov, np.float64)
        if cov.shape != (t.shape[0], 3, 3):
            raise EvaluationError(f"est_cov must be ({t.shape[0]}, 3, 3), got shape {cov.shape}")
        var = np.diagonal(cov[ei], axis1=1, axis2=2)
        sigma = np.sqrt(np.maximum(var, 0.0))
        # a NaN sigma (unknown covariance) is never "inside"
        inside = np.abs(err) <= 3.0 * np.where(np.isfinite(sigma), sigma, -np.inf)
    st = None
    if status is not None:
        s = np.asarray(status).astype(str)
        if s.shape != (t.shape[0],):
            raise EvaluationError(f"status must be ({t.shape[0]},), got shape {s.shape}")
        st = s[ei]
    return AbsoluteErrors(
        t_s=tt[ti],
        truth_index=ti,
        est_index=ei,
        errors=err,
        position_error_m=np.hypot(err[:, 0], err[:, 1]),
        heading_error_deg=np.degrees(np.abs(err[:, 2])),
        sigma=sigma,
        inside_3sigma=inside,
        status=st,
        n_truth=int(tt.shape[0]),
        n_unmatched=int(tt.shape[0] - ti.shape[0]),
        lost_m=float(lost_m),
        max_dt_s=float(max_dt_s),
    )


# -- alignment ---------------------------------------------------------------------------------------------
def transform_poses(transform, poses) -> np.ndarray:
    """T (+) p for every pose (N, 3): the poses moved into the frame in which T is given."""
    x, y, th = (float(v) for v in np.asarray(transform, np.float64).reshape(3))
    p = np.asarray(poses, np.float64).reshape(-1, 3)
    c, s = math.cos(th), math.sin(th)
    return np.column_stack([x + c * p[:, 0] - s * p[:, 1], y + s * p[:, 0] + c * p[:, 1], _wrap(p[:, 2] + th)])


def transform_covariances(transform, cov) -> np.ndarray:
    """Covariances (N, 3, 3) of poses moved by :func:`transform_poses` (rotated by T's heading)."""
    th = float(np.asarray(transform, np.float64).reshape(3)[2])
    c, s = math.cos(th), math.sin(th)
    r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return r @ np.asarray(cov, np.float64) @ r.T


def align_first_pose(est_t_s, est_poses, truth_t_s, truth_poses, *, max_dt_s: float = DEFAULT_MAX_DT_S) -> np.ndarray:
    """T (3,) such that T (+) est = truth at the first truth time that has an estimate.

    This is dead reckoning from a known start: what raw odometry would give a localizer that
    never corrects it. Raises :class:`EvaluationError` if no time pairs up.
    """
    t = _times("est_t_s", est_t_s)
    p = _poses("est_poses", est_poses, t.shape[0])
    tt = _times("truth_t_s", truth_t_s)
    pt = _poses("truth_poses", truth_poses, tt.shape[0])
    idx = associate(t, tt, max_dt_s=max_dt_s)
    ok = np.flatnonzero(idx >= 0)
    if ok.size == 0:
        raise EvaluationError(f"no truth time has an estimate within {max_dt_s} s: nothing to align on")
    # order by time, so "first" is the earliest truth sample even if the file is unsorted
    k = ok[np.argmin(tt[ok])]
    a, b = p[idx[k]], pt[k]
    # T = b (+) a^-1
    c, s = math.cos(b[2] - a[2]), math.sin(b[2] - a[2])
    return np.array([b[0] - (c * a[0] - s * a[1]), b[1] - (s * a[0] + c * a[1]), float(_wrap(b[2] - a[2]))])


def align_se2(est_t_s, est_poses, truth_t_s, truth_poses, *, max_dt_s: float = DEFAULT_MAX_DT_S) -> np.ndarray:
    """T (3,) minimising sum |R p_i + t - q_i|^2 over paired positions (Umeyama 1991 without scale).

    Rotation from the 2x2 cross-covariance of the centred positions (eq. 38-39 reduced to SE(2):
    the angle of its antisymmetric over symmetric part), translation from the centroids (eq. 41).
    Raises :class:`EvaluationError` with fewer than two pairs or when all positions coincide.
    """
    t = _times("est_t_s", est_t_s)
    p = _poses("est_poses", est_poses, t.shape[0])
    tt = _times("truth_t_s", truth_t_s)
    pt = _poses("truth_poses", truth_poses, tt.shape[0])
    idx = associate(t, tt, max_dt_s=max_dt_s)
    ok = np.flatnonzero(idx >= 0)
    if ok.size < 2:
        raise EvaluationError(f"SE(2) alignment needs at least 2 paired poses, got {ok.size}")
    a = p[idx[ok], :2]
    b = pt[ok, :2]
    ma, mb = a.mean(axis=0), b.mean(axis=0)
    ac, bc = a - ma, b - mb
    # Sigma = sum b_i a_i^T; R = rot(atan2(S_yx - S_xy, S_xx + S_yy)) maximises tr(R^T Sigma)
    sxx, sxy = float((bc[:, 0] * ac[:, 0]).sum()), float((bc[:, 0] * ac[:, 1]).sum())
    syx, syy = float((bc[:, 1] * ac[:, 0]).sum()), float((bc[:, 1] * ac[:, 1]).sum())
    num, den = syx - sxy, sxx + syy
    if math.hypot(num, den) < 1e-12 * max(1.0, float((ac * ac).sum())):
        raise EvaluationError("SE(2) alignment is degenerate: the paired positions do not spread")
    th = math.atan2(num, den)
    c, s = math.cos(th), math.sin(th)
    tx = mb[0] - (c * ma[0] - s * ma[1])
    ty = mb[1] - (s * ma[0] + c * ma[1])
    return np.array([tx, ty, th])


# -- where a run does badly --------------------------------------------------------------------------------
def bad_windows(t_s, bad, *, min_duration_s: float = 0.0) -> np.ndarray:
    """Runs of consecutive ``bad`` samples (in time order) as windows (W, 2) [t_start, t_end] [s].

    A run that lasts less than ``min_duration_s`` (end minus start) is dropped.
    """
    t = _times("t_s", t_s)
    b = np.asarray(bad, bool)
    if b.shape != t.shape:
        raise EvaluationError(f"bad {b.shape} and t_s {t.shape} differ in shape")
    order = np.argsort(t, kind="stable")
    t, b = t[order], b[order]
    edges = np.diff(np.concatenate([[0], b.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1) - 1
    w = np.column_stack([t[starts], t[ends]]) if starts.size else np.zeros((0, 2))
    return w[(w[:, 1] - w[:, 0]) >= min_duration_s] if w.size else w


def merge_windows(*windows, gap_s: float = 0.0) -> np.ndarray:
    """The union of window sets (each (W, 2)), joining windows less than ``gap_s`` apart; sorted."""
    parts = [np.asarray(w, np.float64).reshape(-1, 2) for w in windows]
    allw = np.vstack(parts) if parts else np.zeros((0, 2))
    if allw.shape[0] == 0:
        return allw
    allw = allw[np.argsort(allw[:, 0], kind="stable")]
    out = [allw[0].copy()]
    for s, e in allw[1:]:
        if s <= out[-1][1] + gap_s:
            out[-1][1] = max(out[-1][1], e)
        else:
            out.append(np.array([s, e]))
    return np.array(out)


# -- one call for a trajectory ------------------------------------------------------------------------------
ALIGNMENTS = ("none", "first", "se2")


@dataclass(frozen=True, eq=False)
class Evaluation:
    """A trajectory's relation and absolute errors; ``transform`` (3,) is the alignment applied before
    the absolute errors (None for ``align="none"``)."""

    relations: RelationErrors | None
    absolute: AbsoluteErrors | None
    align: str
    transform: np.ndarray | None
    n_poses: int

    def summary(self) -> dict:
        out: dict = {"poses": self.n_poses}
        if self.relations is not None:
            out["relations"] = self.relations.summary()
        if self.absolute is not None:
            out["absolute"] = self.absolute.summary()
            out["absolute"]["align"] = self.align
            if self.transform is not None:
                out["absolute"]["transform_xy_theta"] = [float(v) for v in self.transform]
        return out


def evaluate(
    est_t_s,
    est_poses,
    *,
    est_cov=None,
    status=None,
    relations: tuple | None = None,
    truth: tuple | None = None,
    align: str = "none",
    max_dt_s: float = DEFAULT_MAX_DT_S,
    lost_m: float = DEFAULT_LOST_M,
) -> Evaluation:
    """Score one trajectory against relations ``(t1_s, t2_s, delta)`` and/or a truth ``(t_s, poses)``.

    ``align`` puts the trajectory in the truth's frame before the absolute errors: ``"none"`` (a
    map-frame estimate), ``"first"`` (:func:`align_first_pose`: raw odometry started at the truth's
    first pose) or ``"se2"`` (:func:`align_se2`). The relation errors need no alignment.
    """
    if align not in ALIGNMENTS:
        raise EvaluationError(f"align must be one of {', '.join(ALIGNMENTS)}, got {align!r}")
    t = _times("est_t_s", est_t_s)
    p = _poses("est_poses", est_poses, t.shape[0])
    rel = None
    if relations is not None:
        t1, t2, delta = relations
        rel = relation_errors(t, p, t1, t2, delta, max_dt_s=max_dt_s)
    ab = None
    transform = None
    if truth is not None:
        tt, pt = truth
        cov = est_cov
        if align != "none":
            fit = align_first_pose if align == "first" else align_se2
            transform = fit(t, p, tt, pt, max_dt_s=max_dt_s)
            p = transform_poses(transform, p)
            if cov is not None:
                cov = transform_covariances(transform, cov)
        ab = absolute_errors(t, p, tt, pt, cov, status, lost_m=lost_m, max_dt_s=max_dt_s)
    return Evaluation(relations=rel, absolute=ab, align=align, transform=transform, n_poses=int(t.shape[0]))


def json_clean(obj):
    """``obj`` (a ``summary()`` dict) with NaN and inf turned into None: JSON has no NaN."""
    if isinstance(obj, dict):
        return {k: json_clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_clean(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
