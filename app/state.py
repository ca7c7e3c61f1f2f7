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
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.sources import LiveSource, Replay, odometry_in_map
from vecloc.errors import ParameterError, VeclocError
from vecloc.extraction import extract_vectors
from vecloc.geometry import wrap_angle
from vecloc.globalloc import GlobalResult, GlobalTracker, PairIndex, build_pair_index, global_localize
from vecloc.localizer import Localizer, Status, StepResult, process_scan
from vecloc.matching import Matches
from vecloc.params import LocalizerParams, field_specs, load_params, save_params
from vecloc.scan import Scan, scan_points_xy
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

#: replay speed factors offered by the GUI
SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0)
STATUS_NAMES = tuple(s.value for s in Status)
_STATUS_CODE = {s: i for i, s in enumerate(Status)}
#: colour of each status (RGB) in the scene, the plots and exports: tracking blue / green, a kept
#: prediction orange, lost red, no pose yet (global localization) purple
STATUS_COLORS: dict[str, tuple[int, int, int]] = {
    "ok": (20, 70, 230),
    "singular": (0, 150, 150),
    "too_few_matches": (240, 140, 0),
    "rejected": (200, 110, 40),
    "lost": (220, 20, 20),
    "global": (150, 50, 200),
}
TIMING_KEYS = ("extract", "match", "estimate", "total")
_GLOBAL = _STATUS_CODE[Status.GLOBAL]


def pose_known(pose) -> bool:
    """Whether a pose is a pose (global localization reports NaN while it has no hypothesis)."""
    return bool(np.isfinite(np.asarray(pose, np.float64)).all())


@dataclass(frozen=True, eq=False)
class GlobalSearch:
    """One *Where am I?*: the result of :func:`vecloc.globalloc.global_localize` on scan
    ``scan_index`` (``t_s`` its time), the wall time of the search and of building the pair index
    (0 when it was built before), and the truth at that scan when the run has it."""

    result: GlobalResult
    scan_index: int
    t_s: float
    search_s: float
    index_s: float
    truth_xyt: np.ndarray | None = None
    live: bool = False

    def errors_m(self) -> np.ndarray | None:
        """Distance of each hypothesis from the truth [m] (None without truth)."""
        if self.truth_xyt is None or not self.result.hypotheses:
            return None
        xy = np.array([h.pose[:2] for h in self.result.hypotheses])
        return np.hypot(xy[:, 0] - self.truth_xyt[0], xy[:, 1] - self.truth_xyt[1])

    def summary(self) -> dict:
        r = self.result
        out = {
            "scan": self.scan_index,
            "status": r.status.value,
            "n_hypotheses": len(r.hypotheses),
            "search_ms": 1e3 * self.search_s,
            "index_ms": 1e3 * self.index_s,
            "reason": r.reason,
        }
        best = r.best
        if best is not None:
            out.update(
                best_pose=tuple(float(v) for v in best.pose),
                best_score=float(best.score),
                best_explained=float(best.explained_fraction),
            )
            err = self.errors_m()
            if err is not None:
                out["best_error_m"] = float(err[0])
        return out


@dataclass
class _Chain:
    """The localizer that computes a replay's rows forward: ``k`` the last row it stepped."""

    loc: Localizer
    k: int


def load_params_quietly(path: str | Path) -> LocalizerParams:
    """A parameter file read so that no error quotes it: a file that is not a parameter set
    (other sections, other names, values that are not numbers) gets one message naming nothing
    in it, so the dashboard never shows a stranger what a file holds. Range errors (numbers of a
    real parameter file) are reported as usual."""
    import json
    import tomllib

    p = Path(path)
    name = p.name
    try:
        raw = p.read_bytes()
    except OSError as err:
        raise ParameterError(f"cannot read parameter file {name}") from err
    try:
        text = raw.decode()
        data = tomllib.loads(text) if p.suffix.lower() == ".toml" else json.loads(text)
    except (ValueError, UnicodeDecodeError):
        raise ParameterError(
            f"{name} is not a readable {'TOML' if p.suffix.lower() == '.toml' else 'JSON'} file"
        ) from None
    known: dict[str, set[str]] = {}
    for s in field_specs():
        known.setdefault(s.stage, set()).add(s.name)
    ok = isinstance(data, dict) and all(
        stage in known
        and isinstance(values, dict)
        and all(k in known[stage] and isinstance(v, bool | int | float) for k, v in values.items())
        for stage, values in data.items()
    )
    if not ok:
        raise ParameterError(
            f"{name} is not a vecloc parameter file (sections {', '.join(known)} with the names of "
            "'vecloc params show', numbers or true/false)"
        )
    return LocalizerParams.from_dict(data)


