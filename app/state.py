"""The dashboard's state, without a browser: map, parameters, source, playback clock and results.

One :class:`AppState` holds what every browser sees. GUI callbacks only call its methods; one
loop calls :meth:`AppState.tick` and redraws what changed. Everything here is testable with a fake
clock and no viser.

Replays keep a :class:`Track`: per-scan arrays of the pose, covariance, prediction, counts,
status and timings of the whole run. The scan on screen is re-processed from its stored
prediction (:func:`vecloc.localizer.process_scan`), so a parameter change redraws it at once and
scrubbing anywhere costs one scan. A background re-run (:meth:`AppState.start_rerun`) runs the
whole replay with the current parameters through :class:`vecloc.localizer.Localizer` and swaps
its track in when done; it is started on every change when ``auto_rerun`` is on and restarted
(not queued) when parameters change again while it runs.

Rows are computed forward by a :class:`vecloc.localizer.Localizer` kept along the replay (the
*chain*): the same steps as ``vecloc localize`` (odometry or scan-to-scan prediction, consensus,
the lost status, global localization at the start with ``init_global`` and when lost). When the
chain is not at the row before (after a seek or a re-run), a new one starts from that row's
stored prediction.

Live sources feed scans through a one-place slot (:class:`app.sources.LatestSlot`): the loop
takes the newest scan, steps the localizer and draws; frames that arrive meanwhile are dropped,
never queued.

*Where am I?* (:meth:`AppState.where_am_i`) runs :func:`vecloc.globalloc.global_localize` on the
scan on screen; :meth:`AppState.adopt_hypothesis` starts the localizer again at one of its
hypotheses (a replay from that scan on, the live localizer at once).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from app.sources import LiveSource, Replay, odometry_in_map
from app.start import StartChoice
from app.state_compute import ComputeMixin
from app.state_views import ViewsMixin
from app.track import (
    SPEEDS,
    STATUS_COLORS,
    STATUS_NAMES,
    Frame,
    GlobalSearch,
    Track,
    _Chain,
    load_params_quietly,
    pose_known,
)
from vecloc.errors import VeclocError
from vecloc.globalloc import PairIndex
from vecloc.localizer import Localizer, Status, process_scan
from vecloc.params import LocalizerParams, load_params, save_params
from vecloc.scan import Scan
from vecloc.vmap import VectorMap

__all__ = [
    "SPEEDS",
    "STATUS_COLORS",
    "STATUS_NAMES",
    "AppState",
    "Frame",
    "GlobalSearch",
    "Track",
    "load_params_quietly",
    "pose_known",
]

log = logging.getLogger(__name__)


class AppState(ComputeMixin, ViewsMixin):
    """Map, parameters, source, playback and results; thread-safe (one lock)."""

    def __init__(
        self,
        vector_map: VectorMap,
        params: LocalizerParams | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        auto_rerun: bool = True,
        loop: bool = True,
        tick_budget_s: float = 0.025,
        rerun_delay_s: float = 0.0,
    ) -> None:
        self._lock = threading.RLock()
        self.clock = clock
        self.map = vector_map
        self.params = params or LocalizerParams()
        self.version = 0
        self.auto_rerun = auto_rerun
        self.loop = loop
        self.tick_budget_s = tick_budget_s
        self.rerun_delay_s = rerun_delay_s
        self._rerun_due: float | None = None
        # background re-runs start once this is set (the dashboard holds them until a browser has
        # its first frame: a re-run would compete with that frame for the interpreter)
        self.rerun_gate = threading.Event()
        self.rerun_gate.set()
        self.replay: Replay | None = None
        self.growing = False  # the replay on screen is a prefix; the rest comes by extend_replay
        self.start = StartChoice()  # how the next source starts (the Run tab's initial pose)
        self.view_3d = False  # the 3D orbit view asked for (else the locked top-down view)
        self.live: LiveSource | None = None
        self.track = Track()
        self.index = 0
        self.frame: Frame | None = None
        self.serial = 0  # bumps whenever the frame changes
        self.track_serial = 0  # bumps whenever the track changes (plots)
        self.playing = False
        self.speed = 1.0
        self._t_log = 0.0
        self._last_tick: float | None = None
        self._factor_window: collections.deque[tuple[float, float]] = collections.deque()
        self.replay_factor = 0.0
        self._times = np.zeros(0)
        self._odom_map = np.zeros((0, 3))
        self._chain: _Chain | None = None  # the localizer computing the replay forward
        self._resets: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # replay row -> adopted (pose, cov)
        # global localization: the map's pair index (built once per map), the last Where am I?
        self._pair_index: tuple[VectorMap, PairIndex, float] | None = None
        self._index_lock = threading.Lock()
        self.global_search: GlobalSearch | None = None
        self.global_serial = 0  # bumps whenever the hypotheses change
        # background re-run
        self._bg_thread: threading.Thread | None = None
        self._bg_cancel = threading.Event()
        self._bg_track: Track | None = None
        self.rerun_progress = 1.0
        self.rerun_seconds = 0.0
        # live
        self._localizer: Localizer | None = None
        self._live_scans: list[Scan] = []
        self.live_processed = 0
        self.live_latency_s = 0.0
        self.errors: collections.deque[str] = collections.deque(maxlen=20)

    # -- sources -----------------------------------------------------------------------------------
    @property
    def source_name(self) -> str:
        if self.live is not None:
            return self.live.name
        return self.replay.name if self.replay is not None else "none"

    @property
    def n_scans(self) -> int:
        if self.live is not None:
            return self.track.n
        return len(self.replay) if self.replay is not None else 0

    @property
    def has_truth(self) -> bool:
        return self.live is None and self.replay is not None and self.replay.truth_xyt is not None

    def open_replay(self, replay: Replay, *, use_map: bool = True, play: bool = True, growing: bool = False) -> Frame:
        """Switch to a replay (stopping a live source); its own map replaces the current one if it has one.

        ``growing``: ``replay`` is the start of a longer one that :meth:`extend_replay` brings later
        (the playback waits at its last scan meanwhile instead of looping)."""
        with self._lock:
            self.close_live()
            self.cancel_rerun()
            self.replay = replay
            self.growing = bool(growing)
            if use_map and replay.map is not None:
                self.map = replay.map
            self._times = replay.times_s
            self._odom_map = odometry_in_map(replay.scans, replay.start_pose)
            self._chain = None
            self._resets = {}
            self._clear_global()
            self.version += 1
            self.track = Track(len(replay))
            self.index = 0
            self._t_log = float(self._times[0])
            self._last_tick = None
            self._factor_window.clear()
            self.playing = play
            frame = self._compute_to(0)
            self.track_serial += 1
            if self.auto_rerun:
                self.start_rerun()
            return frame

    def open_live(self, source: LiveSource, init_pose=(0.0, 0.0, 0.0)) -> None:
        """Switch to a live source (already started or not); the localizer starts at ``init_pose``
        (x, y, theta), or with ``"global"`` finds its pose by global localization."""
        with self._lock:
            self.growing = False
            self.cancel_rerun()
            self.close_live()
            self.replay = None
            self._chain = None
            self._resets = {}
            self._clear_global()
            self.live = source
            self._localizer = self._new_localizer(init_pose)
            self._live_scans = []
            self.track = Track()
            self.track.n = 0
            self._odom_map = np.zeros((0, 3))
            self._times = np.zeros(0)
            self.live_processed = 0
            self.index = 0
            self.frame = None
            self.playing = True
            self.track_serial += 1
            # the initial pose is the sensor's pose at the first scan from now on: that one is never
            # dropped for a newer one, however late the loop takes it (scans before now are)
            source.slot.hold_next()
            if not source.started:
                source.start()

    def reset_live(self, pose, cov=None) -> None:
        """Start the live localizer again from ``pose`` (x, y, theta) [m, m, rad], or with
        ``"global"`` from nothing (global localization)."""
        with self._lock:
            if self._localizer is None:
                raise VeclocError("no live source is running")
            self._localizer = self._new_localizer(pose, cov)

    def close_live(self) -> None:
        with self._lock:
            if self.live is not None:
                self.live.stop()
                self.live = None
                self._localizer = None

    # -- map and parameters ------------------------------------------------------------------------
    def set_map(self, vm: VectorMap) -> Frame | None:
        """Use another map from now on and re-process the scan on screen (hypotheses found on
        the old map are cleared)."""
        with self._lock:
            self.map = vm
            if self._localizer is not None:
                self._localizer.set_map(vm)
            self._clear_global()
            return self._changed()

    def set_params(self, params: LocalizerParams) -> Frame | None:
        """New parameters: the scan on screen is re-processed at once; a re-run follows if ``auto_rerun``."""
        with self._lock:
            self.params = params
            if self._localizer is not None:
                self._localizer.set_params(params)
            return self._changed()

    def set_param(self, stage: str, name: str, value) -> Frame | None:
        """One field changed (validated: an out-of-range value raises ParameterError, nothing changes)."""
        with self._lock:
            return self.set_params(self.params.replace(stage, **{name: value}))

    def reset_params(self) -> Frame | None:
        return self.set_params(LocalizerParams())

    def load_params_file(self, path: str | Path, *, quiet: bool = False) -> Frame | None:
        """Load a parameter file; ``quiet`` (a file named in the browser): an error never quotes the file."""
        return self.set_params(load_params_quietly(path) if quiet else load_params(path))

    def save_params_file(self, path: str | Path, *, overwrite: bool = False) -> Path:
        save_params(self.params, path, overwrite=overwrite)
        return Path(path)

    def _changed(self) -> Frame | None:
        self.version += 1
        self.cancel_rerun()
        frame = self._reprocess_current()
        if self.auto_rerun and self.replay is not None and self.live is None:
            if self.rerun_delay_s > 0:  # wait until the slider rests: no re-run competes with a drag
                self._rerun_due = time.monotonic() + self.rerun_delay_s
            else:
                self.start_rerun()
        return frame

    def _reprocess_current(self) -> Frame | None:
        if self.live is not None:
            if self.frame is None:
                return None
            old = self.frame.result
            if not pose_known(old.predicted_pose) or old.status is Status.GLOBAL:
                # no pose yet: nothing to re-process from; the scan is shown with the new segmentation
                res = self._unprocessed(self.frame.scan, old.pose, old.cov, old.reason)
                return self._set_frame(self.frame.index, self.frame.scan, res)
            res = process_scan(
                self.frame.scan, self.map, self.params, old.predicted_pose, old.predicted_cov, view_share=old.view_share
            )
            return self._set_frame(self.frame.index, self.frame.scan, res)
        if self.replay is None:
            return None
        return self._compute_to(self.index)

    # -- playback ----------------------------------------------------------------------------------
    def play(self) -> None:
        with self._lock:
            self.playing = True
            self._last_tick = None
            self._factor_window.clear()

    def pause(self) -> None:
        with self._lock:
            self.playing = False

    def set_speed(self, factor: float) -> None:
        with self._lock:
            if not factor > 0:
                raise VeclocError(f"replay speed must be positive, got {factor}")
            self.speed = float(factor)
            self._factor_window.clear()

    def step(self, n: int = 1) -> Frame | None:
        """Pause and move ``n`` scans (negative: back)."""
        with self._lock:
            self.playing = False
            return self.seek(self.index + n)

    def seek(self, k: int) -> Frame | None:
        """Show scan k (clamped to the replay); the clock jumps there."""
        with self._lock:
            if self.replay is None:
                return None
            k = int(np.clip(k, 0, len(self.replay) - 1))
            frame = self._compute_to(k)
            self._t_log = float(self._times[k])
            self._factor_window.clear()
            return frame

    def tick(self, now: float | None = None, *, wait_s: float = 0.0) -> bool:
        """Advance the source to the clock; True if the frame changed.

        Replay: the log clock runs at ``speed`` times the wall clock; every scan up to it is
        processed (within ``tick_budget_s``; if that is not enough the log clock waits for the
        computation instead of running away). Live: the newest scan is processed, older ones
        that arrived meanwhile were dropped by the slot (waits up to ``wait_s`` for one).
        """
        if self._rerun_due is not None and time.monotonic() >= self._rerun_due:
            self._rerun_due = None
            if self.auto_rerun:
                self.start_rerun()
        if self.live is not None:
            return self._tick_live(wait_s)
        with self._lock:
            now = self.clock() if now is None else now
            if self.replay is None or not self.playing:
                self._last_tick = now
                return False
            if self._last_tick is None:
                self._last_tick = now
                return False
            dt, self._last_tick = max(0.0, now - self._last_tick), now
            self._t_log += dt * self.speed
            n = len(self.replay)
            target = int(np.searchsorted(self._times, self._t_log, side="right")) - 1
            if target >= n - 1 and self.index == n - 1:
                if self.growing:  # the rest of the run is on its way: wait at the last scan
                    self._t_log = float(self._times[-1])
                    return False
                if not self.loop:
                    self.playing = False
                    return False
                # wrap around: start again from the first scan
                self._t_log = float(self._times[0])
                self._factor_window.clear()
                self._compute_to(0)
                return True
            target = min(max(target, self.index), n - 1)
            if target == self.index:
                return False
            frame = self._advance_to(target, self.tick_budget_s)
            if frame.index < target:  # behind: the clock waits for the computation
                self._t_log = float(self._times[frame.index])
            self._factor_window.append((now, float(self._times[frame.index])))
            while len(self._factor_window) > 2 and now - self._factor_window[0][0] > 2.0:
                self._factor_window.popleft()
            (w0, t0), (w1, t1) = self._factor_window[0], self._factor_window[-1]
            if w1 > w0:
                self.replay_factor = (t1 - t0) / (w1 - w0)
            if frame.index % 50 == 0 or frame.index == n - 1:
                self.track_serial += 1
            return True

    def _tick_live(self, wait_s: float) -> bool:
        src = self.live
        if src is None:
            return False
        scan = src.slot.take(wait_s)
        with self._lock:
            if self.live is not src or scan is None or self._localizer is None:
                return False
            t0 = time.monotonic()
            # a scan without odometry (a bare LMS200) is predicted at constant velocity by the localizer
            res = self._localizer.step(scan)
            k = self.track.n
            self.track.store(k, res, self.version)
            self._live_scans = [scan]  # only the newest is kept (re-processing on a parameter change)
            self.live_processed += 1
            self.live_latency_s = time.monotonic() - t0
            self._set_frame(k, scan, res)
            self.index = k
            if k % 20 == 0:
                self.track_serial += 1
            return True

    def close(self) -> None:
        self.cancel_rerun()
        self.close_live()
