"""Evidence over successive scans: hypotheses carried by odometry (or by matching alone), each
re-refined and re-scored at every scan, until one clearly wins.

Every hypothesis is scored on the same scans: one first seen at a later scan is carried back
through the recent motion (odometry increments, or the best hypothesis' own motion without
odometry) and scored on the scans it missed, so an old hypothesis and a new one compare on equal
evidence. The decision is the single-scan one (:func:`vecloc.globalloc.search.decide`) on the
accumulated log-likelihoods: ``found`` when the best beats every other and the reference by
``found_log_ratio``; ``ambiguous`` while several explain the scans (a symmetric corridor).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from vecloc.geometry import compose, motion_novelty, relative
from vecloc.globalloc.index import PairIndex
from vecloc.globalloc.params import GlobalParams
from vecloc.globalloc.search import (
    Candidate,
    GlobalResult,
    GlobalStatus,
    Hypothesis,
    MapData,
    ScanData,
    candidate_at,
    decide,
    null_log_likelihood,
    plausible,
    prepare_scan,
    same_pose,
    score_points,
    search,
)
from vecloc.params import EstimationParams, SegmentationParams
from vecloc.scan import Scan
from vecloc.vmap import VectorMap

__all__ = ["GlobalTracker"]


@dataclass(frozen=True, eq=False)
class _Track:
    """A hypothesis followed over scans; sums over the scans it was scored on."""

    pose: np.ndarray
    cov: np.ndarray
    log_likelihood: float
    sum_explained: float
    sum_through: float
    n_scans: int
    n_matches: int
    singular: bool  # at the last scan
    votes: float = 0.0
    origin: np.ndarray | None = None  # its pose at the tracker's first scan, when it reaches back to it
    #: some scan it was scored on fixed its position in every direction (non-parallel matches);
    #: carried by odometry along parallel walls since (no sliding), the position stays fixed
    fixed: bool = False

    @property
    def explained(self) -> float:
        return self.sum_explained / max(self.n_scans, 1)

    @property
    def through(self) -> float:
        return self.sum_through / max(self.n_scans, 1)


@dataclass(frozen=True, eq=False)
class _Past:
    sd: ScanData
    delta: tuple[float, float, float] | None  # motion from the previous scan to this one (robot frame)
    weight: float  # of its evidence


class GlobalTracker:
    """Global localization over successive scans.

    ``update(scan, odom_delta)`` takes the next scan and the robot-frame odometry increment
    (dx [m], dy [m], dtheta [rad]) since the previous update, or None (a bare scanner: hypotheses
    are then carried by matching alone, with the wider gate ``no_odom_distance_m``), and returns
    the hypotheses so far with a status. ``index``: the map's :class:`PairIndex` (built if not
    given; pass it when several trackers share a map).
    """

    def __init__(
        self,
        vector_map: VectorMap,
        params: GlobalParams | None = None,
        index: PairIndex | None = None,
        *,
        segmentation: SegmentationParams | None = None,
        estimation: EstimationParams | None = None,
        history_scans: int = 30,
    ) -> None:
        self._md = MapData.build(vector_map, params, index, estimation)
        self.params = self._md.params
        self.index = self._md.index
        self._segmentation = segmentation
        self._history: deque[_Past] = deque(maxlen=max(int(history_scans), 1))
        self._tracks: list[_Track] = []
        self._null = 0.0
        self._origins: tuple[np.ndarray | None, ...] = ()
        self.n_updates = 0
        #: refinements (matching and estimation from one pose, then a score) the last update made:
        #: its cost in units that do not depend on the machine
        self.last_refinements = 0

    def reset(self) -> None:
        """Forget every hypothesis and scan (the robot was carried, or a new start)."""
        self._history.clear()
        self._tracks = []
        self._null = 0.0
        self.n_updates = 0

    @property
    def start_poses(self) -> tuple[np.ndarray | None, ...]:
        """For each hypothesis of the last result, its pose at the tracker's first scan (carried
        back through the recorded motion), or None when it does not reach back that far."""
        return self._origins

    @property
    def hypotheses(self) -> tuple[Hypothesis, ...]:
        return self._result(GlobalStatus.NONE, 0.0, None).hypotheses

    def update(self, scan: Scan, odom_delta=None, *, poses=()) -> GlobalResult:
        """One more scan of evidence. ``poses``: poses (x, y, theta) to follow as hypotheses besides
        those the search finds (a tracker's own pose: it then competes on the same evidence)."""
        gp = self.params
        md = self._md
        sd = prepare_scan(scan, gp, self._segmentation)
        delta = None if odom_delta is None else tuple(float(v) for v in odom_delta)
        if delta is not None and (len(delta) != 3 or not all(math.isfinite(v) for v in delta)):
            from vecloc.errors import EstimationError

            raise EstimationError(f"odom_delta must be three finite numbers (dx, dy, dtheta), got {odom_delta!r}")
        first_gate = gp.track_distance_m if delta is not None else gp.no_odom_distance_m
        sticky = delta is not None  # odometry carries a fixed position along parallel walls
        self.last_refinements = 0
        # 1. carry every hypothesis to this scan, re-refine and re-score it
        moved = [self._carry(tr, sd, delta, first_gate) for tr in self._tracks]
        delta_used: tuple[float, float, float] | None = delta
        if delta is None and moved:
            # without odometry the best hypothesis' own motion stands in for it (carrying newcomers back)
            best = max(range(len(moved)), key=lambda k: self._tracks[k].log_likelihood + moved[k].log_likelihood)
            delta_used = relative(self._tracks[best].pose, moved[best].pose)
        # scans taken from about the same place are not independent evidence
        w = 1.0 if not self._history else self._novelty(delta_used)
        carried = [self._add(tr, c, w, sticky=sticky) for tr, c in zip(self._tracks, moved, strict=True)]
        self._history.append(_Past(sd, delta_used, w))
        self._null += w * null_log_likelihood(sd, gp)
        # 2. a fresh search on this scan; poses no hypothesis covers enter, scored on the past scans too
        cands, stats = search(sd, md)
        self.last_refinements += stats.n_seeds
        new = [c for c in cands if not any(same_pose(c.pose, t.pose, gp) for t in carried)]
        for c in new[: gp.max_new_per_scan]:
            carried.append(self._newcomer(c, first_gate, w, sticky=sticky))
        for p in poses:
            p = np.asarray(p, np.float64)
            if p.shape != (3,) or not np.isfinite(p).all() or any(same_pose(p, t.pose, gp) for t in carried):
                continue
            c = self._refine(sd, p, first_gate)
            if c is None:
                sc = score_points(sd, md, p)
                c = Candidate(
                    p,
                    np.diag([gp.sigma_floor_xy_m**2] * 2 + [gp.sigma_floor_theta_rad**2]),
                    sc.log_likelihood,
                    sc.explained_fraction,
                    sc.through_fraction,
                    0,
                    True,
                    0.0,
                )
            carried.append(self._newcomer(c, first_gate, w, sticky=sticky))
        # 3. merge hypotheses that converged, drop the hopeless ones
        self._tracks = self._prune(carried)
        self.n_updates += 1
        # 4. decide
        status, ratio = self._decide()
        return self._result(status, ratio, stats)

    def _refine(self, sd: ScanData, pose, first_gate: float) -> Candidate | None:
        """:func:`candidate_at` without sliding along a corridor, counted in ``last_refinements``."""
        self.last_refinements += 1
        return candidate_at(sd, self._md, pose, first_gate, slide=False)

    def refine_near(self, scan: Scan, pose, radius_m: float, step_m: float) -> Candidate | None:
        """The best pose near ``pose`` on this one scan: refined from a grid of positions ``step_m``
        apart within ``radius_m`` (the heading as given), scored like every hypothesis; None if
        nothing there matches. The tracker's state is unchanged."""
        gp = self.params
        sd = prepare_scan(scan, gp, self._segmentation)
        p0 = np.asarray(pose, np.float64)
        n = int(radius_m / step_m)
        best: Candidate | None = None
        for i in range(-n, n + 1):
            for j in range(-n, n + 1):
                if math.hypot(i, j) * step_m > radius_m + 1e-9:
                    continue
                seed = p0 + np.array([i * step_m, j * step_m, 0.0])
                c = candidate_at(sd, self._md, seed, gp.track_distance_m, slide=False)
                if c is not None and (best is None or c.log_likelihood > best.log_likelihood):
                    best = c
        return best

    def _decide(self) -> tuple[GlobalStatus, float]:
        gp = self.params
        tracks = self._tracks
        status, ratio, _ = decide(
            [t.log_likelihood for t in tracks],
            [plausible(t.explained, t.through, gp) for t in tracks],
            [t.n_scans for t in tracks],
            self._null,
            gp,
            singular=bool(tracks and not tracks[0].fixed),
        )
        return status, ratio

    # -- steps ---------------------------------------------------------------------------------------
    def _novelty(self, delta) -> float:
        """Weight of a scan's evidence: 1 once the robot has moved ``novelty_distance_m`` or turned
        ``novelty_angle_rad`` since the previous scan, less in proportion (0 standing still)."""
        if delta is None:
            return 1.0
        gp = self.params
        return min(1.0, motion_novelty(delta, gp.novelty_distance_m, gp.novelty_angle_rad))

    def _carry(self, tr: _Track, sd: ScanData, delta, first_gate: float) -> Candidate:
        """The hypothesis moved by ``delta`` (if any), refined and scored on ``sd``."""
        pred = np.array(compose(tr.pose, delta)) if delta is not None else tr.pose
        # along parallel walls the odometry carries the position (no sliding to a look-alike place)
        c = self._refine(sd, pred, first_gate)
        if c is None:
            # nothing matched: keep the prediction, score it as it is
            sc = score_points(sd, self._md, pred)
            c = Candidate(
                np.asarray(pred, np.float64),
                tr.cov,
                sc.log_likelihood,
                sc.explained_fraction,
                sc.through_fraction,
                0,
                True,
                0.0,
            )
        return c

    @staticmethod
    def _add(tr: _Track, c: Candidate, w: float, *, move: bool = True, sticky: bool = True) -> _Track:
        """``tr`` with one more scan's evidence ``c`` weighted by ``w`` (and its pose, when ``move``).
        ``sticky``: a position once fixed stays fixed (odometry carried it along parallel walls);
        without odometry only this scan's matches can fix it."""
        return _Track(
            c.pose if move else tr.pose,
            c.cov if move else tr.cov,
            tr.log_likelihood + w * c.log_likelihood,
            tr.sum_explained + c.explained_fraction,
            tr.sum_through + c.through_fraction,
            tr.n_scans + 1,
            c.n_matches if move else tr.n_matches,
            c.singular if move else tr.singular,
            tr.votes,
            tr.origin,
            (tr.fixed and sticky) or not c.singular,
        )

    def _newcomer(self, c: Candidate, first_gate: float, w: float, *, sticky: bool = True) -> _Track:
        """A hypothesis first seen at the latest scan, scored on the earlier scans as well: its pose
        is carried back through the recorded motion and refined at each earlier scan."""
        past = list(self._history)
        tr = _Track(
            c.pose,
            c.cov,
            w * c.log_likelihood,
            c.explained_fraction,
            c.through_fraction,
            1,
            c.n_matches,
            c.singular,
            c.votes,
            fixed=not c.singular,
        )
        pose = np.asarray(c.pose, np.float64)
        for k in range(len(past) - 1, 0, -1):
            d = past[k].delta
            if d is None:
                break
            # the pose at scan k-1: undo the motion from k-1 to k
            pose = np.array(compose(pose, relative(d, (0.0, 0.0, 0.0))))
            back = self._refine(past[k - 1].sd, pose, first_gate)
            if back is None:
                sc = score_points(past[k - 1].sd, self._md, pose)
                back = Candidate(
                    pose, c.cov, sc.log_likelihood, sc.explained_fraction, sc.through_fraction, 0, True, 0.0
                )
            pose = back.pose
            tr = self._add(tr, back, past[k - 1].weight, move=False)
        if not sticky:
            tr = dataclasses.replace(tr, fixed=not c.singular)
        missing = self.n_updates + 1 - tr.n_scans
        if missing == 0:
            tr = dataclasses.replace(tr, origin=pose)
        if missing > 0 and self._tracks:
            # scans it cannot be carried back to: as good as the best hypothesis there, less the entry prior
            best = max(self._tracks, key=lambda t: t.log_likelihood)
            lead = best.log_likelihood / max(best.n_scans, 1)
            tr = dataclasses.replace(tr, log_likelihood=tr.log_likelihood + missing * lead - self.params.new_log_prior)
        return tr

    def _prune(self, tracks: list[_Track]) -> list[_Track]:
        gp = self.params
        out: list[_Track] = []
        for t in sorted(tracks, key=lambda t: -t.log_likelihood):
            if out and t.log_likelihood < out[0].log_likelihood - gp.prune_log_ratio:
                break
            if any(same_pose(t.pose, o.pose, gp) for o in out):
                continue
            out.append(t)
            if len(out) >= gp.max_hypotheses:
                break
        return out

    def _result(self, status: GlobalStatus, ratio: float, stats) -> GlobalResult:
        gp = self.params
        tracks = self._tracks
        ll = np.array([t.log_likelihood for t in tracks] + [self._null])
        post = np.exp(ll - ll.max()) if ll.size else ll
        post = post[:-1] / post.sum() if ll.size else post
        hyps = tuple(
            Hypothesis(
                t.pose,
                t.cov,
                float(p),
                t.explained,
                t.through,
                t.n_scans,
                t.log_likelihood,
                t.n_matches,
                t.singular,
                t.votes,
            )
            for t, p in zip(tracks, post, strict=True)
            if plausible(t.explained, t.through, gp)
        )
        self._origins = tuple(t.origin for t in tracks if plausible(t.explained, t.through, gp))
        if stats is None:
            return GlobalResult(status, hyps, ratio)
        return GlobalResult(
            status,
            hyps,
            ratio,
            stats.n_scan_vectors,
            stats.n_scan_pairs,
            stats.n_votes,
            stats.n_seeds,
            "",
            dict(stats.timings_s),
        )
