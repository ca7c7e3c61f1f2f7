"""The reading half of :class:`app.state.AppState`: what the plots, the status line and the
health badge show, and global localization (*Where am I?*, adopting a hypothesis). A mixin."""

from __future__ import annotations

import math
import time

import numpy as np

from app.track import Frame, GlobalSearch, Track, pose_known
from vecloc.errors import VeclocError
from vecloc.geometry import wrap_angle
from vecloc.globalloc import global_localize


class ViewsMixin:
    """Plots, status, global localization (see :mod:`app.state`)."""

    # -- what the plots and the status line show ---------------------------------------------------
    def plot_track(self) -> Track:
        """The re-run's partial track while it runs (plots fill in with the progress bar), else the track."""
        bg = self._bg_track
        return bg if bg is not None and self.rerunning else self.track

    def plot_data(self) -> dict[str, np.ndarray | None]:
        """Per-scan series for the plots: time, timings [ms], 3-sigma [m, m, rad], errors, counts."""
        with self._lock:
            tr = self.plot_track()
            n = tr.n
            mask = tr.version[:n] >= 0
            idx = np.flatnonzero(mask)
            t0 = float(self._times[0]) if self._times.size else (float(tr.t[0]) if n else 0.0)
            out: dict[str, np.ndarray | None] = {
                "index": idx,
                "t_s": tr.t[idx] - t0,
                "timings_ms": tr.timings_s[idx] * 1e3,
                "sigma3": 3.0 * np.sqrt(np.maximum(np.diagonal(tr.cov[idx], axis1=1, axis2=2), 0.0)),
                "n_vectors": tr.n_vectors[idx].astype(float),
                "n_matches": tr.n_matches[idx].astype(float),
                "status": tr.status[idx],
                "pose": tr.pose[idx],
                "error": None,
                "explained": tr.explained[idx],
            }
            if self.has_truth:
                err = tr.pose[idx] - self.replay.truth_xyt[idx]
                err[:, 2] = wrap_angle(err[:, 2])
                out["error"] = err
            return out

    def scan_at_time(self, t_s: float) -> int:
        """The replay's scan nearest ``t_s`` [s] after its first one (the plots' time axis)."""
        with self._lock:
            if self.live is not None or self.replay is None or self._times.size == 0:
                raise VeclocError("jump to time: only a replay can jump (a live source runs on)")
            return int(np.argmin(np.abs(self._times - self._times[0] - float(t_s))))

    def trajectories(self) -> dict[str, np.ndarray]:
        """(K, 2) polylines: estimated (computed rows), odometry and truth (replay) in the map frame."""
        with self._lock:
            tr = self.track
            n = tr.n
            est = tr.pose[:n][tr.version[:n] >= 0, :2]
            out = {"estimated": est[np.isfinite(est).all(axis=1)]}  # no pose yet (global): no point
            if self.live is None and self.replay is not None:
                out["odometry"] = self._odom_map[:, :2]
                if self.replay.truth_xyt is not None:
                    out["truth"] = self.replay.truth_xyt[:, :2]
            return out

    def status(self) -> dict:
        """Numbers for the status line."""
        with self._lock:
            f = self.frame
            st: dict = {
                "source": self.source_name,
                "index": f.index if f else -1,
                "n_scans": self.n_scans,
                "playing": self.playing,
                "speed": self.speed,
                "replay_factor": self.replay_factor,
                "version": self.version,
                "rerun_progress": self.rerun_progress,
                "growing": self.growing,
            }
            if f is not None:
                r = f.result
                known = pose_known(r.pose)
                st.update(
                    t_s=r.t,
                    n_vectors=r.n_scan_vectors,
                    n_matches=r.n_matches,
                    status=str(r.status),
                    reason=r.reason,
                    timings_ms={k: 1e3 * v for k, v in r.timings_s.items()},
                    pose=tuple(float(v) for v in r.pose),
                    pose_known=known,
                    explained=float(r.explained),
                    view_share=float(r.view_share),
                    since_correction=self.track.since_correction(f.index) if f.index < self.track.n else None,
                    sigma3=tuple(
                        3 * math.sqrt(max(float(r.cov[i, i]), 0.0)) if np.isfinite(r.cov[i, i]) else math.nan
                        for i in range(3)
                    ),
                )
                if f.truth_xyt is not None and known:
                    e = r.pose - f.truth_xyt
                    st["error_m"] = float(np.hypot(e[0], e[1]))
                    st["error_rad"] = float(wrap_angle(e[2]))
            if self.live is not None:
                slot = self.live.slot
                st.update(
                    live_received=self.live.received,
                    live_processed=self.live_processed,
                    live_dropped=slot.dropped,
                    live_rate_hz=self.live.rate_hz,
                    recording=self.live.recording,
                    recorded=self.live.recorded,
                )
            if self.global_search is not None:
                st["global"] = self.global_search.summary()
            return st

    # -- global localization: Where am I? ----------------------------------------------------------
    def where_am_i(self, top_k: int | None = None) -> GlobalSearch:
        """Global localization on the scan on screen, with no prior pose
        (:func:`vecloc.globalloc.global_localize`, the current segmentation and estimation
        parameters); the result is kept in :attr:`global_search` until cleared or replaced."""
        with self._lock:
            f = self.frame
            if f is None:
                raise VeclocError("no scan on screen: open a source first")
            vm, params, live = self.map, self.params, self.live is not None
        index, index_s = self.pair_index(vm)  # outside the lock: the loop goes on meanwhile
        t0 = time.perf_counter()
        res = global_localize(
            vm, f.scan, index=index, segmentation=params.segmentation, estimation=params.estimation, top_k=top_k
        )
        search_s = time.perf_counter() - t0
        truth = None if f.truth_xyt is None else np.asarray(f.truth_xyt, np.float64).copy()
        gs = GlobalSearch(res, f.index, float(f.scan.t), search_s, index_s, truth, live)
        with self._lock:
            if self.map is not vm:
                raise VeclocError("the map changed during the search; search again")
            self.global_search = gs
            self.global_serial += 1
        return gs

    def clear_global(self) -> None:
        """Forget the hypotheses of the last search."""
        with self._lock:
            self._clear_global()

    def _clear_global(self) -> None:
        if self.global_search is not None:
            self.global_search = None
            self.global_serial += 1

    def adopt_hypothesis(self, i: int = 0) -> Frame | None:
        """Start the localizer again at hypothesis ``i`` of the last search (0: the best).

        Live: the localizer restarts there at once. Replay: from the scan the search ran on, the
        rows are computed again from that pose (and every re-run starts again there); the scans
        before it keep their results."""
        with self._lock:
            gs = self.global_search
            if gs is None or not gs.result.hypotheses:
                raise VeclocError("no hypothesis to adopt: press 'Where am I?' first")
            if not 0 <= i < len(gs.result.hypotheses):
                raise VeclocError(f"no hypothesis {i + 1} (there are {len(gs.result.hypotheses)})")
            hyp = gs.result.hypotheses[i]
            pose = np.asarray(hyp.pose, np.float64).copy()
            cov = np.asarray(hyp.cov, np.float64).copy()
            if self.live is not None:
                if not gs.live:
                    raise VeclocError("these hypotheses are of a replay: search again on the live scans")
                self.reset_live(pose, cov)
                return None
            if self.replay is None or gs.live:
                raise VeclocError("these hypotheses are of another source: search again")
            return self._restart_at(gs.scan_index, pose, cov)

    def set_pose(self, pose, cov=None) -> Frame | None:
        """A pose given by the user (2D Pose Estimate): the localizer starts again there, at the scan
        on screen (``cov`` None: the localizer's initial covariance). Live: at once."""
        pose = np.asarray(pose, np.float64).reshape(3).copy()
        if not np.isfinite(pose).all():
            raise VeclocError("the pose must be finite numbers")
        with self._lock:
            if self.live is not None:
                self.reset_live(pose, cov)
                return None
            if self.replay is None:
                raise VeclocError("no source: open a trial, a log or the LMS200 first")
            return self._restart_at(self.index, pose, cov)

    def _restart_at(self, k: int, pose, cov) -> Frame:
        """Replay rows from k on computed again from ``pose`` (every re-run starts again there too)."""
        with self._lock:
            self.cancel_rerun()
            self._resets[k] = (pose, cov)
            self._chain = None
            self.version += 1
            self.track.version[k:] = -1  # recomputed from the adopted pose on
            frame = self._compute_to(k)
            self._t_log = float(self._times[k])
            self.track_serial += 1
            if self.auto_rerun:
                self.start_rerun()
            return frame
