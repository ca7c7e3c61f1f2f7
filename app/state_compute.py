"""The computing half of :class:`app.state.AppState`: localizers, the replay rows (re-processed
or computed forward by the chain), and the background re-run. A mixin: it uses the state's
attributes and lock."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np

from app.sources import Replay, odometry_in_map
from app.track import _GLOBAL, STATUS_NAMES, Frame, Track, _Chain, pose_known
from vecloc.errors import VeclocError
from vecloc.extraction import extract_vectors
from vecloc.globalloc import GlobalTracker, PairIndex, build_pair_index
from vecloc.localizer import Localizer, Status, StepResult, process_scan
from vecloc.matching import Matches
from vecloc.scan import Scan, scan_points_xy
from vecloc.vmap import VectorMap


class ComputeMixin:
    """Localizers, replay rows and the background re-run (see :mod:`app.state`)."""

    # -- localizers ---------------------------------------------------------------------------------
    def pair_index(self, vm: VectorMap | None = None) -> tuple[PairIndex, float]:
        """The pair index of ``vm`` (default: the current map) for global localization, built once
        per map; returns it and the seconds its build took now (0 when it was built before)."""
        vm = self.map if vm is None else vm
        with self._index_lock:
            cached = self._pair_index
            if cached is not None and cached[0] is vm:
                return cached[1], 0.0
            t0 = time.perf_counter()
            index = build_pair_index(vm)
            self._pair_index = (vm, index, time.perf_counter() - t0)
            return index, self._pair_index[2]

    def _new_localizer(self, init, cov=None, *, vm: VectorMap | None = None, params=None) -> Localizer:
        """A localizer at ``init`` (a pose, or ``"global"``). It gets a global tracker on the cached
        pair index when there is one (or when it starts with global localization), else it builds
        its own the first time it is lost."""
        vm = self.map if vm is None else vm
        params = self.params if params is None else params
        reloc = None
        cached = self._pair_index
        if (isinstance(init, str) and init == "global") or (cached is not None and cached[0] is vm):
            index, _ = self.pair_index(vm)
            reloc = GlobalTracker(vm, index=index, segmentation=params.segmentation, estimation=params.estimation)
        if isinstance(init, str):
            return Localizer(vm, params, init_pose=init, relocalizer=reloc)
        return Localizer(vm, params, init_pose=np.asarray(init, np.float64), init_cov=cov, relocalizer=reloc)

    def _unprocessed(self, scan: Scan, pose, cov, reason: str = "") -> StepResult:
        """A scan shown without steps 2-3 (no pose to match from): its points and vectors, status ``global``."""
        sp = self.params.segmentation
        points = scan_points_xy(scan, sp.min_range_m, sp.max_range_m)
        vectors = extract_vectors(points, sp)
        none = Matches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), 0)
        pose = np.asarray(pose, np.float64).copy()
        cov = np.asarray(cov, np.float64).copy()
        return StepResult(scan.t, pose, cov, pose, cov, Status.GLOBAL, points, vectors, none, np.zeros(4), None, reason)

    # -- replay computation ------------------------------------------------------------------------
    def _row_result(self, k: int) -> StepResult:
        """Row k (computed before) shown again: re-processed from its stored prediction with the
        current parameters. A row of these parameters keeps what the tracker decided beyond steps
        1-3 (lost, a consensus, a relocalization: its stored pose, status and reason); a row with
        no pose to start from (``global``) is shown as stored."""
        assert self.replay is not None
        tr, scan = self.track, self.replay.scans[k]
        if tr.status[k] == _GLOBAL or not pose_known(tr.pred_pose[k]):
            return self._unprocessed(scan, tr.pose[k], tr.cov[k], str(tr.reason[k]))
        res = process_scan(
            scan, self.map, self.params, tr.pred_pose[k], tr.pred_cov[k], view_share=float(tr.view_share[k])
        )
        if tr.version[k] == self.version:
            status = STATUS_NAMES[int(tr.status[k])]
            if status != res.status.value or not np.array_equal(tr.pose[k], res.pose):
                res = dataclasses.replace(
                    res, pose=tr.pose[k].copy(), cov=tr.cov[k].copy(), status=Status(status), reason=str(tr.reason[k])
                )
        return res

    def _chain_step(self, j: int) -> StepResult:
        """Row j from the localizer kept along the replay, started anew when it is not at row j-1:
        at the start (the replay's initial pose, or global localization), at a pose adopted from
        global localization, after a ``global`` row (global localization from j), or else from the
        stored prediction of row j-1 (which it re-processes first, so its odometry, motion and
        last-scan state are those of row j-1)."""
        assert self.replay is not None
        replay, tr = self.replay, self.track
        c = self._chain
        if j in self._resets:
            pose, cov = self._resets[j]
            c = _Chain(self._new_localizer(pose, cov), j - 1)
        elif c is None or c.k != j - 1:
            if j == 0:
                c = _Chain(self._new_localizer(replay.localizer_init), -1)
            elif tr.version[j - 1] < 0 or tr.status[j - 1] == _GLOBAL or not pose_known(tr.pred_pose[j - 1]):
                c = _Chain(self._new_localizer("global"), j - 1)
            else:
                c = _Chain(self._new_localizer(tr.pred_pose[j - 1], tr.pred_cov[j - 1]), j - 2)
                c.loc.step(replay.scans[j - 1])
                c.k = j - 1
        self._chain = c
        if c.loc.map is not self.map:
            c.loc.set_map(self.map)
        c.loc.set_params(self.params)
        res = c.loc.step(replay.scans[j])
        c.k = j
        return res

    def _compute_to(self, k: int) -> Frame:
        """Show row k. A row computed before (with any parameters) is re-processed from its stored
        prediction; a row never computed is reached by running the chain from the last one that was."""
        assert self.replay is not None
        tr = self.track
        if tr.version[k] >= 0:
            res = self._row_result(k)
            if tr.version[k] != self.version and res.status is not Status.GLOBAL:
                tr.store(k, res, self.version)
            self.index = k
            return self._set_frame(k, self.replay.scans[k], res)
        j = k
        while j > 0 and tr.version[j - 1] < 0:
            j -= 1
        self.index = j - 1
        return self._advance_to(k, None)

    def _advance_to(self, k: int, budget_s: float | None) -> Frame:
        """Play forward from the row on screen to row k: rows not computed with the current
        parameters are computed by the chain (:meth:`_chain_step`). With ``budget_s`` the
        computation stops early; the frame is then the last row done."""
        assert self.replay is not None
        tr, v = self.track, self.version
        bg = self._bg_track if self.rerunning else None
        t0 = time.perf_counter()
        res, j = None, self.index
        for j in range(self.index + 1, k + 1):
            if tr.version[j] != v and bg is not None and bg.version[j] == v:
                tr.copy_row(bg, j)  # the re-run got there first: take its row
            if tr.version[j] == v:
                res = None
                continue
            res = self._chain_step(j)
            tr.store(j, res, v)
            if budget_s is not None and time.perf_counter() - t0 >= budget_s:
                break
        if res is None:
            res = self._row_result(j)
        self.index = j
        return self._set_frame(j, self.replay.scans[j], res)

    def _set_frame(self, k: int, scan: Scan, res: StepResult) -> Frame:
        truth = self.replay.truth_xyt[k] if self.has_truth else None
        self.serial += 1
        self.frame = Frame(k, self.n_scans, scan, res, truth, self.serial)
        return self.frame

    # -- a replay that grows (a simulated trial whose rest comes later) ---------------------------
    def extend_replay(self, prefix: Replay, full: Replay) -> bool:
        """Grow the replay on screen from ``prefix`` to ``full``, whose first scans are ``prefix``'s
        (a simulated trial whose rest was simulated in the background). The rows computed so far,
        the scan on screen, the parameters and the chain are kept; a re-run starts over the whole.
        False (nothing changed) when ``prefix`` is no longer on screen."""
        if len(full) < len(prefix):
            raise VeclocError(f"{full.name}: {len(full)} scans cannot extend {len(prefix)}")
        times, odom = full.times_s, odometry_in_map(full.scans, full.start_pose)  # outside the lock
        with self._lock:
            cur = self.replay
            # a restart at another initial pose is the prefix with other init fields: extend that
            if cur is None or cur.scans is not prefix.scans or self.live is not None:
                return False
            self.cancel_rerun()  # its rows were the prefix's
            full = dataclasses.replace(full, init_pose=cur.init_pose, init_global=cur.init_global)
            self.replay = full
            self.growing = False
            self._times, self._odom_map = times, odom
            if self.track.capacity < len(full):
                self.track._alloc(len(full))
            self.track.n = len(full)
            f = self.frame
            if f is not None:
                self._set_frame(f.index, f.scan, f.result)
            self.track_serial += 1
            if self.auto_rerun:
                self.start_rerun()
            return True

    # -- background re-run -------------------------------------------------------------------------
    def start_rerun(self) -> threading.Thread | None:
        """Re-run the whole replay with the current parameters in a thread (restarting a running one)."""
        with self._lock:
            if self.replay is None or self.live is not None:
                return None
            self.cancel_rerun()
            cancel = threading.Event()
            self._bg_cancel = cancel
            bg = Track(len(self.replay))
            self._bg_track = bg
            self.rerun_progress = 0.0
            args = (self.replay, self.map, self.params, self.version, bg, cancel, dict(self._resets))
            self._bg_thread = threading.Thread(target=self._rerun, args=args, name="rerun", daemon=True)
            self._bg_thread.start()
            return self._bg_thread

    def cancel_rerun(self) -> None:
        """Stop a running re-run (it notices within one scan; never joined here: it may wait for our lock)."""
        self._bg_cancel.set()
        self._rerun_due = None
        self._bg_thread = None
        self._bg_track = None
        self.rerun_progress = 1.0

    @property
    def rerunning(self) -> bool:
        return self._bg_thread is not None and self._bg_thread.is_alive()

    def wait_rerun(self, timeout_s: float | None = None) -> bool:
        th = self._bg_thread
        if th is not None:
            try:
                th.join(timeout_s)
            except RuntimeError:  # set by start_rerun in another thread, not started yet
                return False
        return not self.rerunning

    def _rerun(self, replay: Replay, vm, params, version, bg: Track, cancel: threading.Event, resets) -> None:
        """The whole replay through one localizer (as ``vecloc localize``), started again at each
        pose adopted from global localization."""
        while not self.rerun_gate.wait(0.1):
            if cancel.is_set():
                return
        t0 = time.perf_counter()
        try:
            loc = self._new_localizer(replay.localizer_init, vm=vm, params=params)
            n = len(replay)
            for k, scan in enumerate(replay.scans):
                if cancel.is_set():
                    return
                if k in resets:
                    loc = self._new_localizer(*resets[k], vm=vm, params=params)
                bg.store(k, loc.step(scan), version)
                if k % 200 == 0:
                    self.rerun_progress = (k + 1) / n
                    self.track_serial += 1
                    time.sleep(0)  # let the playback and GUI threads in
        except VeclocError as err:
            self.errors.append(f"re-run failed: {err}")
            return
        with self._lock:
            if cancel.is_set() or version != self.version or self.replay is not replay:
                return
            self.track = bg
            self._bg_track = None
            self._chain = None  # its rows were the old track's
            self.rerun_progress = 1.0
            self.rerun_seconds = time.perf_counter() - t0
            self.track_serial += 1
            self._compute_to(self.index)