class Track:
    """Per-scan results of one run. ``version[k]`` is the parameter version scan k was computed
    with (-1: never); rows of other versions are stale but still plotted until a re-run."""

    def __init__(self, capacity: int = 0) -> None:
        self.n = 0
        self._alloc(max(int(capacity), 16))
        self.n = int(capacity)

    def _alloc(self, cap: int) -> None:
        old = self.__dict__.copy()
        self.t = np.full(cap, np.nan)
        self.pose = np.full((cap, 3), np.nan)
        self.cov = np.full((cap, 3, 3), np.nan)
        self.pred_pose = np.full((cap, 3), np.nan)
        self.pred_cov = np.full((cap, 3, 3), np.nan)
        self.n_vectors = np.zeros(cap, np.int32)
        self.n_matches = np.zeros(cap, np.int32)
        self.status = np.full(cap, -1, np.int8)
        self.timings_s = np.full((cap, len(TIMING_KEYS)), np.nan)
        self.version = np.full(cap, -1, np.int64)
        self.reason = np.full(cap, "", object)
        if "t" in old:
            m = old["t"].shape[0]
            for name in ("t", "pose", "cov", "pred_pose", "pred_cov", "n_vectors", "n_matches", "status", "reason"):
                getattr(self, name)[:m] = old[name]
            self.timings_s[:m] = old["timings_s"]
            self.version[:m] = old["version"]

    @property
    def capacity(self) -> int:
        return int(self.t.shape[0])

    def store(self, k: int, res: StepResult, version: int) -> None:
        if k >= self.capacity:
            self._alloc(max(2 * self.capacity, k + 1))
        self.n = max(self.n, k + 1)
        self.t[k] = res.t
        self.pose[k] = res.pose
        self.cov[k] = res.cov
        self.pred_pose[k] = res.predicted_pose
        self.pred_cov[k] = res.predicted_cov
        self.n_vectors[k] = res.n_scan_vectors
        self.n_matches[k] = res.n_matches
        self.status[k] = _STATUS_CODE[res.status]
        self.reason[k] = res.reason
        self.timings_s[k] = [res.timings_s.get(key, np.nan) for key in TIMING_KEYS]
        self.version[k] = version

    def copy_row(self, src: Track, k: int) -> None:
        """Row k of ``src`` into this track."""
        self.n = max(self.n, k + 1)
        for name in (
            "t",
            "pose",
            "cov",
            "pred_pose",
            "pred_cov",
            "n_vectors",
            "n_matches",
            "status",
            "reason",
            "timings_s",
        ):
            getattr(self, name)[k] = getattr(src, name)[k]
        self.version[k] = src.version[k]

    def computed(self) -> np.ndarray:
        """Mask (n,) of rows computed at least once."""
        return self.version[: self.n] >= 0

    def n_computed(self) -> int:
        return int(self.computed().sum())


@dataclass(frozen=True, eq=False)
class Frame:
    """What the scene shows: scan ``index`` of ``n_scans`` and its result."""

    index: int
    n_scans: int
    scan: Scan
    result: StepResult
    truth_xyt: np.ndarray | None
    serial: int


class AppState:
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
        self.replay: Replay | None = None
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

    def open_replay(self, replay: Replay, *, use_map: bool = True, play: bool = True) -> Frame:
        """Switch to a replay (stopping a live source); its own map replaces the current one if it has one."""
        with self._lock:
            self.close_live()
            self.cancel_rerun()
            self.replay = replay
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
            res = process_scan(self.frame.scan, self.map, self.params, old.predicted_pose, old.predicted_cov)
            return self._set_frame(self.frame.index, self.frame.scan, res)
        if self.replay is None:
            return None
        return self._compute_to(self.index)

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
        res = process_scan(scan, self.map, self.params, tr.pred_pose[k], tr.pred_cov[k])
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
            th.join(timeout_s)
        return not self.rerunning

    def _rerun(self, replay: Replay, vm, params, version, bg: Track, cancel: threading.Event, resets) -> None:
        """The whole replay through one localizer (as ``vecloc localize``), started again at each
        pose adopted from global localization."""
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
            }
            if self.has_truth:
                err = tr.pose[idx] - self.replay.truth_xyt[idx]
                err[:, 2] = wrap_angle(err[:, 2])
                out["error"] = err
            return out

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
            k = gs.scan_index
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

    def close(self) -> None:
        self.cancel_rerun()
        self.close_live()
